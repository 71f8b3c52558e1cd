"""Small HMR2.0 / CameraHMR / TokenHMR checkpoints in the official layout, with seeded random weights.

Each model is built at reduced width/depth (sizes in the checkpoint's config,
as the loaders read them), given seeded random weights, and saved as the
originals save it: a Lightning dict (``state_dict`` with ``backbone.`` /
``smpl_head.`` prefixes plus the other modules' keys, ``hyper_parameters`` with a
pickled yacs ``CfgNode``); CameraHMR's FoV estimator as ``{"state_dict"}`` with
unprefixed keys; TokenHMR's tokenizer as ``{"net", "hparams"}``. Shared by the
loader tests (test_backbones_ckpt.py) and the end-to-end runs (test_pipeline_checkpoints.py).
"""

from __future__ import annotations

from pathlib import Path

import torch
from yacs.config import CfgNode  # test extra: writes configs exactly as the originals pickle them

from mvhmr_logs.backbones.camerahmr import CameraHMRNet
from mvhmr_logs.backbones.components.pose_transformer import DecoderConfig
from mvhmr_logs.backbones.components.vq_decoder import PoseTokenDecoder, TokenizerConfig
from mvhmr_logs.backbones.fl_net import FLNet
from mvhmr_logs.backbones.heads.cliff_head import CliffSMPLHead
from mvhmr_logs.backbones.hmr2 import HMR2Net
from mvhmr_logs.backbones.hrnet import HRNetConfig
from mvhmr_logs.backbones.tokenhmr import TokenHMRNet
from mvhmr_logs.backbones.vit import ViTConfig

VIT = ViTConfig(embed_dim=32, depth=2, num_heads=2)
DEC = dict(depth=2, heads=2, dim_head=8, mlp_dim=24, context_dim=32)
TOKENIZER = TokenizerConfig(
    code_dim=8, nb_code=16, down_t=1, width=16, depth=2, dilation_rate=3, token_size_mul=1, token_size_div=4
)  # 20 tokens
HRNET = HRNetConfig(width=4, stem=8, layer1_blocks=1, modules=(1, 1, 1), blocks=1, final_channels=24)


def model_cfg(model: str) -> CfgNode:
    c = CfgNode(new_allowed=True)
    c.MODEL = CfgNode(new_allowed=True)
    c.MODEL.IMAGE_SIZE = 256
    c.MODEL.IMAGE_MEAN = [0.485, 0.456, 0.406]
    c.MODEL.IMAGE_STD = [0.229, 0.224, 0.225]
    c.MODEL.BBOX_SHAPE = [192, 256]
    c.MODEL.BACKBONE = CfgNode({"TYPE": "vit", "NUM_HEADS": VIT.num_heads})
    c.MODEL.SMPL_HEAD = CfgNode(new_allowed=True)
    c.MODEL.SMPL_HEAD.TYPE = {"tokenhmr": "token"}.get(model, "transformer_decoder")
    c.MODEL.SMPL_HEAD.TRANSFORMER_DECODER = CfgNode(dict(DEC, dropout=0.0, emb_dropout=0.0, norm="layer"))
    c.MODEL.SMPL_HEAD.JOINT_REP = "6d"
    c.MODEL.SMPL_HEAD.IEF_ITERS = 1
    if model != "camerahmr":
        c.MODEL.SMPL_HEAD.TRANSFORMER_INPUT = "zero"
    if model == "tokenhmr":
        c.MODEL.SMPL_HEAD.TOKENIZER = CfgNode(
            {
                "TOKEN_CODE_DIM": TOKENIZER.code_dim,
                "TOKEN_NUM": TOKENIZER.num_tokens,
                "TOKEN_CLASS_NUM": TOKENIZER.nb_code,
                "TOKENIZER_TYPE": "Vanilla",
            }
        )
        c.MODEL.TOKENIZER_CHECKPOINT_PATH = "data/checkpoints/tokenizer.pth"
    c.SMPL = CfgNode(
        {
            "MODEL_PATH": "data/smpl",
            "GENDER": "neutral",
            "NUM_BODY_JOINTS": 23,
            "MEAN_PARAMS": "data/smpl_mean_params.npz",
        }
    )
    c.EXTRA = CfgNode({"FOCAL_LENGTH": 5000, "NUM_LOG_IMAGES": 4, "PELVIS_IND": 39})
    c.freeze()
    return c


def _randomise(module: torch.nn.Module, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in list(module.named_parameters()) + list(module.named_buffers()):
            if name.endswith("num_batches_tracked"):
                continue
            if name.endswith("running_var"):
                t.copy_(0.5 + torch.rand(t.shape, generator=g))
            elif name.endswith("init_cam"):
                t.copy_(torch.tensor([[0.9, 0.02, -0.05]]))
            elif name.endswith("init_body_pose"):
                t.copy_(
                    torch.tensor([1.0, 0, 0, 0, 1, 0]).repeat(24)[None]
                    + 0.1 * torch.randn(t.shape, generator=g)
                )
            else:
                t.copy_(torch.randn(t.shape, generator=g) * (0.3 if t.ndim > 1 else 0.1))


def _small_net(model: str) -> torch.nn.Module:
    if model == "hmr2":
        net = HMR2Net(VIT, DecoderConfig(token_dim=1, dim=32, **DEC))
    elif model == "camerahmr":
        net = CameraHMRNet(VIT, DecoderConfig(token_dim=CliffSMPLHead.token_dim(), dim=32, **DEC))
    else:
        net = TokenHMRNet(
            VIT, DecoderConfig(token_dim=1, dim=32, **DEC), TOKENIZER.num_tokens, TOKENIZER.nb_code, TOKENIZER
        )
    _randomise(net, seed={"hmr2": 1, "camerahmr": 2, "tokenhmr": 3}[model])
    return net.eval()


def _lightning(net: torch.nn.Module, model: str) -> dict:
    sd = {k: v.clone() for k, v in net.state_dict().items() if k.startswith(("backbone.", "smpl_head."))}
    sd["smpl.body_pose_mean"] = torch.zeros(69)  # other modules' keys, as the training module saves them
    sd["discriminator.D_conv1.weight"] = torch.zeros(32, 9, 1, 1)
    return {
        "epoch": 35,
        "global_step": 1000000,
        "pytorch-lightning_version": "2.0.0",
        "state_dict": sd,
        "hyper_parameters": {"cfg": model_cfg(model)},
        "optimizer_states": [],
        "lr_schedulers": [],
    }


def write_checkpoints(d: Path, names: dict[str, str] | None = None) -> dict[str, Path]:
    """Write the three models' checkpoints (and CameraHMR's FoV / TokenHMR's tokenizer files, under their
    released names) into ``d``; ``names`` maps a model to its checkpoint's file name (default
    ``<model>.ckpt``). Returns model / ``tokenizer`` / ``fov`` → path, and the nets (``_nets``,
    ``_fov_net``)."""
    out: dict[str, Path] = {}
    nets: dict[str, torch.nn.Module] = {}
    for model in ("hmr2", "camerahmr", "tokenhmr"):
        nets[model] = net = _small_net(model)
        out[model] = d / (names or {}).get(model, f"{model}.ckpt")
        torch.save(_lightning(net, model), out[model])
    tok: PoseTokenDecoder = nets["tokenhmr"].tokenizer
    net_sd = {k: v.clone() for k, v in tok.state_dict().items()}
    net_sd["encoder.encoder.0.weight"] = torch.zeros(16, 6, 3)  # the encoder half, unused here
    hp = CfgNode(
        {
            "ARCH": CfgNode(
                {
                    "CODE_DIM": TOKENIZER.code_dim,
                    "NB_CODE": TOKENIZER.nb_code,
                    "DOWN_T": TOKENIZER.down_t,
                    "WIDTH": TOKENIZER.width,
                    "DEPTH": TOKENIZER.depth,
                    "DILATION_RATE": TOKENIZER.dilation_rate,
                    "TOKEN_SIZE_MUL": TOKENIZER.token_size_mul,
                    "TOKEN_SIZE_DIV": TOKENIZER.token_size_div,
                    "ROT_TYPE": "rot6d",
                    "QUANTIZER": "ema_reset",
                    "NB_JOINTS": 21,
                }
            )
        }
    )
    out["tokenizer"] = d / "tokenizer.pth"
    torch.save({"net": net_sd, "hparams": hp}, out["tokenizer"])
    fl = FLNet(HRNET)
    _randomise(fl, seed=4)
    with torch.no_grad():  # keep the random FoV plausible: fc3 bias 0.9 rad, small weights
        fl.fc3.weight.mul_(0.01)
        fl.fc3.bias.fill_(0.9)
    out["fov"] = d / "cam_model_cleaned.ckpt"
    torch.save({"state_dict": fl.state_dict()}, out["fov"])
    out["_nets"] = nets  # type: ignore[assignment]
    out["_fov_net"] = fl.eval()  # type: ignore[assignment]
    return out
