"""CameraHMR (SMPL model) from its Lightning checkpoint plus its FoV estimator (reference/backbones.md §4).

The FoV estimator (``FLNet``, ``cam_model_cleaned.ckpt``) gives each image's
focal; the crop is the raw box's longer side (no aspect expansion, no blur);
the query token carries the box (``bbox_info``) and the mean parameters; the
weak-perspective camera becomes a full-image translation with that focal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mvhmr_logs.backbones.arch_config import decoder_config, vit_config
from mvhmr_logs.backbones.cameras import bbox_info, camerahmr_cam_to_full, vfov_to_focal
from mvhmr_logs.backbones.checkpoint import lightning_parts, load_strict, safe_load, select_prefixes
from mvhmr_logs.backbones.components.pose_transformer import DecoderConfig
from mvhmr_logs.backbones.crops import CropBox, camerahmr_crop_box, flnet_input
from mvhmr_logs.backbones.fl_net import FLNet, hrnet_config_from_state_dict
from mvhmr_logs.backbones.heads.cliff_head import CliffSMPLHead
from mvhmr_logs.backbones.hmr_family import HMRFamilyBackbone, HMRNet
from mvhmr_logs.backbones.mean_params import fill_mean_params
from mvhmr_logs.backbones.spec import BackboneSpec, beside, checkpoint_body
from mvhmr_logs.backbones.vit import ViT, ViTConfig
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, ModelFileError
from mvhmr_logs.types import CameraModel

PREFIXES = ("backbone.", "smpl_head.")
# Where the focal comes from: the FoV estimator (the original), or the recording's calibration.
FOCAL_SOURCES = ("fov", "camera")


class CameraHMRNet(HMRNet):
    def __init__(self, vit: ViTConfig, decoder: DecoderConfig) -> None:
        super().__init__()
        self.backbone = ViT(vit)
        self.smpl_head = CliffSMPLHead(decoder)


def load_camerahmr_net(
    checkpoint: str | Path, mean_params: str | Path | None = None
) -> tuple[CameraHMRNet, dict]:
    """CameraHMR at the checkpoint's sizes, weights loaded strictly; returns ``(net, cfg)``."""
    what = "CameraHMR checkpoint"
    sd, cfg = lightning_parts(safe_load(checkpoint, what), what, checkpoint)
    sd = select_prefixes(sd, PREFIXES, what, checkpoint)
    fill_mean_params(sd, mean_params, f"{what} {checkpoint}")
    net = CameraHMRNet(vit_config(cfg, sd), decoder_config(cfg, sd, token_dim=CliffSMPLHead.token_dim()))
    load_strict(net, sd, what, checkpoint)
    return net, cfg


def load_flnet(checkpoint: str | Path) -> FLNet:
    """The FoV estimator from ``cam_model_cleaned.ckpt`` (``state_dict``, unprefixed keys), strictly."""
    what = "CameraHMR FoV-estimator checkpoint (cam_model_cleaned.ckpt)"
    ckpt = safe_load(checkpoint, what)
    sd = ckpt.get("state_dict", ckpt)
    try:
        hr = hrnet_config_from_state_dict(sd)
    except KeyError as exc:
        raise ModelFileError(f"{what} {checkpoint} does not hold the FLNet weights: {exc.args[0]}") from None
    net = FLNet(hr)
    load_strict(net, sd, what, checkpoint)
    return net


class CameraHMRBackbone(HMRFamilyBackbone):
    """CameraHMR behind the :class:`Backbone` interface; ``K`` is the FoV estimator's."""

    name = "camerahmr"
    antialias = False

    def __init__(
        self,
        net: HMRNet,
        fov_net: FLNet,
        body_model: BodyModel,
        component: str | None = None,
        device: str | torch.device = "cpu",
        fp16: bool = False,
        bgr_input: bool = False,
        focal_source: str = "fov",
    ) -> None:
        super().__init__(net, body_model, component, device, fp16)
        if focal_source not in FOCAL_SOURCES:
            raise ConfigError(f"CameraHMR focal_source must be one of {FOCAL_SOURCES}, got {focal_source!r}")
        self.focal_source = focal_source
        self.fov_net = fov_net.to(self.device).eval()
        for p in self.fov_net.parameters():
            p.requires_grad_(False)
        # Training crops are RGB; the released demo feeds BGR (reference/backbones.md §4.1, UNCONFIRMED).
        self.bgr_input = bgr_input

    def crop_box(self, bbox_xyxy: np.ndarray) -> CropBox:
        return camerahmr_crop_box(bbox_xyxy)

    @torch.no_grad()
    def image_focal(self, image_rgb: np.ndarray, camera: CameraModel | None) -> float:
        """FoV-estimator focal; with ``focal_source="camera"`` the calibrated one where there is one."""
        h = image_rgb.shape[0]
        if self.focal_source == "camera" and camera is not None and camera.has_intrinsics:
            scale = h / camera.height if camera.height else 1.0  # calibration at another resolution
            return float(camera.K[0, 0] + camera.K[1, 1]) / 2.0 * scale
        x = flnet_input(image_rgb)[None].to(self.device)
        with self._autocast():
            vfov = float(self.fov_net(x)[0, 1].float())
        return vfov_to_focal(vfov, h)

    def bbox_info(
        self, box_center: torch.Tensor, box_size: torch.Tensor, img_wh: torch.Tensor, focal: torch.Tensor
    ) -> torch.Tensor:
        return bbox_info(box_center, box_size, img_wh, focal)

    def cam_to_full(
        self,
        cam: torch.Tensor,
        box_center: torch.Tensor,
        box_size: torch.Tensor,
        img_wh: torch.Tensor,
        focal: torch.Tensor,
    ) -> torch.Tensor:
        return camerahmr_cam_to_full(cam, box_center, box_size, img_wh, focal)


def load_camerahmr(
    checkpoint: str | Path,
    fov_checkpoint: str | Path | None,
    body_model: BodyModel,
    mean_params: str | Path | None = None,
    component: str | None = None,
    device: str | torch.device = "cpu",
    fp16: bool = False,
    focal_source: str = "fov",
) -> CameraHMRBackbone:
    """CameraHMR from ``camerahmr_checkpoint_cleaned.ckpt`` + ``cam_model_cleaned.ckpt``.

    ``focal_source="camera"`` conditions on (and converts with) each camera's
    calibrated focal instead of the FoV estimate, where the recording has one.
    """
    if fov_checkpoint is None:
        raise ModelFileError(
            "CameraHMR needs its FoV estimator cam_model_cleaned.ckpt (CameraHMR's data/pretrained-models): "
            "put it beside the checkpoint or pass --fov-checkpoint PATH"
        )
    net, _ = load_camerahmr_net(checkpoint, mean_params)
    return CameraHMRBackbone(
        net, load_flnet(fov_checkpoint), body_model, component, device, fp16, focal_source=focal_source
    )


CHECKPOINT_HINT = "CameraHMR's data/pretrained-models/camerahmr_checkpoint_cleaned.ckpt"


def build(spec: BackboneSpec) -> CameraHMRBackbone:
    """CameraHMR from ``spec.checkpoint`` and its FoV estimator (``spec.fov_checkpoint``, else
    ``cam_model_cleaned.ckpt`` beside the checkpoint) for the SMPL body of ``spec``."""
    checkpoint, body = checkpoint_body(spec, "camerahmr", CHECKPOINT_HINT)
    fov = beside(checkpoint, spec.fov_checkpoint, "cam_model_cleaned.ckpt")
    return load_camerahmr(checkpoint, fov, body, spec.mean_params, spec.component, spec.device, spec.fp16,
                          spec.focal_source)
