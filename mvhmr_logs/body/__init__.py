"""Body models behind one interface (``base.BodyModel``): the embedded Anny, SMPL from a user's file.

``load_body_model("anny")`` or ``load_body_model("smpl", smpl_model_path=PATH)``;
keypoint layouts and mapping live in ``mvhmr_logs.body.keypoints``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mvhmr_logs.body.base import BodyModel, BodyOutput
from mvhmr_logs.errors import ConfigError

BODY_MODELS = ("anny", "smpl")


def load_body_model(
    name: str = "anny",
    smpl_model_path: str | Path | None = None,
    device: str | torch.device = "cpu",
    proportions: bool = False,
) -> BodyModel:
    """The body model ``name`` on ``device``.

    ``"anny"``: the embedded Anny (first use builds anny's cache, about a minute); with
    ``proportions``, its shape also holds the limb and back proportions (``ANNY_PROPORTIONS``).
    ``"smpl"``: SMPL through smplx from ``smpl_model_path`` (a ``.pkl``/``.npz``
    model file, or a folder holding ``SMPL_NEUTRAL.pkl``/``.npz``); raises
    ``ModelFileError`` naming what to get when it is missing or malformed.
    """
    if name == "anny":
        from mvhmr_logs.body.anny import ANNY_PROPORTIONS, AnnyBody

        return AnnyBody(local_changes=ANNY_PROPORTIONS if proportions else ()).to(device)
    if name == "smpl":
        from mvhmr_logs.body.smpl import SMPLBody

        return SMPLBody(smpl_model_path).to(device)
    raise ConfigError(f"unknown body model {name!r}; choose one of {', '.join(BODY_MODELS)}")


__all__ = ["BODY_MODELS", "BodyModel", "BodyOutput", "load_body_model"]
