"""HMR2.0 (4D-Humans, released "HMR2.0b") from its Lightning checkpoint (reference/backbones.md §3).

ViT-H on the 256×192 middle of a 256×256 crop (box expanded to 3:4, anti-alias
blur), HMR2.0's SMPL head (zero query token unless the config says
``mean_shape``), 6D columns convention, weak-perspective camera with f = 5000
for the 256 crop and ``f_full = 5000/256 · max(W, H)`` for the full image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mvhmr_logs.backbones.arch_config import decoder_config, vit_config
from mvhmr_logs.backbones.cameras import HMR2_FOCAL, HMR2_IMAGE_SIZE, cam_crop_to_full, hmr2_full_focal
from mvhmr_logs.backbones.checkpoint import cfg_get, lightning_parts, load_strict, safe_load, select_prefixes
from mvhmr_logs.backbones.components.pose_transformer import DecoderConfig
from mvhmr_logs.backbones.crops import HMR2_BBOX_SHAPE, CropBox, hmr2_crop_box
from mvhmr_logs.backbones.heads.smpl_head import SMPLTransformerDecoderHead
from mvhmr_logs.backbones.hmr_family import HMRFamilyBackbone, HMRNet
from mvhmr_logs.backbones.mean_params import fill_mean_params
from mvhmr_logs.backbones.spec import BackboneSpec, checkpoint_body
from mvhmr_logs.backbones.vit import ViT, ViTConfig
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.types import CameraModel

PREFIXES = ("backbone.", "smpl_head.")


class HMR2Net(HMRNet):
    def __init__(
        self, vit: ViTConfig, decoder: DecoderConfig, mean_shape_input: bool = False, ief_iters: int = 1
    ) -> None:
        super().__init__()
        self.backbone = ViT(vit)
        self.smpl_head = SMPLTransformerDecoderHead(decoder, mean_shape_input, ief_iters)


def head_input_kind(cfg: dict, sd: dict, prefix: str = "smpl_head.transformer.") -> bool:
    """True when the query token is the running prediction (``TRANSFORMER_INPUT: mean_shape``)."""
    kind = cfg_get(cfg, "MODEL.SMPL_HEAD.TRANSFORMER_INPUT")
    if kind is None:
        w = sd.get(f"{prefix}to_token_embedding.weight")
        return w is not None and w.shape[1] == SMPLTransformerDecoderHead.token_dim(True)
    return kind == "mean_shape"


def load_hmr2_net(checkpoint: str | Path, mean_params: str | Path | None = None) -> tuple[HMR2Net, dict]:
    """Build HMR2.0 at the checkpoint's sizes and load its weights strictly; returns ``(net, cfg)``."""
    what = "HMR2.0 checkpoint"
    sd, cfg = lightning_parts(safe_load(checkpoint, what), what, checkpoint)
    sd = select_prefixes(sd, PREFIXES, what, checkpoint)
    fill_mean_params(sd, mean_params, f"{what} {checkpoint}")
    mean_shape = head_input_kind(cfg, sd)
    dec = decoder_config(cfg, sd, token_dim=SMPLTransformerDecoderHead.token_dim(mean_shape))
    ief = int(cfg_get(cfg, "MODEL.SMPL_HEAD.IEF_ITERS", 1))
    net = HMR2Net(vit_config(cfg, sd), dec, mean_shape, ief)
    load_strict(net, sd, what, checkpoint)
    return net, cfg


class HMR2Backbone(HMRFamilyBackbone):
    """HMR2.0 behind the :class:`Backbone` interface."""

    name = "hmr2"

    def __init__(
        self,
        net: HMRNet,
        body_model: BodyModel,
        component: str | None = None,
        device: str | torch.device = "cpu",
        fp16: bool = False,
        cfg: dict | None = None,
    ) -> None:
        super().__init__(net, body_model, component, device, fp16)
        cfg = cfg or {}
        self.focal_crop = float(cfg_get(cfg, "EXTRA.FOCAL_LENGTH", HMR2_FOCAL))
        self.image_size = int(cfg_get(cfg, "MODEL.IMAGE_SIZE", HMR2_IMAGE_SIZE))

    def crop_box(self, bbox_xyxy: np.ndarray) -> CropBox:
        return hmr2_crop_box(bbox_xyxy, HMR2_BBOX_SHAPE)  # load_hmr2 forces BBOX_SHAPE [192, 256]

    def image_focal(self, image_rgb: np.ndarray, camera: CameraModel | None) -> float:
        h, w = image_rgb.shape[:2]
        return hmr2_full_focal(w, h, self.focal_crop, self.image_size)

    def cam_to_full(
        self,
        cam: torch.Tensor,
        box_center: torch.Tensor,
        box_size: torch.Tensor,
        img_wh: torch.Tensor,
        focal: torch.Tensor,
    ) -> torch.Tensor:
        return cam_crop_to_full(cam, box_center, box_size, img_wh, focal)


def load_hmr2(
    checkpoint: str | Path,
    body_model: BodyModel,
    mean_params: str | Path | None = None,
    component: str | None = None,
    device: str | torch.device = "cpu",
    fp16: bool = False,
) -> HMR2Backbone:
    """HMR2.0 from ``epoch=35-step=1000000.ckpt`` (Lightning) for ``body_model`` (SMPL)."""
    net, cfg = load_hmr2_net(checkpoint, mean_params)
    return HMR2Backbone(net, body_model, component, device, fp16, cfg)


CHECKPOINT_HINT = (
    "4D-Humans hmr2_data.tar.gz: logs/train/multiruns/hmr2/0/checkpoints/epoch=35-step=1000000.ckpt"
)


def build(spec: BackboneSpec) -> HMR2Backbone:
    """HMR2.0 from ``spec.checkpoint`` for the SMPL body of ``spec``."""
    checkpoint, body = checkpoint_body(spec, "hmr2", CHECKPOINT_HINT)
    return load_hmr2(checkpoint, body, spec.mean_params, spec.component, spec.device, spec.fp16)
