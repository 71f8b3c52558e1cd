"""Hostile and broken inputs: each is a one-line error (exit 2), or a warning and correct behaviour.

The cases of issue 28 not held elsewhere (see docs/bad-inputs.md for the whole catalogue).
"""

from __future__ import annotations

import dataclasses
import struct
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from ingest_cli import run_cli

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.ingest.sample import ring_cameras, sample_image, write_sample_recording
from mvhmr_logs.ingest.writer import FoxgloveMcapWriter

T0 = 1_700_000_000_000_000_000


def _one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sample") / "sample.mcap"
    write_sample_recording(path, n_frames=4, chunk_size=1024)
    return path


# -- recordings ----------------------------------------------------------------------------------------
def test_tf_cycle_is_one_line_for_inspect_and_process(tmp_path: Path) -> None:
    path = tmp_path / "cycle.mcap"
    cams = ring_cameras(2)
    eye, zero = np.eye(3), np.zeros(3)
    with FoxgloveMcapWriter(path) as w:
        loop = [("rig", "cam01", eye, zero), ("cam01", "rig", eye, zero), ("world", "cam02", eye, zero)]
        w.write_tf(loop, T0)
        for f in range(2):
            for i, cam in enumerate(cams):
                w.write_calibration(cam, T0 + f * 33_000_000)
                w.write_image(cam.name, sample_image(i, f, cam.width, cam.height), T0 + f * 33_000_000)
    _one_line_error(run_cli("inspect", str(path)), str(path), "cycle through frame")
    _one_line_error(run_cli("process", str(path), "-o", str(tmp_path / "out")), "cycle through frame")


def test_corrupt_chunk_in_a_linear_read_is_a_warning_at_its_byte(tmp_path: Path, sample: Path) -> None:
    """7 bytes inserted mid-file: the summary no longer matches, the linear reader meets a chunk whose
    zstd data is damaged; the messages before it are read, with a warning naming the byte."""
    data = sample.read_bytes()
    pos, chunks = 8, []
    while pos + 9 <= len(data):
        op, (length,) = data[pos], struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    start, length = chunks[len(chunks) // 2]
    cut = start + 9 + length // 2
    path = tmp_path / "inserted.mcap"
    path.write_bytes(data[:cut] + b"\x07" * 7 + data[cut:])
    rec = open_recording(path, IngestOptions(min_views=1))
    sets = list(rec.iter_framesets())
    warning = next(w for w in rec.warnings if "corrupt chunk or record at byte" in w)
    assert str(path) in warning and str(start) in warning and "Zstd" in warning
    assert 0 < len(sets) < 4  # what came before the damage, not nothing


def _with_camera(tmp_path: Path, name: str, **change) -> Path:
    cams = ring_cameras(3)
    cams = [dataclasses.replace(c, **change) if c.name == name else c for c in cams]
    path = tmp_path / f"{name}-{'-'.join(change)}.mcap"
    write_sample_recording(path, cameras=cams, n_frames=3)
    return path


@pytest.mark.parametrize("change, why", [
    ("nan_cx", "K holds NaN"), ("nan_fx", "K holds NaN"), ("inf_d", "distortion D holds NaN or infinite"),
    ("negative_f", "no positive focal length"),
])
def test_unusable_camera_model_is_left_out_with_a_warning(tmp_path: Path, change: str, why: str) -> None:
    K = ring_cameras(3)[1].K.copy()
    D = ring_cameras(3)[1].D.copy()
    if change == "nan_cx":
        K[0, 2] = np.nan
    elif change == "nan_fx":
        K[0, 0] = np.nan
    elif change == "negative_f":
        K[1, 1] = -K[1, 1]
    else:
        D[0] = np.inf
    path = _with_camera(tmp_path, "cam02", K=K, D=D)
    rec = open_recording(path)
    assert sorted(rec.cameras) == ["cam01", "cam03"]
    warning = next(w for w in rec.warnings if "camera cam02 left out" in w)
    assert why in warning
    assert all(fs.cameras.keys() <= {"cam01", "cam03"} for fs in rec.iter_framesets())
    assert "cam02" in rec.summary()["warnings"][-1] or any("cam02" in w for w in rec.summary()["warnings"])


def test_no_usable_camera_is_one_line(tmp_path: Path) -> None:
    cams = [dataclasses.replace(c, K=np.full((3, 3), np.nan)) for c in ring_cameras(2)]
    path = tmp_path / "all-bad.mcap"
    write_sample_recording(path, cameras=cams, n_frames=2)
    with pytest.raises(InputError, match="no usable camera: camera cam01: .*K holds NaN"):
        open_recording(path)


# -- flags and settings ------------------------------------------------------------------------------
@pytest.mark.parametrize("flags, needle", [
    (("--steps", "0"), "--steps must be at least 1"),
    (("--start", "nan"), "--start must be a finite number"),
    (("--end", "nan"), "--end must be a finite number"),
    (("--start", "inf"), "--start must be a finite number"),
])
def test_bad_numbers_are_one_line_before_any_work(sample: Path, tmp_path: Path, flags, needle) -> None:
    out = tmp_path / "out"
    _one_line_error(run_cli("process", str(sample), "-o", str(out), *flags), needle)
    assert not (out / "run.json").exists()


def test_inspect_start_nan_is_one_line(sample: Path) -> None:
    _one_line_error(run_cli("inspect", str(sample), "--start", "nan"), "--start must be a finite number")
    with pytest.raises(ConfigError, match="--end must be a finite number"):
        IngestOptions(end_s=float("nan")).validate()


def test_output_naming_a_file_or_an_unwritable_folder(sample: Path, tmp_path: Path) -> None:
    a_file = tmp_path / "taken"
    a_file.write_text("mine")
    _one_line_error(run_cli("process", str(sample), "-o", str(a_file)), str(a_file), "is an existing file")
    assert a_file.read_text() == "mine"
    # /sys refuses new folders even to root (a chmod'ed folder would not stop root)
    _one_line_error(run_cli("process", str(sample), "-o", "/sys/mvhmr-out"), "cannot write /sys/mvhmr-out",
                    "Errno")


def test_read_only_folder_when_not_root(sample: Path, tmp_path: Path) -> None:
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders (the /sys case above holds it)")
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        _one_line_error(run_cli("process", str(sample), "-o", str(folder)), "cannot write", "Permission")
    finally:
        folder.chmod(0o755)


def test_damaged_part_file_says_overwrite(tmp_path: Path) -> None:
    from mvhmr_logs.export.chunked import ChunkedParquetFile, ChunkRecord

    parts = ChunkedParquetFile(tmp_path / "tracks.parquet", {"config": "{}"})
    parts.write_chunk(ChunkRecord(0, 0, 3, {}), pa.table({"x": [1.0, 2.0]}))
    part = next((tmp_path / "tracks.parts").glob("chunk-*.parquet"))
    part.write_bytes(part.read_bytes()[:-30] + b"\x00" * 30)  # the footer damaged
    for call in (parts.finished_chunks, parts.stored_metadata, parts.consolidate):
        with pytest.raises(InputError, match="damaged part of an earlier run .*--overwrite") as err:
            call()
        assert str(part) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("text, needle", [
    (b"steps = 5\n\xff\xfe\x00binary", "not TOML text (byte"),
    (b"[tta.weights]\nkp = \"heavy\"\n", "'weights.kp' must be a number"),
    (b"[tta]\nlr = nan\n", "'lr' must be a finite number"),
    (b"[tta]\nsteps = 2.5\n", "'steps' must be an integer"),
    (b"[tta]\nuse_keypoints = 1\n", "'use_keypoints' must be true or false"),
    (b"start = nan\n", "--start must be a finite number"),
])
def test_bad_toml_values_are_one_line(sample: Path, tmp_path: Path, text: bytes, needle: str) -> None:
    config = tmp_path / "bad.toml"
    config.write_bytes(text)
    _one_line_error(run_cli("process", str(sample), "-o", str(tmp_path / "o"), "--config", str(config)),
                    needle)


# -- smooth ------------------------------------------------------------------------------------------
def _tracks(path: Path, stamps: list[int]) -> Path:
    from mvhmr_logs.export.parquet import rows_to_table
    from mvhmr_logs.types import BodyTrackRow

    rows = [BodyTrackRow(frame_index=i, timestamp_ns=s, person_id=0, body_model="anny",
                         frame_of_reference="world", global_orient=np.zeros(3), body_pose=np.zeros(6),
                         shape=np.zeros(2),
                         transl=np.array([0.01 * i, 0, 0.9]), joints3d=np.zeros((2, 3)), views=("cam01",),
                         reprojection_error_px=1.0, tta_steps=10, loss_final=1.0,
                         joints_observed=np.ones(2, dtype=bool))
            for i, s in enumerate(stamps)]
    pq.write_table(rows_to_table(rows), path)
    return path


def test_smooth_edge_cases(tmp_path: Path) -> None:
    good = _tracks(tmp_path / "tracks.parquet", [T0 + i * 33_333_333 for i in range(40)])
    _one_line_error(run_cli("smooth", str(good), "--cutoff-hz", "nan"), "--cutoff-hz must be a finite number")
    same = _tracks(tmp_path / "same.parquet", [T0] * 40)
    _one_line_error(run_cli("smooth", str(same)), str(same), "sharing timestamp")
    folder = tmp_path / "folder"
    folder.mkdir()
    _one_line_error(run_cli("smooth", str(good), "-o", str(folder)), "is a folder")
    assert not list(tmp_path.glob("*.tmp")) and not list(folder.iterdir())
    done = run_cli("smooth", str(good), "-o", str(tmp_path / "smoothed.parquet"))
    assert done.returncode == 0, done.stderr


# -- damage that used to be silent or misreported ----------------------------------------------------------
def _chunks(data: bytes) -> list[tuple[int, int]]:
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, (length,) = data[pos], struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            out.append((pos, 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def test_a_removed_chunk_is_a_warning_that_data_is_missing(tmp_path: Path, sample: Path) -> None:
    data = sample.read_bytes()
    start, length = _chunks(data)[len(_chunks(data)) // 2]
    path = tmp_path / "dropped.mcap"
    path.write_bytes(data[:start] + data[start + length:])
    rec = open_recording(path, IngestOptions(min_views=1))
    assert any("messages its statistics count are missing" in w for w in rec.warnings), rec.warnings
    assert not any("missing" in w for w in open_recording(sample).warnings)


def test_a_damaged_summary_is_not_called_a_truncation(tmp_path: Path, sample: Path) -> None:
    data = bytearray(sample.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    for k in range(8):
        data[summary_start + 1 + k] ^= 0xFF  # the first summary record's length
    path = tmp_path / "summary.mcap"
    path.write_bytes(bytes(data))
    rec = open_recording(path, IngestOptions(min_views=1))
    assert len(list(rec.iter_framesets())) == 4  # every frame set: the data section is whole
    assert any(f"summary section is damaged at byte {summary_start}" in w for w in rec.warnings), rec.warnings
    assert not any("truncated" in w for w in rec.warnings)


def test_a_huge_raw_image_is_refused_with_its_reason(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    path = tmp_path / "huge.mcap"
    cams = ring_cameras(2)
    with FoxgloveMcapWriter(path) as w:
        for f in range(2):
            t = T0 + f * 33_000_000
            for i, cam in enumerate(cams):
                if cam.name == "cam02":
                    msg = RawImage(width=100_000, height=100_000, encoding="rgb8", step=300_000,
                                   data=b"\x00" * 64)
                    msg.timestamp.FromNanoseconds(t)
                    w.write_message("/cam02/image", msg, t)
                else:
                    w.write_image(cam.name, sample_image(i, f, cam.width, cam.height), t)
    rec = open_recording(path, IngestOptions(min_views=1))
    assert list(rec.cameras) == ["cam01"]  # left out, saying why
    assert any("/cam02/image" in w and "100000x100000 rgb8 needs 30000000000" in w for w in rec.warnings)


def test_cameras_far_apart_in_time_are_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "apart.mcap"
    write_sample_recording(path, n_frames=3, lag_ms={"cam02": 100_000.0})
    rec = open_recording(path, IngestOptions(min_views=1))
    rec.summary()
    assert any("/cam02/" in w and "100.0 s after" in w for w in rec.warnings), rec.warnings


def test_a_corrupt_indexed_chunk_is_named_by_its_byte(tmp_path: Path) -> None:
    from mcap.reader import SeekingReader

    path = tmp_path / "flip.mcap"
    write_sample_recording(path, "foxglove", ring_cameras(2, width=160, height=120), n_frames=20, image="png",
                           chunk_size=2048)
    with open(path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    chunk = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid : mid + 64] = bytes(64)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=f"corrupt chunk at byte {chunk.chunk_start_offset} "):
        rec = open_recording(path)
        for fs in rec.iter_framesets():
            for img in fs.images.values():
                img.decode()
