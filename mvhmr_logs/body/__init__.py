"""Body models behind one interface (``base.BodyModel``): the embedded Anny, SMPL from a user's file.

``load_body_model("anny")`` or ``load_body_model("smpl", smpl_model_path=PATH)``. ``BODY_MODELS``
maps each name to the module whose ``build(spec: BodySpec)`` makes it, imported only when that
model is built; keypoint layouts and mapping live in ``mvhmr_logs.body.keypoints``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mvhmr_logs import registry
from mvhmr_logs.body.base import BodyModel, BodyOutput, BodySpec

BODY_MODELS: dict[str, str] = {
    "anny": "mvhmr_logs.body.anny",
    "smpl": "mvhmr_logs.body.smpl",
}


def build_body_model(name: str, spec: BodySpec) -> BodyModel:
    """The body model called ``name`` (a key of ``BODY_MODELS``) built from ``spec``."""
    return registry.build(BODY_MODELS, "body model", name, spec)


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
    return build_body_model(name, BodySpec(smpl_model_path, device, proportions))


__all__ = ["BODY_MODELS", "BodyModel", "BodyOutput", "BodySpec", "build_body_model", "load_body_model"]
