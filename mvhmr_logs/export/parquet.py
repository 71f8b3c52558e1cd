"""tracks.parquet and traces.parquet writers (chunk by chunk, crash-safe, resumable).

Columns and required metadata come from ``schemas/tracks.schema.json``
(see ``mvhmr_logs.export.schema``). Rows with any non-finite value never reach
the file: they are dropped and reported (``NanReport``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mvhmr_logs import __version__
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.export.chunked import ChunkedParquetFile, ChunkRecord
from mvhmr_logs.export.schema import coco17_names, metadata_keys, traces_schema, tracks_schema
from mvhmr_logs.types import BodyTrackRow

_FLOAT_FIELDS = (
    "global_orient",
    "body_pose",
    "shape",
    "transl",
    "joints3d",
    "reprojection_error_px",
    "loss_final",
)


@dataclass
class NanReport:
    """Rows dropped because a value was not finite: ``(frame_index, person_id, column)`` each."""

    dropped: list[tuple[int, int, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.dropped)

    def summary(self) -> str:
        if not self.dropped:
            return "no non-finite values"
        shown = ", ".join(f"frame {f} person {p} ({c})" for f, p, c in self.dropped[:5])
        more = f" and {len(self.dropped) - 5} more" if len(self.dropped) > 5 else ""
        return f"dropped {len(self.dropped)} row(s) with non-finite values: {shown}{more}"


def tracks_metadata(
    *,
    config: Mapping[str, Any],
    source: Mapping[str, Any],
    joint_names: Sequence[str],
    body_pose_joint_names: Sequence[str],
    shape_names: Sequence[str],
) -> dict[str, str]:
    """The schema metadata of tracks.parquet, every value a JSON string.

    Raises ``ConfigError`` when ``joint_names`` lacks one of the 17 COCO names.
    """
    missing = [n for n in coco17_names() if n not in joint_names]
    if missing:
        raise ConfigError(f"joint_names lacks the COCO joint(s) {', '.join(missing)}")
    meta = {
        "mvhmr_logs_version": json.dumps(__version__),
        "config": json.dumps(config, sort_keys=True, default=str),
        "source": json.dumps(source, sort_keys=True, default=str),
        "joint_names": json.dumps(list(joint_names)),
        "body_pose_joint_names": json.dumps(list(body_pose_joint_names)),
        "shape_names": json.dumps(list(shape_names)),
    }
    assert set(meta) == set(metadata_keys()), "schemas/tracks.schema.json metadata_keys changed"
    return meta


def _non_finite_field(row: BodyTrackRow) -> str | None:
    for name in _FLOAT_FIELDS:
        if not np.all(np.isfinite(np.asarray(getattr(row, name), dtype=np.float64))):
            return name
    return None


def finite_rows(
    rows: Sequence[BodyTrackRow], traces: Sequence[TraceRows], report: NanReport
) -> tuple[list[BodyTrackRow], list[TraceRows]]:
    """The rows (and their traces) whose values are all finite; the others go to ``report``."""
    kept, bad = [], set()
    for row in rows:
        name = _non_finite_field(row)
        if name is None:
            kept.append(row)
        else:
            report.dropped.append((int(row.frame_index), int(row.person_id), name))
            bad.add((int(row.frame_index), int(row.person_id)))
    return kept, [t for t in traces if (t.frame_index, t.person_id) not in bad]


def rows_to_table(rows: Sequence[BodyTrackRow], report: NanReport | None = None) -> pa.Table:
    """Rows → an arrow table with exactly the schema file's columns; non-finite rows dropped."""
    schema = tracks_schema()
    kept = []
    for row in rows:
        bad = _non_finite_field(row)
        if bad is not None:
            if report is not None:
                report.dropped.append((int(row.frame_index), int(row.person_id), bad))
            continue
        kept.append(row)

    def f32(values: Any) -> list[float]:
        return np.asarray(values, dtype=np.float32).reshape(-1).tolist()

    columns = {
        "frame_index": [int(r.frame_index) for r in kept],
        "timestamp_ns": [int(r.timestamp_ns) for r in kept],
        "person_id": [int(r.person_id) for r in kept],
        "body_model": [str(r.body_model) for r in kept],
        "frame_of_reference": [str(r.frame_of_reference) for r in kept],
        "global_orient": [f32(r.global_orient) for r in kept],
        "body_pose": [f32(r.body_pose) for r in kept],
        "shape": [f32(r.shape) for r in kept],
        "transl": [f32(r.transl) for r in kept],
        "joints3d": [np.asarray(r.joints3d, dtype=np.float32).reshape(-1, 3).tolist() for r in kept],
        "views": [list(r.views) for r in kept],
        "reprojection_error_px": [float(r.reprojection_error_px) for r in kept],
        "tta_steps": [int(r.tta_steps) for r in kept],
        "loss_final": [float(r.loss_final) for r in kept],
        "joints_observed": [np.asarray(r.joints_observed, dtype=bool).reshape(-1).tolist() for r in kept],
    }
    return pa.table(
        {name: pa.array(columns[name], type=schema.field(name).type) for name in schema.names}, schema=schema
    )


@dataclass(frozen=True)
class TraceRows:
    """Per-step losses of one frame set and person: ``losses[term]`` is (steps,)."""

    frame_index: int
    person_id: int
    losses: Mapping[str, np.ndarray]


def traces_to_table(traces: Sequence[TraceRows], loss_terms: Sequence[str] | None = None) -> pa.Table:
    """Traces → frame_index, person_id, step, one float32 column per loss term (missing terms NaN-free 0)."""
    terms = (
        tuple(loss_terms)
        if loss_terms is not None
        else tuple(sorted({t for tr in traces for t in tr.losses}))
    )
    schema = traces_schema(terms)
    cols: dict[str, list] = {name: [] for name in schema.names}
    for tr in traces:
        steps = max((len(np.asarray(v).reshape(-1)) for v in tr.losses.values()), default=0)
        cols["frame_index"] += [int(tr.frame_index)] * steps
        cols["person_id"] += [int(tr.person_id)] * steps
        cols["step"] += list(range(steps))
        for term in terms:
            values = np.asarray(tr.losses.get(term, np.zeros(steps)), dtype=np.float32).reshape(-1)
            values = np.nan_to_num(values, nan=0.0, posinf=np.finfo(np.float32).max)
            cols[term] += values.tolist()
    return pa.table({n: pa.array(cols[n], type=schema.field(n).type) for n in schema.names}, schema=schema)


class TracksWriter:
    """Writes ``out_dir/tracks.parquet`` and ``out_dir/traces.parquet`` one finished chunk at a time.

    ``finished_chunks()`` lists the chunks a previous (interrupted) run completed;
    a resume must use the same ``metadata["config"]`` (else ``ConfigError``).
    """

    def __init__(
        self, out_dir: Path, metadata: dict[str, str], consolidate: bool = True, several_people: bool = False
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.tracks = ChunkedParquetFile(self.out_dir / "tracks.parquet", metadata, consolidate=consolidate)
        self.traces = ChunkedParquetFile(
            self.out_dir / "traces.parquet", {"config": metadata["config"]}, consolidate=consolidate
        )
        # several people: the parts' person ids are their tracking segment's, stitched when consolidated
        self.tracks.stitch_people = self.traces.stitch_people = several_people
        self.nan_report = NanReport()
        self._loss_terms: tuple[str, ...] | None = None

    def set_joint_names(self, names: Sequence[str]) -> None:
        """Name ``joints3d`` (from the first TTA result); must keep the 17 COCO names."""
        missing = [n for n in coco17_names() if n not in names]
        if missing:
            raise ConfigError(f"joint_names lacks the COCO joint(s) {', '.join(missing)}")
        self.tracks.metadata["joint_names"] = json.dumps(list(names))

    def check_resumable(self) -> None:
        stored = self.tracks.stored_metadata()
        if stored is not None and stored.get("config") != self.tracks.metadata["config"]:
            raise ConfigError(
                f"{self.tracks.parts_dir} holds an interrupted run with a different configuration; "
                "pass --overwrite to start again"
            )
        parts = self.tracks.part_paths()
        if parts and pq.read_schema(parts[0]).names != tracks_schema().names:
            raise ConfigError(
                f"{self.tracks.parts_dir} holds an interrupted run of another mvhmr-logs version "
                "(other columns); "
                "pass --overwrite to start again"
            )

    def finished_chunks(self) -> list[ChunkRecord]:
        return self.tracks.finished_chunks()

    def clear(self) -> None:
        self.tracks.clear()
        self.traces.clear()

    def write_chunk(
        self, record: ChunkRecord, rows: Sequence[BodyTrackRow], traces: Sequence[TraceRows]
    ) -> int:
        """Write one chunk's rows and traces; returns how many rows were kept (NaN rows dropped)."""
        before = len(self.nan_report)
        table = rows_to_table(rows, self.nan_report)
        dropped = {(f, p) for f, p, _ in self.nan_report.dropped[before:]}
        kept_traces = [t for t in traces if (t.frame_index, t.person_id) not in dropped]
        if self._loss_terms is None and kept_traces:
            self._loss_terms = tuple(sorted({k for t in kept_traces for k in t.losses}))
        # traces first: a part of tracks is the resume record, so it must be the last thing written
        self.traces.write_chunk(record, traces_to_table(kept_traces, self._loss_terms or ()))
        self.tracks.write_chunk(record, table)
        return table.num_rows

    def consolidate(self) -> None:
        """Rebuild both files from the parts now (the parts stay: they are the resume record)."""
        self.traces.consolidate()
        self.tracks.consolidate()

    def maybe_consolidate(self) -> None:
        """``consolidate`` when the throttle allows (``ChunkedParquetFile.maybe_consolidate``)."""
        self.traces.maybe_consolidate()
        self.tracks.maybe_consolidate()

    def finish(self, keep_parts: bool = False) -> None:
        self.traces.finish(keep_parts)
        self.tracks.finish(keep_parts)
