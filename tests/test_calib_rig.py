"""Recovering a rig's extrinsics from the person it films (calib/rig.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mvhmr_logs.calib.rig import Rig, initial_rig, poses_in_frame_of, recover_rig, segment_lengths
from mvhmr_logs.errors import InputError
from mvhmr_logs.eval.rigs import make_rig

FRAMES, POINTS = 30, 17
SEGMENTS = [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9)]  # the cloud is rigid: any pair keeps its length


def _walk(rng: np.random.Generator) -> np.ndarray:
    """[F, K, 3] world points of a person-sized cloud (z up) walking about the origin, metres."""
    body = rng.normal(0.0, [0.15, 0.1, 0.45], size=(POINTS, 3)) + [0.0, 0.0, 1.0]
    out = []
    for f in range(FRAMES):
        a = 0.2 * f
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(body @ Rz.T + [0.8 * np.sin(0.15 * f), 0.5 * np.cos(0.1 * f), 0.0])
    return np.stack(out)


def _scene(seed: int, depth_error: float = 0.05, pixel_noise: float = 1.0):
    """Cameras, detections (px, confidence 1) and monocular body points (each frame's cloud moved
    along its viewing ray by ``depth_error`` relative, plus 1 cm noise), per camera."""
    rng = np.random.default_rng(seed)
    world = _walk(rng)
    cameras = make_rig(rng, 4, "pose2sim", world.reshape(-1, 3))
    detections, bodies = {}, {}
    for name, cam in cameras.items():
        X = world @ cam.R_world_to_cam.T + cam.t_world_to_cam  # [F, K, 3] camera frame
        uv = (X[..., :2] / X[..., 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        detections[name] = np.concatenate(
            [uv + rng.normal(0.0, pixel_noise, uv.shape), np.ones((FRAMES, POINTS, 1))], -1
        )
        centroid = X.mean(1, keepdims=True)
        factor = 1.0 + rng.normal(0.0, depth_error, (FRAMES, 1, 1))  # a monocular fit's depth error
        bodies[name] = X - centroid + factor * centroid + rng.normal(0.0, 0.01, X.shape)
    return cameras, detections, bodies


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_recovered_rig_matches_the_true_one() -> None:
    cameras, detections, bodies = _scene(seed=1)
    uncalibrated = {
        n: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None) for n, c in cameras.items()
    }
    rig = recover_rig(uncalibrated, detections, SEGMENTS, segment_lengths(bodies, SEGMENTS))
    truth = poses_in_frame_of(cameras, rig.reference)
    initial = initial_rig(uncalibrated, detections, 0.5)
    for name in cameras:
        R_true, t_true = truth[name]
        centre_true = -R_true.T @ t_true
        centre = -rig.rotations[name].T @ rig.translations[name]
        assert _angle_deg(rig.rotations[name], R_true) < 0.3
        # metric through the bodies' size: within 3 % of the camera's distance from the reference
        assert np.linalg.norm(centre - centre_true) < 0.03 * max(np.linalg.norm(centre_true), 1.0)
        assert rig.median_error_px[name] < 2.0  # 1 px noise: the adjusted points meet the detections
        # the bundle adjustment beats the bodies' rough placement
        R0 = initial[1][name]
        assert _angle_deg(rig.rotations[name], R_true) <= _angle_deg(R0, R_true) + 1e-6
    placed = rig.apply(uncalibrated)
    assert all(c.has_extrinsics for c in placed.values())
    np.testing.assert_allclose(placed[rig.reference].R_world_to_cam, np.eye(3), atol=1e-12)


def test_rig_round_trips_through_json(tmp_path) -> None:
    cameras, detections, bodies = _scene(seed=2)
    rig = recover_rig(cameras, detections, SEGMENTS, segment_lengths(bodies, SEGMENTS))
    rig.save(tmp_path / "rig.json")
    back = Rig.load(tmp_path / "rig.json")
    assert back.reference == rig.reference and back.frames == FRAMES
    for name in cameras:
        np.testing.assert_allclose(back.rotations[name], rig.rotations[name])
        np.testing.assert_allclose(back.translations[name], rig.translations[name])


def test_a_camera_that_barely_sees_the_person_is_named() -> None:
    cameras, detections, bodies = _scene(seed=3)
    detections["cam04"][1:, :, 2] = 0.0  # one frame of 17 points: too few to place it
    with pytest.raises(InputError, match="cam04"):
        recover_rig(cameras, detections, SEGMENTS, segment_lengths(bodies, SEGMENTS))
