"""No optional stage can end a run: each degenerate input is solved robustly or skipped with one warning.

Landmark self-calibration (no frame, one frame, a point never seen, all supports collinear, NaN fits),
the lens model far outside the image, a view's non-finite single-view estimate, keypoints off the
image, stitching with NaN ends and the pipeline's guard itself.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from mvhmr_logs.detect.base import inside_image
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.geometry.projection import distort_normalized, project_points
from mvhmr_logs.pipeline import optional_stage
from mvhmr_logs.pipeline.stages import Item, finite_estimates
from mvhmr_logs.track.stitching import ENDS_KEY, SEGMENT_KEY, stitch_person_ids
from mvhmr_logs.tta.landmarks import MIN_FRAMES, _solve, calibrate_landmarks
from mvhmr_logs.types import Detections, PersonDetection, ViewEstimate

LAYOUT = "blazepose33"


# -- landmark calibration ----------------------------------------------------------------------------


def test_solve_with_no_finite_frame_keeps_the_original_weights() -> None:
    w0 = torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64)
    A = torch.full((6, 3, 3), float("nan"), dtype=torch.float64)
    b = torch.zeros(6, 3, dtype=torch.float64)
    assert torch.equal(_solve(A, b, w0, ridge=1e-5), w0)
    assert torch.equal(_solve(A[:0], b[:0], w0, ridge=1e-5), w0)  # no frame at all


def test_solve_with_collinear_supports_and_no_ridge_gives_a_finite_answer_on_the_constraint() -> None:
    # every support point is the same point: the normal equations are singular (rank 1 x 3 columns)
    rng = np.random.default_rng(0)
    p = torch.as_tensor(rng.normal(size=(10, 3)), dtype=torch.float64)
    A = p[:, :, None].expand(10, 3, 4).clone()  # [N, 3, n]: four identical supports
    w0 = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    w = _solve(A, p, w0, ridge=0.0)
    assert torch.isfinite(w).all()
    assert abs(float(w.sum()) - 1.0) < 1e-9
    assert float(torch.linalg.norm(A @ w - p, dim=-1).max()) < 1e-9  # it still meets the targets


def test_solve_with_one_frame_and_nan_frames_among_good_ones() -> None:
    rng = np.random.default_rng(1)
    A = torch.as_tensor(rng.normal(size=(12, 3, 5)), dtype=torch.float64)
    w_true = torch.tensor([0.4, 0.3, 0.2, 0.1, 0.0], dtype=torch.float64)
    b = A @ w_true
    w0 = torch.full((5,), 0.2, dtype=torch.float64)
    assert torch.isfinite(_solve(A[:1], b[:1], w0, ridge=1e-5)).all()
    A_bad, b_bad = A.clone(), b.clone()
    A_bad[[2, 5]] = float("nan")
    b_bad[7] = float("inf")
    good = torch.ones(12, dtype=torch.bool)
    good[[2, 5, 7]] = False
    np.testing.assert_allclose(
        _solve(A_bad, b_bad, w0, ridge=1e-5).numpy(), _solve(A[good], b[good], w0, ridge=1e-5).numpy()
    )


def test_calibration_from_failed_fits_and_a_point_never_seen_calibrates_nothing(anny_body) -> None:
    n = MIN_FRAMES + 4
    z = anny_body.zero_params(n)
    with torch.no_grad():
        out = anny_body(
            z["global_orient"], z["body_pose"], z["shape"], z["transl"], layouts=(LAYOUT,), vertex_ids=None
        )
    V, J = out.vertices.double().numpy(), out.joints.double().numpy()
    targets = out.keypoints[LAYOUT].double().numpy() + 0.03  # 3 cm off, every point, every frame
    never = targets.copy()
    never[:] = np.nan  # no point ever triangulated
    assert calibrate_landmarks(anny_body, V, J, never, LAYOUT, ridge=1e-5) is None
    V_nan = V.copy()
    V_nan[:] = np.nan  # every fit failed
    assert calibrate_landmarks(anny_body, V_nan, J, targets, LAYOUT, ridge=1e-5) is None
    assert calibrate_landmarks(anny_body, V[:1], J[:1], targets[:1], LAYOUT, ridge=1e-5) is None  # one frame


# -- geometry ----------------------------------------------------------------------------------------


def test_a_point_near_the_camera_plane_projects_finite_with_a_finite_gradient() -> None:
    # caliscope's cam_0 (k1 = -0.34): a body point beside the lens used to overflow float32 to NaN
    D = torch.tensor([-0.338357, 0.096727, -0.001351, 0.003156, -0.003749])
    K = torch.tensor([[894.5, 0.0, 624.0], [0.0, 896.9, 361.3], [0.0, 0.0, 1.0]])
    X = torch.tensor([[[0.4, 0.3, 1e-4], [0.1, 0.0, 1.0], [0.5, -0.6, -0.2]]], requires_grad=True)
    uv = project_points(X, K, D, "plumb_bob")
    assert torch.isfinite(uv).all()
    uv.square().sum().backward()
    assert torch.isfinite(X.grad).all()


def test_the_lens_model_is_unchanged_inside_its_circle_and_continuous_at_it() -> None:
    D = torch.tensor([-0.25, 0.06, 0.001, -0.002, 0.01], dtype=torch.float64)
    xy = torch.tensor([[0.3, -0.2], [1.1, 0.9], [2.0, 2.2]], dtype=torch.float64)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (-0.25 + r2 * (0.06 + r2 * 0.01))
    plain = torch.stack(
        [x * radial + 2 * 0.001 * x * y - 0.002 * (r2 + 2 * x * x),
         y * radial + 0.001 * (r2 + 2 * y * y) + 2 * -0.002 * x * y], dim=-1
    )
    assert torch.equal(distort_normalized(xy, D, "plumb_bob"), plain)
    edge = torch.tensor([[3.0 - 1e-9, 0.0], [3.0 + 1e-9, 0.0]], dtype=torch.float64)
    a, b = distort_normalized(edge, D, "plumb_bob")
    assert float(torch.linalg.norm(a - b)) < 1e-6


# -- detections and estimates ------------------------------------------------------------------------


def test_keypoints_off_the_image_are_not_observations() -> None:
    kp = np.array([[10.0, 10.0, 0.9], [-3.0, 50.0, 0.8], [50.0, 130.0, 0.95], [99.0, 119.0, 0.7]])
    person = PersonDetection(np.array([0, 0, 100, 120.0]), kp, "coco17")
    out = inside_image(person, width=100, height=120)
    np.testing.assert_array_equal(out.keypoints[:, 2], [0.9, 0.0, 0.0, 0.7])
    np.testing.assert_array_equal(out.keypoints[:, :2], kp[:, :2])
    inside = PersonDetection(np.zeros(4), kp[[0, 3]], "coco17")
    assert inside_image(inside, 100, 120) is inside


def test_a_non_finite_view_estimate_is_dropped_and_counted_not_fused() -> None:
    def estimate(camera: str, value: float) -> ViewEstimate:
        return ViewEstimate(
            camera, 0, np.eye(3), np.zeros((2, 3, 3)), np.zeros(4), np.full(3, value), np.eye(3), {}
        )

    person = PersonDetection(np.zeros(4), np.zeros((17, 3)), "coco17")
    det = Detections(0, {"a": (person,), "b": (person,), "c": (person,)})
    item = Item(frameset=None, detections=det, person_id=0)  # type: ignore[arg-type]
    kept, dropped = finite_estimates([item], [[estimate("a", 1.0), estimate("b", np.nan)]])
    assert [e.camera for e in kept[0]] == ["a"]
    assert sorted(dropped) == [
        ("b", "non-finite single-view estimate"),
        ("c", "no single-view estimate (too few keypoints for the backbone)"),
    ]


# -- stitching and the guard -------------------------------------------------------------------------


def test_stitching_with_nan_ends_and_without_segments_is_total() -> None:
    def ends(first: int, last: int, joints: float) -> dict:
        return {"0": {"first": [first, 10**9, *([0.0] * 51)], "last": [last, 10**9, *([joints] * 51)]}}

    infos = [
        {SEGMENT_KEY: {"start": 0, "first": True}, ENDS_KEY: ends(0, 12, np.nan)},
        {SEGMENT_KEY: {"start": 13, "first": False}, ENDS_KEY: ends(13, 20, 0.0)},
    ]
    assert stitch_person_ids(infos) == {0: {0: 0}, 13: {0: 1}}  # NaN joints match no one: someone new
    assert stitch_person_ids([]) == {}
    assert stitch_person_ids([{"framesets": 3}]) == {}


def test_a_failing_optional_stage_warns_once_and_a_setting_error_still_ends_the_run(caplog) -> None:
    warnings: list[str] = []

    def singular() -> None:
        raise torch.linalg.LinAlgError("torch.linalg.solve: The solver failed\nbecause the input is singular")

    with caplog.at_level(logging.WARNING, logger="mvhmr_logs"):
        assert optional_stage("landmark calibration", warnings, singular) is None
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert warnings[0].startswith("landmark calibration skipped (LinAlgError: torch.linalg.solve")
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [(logging.WARNING, warnings[0])]
    assert optional_stage("x", warnings, lambda a: a + 1, 1) == 2

    def bad_setting() -> None:
        raise ConfigError("TTA setting landmark_points must be one of face")

    with pytest.raises(ConfigError):
        optional_stage("landmark calibration", warnings, bad_setting)
