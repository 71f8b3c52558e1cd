"""Landmark self-calibration (tta/landmarks.py): a detector that puts a point elsewhere than the body
model's regressor is learnt from posed bodies and triangulated targets, and every layout follows."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.tta.landmarks import (
    FACE_POINTS,
    MIN_FRAMES,
    LandmarkCalibration,
    apply_landmarks,
    calibrate_landmarks,
    scope_points,
)

LAYOUT = "blazepose33"
# "The detector" puts these points 4 cm in front of (and 1 cm above) the model's, in the head's frame.
MOVED = ("left_ear", "right_ear", "nose")
HEAD_OFFSET_M = torch.tensor([0.0, 0.01, 0.04], dtype=torch.float64)  # canonical frame: y up, z forward


def _rest(body) -> torch.Tensor:
    z = body.zero_params(1)
    with torch.no_grad():
        return body(z["global_orient"], z["body_pose"], z["shape"], z["transl"], vertex_ids=None).vertices[0]


def _head_ids(body) -> torch.Tensor:
    """Skin vertices of the head (above the ears' height) on the rest mesh: a near-rigid part."""
    rest = _rest(body)
    ear_y = float(body(*body.zero_params(1).values(), layouts=("coco17",)).keypoints["coco17"][0, 3, 1])
    return torch.nonzero((rest[:, 1] > ear_y) & body.skin_vertex_mask()).flatten()


def _posed(body, n: int, seed: int) -> dict[str, np.ndarray]:
    """Full meshes, skeletons, the layout's points (metres, world) of ``n`` random poses, and the points
    "the detector" reports: the moved ones displaced by ``HEAD_OFFSET_M`` in each pose's head frame."""
    g = torch.Generator().manual_seed(seed)
    orient = torch.randn(n, 3, generator=g) * 0.6
    pose = torch.randn(n, body.num_body_joints, 3, generator=g) * 0.25
    shape = torch.randn(n, body.shape_dim, generator=g) * 0.3
    transl = torch.randn(n, 3, generator=g)
    with torch.no_grad():
        out = body(orient, pose, shape, transl, rotation="axis_angle", layouts=(LAYOUT,), vertex_ids=None)
    V, P = out.vertices.double(), out.keypoints[LAYOUT].double()
    head = _head_ids(body)
    R = similarity_procrustes(_rest(body).double()[head].expand(n, -1, -1), V[:, head], scaling=False).R
    detector = P.clone()
    for name in MOVED:
        detector[:, get_layout(LAYOUT).index(name)] += R @ HEAD_OFFSET_M
    return {"V": V.numpy(), "J": out.joints.double().numpy(), "P": P.numpy(), "det": detector.numpy()}


def _points(body, name: str, V: np.ndarray, J: np.ndarray) -> np.ndarray:
    reg = body.regressor(LAYOUT).to("cpu")
    k = get_layout(LAYOUT).index(name)
    pts = np.einsum("fmd,m->fd", V[:, reg.vertex_ids[k]], reg.vertex_weights[k].double().numpy())
    return pts + np.einsum("fjd,j->fd", J, reg.joint_weights[k].double().numpy())


def test_calibration_learns_where_the_detector_puts_a_point(anny_body) -> None:
    fit = _posed(anny_body, 32, seed=0)
    targets = fit["det"] + np.random.default_rng(0).normal(0, 0.005, fit["P"].shape)  # 5 mm noise
    targets[::7, :5] = np.nan  # some frames miss the face points
    targets[3, get_layout(LAYOUT).index("left_ear")] += 0.3  # one wild triangulation
    cal = calibrate_landmarks(anny_body, fit["V"], fit["J"], targets, LAYOUT, ridge=1e-4)
    assert cal is not None and set(MOVED) <= set(cal.terms)
    moved_mm = float(torch.linalg.norm(HEAD_OFFSET_M)) * 1000
    for name in MOVED:
        assert abs(cal.shift_mm[name] - moved_mm) < 5.0, (name, cal.shift_mm[name], moved_mm)
    # points the detector agrees on keep their definition (a new one would predict no better)
    assert not {"left_wrist", "left_knee", "right_hip", "left_shoulder"} & set(cal.terms)

    # unseen poses: the new definitions land on the detector's points (within the 5 mm noise and the
    # neck's skinning, which the head frame ignores), the old ones 4 cm off
    body = copy.copy(anny_body)
    apply_landmarks(body, LandmarkCalibration.from_json(cal.to_json()))
    test = _posed(anny_body, 10, seed=1)
    for name in MOVED:
        k = get_layout(LAYOUT).index(name)
        new = np.linalg.norm(_points(body, name, test["V"], test["J"]) - test["det"][:, k], axis=-1) * 1000
        old = (
            np.linalg.norm(_points(anny_body, name, test["V"], test["J"]) - test["det"][:, k], axis=-1) * 1000
        )
        assert np.median(new) < 7.0 and new.max() < 12.0 and old.min() > 35.0, (name, new, old)


def test_every_layout_naming_a_point_follows_and_the_original_model_keeps_its_own(anny_body) -> None:
    fit = _posed(anny_body, MIN_FRAMES, seed=2)
    cal = calibrate_landmarks(anny_body, fit["V"], fit["J"], fit["det"], LAYOUT, ridge=1e-4)
    body = copy.copy(anny_body)
    apply_landmarks(body, cal)
    args = (torch.zeros(1, 3), torch.zeros(1, body.num_body_joints, 3), torch.zeros(1, body.shape_dim))
    layouts = ("blazepose33", "coco17", "openpose25+19")
    with torch.no_grad():
        new = body(*args, rotation="axis_angle", layouts=layouts)
        old = anny_body(*args, rotation="axis_angle", layouts=layouts)
    assert torch.equal(new.joints, old.joints)  # the skeleton is never redefined
    for name in MOVED:
        a = new.keypoints["blazepose33"][0, get_layout("blazepose33").index(name)]
        for layout in ("coco17", "openpose25+19"):
            assert torch.allclose(new.keypoints[layout][0, get_layout(layout).index(name)], a, atol=1e-6)
        moved = a - old.keypoints["coco17"][0, get_layout("coco17").index(name)]
        assert float(torch.linalg.norm(moved)) > 0.03
    neck = get_layout("openpose25+19").index("neck")  # not a detector point: untouched
    assert torch.equal(new.keypoints["openpose25+19"][0, neck], old.keypoints["openpose25+19"][0, neck])


def test_too_few_frames_calibrate_nothing(anny_body) -> None:
    fit = _posed(anny_body, MIN_FRAMES - 1, seed=3)
    assert calibrate_landmarks(anny_body, fit["V"], fit["J"], fit["det"], LAYOUT, ridge=1e-4) is None
    with pytest.raises(KeyError):
        copy.copy(anny_body).replace_regressors({"no-such-layout": anny_body.regressor(LAYOUT)})


def test_only_the_named_points_are_redefined(anny_body) -> None:
    fit = _posed(anny_body, 16, seed=4)
    cal = calibrate_landmarks(
        anny_body, fit["V"], fit["J"], fit["det"], LAYOUT, ridge=1e-4, points={"left_ear"}
    )
    assert cal is not None and set(cal.terms) == {"left_ear"}


def test_point_scopes() -> None:
    assert scope_points("face", LAYOUT) == FACE_POINTS
    assert scope_points("face", "coco17") == {"nose", "left_eye", "right_eye", "left_ear", "right_ear"}
    body = scope_points("all-but-hips", LAYOUT)
    assert body is not None and "left_hip" not in body and {"left_knee", "left_ear"} <= body
    assert scope_points("all", LAYOUT) is None
    with pytest.raises(ValueError, match="legs"):
        scope_points("legs", LAYOUT)
