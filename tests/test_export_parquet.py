"""tracks.parquet / traces.parquet writers on synthetic rows: schema, NaN guard, crash safety, resume."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mvhmr_logs.errors import ConfigError
from mvhmr_logs.export.chunked import ChunkRecord
from mvhmr_logs.export.parquet import TraceRows, TracksWriter, rows_to_table, tracks_metadata
from mvhmr_logs.export.schema import SCHEMA_FILE, coco17_names, metadata_keys, tracks_schema
from mvhmr_logs.types import BodyTrackRow

JOINTS = (*coco17_names(), "pelvis")


def _row(frame: int, rng: np.random.Generator, nan: bool = False) -> BodyTrackRow:
    joints = rng.normal(size=(len(JOINTS), 3))
    if nan:
        joints[3, 1] = np.nan
    return BodyTrackRow(
        frame_index=frame,
        timestamp_ns=1_700_000_000_000_000_000 + frame * 16_666_667,
        person_id=0,
        body_model="anny",
        frame_of_reference="world",
        global_orient=rng.normal(size=3),
        body_pose=rng.normal(size=3 * 5),
        shape=rng.normal(size=4),
        transl=rng.normal(size=3),
        joints3d=joints,
        views=("cam01", "cam02"),
        reprojection_error_px=3.5,
        tta_steps=10,
        loss_final=0.25,
        joints_observed=np.arange(len(JOINTS)) % 3 != 0,
    )


def _meta(config: dict | None = None) -> dict[str, str]:
    return tracks_metadata(
        config=config or {"steps": 10},
        source={"path": "x.mcap", "size_bytes": 1},
        joint_names=JOINTS,
        body_pose_joint_names=[f"j{i}" for i in range(5)],
        shape_names=["a", "b", "c", "d"],
    )


def _write(out, frames_per_chunk, chunks, config=None, stop_after=None):
    rng = np.random.default_rng(0)
    writer = TracksWriter(out, _meta(config))
    done = {c.index for c in writer.finished_chunks()}
    for c in range(chunks):
        frames = list(range(c * frames_per_chunk, (c + 1) * frames_per_chunk))
        rows = [_row(f, rng) for f in frames]
        if c in done:
            continue
        traces = [TraceRows(f, 0, {"total": np.linspace(1, 0, 10), "kp": np.ones(10)}) for f in frames]
        writer.write_chunk(ChunkRecord(c, frames[0], frames[-1], {"framesets": len(frames)}), rows, traces)
        if stop_after is not None and c == stop_after:
            return writer  # simulated crash: no finish()
    writer.finish()
    return writer


def test_schema_file_matches_the_issue() -> None:
    schema = tracks_schema()
    assert schema.names == [
        "frame_index",
        "timestamp_ns",
        "person_id",
        "body_model",
        "frame_of_reference",
        "global_orient",
        "body_pose",
        "shape",
        "transl",
        "joints3d",
        "views",
        "reprojection_error_px",
        "tta_steps",
        "loss_final",
        "joints_observed",
    ]
    assert schema.field("joints_observed").type == pa.list_(pa.field("item", pa.bool_(), False))
    assert schema.field("global_orient").type == pa.list_(pa.field("item", pa.float32(), False), 3)
    assert schema.field("joints3d").type.value_type == pa.list_(pa.field("item", pa.float32(), False), 3)
    assert schema.field("views").type.value_type == pa.string()
    assert schema.field("person_id").type == pa.int32()
    assert json.loads(SCHEMA_FILE.read_text())["metadata_keys"] == list(metadata_keys())


def test_written_file_has_exact_schema_and_metadata(tmp_path) -> None:
    _write(tmp_path, 3, 2)
    table = pq.read_table(tmp_path / "tracks.parquet")
    assert table.schema.remove_metadata().equals(tracks_schema())
    meta = {k.decode(): json.loads(v) for k, v in table.schema.metadata.items()}
    assert set(meta) >= set(metadata_keys())
    assert meta["joint_names"] == list(JOINTS)
    assert table.num_rows == 6
    observed = table.column("joints_observed").to_pylist()
    assert all(len(o) == len(JOINTS) for o in observed)
    assert observed[0] == (np.arange(len(JOINTS)) % 3 != 0).tolist()
    assert not (tmp_path / "tracks.parts").exists()
    traces = pq.read_table(tmp_path / "traces.parquet")
    assert traces.schema.names == ["frame_index", "person_id", "step", "kp", "total"]
    assert traces.num_rows == 60 and traces.schema.field("total").type == pa.float32()
    pandas = pytest.importorskip("pandas")
    df = pandas.read_parquet(tmp_path / "tracks.parquet")
    assert df["frame_index"].tolist() == list(range(6))


def test_nan_rows_are_dropped_and_reported() -> None:
    rng = np.random.default_rng(1)
    from mvhmr_logs.export.parquet import NanReport

    report = NanReport()
    table = rows_to_table([_row(0, rng), _row(1, rng, nan=True), _row(2, rng)], report)
    assert table.column("frame_index").to_pylist() == [0, 2]
    assert report.dropped == [(1, 0, "joints3d")]
    assert "frame 1" in report.summary()


def test_missing_coco_joint_is_a_config_error() -> None:
    with pytest.raises(ConfigError):
        tracks_metadata(config={}, source={}, joint_names=["nose"], body_pose_joint_names=[], shape_names=[])


def test_interrupted_write_leaves_valid_file_and_resume_matches(tmp_path) -> None:
    full = tmp_path / "full"
    _write(full, 4, 3)
    crashed = tmp_path / "crashed"
    _write(crashed, 4, 3, stop_after=0)
    partial = pq.read_table(crashed / "tracks.parquet")  # valid after one chunk
    assert partial.column("frame_index").to_pylist() == [0, 1, 2, 3]
    assert [c.last_frame for c in TracksWriter(crashed, _meta()).finished_chunks()] == [3]
    _write(crashed, 4, 3)  # resume
    assert pq.read_table(crashed / "tracks.parquet").equals(pq.read_table(full / "tracks.parquet"))
    assert pq.read_table(crashed / "traces.parquet").equals(pq.read_table(full / "traces.parquet"))


def test_resume_with_other_config_is_refused(tmp_path) -> None:
    _write(tmp_path, 2, 2, stop_after=0)
    writer = TracksWriter(tmp_path, _meta({"steps": 99}))
    with pytest.raises(ConfigError):
        writer.check_resumable()
