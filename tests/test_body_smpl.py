"""SMPL through smplx from a user file: loader (pkl/npz/chumpy, malformed files), equality with smplx,
subset evaluation, gradients, layouts."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import roma
import smplx
import torch

from mvhmr_logs.body import load_body_model
from mvhmr_logs.body.smpl import SMPL_TO_OPENPOSE, SMPLBody, load_smpl_arrays
from mvhmr_logs.errors import ConfigError, ModelFileError
from mvhmr_logs.eval.fake_smpl import fake_smpl_data, write_fake_smpl


@pytest.fixture(scope="module")
def smpl_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_fake_smpl(tmp_path_factory.mktemp("smpl") / "SMPL_NEUTRAL.pkl")


@pytest.fixture(scope="module")
def smpl_body(smpl_file: Path) -> SMPLBody:
    return load_body_model("smpl", smpl_model_path=smpl_file)


def _params(B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "global_orient": roma.rotvec_to_rotmat(torch.randn(B, 3, generator=g)),
        "body_pose": roma.rotvec_to_rotmat(0.4 * torch.randn(B, 23, 3, generator=g)),
        "shape": torch.randn(B, 10, generator=g),
        "transl": torch.randn(B, 3, generator=g),
    }


def test_matches_smplx(smpl_body: SMPLBody, smpl_file: Path) -> None:
    p = _params(3)
    ours = smpl_body(**p, layouts=["openpose25+19"])
    ref = smplx.SMPLLayer(model_path=str(smpl_file))(betas=p["shape"], global_orient=p["global_orient"],
                                                      body_pose=p["body_pose"], transl=p["transl"])
    assert (ours.vertices - ref.vertices).abs().max() < 1e-5
    assert (ours.joints - ref.joints[:, :24]).abs().max() < 1e-5
    op = ours.keypoints["openpose25+19"][:, :25]
    assert (op - ref.joints[:, list(SMPL_TO_OPENPOSE)]).abs().max() < 1e-5
    assert ours.keypoints["openpose25+19"].shape == (3, 44, 3)


def test_zero_pose_mean_shape_is_the_template(smpl_body: SMPLBody) -> None:
    out = smpl_body(**smpl_body.zero_params(1))
    assert (out.vertices[0] - smpl_body.v_template).abs().max() < 1e-6
    assert (out.joints[0] - smpl_body.J_regressor @ smpl_body.v_template).abs().max() < 1e-6


def test_subset_equals_full_and_gradients(smpl_body: SMPLBody) -> None:
    p = {k: v.clone().requires_grad_() for k, v in _params(2, 1).items()}
    layouts = ["coco17+feet", "anatomical35", "openpose25+19"]
    full = smpl_body(**p, layouts=layouts)
    ids = smpl_body.consistency_vertex_ids()
    sub = smpl_body(**p, layouts=layouts, vertex_ids=ids)
    assert (sub.vertices - full.vertices[:, ids]).abs().max() < 1e-6
    for n in layouts:
        assert (sub.keypoints[n] - full.keypoints[n]).abs().max() < 1e-6
    (sub.vertices.square().sum() + sub.keypoints["anatomical35"].square().sum()).backward()
    for name, t in p.items():
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0, name
    assert smpl_body(**_params(1), vertex_ids=()).vertices is None


@pytest.mark.parametrize("variant", ["npz", "chumpy", "folder"])
def test_loads_npz_chumpy_pickles_and_folders(tmp_path: Path, variant: str, smpl_body: SMPLBody) -> None:
    if variant == "npz":
        path = write_fake_smpl(tmp_path / "model.npz")
    elif variant == "chumpy":
        path = write_fake_smpl(tmp_path / "model.pkl", chumpy=True)
    else:
        write_fake_smpl(tmp_path / "SMPL_NEUTRAL.pkl")
        path = tmp_path
    body = load_body_model("smpl", smpl_model_path=path)
    p = _params(1)
    assert (body(**p).vertices - smpl_body(**p).vertices).abs().max() < 1e-6


def test_missing_file_names_what_to_get(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="smpl.is.tue.mpg.de"):
        load_body_model("smpl")
    with pytest.raises(ModelFileError, match="not found"):
        load_body_model("smpl", smpl_model_path=tmp_path / "nope.pkl")
    with pytest.raises(ModelFileError, match="no SMPL_NEUTRAL"):
        load_body_model("smpl", smpl_model_path=tmp_path)
    with pytest.raises(ConfigError):
        load_body_model("smplx")


def _write(path: Path, data: dict) -> Path:
    with open(path, "wb") as fh:
        pickle.dump(data, fh)
    return path


def test_malformed_files_are_rejected_clearly(tmp_path: Path) -> None:
    good = fake_smpl_data()
    no_posedirs = {k: v for k, v in good.items() if k != "posedirs"}
    with pytest.raises(ModelFileError, match="missing posedirs"):
        load_smpl_arrays(_write(tmp_path / "a.pkl", no_posedirs))
    bad_shape = dict(good, v_template=np.zeros((100, 3)))
    with pytest.raises(ModelFileError, match="'v_template' has shape"):
        load_smpl_arrays(_write(tmp_path / "b.pkl", bad_shape))
    nan = dict(good, weights=np.full((6890, 24), np.nan))
    with pytest.raises(ModelFileError, match="NaN"):
        load_smpl_arrays(_write(tmp_path / "c.pkl", nan))
    (tmp_path / "d.pkl").write_bytes(b"this is not a pickle")
    with pytest.raises(ModelFileError, match="not a readable SMPL model file"):
        load_smpl_arrays(tmp_path / "d.pkl")
    with pytest.raises(ModelFileError, match="not an SMPL model file"):
        load_smpl_arrays(_write(tmp_path / "e.pkl", [1, 2, 3]))  # type: ignore[arg-type]
    few = dict(good, shapedirs=np.zeros((6890, 3, 4)))
    with pytest.raises(ModelFileError, match="betas"):
        load_smpl_arrays(_write(tmp_path / "f.pkl", few))
    # the message is one line that names the file
    try:
        load_smpl_arrays(tmp_path / "d.pkl")
    except ModelFileError as exc:
        assert "\n" not in str(exc) and "d.pkl" in str(exc)


def test_j19_regressor_file_is_used_when_present(tmp_path: Path) -> None:
    path = write_fake_smpl(tmp_path / "SMPL_NEUTRAL.pkl")
    assert not load_body_model("smpl", smpl_model_path=path).has_j19
    rng = np.random.default_rng(0)
    j19 = np.zeros((19, 6890))
    for r in range(19):
        ids = rng.choice(6890, 5, replace=False)
        j19[r, ids] = rng.uniform(0.1, 1.0, 5)
    import scipy.sparse

    _write(tmp_path / "SMPL_to_J19.pkl", scipy.sparse.csr_matrix(j19))  # type: ignore[arg-type]
    body = load_body_model("smpl", smpl_model_path=path)
    assert body.has_j19
    out = body(**_params(1), layouts=["openpose25+19"])
    expect = torch.from_numpy(j19 / j19.sum(1, keepdims=True)).float() @ out.vertices[0]
    assert (out.keypoints["openpose25+19"][0, 25:] - expect).abs().max() < 1e-5


def test_smpl_layouts_complete_and_plausible(smpl_body: SMPLBody) -> None:
    from mvhmr_logs.body.keypoints import get_layout

    wanted = {"coco17", "coco17+feet", "blazepose33", "openpose25+19", "anatomical35"}
    assert wanted <= set(smpl_body.layouts())
    out = smpl_body(**smpl_body.zero_params(1), layouts=list(smpl_body.layouts()))
    for name, kp in out.keypoints.items():
        assert kp.shape == (1, len(get_layout(name)), 3) and torch.isfinite(kp).all(), name
    coco = dict(zip(get_layout("coco17").names, out.keypoints["coco17"][0], strict=True))
    assert torch.allclose(coco["left_wrist"], out.joints[0, 20])
    assert torch.allclose(coco["right_ankle"], out.joints[0, 8])
    ana = out.keypoints["anatomical35"][0]
    assert torch.allclose(ana[get_layout("anatomical35").index("C7")], smpl_body.v_template[3470])
