"""``BackboneSpec``: what a backbone is built from, and the steps every checkpoint backbone shares.

Each backbone module exposes ``build(spec: BackboneSpec)``; ``backbones.factory`` looks it up by
name. The checkpoint backbones (HMR2.0, CameraHMR, TokenHMR) predict SMPL parameters and read
their files unchanged; ``checkpoint_body`` checks the component, the checkpoint and the SMPL body
model before any file is read, each failing with a one-line error naming what to get.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, ModelFileError


@dataclass(frozen=True)
class BackboneSpec:
    """The body model a backbone predicts for and the files and settings it may need.

    ``checkpoint``: the model's weights; ``smpl_model``: the SMPL file, loaded when ``body_model``
    is None; ``mean_params``: only for a checkpoint saved without its mean-parameter buffers;
    ``fov_checkpoint`` (CameraHMR) and ``tokenizer_checkpoint`` (TokenHMR): looked for beside
    ``checkpoint`` under the released name when None. ``component`` (one of ``config.COMPONENTS``;
    None: the backbone's first) is what TTA optimises. ``focal_source="camera"`` makes CameraHMR use
    each camera's calibrated focal instead of its FoV estimate.
    """

    body_model: BodyModel | None = None
    checkpoint: str | Path | None = None
    smpl_model: str | Path | None = None
    mean_params: str | Path | None = None
    fov_checkpoint: str | Path | None = None
    tokenizer_checkpoint: str | Path | None = None
    device: str | torch.device = "cpu"
    component: str | None = None
    fp16: bool = False
    focal_source: str = "fov"


def checkpoint_body(spec: BackboneSpec, name: str, hint: str) -> tuple[str | Path, BodyModel]:
    """``(checkpoint, SMPL body)`` for checkpoint backbone ``name``, or a one-line error: a component
    it lacks (before any file is read), no checkpoint (``hint`` says which file), no SMPL body."""
    if spec.component is not None:
        from mvhmr_logs.backbones.base import check_component
        from mvhmr_logs.backbones.hmr_family import HMRFamilyBackbone

        check_component(name, HMRFamilyBackbone.components, spec.component)
    if spec.checkpoint is None:
        raise ModelFileError(f"--backbone {name} needs --checkpoint PATH ({hint})")
    return spec.checkpoint, _smpl(spec.body_model, spec.smpl_model, name, str(spec.device))


def _smpl(body_model: BodyModel | None, smpl_model: str | Path | None, name: str, device: str) -> BodyModel:
    """The SMPL body model the checkpoint backbones predict for (given, or loaded from ``smpl_model``)."""
    if body_model is not None:
        if getattr(body_model, "name", "") != "smpl":
            raise ConfigError(
                f"{name} predicts SMPL parameters but the body model is {body_model.name!r}; "
                "run with the SMPL body model (--body-model smpl --smpl-model PATH/SMPL_NEUTRAL.pkl)"
            )
        return body_model
    if smpl_model is None:
        raise ModelFileError(
            f"{name} predicts SMPL parameters: pass --smpl-model PATH/SMPL_NEUTRAL.pkl "
            "(the licensed SMPL model from smpl.is.tue.mpg.de)"
        )
    from mvhmr_logs.body import load_body_model

    return load_body_model("smpl", smpl_model_path=smpl_model, device=device)


def beside(checkpoint: str | Path, given: str | Path | None, sibling: str) -> str | Path | None:
    """``given``, else the file ``sibling`` beside ``checkpoint`` where the release puts it, else None."""
    if given is not None:
        return given
    candidate = Path(checkpoint).expanduser().parent / sibling
    return candidate if candidate.is_file() else None
