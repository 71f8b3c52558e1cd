"""Zero-lag Butterworth smoothing of tracks (``mvhmr-logs smooth``) on synthetic noisy tracks."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from mvhmr_logs.cli import app
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.export.parquet import rows_to_table
from mvhmr_logs.export.schema import tracks_schema
from mvhmr_logs.export.smoothing import runs_without_gaps, smooth_tracks
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat, geodesic_angle
from mvhmr_logs.types import BodyTrackRow

FPS = 60.0
T0 = 1_700_000_000_000_000_000


def _clean(t: np.ndarray) -> dict[str, np.ndarray]:
    """A body swaying at 1 Hz: translation (m), a turn about z and a bent joint (rad), 2 joints."""
    s = np.sin(2 * np.pi * t)
    transl = np.c_[0.1 * s, 0.05 * np.cos(2 * np.pi * t), np.full_like(t, 0.9)]
    orient = np.c_[np.zeros_like(t), np.zeros_like(t), 0.3 * s]
    pose = np.c_[0.4 + 0.2 * s, np.zeros_like(t), np.zeros_like(t), np.zeros((len(t), 3))]
    joints = np.stack([transl, transl + [0.0, 0.0, 0.5]], axis=1)
    return {"transl": transl, "global_orient": orient, "body_pose": pose, "joints3d": joints}


def _table(frames: np.ndarray, noise: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = frames / FPS
    clean = _clean(t)
    rows = []
    for i, f in enumerate(frames):
        rows.append(
            BodyTrackRow(
                frame_index=int(f),
                timestamp_ns=T0 + int(round(f * 1e9 / FPS)) + int(rng.integers(-1_000_000, 1_000_000)),
                person_id=0,
                body_model="anny",
                frame_of_reference="world",
                global_orient=clean["global_orient"][i] + rng.normal(0, 0.03 * noise, 3),
                body_pose=clean["body_pose"][i] + rng.normal(0, 0.03 * noise, 6),
                shape=np.array([0.5, -0.2]) + rng.normal(0, 0.01 * noise, 2),
                transl=clean["transl"][i] + rng.normal(0, 0.005 * noise, 3),
                joints3d=clean["joints3d"][i] + rng.normal(0, 0.005 * noise, (2, 3)),
                views=("cam01", "cam02"),
                reprojection_error_px=3.0,
                tta_steps=200,
                loss_final=1.0,
                joints_observed=np.array([True, False]),
            )
        )
    table = rows_to_table(rows)
    meta = {b"config": json.dumps({"detector": "blazepose"}).encode()}
    return table.replace_schema_metadata(meta), clean


def _array(table, name) -> np.ndarray:
    return np.asarray(table.column(name).to_pylist(), dtype=np.float64)


def _angle_error(axis_angle: np.ndarray, truth: np.ndarray) -> np.ndarray:
    a = axis_angle_to_rotmat(torch.as_tensor(axis_angle.reshape(-1, 3)))
    b = axis_angle_to_rotmat(torch.as_tensor(truth.reshape(-1, 3)))
    return geodesic_angle(a, b).numpy()


def test_smoothing_removes_jitter_and_keeps_the_motion() -> None:
    frames = np.arange(240)
    noisy, clean = _table(frames, noise=1.0)
    smoothed, report = smooth_tracks(noisy, cutoff_hz=6.0)
    assert report.runs_filtered == 1 and report.runs_too_short == 0
    inner = slice(20, -20)  # the ends of a zero-lag filter see half a window
    # white noise keeps 6 of its 30 Hz: its RMS falls by about sqrt(30 / 6) = 2.2
    for name in ("transl", "joints3d"):
        before = np.linalg.norm((_array(noisy, name) - clean[name])[inner], axis=-1)
        after = np.linalg.norm((_array(smoothed, name) - clean[name])[inner], axis=-1)
        assert np.sqrt((after**2).mean()) < np.sqrt((before**2).mean()) / 1.9, name
        assert np.sqrt((after**2).mean()) < 0.005, name  # metres: the 1 Hz sway is kept
    for name in ("global_orient", "body_pose"):
        before = _angle_error(_array(noisy, name)[inner], clean[name][inner])
        after = _angle_error(_array(smoothed, name)[inner], clean[name][inner])
        assert after.mean() < before.mean() / 1.9, name
    # the schema, the rows and what is not a function of time stay as they were
    assert smoothed.schema.remove_metadata().equals(tracks_schema())
    for name in ("frame_index", "timestamp_ns", "views", "reprojection_error_px", "loss_final"):
        assert smoothed.column(name).equals(noisy.column(name)), name
    config = json.loads(smoothed.schema.metadata[b"config"])
    assert config["detector"] == "blazepose" and config["smoothing"]["cutoff_hz"] == 6.0


def test_a_gap_splits_the_filter_and_short_runs_are_left_alone() -> None:
    frames = np.r_[np.arange(0, 100), np.arange(130, 230), np.arange(260, 270)]
    table, _ = _table(frames, noise=1.0)
    # the subject is elsewhere after the first gap: a filter across it would smear the jump
    transl = _array(table, "transl")
    transl[100:] += [2.0, 0.0, 0.0]
    i = table.schema.get_field_index("transl")
    field = table.schema.field(i)
    table = table.set_column(i, field, pa.array(transl.astype(np.float32).tolist(), type=field.type))
    stamps = np.asarray(table.column("timestamp_ns").to_pylist())
    assert [len(r) for r in runs_without_gaps(stamps)] == [100, 100, 10]
    # a calibration-free run whose reference camera changes is cut there too
    references = np.array(["cam01"] * 50 + ["cam02"] * 50)
    assert [len(r) for r in runs_without_gaps(stamps[:100], references)] == [50, 50]
    smoothed, report = smooth_tracks(table, cutoff_hz=6.0)
    assert (report.runs_filtered, report.runs_too_short) == (2, 1)
    out = _array(smoothed, "transl")
    assert abs(out[99, 0] - 0.1 * np.sin(2 * np.pi * 99 / FPS)) < 0.02  # no pull towards +2 m
    assert abs(out[100, 0] - 2.0 - 0.1 * np.sin(2 * np.pi * 130 / FPS)) < 0.02
    np.testing.assert_array_equal(out[200:], transl[200:].astype(np.float32))  # too short: unchanged


def test_a_cutoff_at_or_above_nyquist_is_refused() -> None:
    table, _ = _table(np.arange(100), noise=1.0)
    with pytest.raises(ConfigError, match="half the frame rate"):
        smooth_tracks(table, cutoff_hz=30.0)


def test_cli_smooth_writes_beside_the_input_and_rejects_bad_files(tmp_path) -> None:
    table, _ = _table(np.arange(120), noise=1.0)
    path = tmp_path / "tracks.parquet"
    pq.write_table(table, path)
    runner = CliRunner()
    ok = runner.invoke(app, ["smooth", str(path), "--cutoff-hz", "4"])
    assert ok.exit_code == 0, ok.output
    assert "1 runs filtered at 4 Hz" in ok.output
    assert pq.read_table(tmp_path / "tracks.smoothed.parquet").num_rows == 120
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    bad = runner.invoke(app, ["smooth", str(tmp_path / "bad.parquet")])
    assert bad.exit_code != 0 and "bad.parquet" in str(bad.exception)
