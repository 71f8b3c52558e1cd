"""Crash-safe chunked Parquet output: one part file per finished chunk, consolidated atomically.

Why parts + atomic consolidation rather than one growing file: a Parquet file is
only readable once its footer is written, so appending row groups to an open
``ParquetWriter`` leaves an unreadable file when the process dies. Instead every
finished chunk becomes its own small, complete part file
(``<name>.parts/chunk-000000064.parquet``, named by the chunk's first frame index,
written to a temporary name and ``os.replace``-d, so a part is either whole or
absent), and the user-facing file is rebuilt from the parts into a temporary
file and renamed over the old one.
At any instant ``<name>.parquet`` is therefore a valid file of finished chunks,
and the parts (each carrying its chunk's frame range in its metadata) are the
resume record. Consolidation streams one part at a time (memory bounded) and is
throttled so it never costs more than a fraction of the processing time.

A chunk is known by its frame range, so the parts of several processes (distributed
runs write into one folder, each its own chunks) and of runs with different chunk
sizes sit side by side; ``plan_chunks`` cuts what is left of a run into chunks.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mvhmr_logs.errors import InputError, writing_to
from mvhmr_logs.track.stitching import segment_start, stitch_person_ids

CHUNK_KEY = b"mvhmr_chunk"
PART_DIGITS = 9  # part names sort in frame order up to a billion frame sets


@dataclass(frozen=True)
class ChunkRecord:
    """What a finished chunk covered: ``first_frame``..``last_frame`` inclusive, and its counters."""

    index: int
    first_frame: int
    last_frame: int
    info: dict[str, Any]


def plan_chunks(
    frame_indices: Sequence[int], size: int, finished: Sequence[ChunkRecord] = ()
) -> list[tuple[int, int]]:
    """Cut the frame sets not yet done into chunks: ``(first_frame, last_frame)`` inclusive, in order.

    ``frame_indices``: the run's frame sets in reading order. A frame set inside a ``finished``
    chunk's range is done; a chunk holds at most ``size`` consecutive frame sets that are not, and
    never reaches across a done one, so no two chunks' ranges overlap whatever their sizes.
    """
    frames = np.asarray(frame_indices, dtype=np.int64)
    done = np.zeros(frames.shape, dtype=bool)
    for record in finished:
        done |= (frames >= record.first_frame) & (frames <= record.last_frame)
    plan: list[tuple[int, int]] = []
    # runs of consecutive frame sets not done, each cut into pieces of ``size``
    edges = np.flatnonzero(np.diff(np.concatenate([[1], done.view(np.int8), [1]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        for lo in range(int(start), int(stop), size):
            hi = min(lo + size, int(stop)) - 1
            plan.append((int(frames[lo]), int(frames[hi])))
    return plan


def chunk_predecessors(
    frame_indices: Sequence[int], plan: Sequence[tuple[int, int]], finished: Sequence[ChunkRecord]
) -> dict[int, ChunkRecord | None]:
    """What comes before each planned chunk that does not follow the planned chunk before it: the
    finished chunk just before it, or None where it begins the run (keyed by its first frame)."""
    position = {int(f): i for i, f in enumerate(frame_indices)}
    ends = {record.last_frame: record for record in finished}
    out: dict[int, ChunkRecord | None] = {}
    for first, _ in plan:
        p = position[first]
        if p == 0:
            out[first] = None
        elif int(frame_indices[p - 1]) in ends:
            out[first] = ends[int(frame_indices[p - 1])]
    return out


def read_record(part: Path) -> ChunkRecord:
    """The record a finished part carries in its metadata (the schema is read, not the rows).

    Raises ``InputError`` (saying ``--overwrite``) when the part is damaged."""
    with damaged_part(part):
        raw = json.loads((pq.read_schema(part).metadata or {})[CHUNK_KEY])
        return ChunkRecord(int(raw["index"]), int(raw["first_frame"]), int(raw["last_frame"]),
                           dict(raw["info"]))


@contextmanager
def damaged_part(part: Path) -> Iterator[None]:
    """A part of an earlier run that cannot be read is one line saying how to start again."""
    try:
        yield
    except (pa.ArrowException, OSError, KeyError, ValueError, TypeError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise InputError(f"{part}: a damaged part of an earlier run ({reason}); pass --overwrite to "
                         "start again, or delete that file to redo its chunk") from None


def part_name(first_frame: int, suffix: str) -> str:
    """The part file of the chunk starting at ``first_frame`` (``suffix`` with its dot)."""
    return f"chunk-{max(first_frame, 0):0{PART_DIGITS}d}{suffix}"


class ChunkedParquetFile:
    """``path`` (the consolidated file) plus ``path.parts/`` (one complete Parquet file per chunk).

    ``metadata`` (str → JSON str) goes into every part and the consolidated file.
    ``consolidate``: False where other processes write parts into the same folder (distributed
    runs); then only the process that owns the run builds ``path`` (``maybe_consolidate``, ``finish``).
    """

    def __init__(
        self,
        path: Path,
        metadata: dict[str, str],
        max_consolidate_fraction: float = 0.1,
        consolidate: bool = True,
    ) -> None:
        self.path = Path(path)
        self.parts_dir = self.path.with_name(self.path.stem + ".parts")
        self.metadata = dict(metadata)
        self.max_consolidate_fraction = max_consolidate_fraction
        self.consolidate_while_writing = consolidate
        self.stitch_people = False  # several people: one id per person over all tracking segments
        self._last_consolidate_s = 0.0
        self._since_consolidate_s = 0.0
        self._last_write_t = time.perf_counter()

    # ---- resume ---------------------------------------------------------------------------------
    def part_paths(self) -> list[Path]:
        if not self.parts_dir.is_dir():
            return []
        return sorted(p for p in self.parts_dir.glob("chunk-*.parquet"))

    def finished_chunks(self) -> list[ChunkRecord]:
        """The chunks already written (from the parts' metadata), in order."""
        return [read_record(part) for part in self.part_paths()]

    def stored_metadata(self) -> dict[str, str] | None:
        """The metadata of the first existing part (to check a resume uses the same config)."""
        parts = self.part_paths()
        if not parts:
            return None
        with damaged_part(parts[0]):
            meta = pq.read_schema(parts[0]).metadata or {}
        return {k.decode(): v.decode() for k, v in meta.items() if k != CHUNK_KEY}

    def clear(self) -> None:
        """Remove the consolidated file and all parts (``--overwrite``)."""
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self.path.unlink(missing_ok=True)

    # ---- writing --------------------------------------------------------------------------------
    def write_chunk(self, record: ChunkRecord, table: pa.Table) -> Path:
        """Write one finished chunk as a complete part file (atomically), then maybe consolidate."""
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        chunk_meta = {
            "index": record.index,
            "first_frame": record.first_frame,
            "last_frame": record.last_frame,
            "info": record.info,
        }
        meta = {k.encode(): v.encode() for k, v in self.metadata.items()}
        meta[CHUNK_KEY] = json.dumps(chunk_meta).encode()
        table = table.replace_schema_metadata(meta)
        part = self.parts_dir / part_name(record.first_frame, ".parquet")
        tmp = part.with_suffix(".parquet.tmp")
        with writing_to(tmp):
            pq.write_table(table, tmp)
            os.replace(tmp, part)
        if self.consolidate_while_writing:
            self.maybe_consolidate()
        return part

    def maybe_consolidate(self) -> None:
        """Consolidate, unless the last consolidation took more than ``max_consolidate_fraction`` of
        the time since it (so rebuilding the file never dominates a long run)."""
        now = time.perf_counter()
        self._since_consolidate_s += now - self._last_write_t
        self._last_write_t = now
        if self._last_consolidate_s <= self.max_consolidate_fraction * self._since_consolidate_s:
            self.consolidate()

    def consolidate(self) -> None:
        """Rebuild ``path`` from all parts (streamed part by part) and rename it into place; with
        ``stitch_people``, the person ids of every tracking segment made the run's (track/stitching.py)."""
        start = time.perf_counter()
        parts = self.part_paths()
        if not parts:
            return
        run_ids = None
        if self.stitch_people:
            infos = [read_record(p).info for p in parts]
            stitched = stitch_person_ids(infos)
            run_ids = [stitched.get(segment_start(info), {}) for info in infos]
        with_rows = []
        for p in parts:
            with damaged_part(p):
                if pq.ParquetFile(p).metadata.num_rows > 0:
                    with_rows.append(p)
        # empty parts (chunks where nobody was seen) may lack data-dependent columns
        schema = pq.read_schema(with_rows[0] if with_rows else parts[0])
        meta = {k.encode(): v.encode() for k, v in self.metadata.items()}
        schema = schema.remove_metadata().with_metadata(meta)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with writing_to(tmp), pq.ParquetWriter(tmp, schema) as writer:
            for k, part in enumerate(parts):
                with damaged_part(part):
                    table = pq.read_table(part)
                if table.num_rows == 0:
                    continue
                if run_ids is not None:
                    table = _renumbered(table, run_ids[k])
                writer.write_table(table.replace_schema_metadata(meta).select(schema.names).cast(schema))
        with writing_to(self.path):
            os.replace(tmp, self.path)
        self._last_consolidate_s = time.perf_counter() - start
        self._since_consolidate_s = 0.0

    def finish(self, keep_parts: bool = False) -> None:
        """Consolidate a last time; drop the parts unless asked to keep them."""
        self.consolidate()
        if not self.path.exists():  # no chunk at all: still leave a valid, empty file
            return
        if not keep_parts:
            shutil.rmtree(self.parts_dir, ignore_errors=True)


class FrameRangeReader:
    """Reads the rows of frame index ``first``..``last`` from a consolidated file (rows in frame order),
    opening it once and reading only the row groups whose ``frame_index`` statistics reach the range
    (a filtered ``read_table`` per range would parse the footer of every row group each time)."""

    def __init__(self, path: Path) -> None:
        self.file = pq.ParquetFile(path)
        column = self.file.schema_arrow.get_field_index("frame_index")
        bounds = np.array(  # (row groups, 2): min and max frame index; no statistics: reaches everything
            [_frame_bounds(self.file.metadata.row_group(i).column(column).statistics)
             for i in range(self.file.metadata.num_row_groups)],
            dtype=np.int64,
        ).reshape(-1, 2)
        self._lo, self._hi = bounds[:, 0], bounds[:, 1]

    def read(self, first: int, last: int) -> pa.Table:
        """The rows with ``first`` <= ``frame_index`` <= ``last``."""
        groups = np.flatnonzero((self._hi >= first) & (self._lo <= last)).tolist()
        table = self.file.read_row_groups(groups) if groups else self.file.schema_arrow.empty_table()
        frames = table.column("frame_index").to_numpy()
        return table.filter(pa.array((frames >= first) & (frames <= last)))


def _frame_bounds(stats: Any) -> tuple[int, int]:
    return (stats.min, stats.max) if stats is not None and stats.has_min_max else (-(2**62), 2**62)


def _renumbered(table: pa.Table, ids: Mapping[int, int]) -> pa.Table:
    """``table`` with its ``person_id`` column mapped through ``ids`` (ids not in it are kept), its
    rows in the order of a part's (frame, then person, then the columns after them)."""
    if all(k == v for k, v in ids.items()):
        return table
    column = table.schema.get_field_index("person_id")
    old = table.column(column).to_numpy()
    new = np.array([ids.get(int(p), int(p)) for p in old], dtype=old.dtype)
    table = table.set_column(column, table.schema.field(column), pa.array(new))
    keys = [k for k in ("frame_index", "person_id", "step") if k in table.schema.names]
    return table.sort_by([(k, "ascending") for k in keys])
