"""Person ids over tracking segments (track/stitching.py), and the chunk plan's predecessors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from test_export_parquet import JOINTS, _meta, _row

from mvhmr_logs.export.chunked import ChunkRecord, FrameRangeReader, chunk_predecessors
from mvhmr_logs.export.parquet import TraceRows, TracksWriter
from mvhmr_logs.track.stitching import ENDS_KEY, SEGMENT_KEY, person_ends, stitch_person_ids

FPS = 60


def _body(x: float, y: float) -> np.ndarray:
    """COCO joints (and the rest of ``JOINTS``) of a person standing at (x, y), metres."""
    rng = np.random.default_rng(1)
    return np.array([x, y, 1.0]) + 0.3 * rng.normal(size=(len(JOINTS), 3))


def _rows(frames, people: dict[int, tuple[float, float, float]]):
    """Rows of ``people`` (id → x, y at frame 0, walking speed along x in m/s) over ``frames``."""
    rng = np.random.default_rng(0)
    out = []
    for f in frames:
        for pid, (x, y, v) in people.items():
            row = _row(f, rng)
            out.append(dataclasses.replace(row, person_id=pid, joints3d=_body(x + v * f / FPS, y)))
    return out


def _info(start: int, first: bool, rows) -> dict:
    return {SEGMENT_KEY: {"start": start, "first": first}, ENDS_KEY: person_ends(rows)}


def test_a_later_segment_takes_the_ids_of_the_people_it_continues() -> None:
    # segment 0 sees A (id 0) walking +x and B (id 1) still; the segment from frame 10 lists
    # them the other way round, plus C, far away
    a, b, c = (0.0, 0.0, 1.5), (0.0, -0.9, 0.0), (5.0, 3.0, 0.0)
    first = _info(0, True, _rows(range(10), {0: a, 1: b}))
    later = _info(10, False, _rows(range(10, 20), {0: b, 1: a, 2: c}))
    assert stitch_person_ids([first, later]) == {0: {0: 0, 1: 1}, 10: {0: 1, 1: 0, 2: 2}}


def test_the_first_segment_keeps_its_ids_and_a_long_gap_is_someone_new() -> None:
    b = (0.0, -0.9, 0.0)
    first = _info(0, True, _rows(range(5), {3: b}))  # ids need not start at 0
    # B unseen from frame 4 until 40 (> MAX_GAP_FRAMES frame sets): a new person to the tracker too
    later = _info(40, False, _rows(range(40, 45), {0: b}))
    assert stitch_person_ids([later, first]) == {0: {3: 3}, 40: {0: 4}}


def test_ends_of_one_segment_over_several_chunks_are_its_first_and_last_rows() -> None:
    people = {0: (0.0, 0.0, 1.5)}
    chunks = [_info(0, True, _rows(range(k * 4, k * 4 + 4), people)) for k in range(3)]
    # the later segment starts where the first one's last chunk ends: matched to its last row
    later = _info(12, False, _rows(range(12, 16), {7: people[0]}))
    assert stitch_person_ids([*chunks, later])[12] == {7: 0}


def test_consolidation_renumbers_tracks_and_traces_but_not_the_parts(tmp_path) -> None:
    a, b = (0.0, 0.0, 1.5), (0.0, -0.9, 0.0)
    writer = TracksWriter(tmp_path, _meta(), several_people=True)
    for k, (start, first, people) in enumerate([(0, True, {0: a, 1: b}), (4, False, {0: b, 1: a})]):
        rows = _rows(range(start, start + 4), people)
        # each curve holds its person's y, to tell whose it is after renumbering
        traces = [
            TraceRows(r.frame_index, r.person_id, {"total": np.full(3, r.joints3d[0, 1])}) for r in rows
        ]
        record = ChunkRecord(k, start, start + 3, _info(start, first, rows))
        writer.write_chunk(record, rows, traces)
    writer.consolidate()
    tracks = pq.read_table(tmp_path / "tracks.parquet").to_pylist()
    # each id is one person: A walks +x, B stands at y = -0.9
    for pid, y in ((0, 0.0), (1, -0.9)):
        means = [np.mean(np.asarray(r["joints3d"])[:17, 1]) for r in tracks if r["person_id"] == pid]
        assert len(means) == 8 and np.allclose(means, np.mean(_body(0, y)[:17, 1]), atol=1e-5)
    traces = pq.read_table(tmp_path / "traces.parquet").to_pandas()
    y_of = traces.groupby("person_id")["total"].agg(["min", "max"])
    assert np.allclose(y_of.loc[1], _body(0, -0.9)[0, 1], atol=1e-5)  # B's curves, both segments
    parts = sorted((tmp_path / "tracks.parts").glob("*.parquet"))
    assert pq.read_table(parts[1]).column("person_id").to_pylist()[:2] == [0, 1]  # the segment's own


def test_predecessors_of_a_plan_around_finished_chunks() -> None:
    frames = list(range(0, 20, 2))  # --every 2
    finished = [ChunkRecord(0, 4, 6, {}), ChunkRecord(1, 12, 12, {})]
    plan = [(0, 2), (8, 10), (14, 16), (18, 18)]
    before = chunk_predecessors(frames, plan, finished)
    # (0, 2) begins the run; (8, 10) and (14, 16) come after finished chunks; (18, 18) after (14, 16)
    assert before == {0: None, 8: finished[0], 14: finished[1]}


def test_a_frame_range_is_read_from_the_row_groups_that_reach_it(tmp_path) -> None:
    path = tmp_path / "rows.parquet"
    schema = pa.schema([("frame_index", pa.int64()), ("person_id", pa.int32())])
    with pq.ParquetWriter(path, schema) as writer:
        for first in range(0, 40, 10):  # one row group per chunk of 10 frame sets, two people each
            frames = np.repeat(np.arange(first, first + 10), 2)
            writer.write_table(
                pa.table({"frame_index": frames, "person_id": np.tile([0, 1], 10)}, schema=schema)
            )
    reader = FrameRangeReader(path)
    assert reader.read(8, 21).column("frame_index").to_pylist() == list(np.repeat(np.arange(8, 22), 2))
    assert reader.read(50, 60).num_rows == 0
