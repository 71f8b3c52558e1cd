"""TokenHMR from its Lightning checkpoint and its separate ``tokenizer.pth`` (reference/backbones.md §5).

Crop, normalisation and camera as HMR2.0 (the ViT slices the 256×256 input
itself); the head decodes the body pose through pose-token probabilities and
the tokenizer's codebook + VQ decoder, adds the mean pose, and converts 6D with
the **rows** convention.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mvhmr_logs.backbones.arch_config import decoder_config, vit_config
from mvhmr_logs.backbones.checkpoint import (
    as_plain_dict,
    cfg_get,
    lightning_parts,
    load_strict,
    safe_load,
    select_prefixes,
)
from mvhmr_logs.backbones.components.pose_transformer import DecoderConfig
from mvhmr_logs.backbones.components.token_classifier import HIDDEN_DIM
from mvhmr_logs.backbones.components.vq_decoder import PoseTokenDecoder, TokenizerConfig
from mvhmr_logs.backbones.heads.smpl_head import SMPLTransformerDecoderHead
from mvhmr_logs.backbones.heads.token_head import TokenSMPLHead
from mvhmr_logs.backbones.hmr2 import HMR2Backbone, head_input_kind
from mvhmr_logs.backbones.hmr_family import HMRNet
from mvhmr_logs.backbones.mean_params import fill_mean_params
from mvhmr_logs.backbones.spec import BackboneSpec, beside, checkpoint_body
from mvhmr_logs.backbones.vit import ViT, ViTConfig
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ModelFileError

PREFIXES = ("backbone.", "smpl_head.")
_TOKENIZER_PREFIXES = ("decoder.", "quantizer.")


class TokenHMRNet(HMRNet):
    slice_before_backbone = False  # TokenHMR's ViT slices inside its forward

    def __init__(
        self,
        vit: ViTConfig,
        decoder: DecoderConfig,
        token_num: int,
        token_class_num: int,
        tokenizer: TokenizerConfig,
        mean_shape_input: bool = False,
        ief_iters: int = 1,
    ) -> None:
        super().__init__()
        self.backbone = ViT(vit, slice_input=True)
        self.smpl_head = TokenSMPLHead(decoder, token_num, token_class_num, mean_shape_input, ief_iters)
        self.tokenizer = PoseTokenDecoder(tokenizer)

    def head_kwargs(self) -> dict[str, object]:
        return {"vq": self.tokenizer}


def tokenizer_config(hparams: dict) -> TokenizerConfig:
    d = TokenizerConfig()
    arch = cfg_get(hparams, "ARCH", {}) or {}
    return TokenizerConfig(
        code_dim=int(arch.get("CODE_DIM", d.code_dim)),
        nb_code=int(arch.get("NB_CODE", d.nb_code)),
        down_t=int(arch.get("DOWN_T", d.down_t)),
        width=int(arch.get("WIDTH", d.width)),
        depth=int(arch.get("DEPTH", d.depth)),
        dilation_rate=int(arch.get("DILATION_RATE", d.dilation_rate)),
        token_size_mul=int(arch.get("TOKEN_SIZE_MUL", d.token_size_mul)),
        token_size_div=int(arch.get("TOKEN_SIZE_DIV", d.token_size_div)),
    )


def load_tokenhmr_net(
    checkpoint: str | Path, tokenizer_checkpoint: str | Path, mean_params: str | Path | None = None
) -> tuple[TokenHMRNet, dict]:
    """TokenHMR at the checkpoints' sizes; both files loaded strictly; returns ``(net, cfg)``."""
    what = "TokenHMR checkpoint"
    sd, cfg = lightning_parts(safe_load(checkpoint, what), what, checkpoint)
    sd = select_prefixes(sd, PREFIXES, what, checkpoint)
    fill_mean_params(sd, mean_params, f"{what} {checkpoint}")

    twhat = "TokenHMR tokenizer (tokenizer.pth)"
    tok = safe_load(tokenizer_checkpoint, twhat)
    if not isinstance(tok.get("net"), dict):
        raise ModelFileError(f"{twhat} {tokenizer_checkpoint} has no 'net' state dict")
    tcfg = tokenizer_config(as_plain_dict(tok.get("hparams") or {}))
    tsd = {k: v for k, v in select_prefixes(tok["net"], _TOKENIZER_PREFIXES).items() if "body_model" not in k}

    cls_w = sd.get("smpl_head.decpose.class_pred_layer.weight")
    trans_w = sd.get("smpl_head.decpose.mixer_trans.ff.0.weight")
    token_num = int(
        cfg_get(
            cfg,
            "MODEL.SMPL_HEAD.TOKENIZER.TOKEN_NUM",
            trans_w.shape[0] // HIDDEN_DIM if trans_w is not None else tcfg.num_tokens,
        )
    )
    class_num = int(
        cfg_get(
            cfg,
            "MODEL.SMPL_HEAD.TOKENIZER.TOKEN_CLASS_NUM",
            cls_w.shape[0] if cls_w is not None else tcfg.nb_code,
        )
    )
    if token_num != tcfg.num_tokens or class_num != tcfg.nb_code:
        raise ModelFileError(
            f"{twhat} {tokenizer_checkpoint} does not fit {checkpoint}: the head predicts {token_num} "
            f"tokens of {class_num} classes, the tokenizer decodes {tcfg.num_tokens} tokens of {tcfg.nb_code}"
        )
    mean_shape = head_input_kind(cfg, sd)
    dec = decoder_config(cfg, sd, token_dim=SMPLTransformerDecoderHead.token_dim(mean_shape))
    ief = int(cfg_get(cfg, "MODEL.SMPL_HEAD.IEF_ITERS", 1))
    net = TokenHMRNet(vit_config(cfg, sd), dec, token_num, class_num, tcfg, mean_shape, ief)
    main = torch.nn.ModuleDict({"backbone": net.backbone, "smpl_head": net.smpl_head})
    load_strict(main, sd, what, checkpoint)
    load_strict(net.tokenizer, tsd, twhat, tokenizer_checkpoint)
    return net, cfg


class TokenHMRBackbone(HMR2Backbone):
    """TokenHMR behind the :class:`Backbone` interface (HMR2.0's crop and camera)."""

    name = "tokenhmr"


def load_tokenhmr(
    checkpoint: str | Path,
    tokenizer_checkpoint: str | Path | None,
    body_model: BodyModel,
    mean_params: str | Path | None = None,
    component: str | None = None,
    device: str | torch.device = "cpu",
    fp16: bool = False,
) -> TokenHMRBackbone:
    """TokenHMR from ``tokenhmr_model_latest.ckpt`` + ``tokenizer.pth``."""
    if tokenizer_checkpoint is None:
        raise ModelFileError(
            "TokenHMR needs its pose tokenizer tokenizer.pth (TokenHMR's data/checkpoints): "
            "put it beside the checkpoint or pass --tokenizer-checkpoint PATH"
        )
    net, cfg = load_tokenhmr_net(checkpoint, tokenizer_checkpoint, mean_params)
    return TokenHMRBackbone(net, body_model, component, device, fp16, cfg)


CHECKPOINT_HINT = "TokenHMR's data/checkpoints/tokenhmr_model_latest.ckpt"


def build(spec: BackboneSpec) -> TokenHMRBackbone:
    """TokenHMR from ``spec.checkpoint`` and its pose tokenizer (``spec.tokenizer_checkpoint``, else
    ``tokenizer.pth`` beside the checkpoint) for the SMPL body of ``spec``."""
    checkpoint, body = checkpoint_body(spec, "tokenhmr", CHECKPOINT_HINT)
    tokenizer = beside(checkpoint, spec.tokenizer_checkpoint, "tokenizer.pth")
    return load_tokenhmr(checkpoint, tokenizer, body, spec.mean_params, spec.component, spec.device,
                         spec.fp16)
