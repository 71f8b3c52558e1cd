"""HMR2.0 / CameraHMR / TokenHMR from checkpoints in the official layout (small random weights).

Each model is built at reduced width/depth (sizes in the checkpoint's config,
as the loaders read them), given seeded random weights, and saved as the
originals save it: a Lightning dict (``state_dict`` with ``backbone.`` /
``smpl_head.`` prefixes plus the other modules' keys, ``hyper_parameters`` with a
pickled yacs ``CfgNode``); CameraHMR's FoV estimator as ``{"state_dict"}`` with
unprefixed keys; TokenHMR's tokenizer as ``{"net", "hparams"}``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from ckpt_files import DEC, TOKENIZER, VIT, write_checkpoints
from ckpt_files import model_cfg as _cfg
from yacs.config import CfgNode  # test extra: writes configs exactly as the originals pickle them

from mvhmr_logs.backbones.camerahmr import CameraHMRNet
from mvhmr_logs.backbones.cameras import cam_crop_to_full, camerahmr_cam_to_full
from mvhmr_logs.backbones.checkpoint import safe_load
from mvhmr_logs.backbones.components.pose_transformer import DecoderConfig
from mvhmr_logs.backbones.components.vq_decoder import PoseTokenDecoder, TokenizerConfig
from mvhmr_logs.backbones.crops import crop_patch, hmr2_crop_box, normalise
from mvhmr_logs.backbones.factory import make_backbone
from mvhmr_logs.backbones.fl_net import FLNet
from mvhmr_logs.backbones.heads.cliff_head import CliffSMPLHead
from mvhmr_logs.backbones.hmr2 import HMR2Net
from mvhmr_logs.backbones.hrnet import HRNetConfig
from mvhmr_logs.backbones.vit import ViTConfig
from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.geometry.rotations import sixd_to_rotmat
from mvhmr_logs.types import CameraModel, Detections, FrameSet, LazyImage, PersonDetection

IMAGE_WH = (320, 240)
BOXES = {"cam_a": [100.0, 40.0, 180.0, 220.0], "cam_b": [60.0, 30.0, 260.0, 200.0]}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return write_checkpoints(tmp_path_factory.mktemp("ckpts"))


@pytest.fixture(scope="module")
def smpl_body(tmp_path_factory: pytest.TempPathFactory):
    from mvhmr_logs.eval.fake_smpl import write_fake_smpl

    path = write_fake_smpl(tmp_path_factory.mktemp("smpl") / "SMPL_NEUTRAL.pkl")
    from mvhmr_logs.body import load_body_model

    return load_body_model("smpl", smpl_model_path=path)


def _load(model: str, files: dict, body, component: str | None = None):
    return make_backbone(
        model,
        body,
        checkpoint=files[model],
        fov_checkpoint=files["fov"],
        tokenizer_checkpoint=files["tokenizer"],
        component=component,
    )


def _scene(seed: int = 0) -> tuple[FrameSet, Detections]:
    rng = np.random.default_rng(seed)
    w, h = IMAGE_WH
    images, cams, dets = {}, {}, {}
    for name, box in BOXES.items():
        img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        images[name] = LazyImage(decoder=lambda img=img: img, encoding="rgb8", width=w, height=h)
        cams[name] = CameraModel(
            name=name, width=w, height=h, K=np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
        )
        dets[name] = (PersonDetection(bbox_xyxy=np.array(box), keypoints=np.zeros((17, 3)), layout="coco17"),)
    fs = FrameSet(
        frame_index=0,
        timestamp_ns=0,
        images=images,
        cameras=cams,
        stamps_ns={n: 0 for n in images},
        skew_ns=0,
    )
    return fs, Detections(frame_index=0, per_camera=dets)


MODELS = ("hmr2", "camerahmr", "tokenhmr")


# --- (a) strict loading, with the official names -----------------------------------------------
OFFICIAL_KEYS = [
    "backbone.patch_embed.proj.weight",
    "backbone.pos_embed",
    "backbone.blocks.0.norm1.weight",
    "backbone.blocks.0.attn.qkv.weight",
    "backbone.blocks.0.attn.qkv.bias",
    "backbone.blocks.0.attn.proj.weight",
    "backbone.blocks.0.norm2.bias",
    "backbone.blocks.0.mlp.fc1.weight",
    "backbone.blocks.0.mlp.fc2.bias",
    "backbone.last_norm.weight",
    "smpl_head.transformer.to_token_embedding.weight",
    "smpl_head.transformer.pos_embedding",
    "smpl_head.transformer.transformer.layers.0.0.norm.weight",
    "smpl_head.transformer.transformer.layers.0.0.fn.to_qkv.weight",
    "smpl_head.transformer.transformer.layers.0.0.fn.to_out.0.weight",
    "smpl_head.transformer.transformer.layers.1.1.fn.to_q.weight",
    "smpl_head.transformer.transformer.layers.1.1.fn.to_kv.weight",
    "smpl_head.transformer.transformer.layers.1.2.fn.net.0.weight",
    "smpl_head.transformer.transformer.layers.1.2.fn.net.3.bias",
    "smpl_head.decshape.weight",
    "smpl_head.deccam.bias",
    "smpl_head.init_body_pose",
    "smpl_head.init_betas",
    "smpl_head.init_cam",
]
MODEL_KEYS = {
    "hmr2": ["smpl_head.decpose.weight"],
    "camerahmr": ["smpl_head.decpose.weight", "smpl_head.deckp.weight"],
    "tokenhmr": [
        "smpl_head.decpose_grot.weight",
        "smpl_head.decpose_hands.bias",
        "smpl_head.decpose.mixer_trans.ff.0.weight",
        "smpl_head.decpose.mixer_trans.ff.1.weight",
        "smpl_head.decpose.mixer_head.3.layernorm1.weight",
        "smpl_head.decpose.mixer_head.0.MLP_token.ff.0.weight",
        "smpl_head.decpose.mixer_head.0.MLP_channel.ff.3.weight",
        "smpl_head.decpose.mixer_norm_layer.ff.0.weight",
        "smpl_head.decpose.class_pred_layer.weight",
    ],
}


@pytest.mark.parametrize("model", MODELS)
def test_official_names_and_strict_load(model: str, files: dict, smpl_body) -> None:
    saved = torch.load(files[model], weights_only=False)["state_dict"]
    for key in OFFICIAL_KEYS + MODEL_KEYS[model]:
        assert key in saved, key
    bb = _load(model, files, smpl_body)
    loaded = bb.net.state_dict()
    for key, value in saved.items():
        if key.startswith(("backbone.", "smpl_head.")):
            assert torch.equal(loaded[key], value), key
    assert tuple(bb.net.backbone.pos_embed.shape) == (1, 193, VIT.embed_dim)  # 16×12 patches + 1


def test_tokenizer_and_fov_names(files: dict) -> None:
    tok = torch.load(files["tokenizer"], weights_only=False)["net"]
    assert tok["quantizer.codebook"].shape == (TOKENIZER.nb_code, TOKENIZER.code_dim)
    for key in (
        "decoder.decoder.0.weight",
        "decoder.decoder.3.weight",
        "decoder.decoder.14.0.model.0.conv1.weight",
        "decoder.decoder.14.0.model.1.conv2.bias",
        "decoder.decoder.14.1.weight",
        "decoder.decoder.15.weight",
    ):
        assert key in tok, key
    fov = torch.load(files["fov"], weights_only=False)["state_dict"]
    for key in (
        "backbone.conv1.weight",
        "backbone.layer1.0.downsample.0.weight",
        "backbone.transition1.1.0.0.weight",
        "backbone.stage2.0.branches.1.0.conv2.weight",
        "backbone.stage3.0.fuse_layers.2.0.1.0.weight",
        "backbone.stage4.0.fuse_layers.0.3.0.weight",
        "backbone.final_layer.weight",
        "backbone.downsample_stage_1.6.weight",
        "backbone.downsample_stage_3.1.running_var",
        "fc1.weight",
        "fc2.weight",
        "fc3.bias",
    ):
        assert key in fov, key


# --- (b) a renamed or resized key is reported by name ---------------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_renamed_key_is_reported(model: str, files: dict, smpl_body, tmp_path: Path) -> None:
    ckpt = torch.load(files[model], weights_only=False)
    sd = ckpt["state_dict"]
    sd["smpl_head.deccam_v2.weight"] = sd.pop("smpl_head.deccam.weight")
    bad = tmp_path / "renamed.ckpt"
    torch.save(ckpt, bad)
    with pytest.raises(ModelFileError) as err:
        make_backbone(
            model,
            smpl_body,
            checkpoint=bad,
            fov_checkpoint=files["fov"],
            tokenizer_checkpoint=files["tokenizer"],
        )
    msg = str(err.value)
    assert "missing 1: smpl_head.deccam.weight" in msg and "unexpected 1: smpl_head.deccam_v2.weight" in msg
    assert "\n" not in msg


def test_resized_key_and_tokenizer_key_reported(files: dict, smpl_body, tmp_path: Path) -> None:
    ckpt = torch.load(files["hmr2"], weights_only=False)
    ckpt["state_dict"]["smpl_head.decshape.weight"] = torch.zeros(11, 32)
    torch.save(ckpt, tmp_path / "resized.ckpt")
    with pytest.raises(
        ModelFileError, match=r"shape mismatch 1: smpl_head.decshape.weight \(11, 32\)≠\(10, 32\)"
    ):
        make_backbone("hmr2", smpl_body, checkpoint=tmp_path / "resized.ckpt")
    tok = torch.load(files["tokenizer"], weights_only=False)
    tok["net"]["decoder.decoder.15.bias_old"] = tok["net"].pop("decoder.decoder.15.bias")
    torch.save(tok, tmp_path / "tokenizer.pth")
    with pytest.raises(ModelFileError, match=r"tokenizer.*missing 1: decoder.decoder.15.bias"):
        make_backbone(
            "tokenhmr",
            smpl_body,
            checkpoint=files["tokenhmr"],
            tokenizer_checkpoint=tmp_path / "tokenizer.pth",
        )


# --- the allow-list ---------------------------------------------------------------------------------
class NotAConfig:
    """A class no allow-list admits (stands for anything a hostile checkpoint could pickle)."""

    def __init__(self) -> None:
        self.payload = "x"


def test_allow_list_admits_cfgnode_and_refuses_other_classes(files: dict, smpl_body, tmp_path: Path) -> None:
    ckpt = safe_load(files["hmr2"], "HMR2.0 checkpoint")
    cfg = ckpt["hyper_parameters"]["cfg"]
    assert isinstance(cfg, dict) and not isinstance(cfg, CfgNode)  # plain dicts, yacs never runs
    assert cfg["MODEL"]["SMPL_HEAD"]["TRANSFORMER_DECODER"]["depth"] == DEC["depth"]
    for bad_obj, name in (
        (NotAConfig(), "NotAConfig"),
        (argparse.Namespace(lr=1), "argparse.Namespace"),
        (os.system, "system"),
    ):
        bad = tmp_path / "bad.ckpt"
        torch.save({"state_dict": {}, "hyper_parameters": {"cfg": _cfg("hmr2"), "extra": bad_obj}}, bad)
        with pytest.raises(
            ModelFileError, match="refused: it pickles .* not on the allow-list"
        ) as err:
            safe_load(bad, "HMR2.0 checkpoint")
        assert name in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ModelFileError, match="refused"):
        make_backbone("hmr2", smpl_body, checkpoint=bad)


# --- (c) decode(state) equals the full forward output -----------------------------------------------
def _reference_forward(model: str, files: dict, fs: FrameSet, det: Detections) -> dict[str, dict]:
    """The forward pass composed independently of the backbone wrapper (crop → net → 6D → camera)."""
    net = files["_nets"][model]
    out = {}
    for cam in fs.images:
        rgb = fs.images[cam].decode()
        h, w = rgb.shape[:2]
        box = np.array(det.per_camera[cam][0].bbox_xyxy)
        if model == "camerahmr":
            from mvhmr_logs.backbones.cameras import bbox_info, vfov_to_focal
            from mvhmr_logs.backbones.crops import camerahmr_crop_box, flnet_input

            crop = camerahmr_crop_box(box)
            vfov = float(files["_fov_net"](flnet_input(rgb)[None])[0, 1])
            focal = vfov_to_focal(vfov, h)
            x = normalise(crop_patch(rgb, crop, antialias=False))[None]
            info = bbox_info(
                torch.tensor([crop.center]),
                torch.tensor([crop.size]),
                torch.tensor([[w, h]], dtype=torch.float32),
                focal,
            )
            head = net(x, bbox_info=info)
            transl = camerahmr_cam_to_full(
                head.cam,
                torch.tensor([crop.center]),
                torch.tensor([crop.size]),
                torch.tensor([[w, h]], dtype=torch.float32),
                focal,
            )
        else:
            crop = hmr2_crop_box(box)
            focal = 5000 / 256 * max(w, h)
            x = normalise(crop_patch(rgb, crop, antialias=True))[None]
            head = net(x)
            transl = cam_crop_to_full(
                head.cam,
                torch.tensor([crop.center]),
                torch.tensor([crop.size]),
                torch.tensor([[w, h]], dtype=torch.float32),
                focal,
            )
        conv = "rows" if model == "tokenhmr" else "columns"
        rot = sixd_to_rotmat(head.pose_6d.reshape(1, 24, 6), conv)
        out[cam] = {
            "global_orient": rot[0, 0],
            "body_pose": rot[0, 1:],
            "shape": head.betas[0],
            "transl": transl[0],
            "focal": focal,
        }
    return out


# The decoder-weights state shares one code path across the three; it is checked on HMR2.0 (heavier).
@pytest.mark.parametrize(
    ("model", "component"),
    [(m, c) for m in MODELS for c in ("learned_token", "query_token", "params")] + [("hmr2", "decoder")],
)
def test_decode_equals_forward(model: str, component: str, files: dict, smpl_body) -> None:
    bb = _load(model, files, smpl_body, component)
    fs, det = _scene()
    with torch.no_grad():
        ref = _reference_forward(model, files, fs, det)
    ests = bb.estimate(fs, det)
    assert [e.camera for e in ests] == list(BOXES)
    for est in ests:
        r = ref[est.camera]
        for key in ("global_orient", "body_pose", "shape", "transl"):
            np.testing.assert_allclose(getattr(est, key), r[key].numpy(), rtol=1e-4, atol=1e-5, err_msg=key)
        decoded = bb.decode(est.state)
        for key in ("global_orient", "body_pose", "shape", "transl"):
            # query_token decodes re-run the six decoder layers in float32: 1e-5 is the reassociation noise.
            np.testing.assert_allclose(getattr(decoded, key).numpy(), getattr(est, key), rtol=1e-5, atol=5e-5)
        assert est.K[0, 0] == pytest.approx(r["focal"], rel=1e-5)
    # Batched decode over stacked views equals the per-view decodes, and is differentiable.
    stacked = {k: torch.stack([e.state[k] for e in ests]) for k in ests[0].state}
    trainable = bb.trainable_state(stacked)
    assert trainable and not any(k.startswith("const_") for k in trainable)
    leaves = {k: v.clone().requires_grad_(True) for k, v in trainable.items()}
    out = bb.decode({**stacked, **leaves})
    np.testing.assert_allclose(
        out.transl.detach().numpy(), np.stack([e.transl for e in ests]), rtol=1e-5, atol=1e-6
    )
    two_lead = bb.decode({k: v[None] for k, v in stacked.items()})  # [frames, views, ...] as TTA batches
    np.testing.assert_allclose(two_lead.body_pose[0].numpy(), out.body_pose.detach().numpy(), atol=1e-5)
    (out.body_pose.sum() + out.transl.sum() + out.shape.sum()).backward()
    assert any(
        v.grad is not None and torch.isfinite(v.grad).all() and v.grad.abs().sum() > 0
        for v in leaves.values()
    )


# --- (d) shapes and the camera conversion on a known crop --------------------------------------------
def test_hmr2_crop_and_camera_on_known_box(files: dict, smpl_body) -> None:
    box = hmr2_crop_box(np.array([100.0, 50.0, 300.0, 450.0]))  # 200×400 → 300×400 at 3:4 → side 400
    assert box.center == (200.0, 250.0) and box.size == pytest.approx(400.0)
    bb = _load("hmr2", files, smpl_body, "params")
    w, h = 640, 480
    state = {
        "pose_6d": torch.tensor([1.0, 0, 0, 0, 1, 0]).repeat(24),
        "betas": torch.zeros(10),
        "cam": torch.tensor([0.8, 0.1, -0.2]),
        "const_box_center": torch.tensor([200.0, 250.0]),
        "const_box_size": torch.tensor(400.0),
        "const_img_wh": torch.tensor([float(w), float(h)]),
        "const_focal": torch.tensor(5000 / 256 * 640),
    }
    out = bb.decode(state)
    # f_full = 12500; s·b = 320 → tz = 2·12500/320; tx = 0.1 + 2(200 − 320)/320; ty = −0.2 + 2(250 − 240)/320.
    np.testing.assert_allclose(out.transl.numpy(), [0.1 - 0.75, -0.2 + 0.0625, 78.125], rtol=1e-5)
    assert (
        out.global_orient.shape == (3, 3) and out.body_pose.shape == (23, 3, 3) and out.shape.shape == (10,)
    )
    np.testing.assert_allclose(out.body_pose.numpy(), np.broadcast_to(np.eye(3), (23, 3, 3)), atol=1e-6)


def test_camerahmr_camera_and_bbox_info() -> None:
    from mvhmr_logs.backbones.cameras import bbox_info

    c, b, wh = torch.tensor([200.0, 250.0]), torch.tensor(400.0), torch.tensor([640.0, 480.0])
    t = camerahmr_cam_to_full(torch.tensor([0.8, 0.1, -0.2]), c, b, wh, 1000.0)
    np.testing.assert_allclose(t.numpy(), [0.1 - 0.75, -0.2 + 0.0625, 2000 / 320], rtol=1e-6)
    np.testing.assert_allclose(bbox_info(c, b, wh, 1000.0).numpy(), [-0.12, 0.01, 0.4], rtol=1e-6)


@pytest.mark.parametrize("model", MODELS)
def test_estimate_shapes(model: str, files: dict, smpl_body) -> None:
    bb = _load(model, files, smpl_body)
    fs, det = _scene(1)
    ests = bb.estimate(fs, det)
    assert len(ests) == 2
    for e in ests:
        assert e.global_orient.shape == (3, 3) and e.body_pose.shape == (23, 3, 3)
        assert e.shape.shape == (10,) and e.transl.shape == (3,) and e.K.shape == (3, 3)
        np.testing.assert_allclose(e.global_orient @ e.global_orient.T, np.eye(3), atol=1e-5)
        assert e.state["token"].shape == (32,)  # the learned SMPL token (1024 at full size)
        assert e.K[0, 2] == IMAGE_WH[0] / 2 and e.K[1, 2] == IMAGE_WH[1] / 2
    if model != "camerahmr":
        assert ests[0].K[0, 0] == pytest.approx(5000 / 256 * max(IMAGE_WH))
    decoded = bb.decode({k: torch.stack([e.state[k] for e in ests]) for k in ests[0].state})
    posed = smpl_body(decoded.global_orient, decoded.body_pose, decoded.shape, decoded.transl)
    assert posed.vertices.shape == (2, 6890, 3) and torch.isfinite(posed.joints).all()


# --- crops ------------------------------------------------------------------------------------------
def test_antialias_crop_equals_blurring_the_whole_image() -> None:
    from scipy.ndimage import gaussian_filter

    from mvhmr_logs.backbones.crops import antialias_sigma, crop_transform

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, size=(700, 900, 3), dtype=np.uint8)
    import cv2

    # side 670 → factor 1.31 (blurred, crop inside the image); then a crop overhanging every border.
    for xyxy in ([300.0, 20.0, 700.0, 690.0], [-150.0, -80.0, 1000.0, 820.0]):
        box = hmr2_crop_box(np.array(xyxy))
        sigma = antialias_sigma(box.size)
        assert sigma == pytest.approx((box.size / 512 - 1) / 2)
        full = gaussian_filter(img.astype(np.float64), sigma=(sigma, sigma, 0), mode="nearest", truncate=4.0)
        ref = cv2.warpAffine(
            full,
            crop_transform(box),
            (256, 256),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        np.testing.assert_allclose(crop_patch(img, box), ref, atol=1e-3)
    small = hmr2_crop_box(np.array([10.0, 10.0, 100.0, 200.0]))
    assert antialias_sigma(small.size) is None
    patch = crop_patch(img, small)
    assert patch.dtype == np.float32 and np.all(patch == np.round(patch))  # uint8 path, as the original
    x = normalise(patch)
    assert x.shape == (3, 256, 256)
    np.testing.assert_allclose(x[0, 128, 128].item(), (patch[128, 128, 0] - 123.675) / 58.395, rtol=1e-5)


# --- missing files: one line naming what to get ------------------------------------------------------
def test_missing_files_give_one_line_errors(files: dict, smpl_body, tmp_path: Path) -> None:
    import shutil

    alone = {m: shutil.copy(files[m], tmp_path / f"{m}.ckpt") for m in ("camerahmr", "tokenhmr")}
    cases = [
        (dict(name="hmr2", body_model=smpl_body), "--checkpoint"),
        (dict(name="hmr2", body_model=None, checkpoint=files["hmr2"]), "SMPL_NEUTRAL.pkl"),
        (
            dict(name="camerahmr", body_model=smpl_body, checkpoint=alone["camerahmr"]),
            "cam_model_cleaned.ckpt",
        ),
        (dict(name="tokenhmr", body_model=smpl_body, checkpoint=alone["tokenhmr"]), "tokenizer.pth"),
        (dict(name="hmr2", body_model=smpl_body, checkpoint=tmp_path / "nope.ckpt"), "not found"),
    ]
    for kwargs, needle in cases:
        with pytest.raises(ModelFileError) as err:
            make_backbone(**kwargs)
        assert needle in str(err.value) and "\n" not in str(err.value)
    ckpt = torch.load(files["hmr2"], weights_only=False)
    del ckpt["state_dict"]["smpl_head.init_cam"]
    torch.save(ckpt, tmp_path / "no_mean.ckpt")
    with pytest.raises(ModelFileError, match="smpl_mean_params.npz"):
        make_backbone("hmr2", smpl_body, checkpoint=tmp_path / "no_mean.ckpt")
    np.savez(
        tmp_path / "smpl_mean_params.npz", pose=np.zeros(144), shape=np.zeros(10), cam=np.array([0.9, 0, 0])
    )
    bb = make_backbone(
        "hmr2", smpl_body, checkpoint=tmp_path / "no_mean.ckpt", mean_params=tmp_path / "smpl_mean_params.npz"
    )
    np.testing.assert_allclose(bb.net.smpl_head.init_cam.numpy(), [[0.9, 0, 0]])


# --- full size: the released sizes come out of the released shapes (meta tensors, no memory) ---------
def test_full_size_configs_from_released_shapes() -> None:
    from mvhmr_logs.backbones.arch_config import decoder_config, vit_config
    from mvhmr_logs.backbones.fl_net import hrnet_config_from_state_dict

    released_decoder = {
        "depth": 6,
        "heads": 8,
        "mlp_dim": 1024,
        "dim_head": 64,
        "dropout": 0.0,
        "emb_dropout": 0.0,
        "norm": "layer",
        "context_dim": 1280,
    }
    cfg = {"MODEL": {"SMPL_HEAD": {"TRANSFORMER_DECODER": released_decoder}}}
    with torch.device("meta"):
        hmr2 = HMR2Net(ViTConfig(), DecoderConfig(token_dim=1))
        cam = CameraHMRNet(ViTConfig(), DecoderConfig(token_dim=CliffSMPLHead.token_dim()))
        fl = FLNet(HRNetConfig())
        tok = PoseTokenDecoder(TokenizerConfig())
    sd = hmr2.state_dict()
    assert tuple(sd["backbone.blocks.31.attn.qkv.weight"].shape) == (3840, 1280)
    assert tuple(sd["backbone.patch_embed.proj.weight"].shape) == (1280, 3, 16, 16)
    assert tuple(sd["smpl_head.transformer.transformer.layers.5.1.fn.to_kv.weight"].shape) == (1024, 1280)
    assert tuple(sd["smpl_head.transformer.to_token_embedding.weight"].shape) == (1024, 1)
    assert tuple(cam.state_dict()["smpl_head.transformer.to_token_embedding.weight"].shape) == (1024, 160)
    assert vit_config({}, sd) == ViTConfig()
    assert decoder_config(cfg, sd, token_dim=1) == DecoderConfig(token_dim=1)
    assert sum(p.numel() for p in hmr2.backbone.parameters()) == pytest.approx(631e6, rel=0.01)  # ViT-H
    assert hrnet_config_from_state_dict(fl.state_dict()) == HRNetConfig()
    assert fl.fc1.in_features == 720  # 48 + 96 + 192 + 384 channels at 1/32
    tsd = tok.state_dict()
    assert tuple(tsd["quantizer.codebook"].shape) == (2048, 256) and TokenizerConfig().num_tokens == 160
    assert TokenizerConfig().upsample_lengths() == [125, 90, 55, 21]
    assert "decoder.decoder.15.weight" in tsd and tuple(tsd["decoder.decoder.15.weight"].shape) == (6, 512, 3)


def test_sidecar_model_config_yaml_is_used(files: dict, smpl_body, tmp_path: Path) -> None:
    """The originals read ``model_config.yaml`` beside (or above) the checkpoint; so do we."""
    ckpt = torch.load(files["hmr2"], weights_only=False)
    cfg = ckpt.pop("hyper_parameters")["cfg"]
    (tmp_path / "checkpoints").mkdir()
    path = tmp_path / "checkpoints" / "epoch=35-step=1000000.ckpt"
    torch.save(ckpt, path)
    (tmp_path / "model_config.yaml").write_text(cfg.dump())
    fs, det = _scene(2)
    with_yaml = make_backbone("hmr2", smpl_body, checkpoint=path).estimate(fs, det)
    reference = _load("hmr2", files, smpl_body).estimate(fs, det)
    for a, b in zip(with_yaml, reference, strict=True):
        np.testing.assert_allclose(a.body_pose, b.body_pose, atol=1e-6)
    (tmp_path / "model_config.yaml").unlink()  # no config: the released decoder heads (8 × 64) do not fit
    with pytest.raises(ModelFileError, match="shape mismatch 10: smpl_head.transformer"):
        make_backbone("hmr2", smpl_body, checkpoint=path)


@pytest.mark.parametrize("model", MODELS)
def test_full_image_camera_reprojects_like_the_crop_camera(model: str, files: dict, smpl_body) -> None:
    """The body origin seen by the full-image camera (K, transl) lands where the weak-perspective crop
    camera puts it, mapped back from crop to image: cx + s·tx·b/2, cy + s·ty·b/2."""
    bb = _load(model, files, smpl_body, "params")
    fs, det = _scene(4)
    for est in bb.estimate(fs, det):
        s, tx, ty = est.state["cam"].tolist()
        (cx, cy), b = est.state["const_box_center"].tolist(), float(est.state["const_box_size"])
        uvw = est.K @ est.transl
        np.testing.assert_allclose(uvw[:2] / uvw[2], [cx + s * tx * b / 2, cy + s * ty * b / 2], rtol=1e-4)


def test_crop_samples_the_box_centre() -> None:
    xs = np.tile(np.arange(400, dtype=np.float64)[None, :, None] % 256, (300, 1, 3)).astype(np.uint8)
    box = hmr2_crop_box(np.array([100.0, 100.0, 160.0, 180.0]))  # centre (130, 140), side 80: no blur
    patch = crop_patch(xs, box)
    assert patch[128, 128, 0] == 130 and patch[128, 160, 0] == pytest.approx(130 + 32 * 80 / 256, abs=1)
    outside = crop_patch(xs, hmr2_crop_box(np.array([-300.0, -300.0, -200.0, -100.0])))
    assert outside.max() == 0  # constant-0 border, as the original


def test_checkpoint_without_the_expected_prefixes_is_named(smpl_body, tmp_path: Path) -> None:
    torch.save({"state_dict": {"model.backbone.pos_embed": torch.zeros(1)}}, tmp_path / "odd.ckpt")
    with pytest.raises(ModelFileError, match=r"has no backbone\./smpl_head\. weights .*start with: model\."):
        make_backbone("camerahmr", smpl_body, checkpoint=tmp_path / "odd.ckpt", fov_checkpoint=tmp_path / "x")
    torch.save([1, 2], tmp_path / "list.ckpt")
    with pytest.raises(ModelFileError, match="holds a list, not a checkpoint dict"):
        make_backbone("hmr2", smpl_body, checkpoint=tmp_path / "list.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelFileError, match="junk.ckpt"):
        make_backbone("hmr2", smpl_body, checkpoint=tmp_path / "junk.ckpt")


@pytest.mark.shared_data
def test_real_recording_frames(real_mcap: Path, files: dict, smpl_body) -> None:
    """A real 4-camera frame set (JPEG, portrait) through HMR2.0 and CameraHMR (random weights)."""
    from mvhmr_logs.ingest import IngestOptions, open_recording

    fs = next(iter(open_recording(real_mcap, IngestOptions()).iter_framesets()))
    dets = {}
    for cam in fs.images:
        h, w = fs.images[cam].decode().shape[:2]
        dets[cam] = (
            PersonDetection(
                bbox_xyxy=np.array([0.3 * w, 0.15 * h, 0.7 * w, 0.95 * h]),
                keypoints=np.zeros((17, 3)),
                layout="coco17",
            ),
        )
    det = Detections(frame_index=fs.frame_index, per_camera=dets)
    for model in ("hmr2", "camerahmr"):
        ests = _load(model, files, smpl_body).estimate(fs, det)
        assert sorted(e.camera for e in ests) == sorted(fs.images)
        for e in ests:
            h, w = fs.images[e.camera].decode().shape[:2]
            assert np.isfinite(e.transl).all() and e.K[0, 2] == w / 2 and e.K[1, 2] == h / 2
            if model == "hmr2":
                assert e.K[0, 0] == pytest.approx(5000 / 256 * max(w, h))


def test_empty_box_is_a_one_line_input_error(files: dict, smpl_body) -> None:
    from mvhmr_logs.errors import InputError

    fs, det = _scene()
    bad = Detections(
        0,
        {
            **det.per_camera,
            "cam_b": (PersonDetection(np.array([50.0, 60.0, 50.0, 90.0]), np.zeros((17, 3)), "coco17"),),
        },
    )
    with pytest.raises(
        InputError, match=r"camera 'cam_b', person 0: bounding box \[50.0, 60.0, 50.0, 90.0\]"
    ):
        _load("hmr2", files, smpl_body).estimate(fs, bad)
    empty = Detections(0, {})
    assert _load("hmr2", files, smpl_body).estimate(fs, empty) == []


def test_auxiliary_files_found_beside_the_checkpoint(files: dict, smpl_body) -> None:
    """cam_model_cleaned.ckpt / tokenizer.pth sit beside the main checkpoint in the releases."""
    fs, det = _scene(5)
    for model in ("camerahmr", "tokenhmr"):
        found = make_backbone(model, smpl_body, checkpoint=files[model]).estimate(fs, det)
        given = _load(model, files, smpl_body).estimate(fs, det)
        np.testing.assert_allclose(found[0].transl, given[0].transl, rtol=1e-6)


def test_factory_names(smpl_body) -> None:
    from mvhmr_logs.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown backbone 'hmr3'; choose one of blazepose-fit, hmr2"):
        make_backbone("hmr3", smpl_body)
    # blazepose-fit is built lazily with (body_model, component, device).
    fit = make_backbone("blazepose-fit", smpl_body)
    assert fit.name == "blazepose-fit" and fit.component == "params"

    class Anny(torch.nn.Module):
        name, num_body_joints, shape_dim = "anny", 24, 6

    with pytest.raises(ConfigError, match="--body-model smpl"):
        make_backbone("hmr2", Anny(), checkpoint="unused.ckpt")


def test_batch_of_frames_equals_frames_alone(files: dict, smpl_body) -> None:
    bb = _load("tokenhmr", files, smpl_body)
    scenes = [_scene(6), _scene(7)]
    batched = bb.estimate_batch([s[0] for s in scenes], [s[1] for s in scenes])
    for (fs, det), together in zip(scenes, batched, strict=True):
        alone = bb.estimate(fs, det)
        for a, b in zip(alone, together, strict=True):
            assert a.camera == b.camera
            np.testing.assert_allclose(a.body_pose, b.body_pose, atol=1e-5)
            np.testing.assert_allclose(a.transl, b.transl, rtol=1e-5)


def test_camerahmr_can_use_the_calibrated_focal(files: dict, smpl_body) -> None:
    from mvhmr_logs.backbones.camerahmr import load_camerahmr

    fs, det = _scene(8)
    calibrated = make_backbone("camerahmr", smpl_body, checkpoint=files["camerahmr"], focal_source="camera")
    fov = load_camerahmr(files["camerahmr"], files["fov"], smpl_body)
    for a, b in zip(calibrated.estimate(fs, det), fov.estimate(fs, det), strict=True):
        assert a.K[0, 0] == pytest.approx(300.0) and b.K[0, 0] != pytest.approx(300.0)
        assert not np.allclose(a.transl, b.transl)  # the focal conditions the head and sets the depth
