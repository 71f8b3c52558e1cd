"""Reading a peer's .trc files and the figures that compare its 3D keypoints with ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mvhmr_logs.errors import InputError
from mvhmr_logs.eval.peer import (
    acceleration,
    best_frame_offset,
    flexion_deg,
    joint_agreement,
    segment_lengths,
)
from mvhmr_logs.eval.trc import pose2sim_to_world, read_trc

SHARED_TRC = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "reference"
    / "pose2sim_demo_outputs"
    / "S00_P00_T01_BalancingTrial_0-100.trc"
)


def _write_trc(path: Path, rows: list[str], units: str = "mm", markers: int = 2) -> Path:
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"60\t60\t{len(rows)}\t{markers}\t{units}\t60\t0\t{len(rows)}",
        "Frame#\tTime\tHip\t\t\tKnee\t\t",
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2",
        "",
    ]
    path.write_text("\n".join(header + rows) + "\n")
    return path


def test_trc_reads_names_frames_and_metres_with_missing_cells_as_nan(tmp_path):
    trc = _write_trc(
        tmp_path / "a.trc",
        ["1\t0.0167\t100\t900\t-1400\t0\t500\t-1450", "2\t0.0333\t110\t905\t-1390\t\t\t"],
    )
    m = read_trc(trc)
    assert m.names == ("Hip", "Knee") and m.rate_hz == 60.0
    assert m.frame_numbers.tolist() == [1, 2]
    np.testing.assert_allclose(m.marker("Hip")[0], [0.1, 0.9, -1.4])
    assert np.isnan(m.marker("Knee")[1]).all()
    # Pose2Sim's Y-up axes back to a Z-up world: x = Z, y = X, z = Y.
    np.testing.assert_allclose(pose2sim_to_world(m.marker("Hip")[0]), [-1.4, 0.1, 0.9])


def test_trc_errors_name_the_file_and_line(tmp_path):
    bad = tmp_path / "b.trc"
    bad.write_text("hello\n")
    with pytest.raises(InputError, match="b.trc: not a .trc file"):
        read_trc(bad)
    trc = _write_trc(tmp_path / "c.trc", ["1\t0.0167\t1\t2\t3\t4\t5\tx"])
    with pytest.raises(InputError, match=r"c.trc: line 7: not a number"):
        read_trc(trc)
    with pytest.raises(InputError, match="unknown units"):
        read_trc(_write_trc(tmp_path / "d.trc", [], units="furlong"))


def test_best_frame_offset_finds_a_known_shift():
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0, 0.02, (60, 3, 3)), axis=0)
    shift, a, b = best_frame_offset(walk, _pad(walk, 2, rng))
    assert shift == 2
    assert len(a) == len(b) == 58 and np.nanmedian(np.linalg.norm(a - b, axis=-1)) < 0.01


def _pad(walk: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Their rows: our frame ``t`` at row ``t + k`` (with a little noise)."""
    out = np.full_like(walk, np.nan)
    out[k:] = walk[:-k] + rng.normal(0, 0.002, walk[:-k].shape)
    return out


def test_agreement_splits_a_constant_offset_from_the_frame_to_frame_scatter():
    rng = np.random.default_rng(1)
    ours = rng.normal(0, 0.3, (200, 2, 3))
    theirs = ours + np.array([0.03, 0.0, 0.0]) + rng.normal(0, 0.002, ours.shape)
    theirs[5, 1] = np.nan
    g = joint_agreement(ours, theirs, ("a", "b"))
    assert abs(g["a"].bias_mm - 30.0) < 1.0 and g["a"].scatter_mm < 5.0
    assert abs(g["a"].median_mm - 30.0) < 2.0
    assert g["a"].frames == 200 and g["b"].frames == 199


def test_segments_flexion_and_acceleration_on_known_motion():
    names = ("left_hip", "left_knee", "left_ankle")
    t = np.arange(30) / 60.0
    hip = np.stack([np.zeros(30), np.zeros(30), np.full(30, 1.0)], -1)
    knee = hip - np.array([0.0, 0.0, 0.4])
    # The shank swings from straight down to horizontal: flexion 0 → 90°.
    angle = np.linspace(0.0, np.pi / 2, 30)
    ankle = knee + 0.38 * np.stack([np.zeros(30), np.sin(angle), -np.cos(angle)], -1)
    points = np.stack([hip, knee, ankle], axis=1)
    flex = flexion_deg(points, names)["left_knee"]
    np.testing.assert_allclose(flex[[0, -1]], [0.0, 90.0], atol=1e-6)
    seg = segment_lengths(points, names)
    np.testing.assert_allclose(seg["left_thigh"], 400.0)
    np.testing.assert_allclose(seg["left_shank"], 380.0)
    # A point falling freely accelerates at g; one at rest not at all.
    fall = np.stack([np.zeros(30), np.zeros(30), 2.0 - 0.5 * 9.81 * t**2], -1)[:, None]
    np.testing.assert_allclose(
        acceleration(np.concatenate([fall, hip[:, None]], 1), 60.0), [9.81, 0.0], atol=1e-6
    )


@pytest.mark.skipif(not SHARED_TRC.exists(), reason="shared Pose2Sim outputs absent")
def test_the_shared_pose2sim_trc_reads_as_a_standing_person_in_the_world():
    m = read_trc(SHARED_TRC)
    assert len(m.names) == 21 and m.positions_m.shape == (100, 21, 3) and m.rate_hz == 60.0
    world = pose2sim_to_world(m.positions_m)
    head = world[:, m.names.index("Head"), 2]
    standing = np.minimum(world[:, m.names.index("LAnkle"), 2], world[:, m.names.index("RAnkle"), 2])
    assert np.isfinite(world).all()
    assert (head - standing > 1.2).all()  # z is up: the head 1.3-1.6 m above the ankle the subject stands on
