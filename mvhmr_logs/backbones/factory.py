"""``make_backbone``: pick a single-view backbone by name, from the files the user gives.

``blazepose-fit`` (the embedded default, no files) is built lazily so that
importing this module loads no checkpoint code; ``hmr2``, ``camerahmr`` and
``tokenhmr`` load their checkpoints unchanged, each failing with a one-line
error naming the file to get when one is missing. No downloads.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, ModelFileError

BACKBONES = ("blazepose-fit", "hmr2", "camerahmr", "tokenhmr")
CHECKPOINT_HINT = {
    "hmr2": "4D-Humans hmr2_data.tar.gz: logs/train/multiruns/hmr2/0/checkpoints/epoch=35-step=1000000.ckpt",
    "camerahmr": "CameraHMR's data/pretrained-models/camerahmr_checkpoint_cleaned.ckpt",
    "tokenhmr": "TokenHMR's data/checkpoints/tokenhmr_model_latest.ckpt",
}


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


# Auxiliary files the originals keep beside the main checkpoint, found there when not given.
SIBLING_FILES = {"camerahmr": "cam_model_cleaned.ckpt", "tokenhmr": "tokenizer.pth"}


def _beside(checkpoint: str | Path, given: str | Path | None, name: str) -> str | Path | None:
    if given is not None:
        return given
    candidate = Path(checkpoint).expanduser().parent / SIBLING_FILES[name]
    return candidate if candidate.is_file() else None


def make_backbone(
    name: str,
    body_model: BodyModel | None,
    checkpoint: str | Path | None = None,
    smpl_model: str | Path | None = None,
    mean_params: str | Path | None = None,
    fov_checkpoint: str | Path | None = None,
    tokenizer_checkpoint: str | Path | None = None,
    device: str | torch.device = "cpu",
    component: str | None = None,
    fp16: bool = False,
    focal_source: str = "fov",
):
    """The backbone called ``name`` (one of :data:`BACKBONES`) for ``body_model``.

    Checkpoint backbones need ``checkpoint`` and the SMPL body model (given as
    ``body_model`` or loaded from ``smpl_model``); CameraHMR also
    ``fov_checkpoint``, TokenHMR ``tokenizer_checkpoint`` (each looked for beside
    ``checkpoint`` under its released name when not given, as the releases ship them). ``mean_params`` is
    needed only for a checkpoint saved without the mean-parameter buffers.
    ``focal_source="camera"`` makes CameraHMR use each camera's calibrated focal
    instead of its FoV estimate (the others have a fixed focal convention).
    ``component`` (one of ``config.COMPONENTS``; None: the backbone's first) is what TTA optimises;
    one the backbone lacks is a one-line ``ConfigError``.
    """
    if name == "blazepose-fit":
        if body_model is None:
            raise ConfigError("blazepose-fit needs a body model")
        from mvhmr_logs.backbones.blazepose_fit import BlazePoseFitBackbone

        return BlazePoseFitBackbone(body_model, component=component, device=str(device))
    if name not in CHECKPOINT_HINT:
        raise ConfigError(f"unknown backbone {name!r}; choose one of {', '.join(BACKBONES)}")
    if component is not None:  # before any file is read
        from mvhmr_logs.backbones.base import check_component
        from mvhmr_logs.backbones.hmr_family import HMRFamilyBackbone

        check_component(name, HMRFamilyBackbone.components, component)
    if checkpoint is None:
        raise ModelFileError(f"--backbone {name} needs --checkpoint PATH ({CHECKPOINT_HINT[name]})")
    body = _smpl(body_model, smpl_model, name, str(device))
    if name == "hmr2":
        from mvhmr_logs.backbones.hmr2 import load_hmr2

        return load_hmr2(checkpoint, body, mean_params, component, device, fp16)
    if name == "camerahmr":
        from mvhmr_logs.backbones.camerahmr import load_camerahmr

        fov = _beside(checkpoint, fov_checkpoint, name)
        return load_camerahmr(checkpoint, fov, body, mean_params, component, device, fp16, focal_source)
    from mvhmr_logs.backbones.tokenhmr import load_tokenhmr

    tokenizer = _beside(checkpoint, tokenizer_checkpoint, name)
    return load_tokenhmr(checkpoint, tokenizer, body, mean_params, component, device, fp16)
