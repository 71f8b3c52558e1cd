"""run.rrd's parts and their merging: ``run.parts/`` holds one ``.rrd`` per chunk (plus ``header.rrd``
and ``people.rrd``), each encoded by the one recording stream of the run and written with our own
writes, and ``run.rrd`` is merged from them with ``rerun rrd merge`` on a geometric schedule (the
schedule and why: ``export/rrd.py``'s docstring)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

import rerun as rr

from mvhmr_logs.errors import MvhmrError, OutputError, writing_to

APPLICATION_ID = "mvhmr-logs"
MERGE_FRACTION = 0.25
PEOPLE_PART = "people.rrd"  # run.parts' bodies and loss curves under stitched person ids (write_people)
MERGE_BATCH = 256  # files per `rerun rrd merge` call when rebuilding (bounded command lines)


def rows_per_entity(path: Path) -> dict[str, int]:
    """What an .rrd holds over time: the number of temporal rows per entity path (static ones left out)."""
    rows: dict[str, int] = {}
    for line in rr.chunk.RrdReader(path).store().summary().splitlines():
        entity, _, rest = line.partition(" rows=")
        if rest and "static=False" in rest:
            rows[entity] = rows.get(entity, 0) + int(rest.split()[0])
    return rows


def _rerun_executable() -> str:
    here = Path(sys.executable).parent / "rerun"
    found = str(here) if here.exists() else shutil.which("rerun")
    if not found:
        raise MvhmrError("the `rerun` command of rerun-sdk is not on PATH (needed to merge run.rrd)")
    return found


class RrdParts:
    """``out_dir/run.parts`` and ``out_dir/run.rrd`` of one writer: parts opened and closed one at a
    time (``open`` / ``close``), the finished ones merged into run.rrd (``merge_if_due``, ``merge``).

    ``merge``: False where other processes write parts into the same folder (distributed runs): then
    the parts are only merged by ``finish``, in the process that owns the run.
    """

    def __init__(self, out_dir: Path, recording_id: str, merge: bool = True) -> None:
        self.path = Path(out_dir) / "run.rrd"
        self.parts_dir = Path(out_dir) / "run.parts"
        self.recording_id = recording_id
        self.merge_while_writing = merge
        self._stream: rr.RecordingStream | None = None  # see open
        self._file: BinaryIO | None = None  # the open part's temporary file (see open)
        self._sink: rr.BinaryStream | None = None
        # chunk parts in run.rrd; None until this writer has built run.rrd itself (a run.rrd left
        # by an earlier process may lack parts, or hold a chunk it redid)
        self._merged_count: int | None = None
        self._unmerged: list[Path] = []  # parts this writer finished since its last merge
        if merge:  # the stitched people are rewritten whole by the run that finishes (write_people)
            (self.parts_dir / PEOPLE_PART).unlink(missing_ok=True)

    def open(self, part: Path) -> rr.RecordingStream:
        """The writer's one recording stream, now encoding ``part``: into memory (a chunk's JPEG
        images and overlays), written to the part's temporary name by ``close`` with our own writes,
        so a full disk or a file-size limit is an ``OutputError`` naming the file (Rerun's file sink
        only logs it, and its flush then waits forever; reading the stream in pieces before the
        end gave parts that fail their CRC check). One stream for all parts: rerun-sdk 0.41 keeps
        memory for every stream made, which a new stream per chunk turned into growth without bound
        over a long run (docs/notes/code-figures.md)."""
        with writing_to(self.parts_dir):
            self.parts_dir.mkdir(parents=True, exist_ok=True)
        if self._stream is None:
            self._stream = rr.RecordingStream(
                APPLICATION_ID, recording_id=self.recording_id, send_properties=False
            )
        self._stream.reset_time()
        tmp = part.with_suffix(".rrd.tmp")
        with writing_to(tmp):
            self._file = open(tmp, "wb")  # noqa: SIM115 - closed by close
        self._sink = self._stream.binary_stream()
        return self._stream

    def _drain(self) -> None:
        """Write what the stream has encoded into the open part."""
        data = self._sink.read(flush=True) if self._sink is not None else None
        if data and self._file is not None:
            with writing_to(self._file.name):
                self._file.write(data)

    def close(self, rec: rr.RecordingStream, part: Path) -> None:
        tmp = part.with_suffix(".rrd.tmp")
        try:
            self._drain()
            with writing_to(tmp):
                self._file.flush()
                os.fsync(self._file.fileno())
        except OutputError:
            tmp.unlink(missing_ok=True)  # never a part; what was finished before stays valid
            raise
        finally:
            file, self._file, self._sink = self._file, None, None
            rec.disconnect()
            with contextlib.suppress(OSError):  # the error that matters was raised above
                file.close()
        with writing_to(part):
            os.replace(tmp, part)

    def finished(self, part: Path) -> None:
        """``part`` (closed) is to be merged into run.rrd."""
        self._unmerged.append(part)

    def merge_if_due(self) -> None:
        """Merge the finished parts into run.rrd when the schedule says so."""
        due = max(1.0, MERGE_FRACTION * (self._merged_count or 0))
        if self.merge_while_writing and (self._merged_count is None or len(self._unmerged) >= due):
            self.merge()

    def merge(self) -> None:
        """Bring run.rrd up to date with the parts: the new ones merged into it, or, the first time
        in this writer, all of them from scratch."""
        if self._merged_count is None:
            header = self.parts_dir / "header.rrd"
            base = None
            pending = ([header] if header.exists() else []) + sorted(self.parts_dir.glob("chunk-*.rrd"))
            pending += [p for p in (self.parts_dir / PEOPLE_PART,) if p.exists()]
            self._merged_count = 0
        else:
            base, pending = self.path, self._unmerged
        for start in range(0, len(pending), MERGE_BATCH):
            batch = pending[start : start + MERGE_BATCH]
            self._merge_files(([base] if base is not None else []) + batch)
            base = self.path
            self._merged_count += sum(p.name.startswith("chunk-") for p in batch)
        self._unmerged = []

    def _merge_files(self, files: Sequence[Path]) -> None:
        tmp = self.path.with_name("run.rrd.tmp")
        result = subprocess.run(
            [_rerun_executable(), "rrd", "merge", *map(str, files), "-o", str(tmp)],
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode < 0:  # e.g. SIGXFSZ: the merged file passed the file-size limit
            raise MvhmrError(f"cannot write {tmp}: `rerun rrd merge` was killed by signal "
                             f"{signal.Signals(-result.returncode).name}")
        if result.returncode != 0:
            raise MvhmrError(f"rerun rrd merge failed for {self.parts_dir}: {result.stderr.strip()[-300:]}")
        os.replace(tmp, self.path)

    def finish(self, keep_parts: bool = False) -> None:
        self.merge()
        if not keep_parts and self.path.exists():
            shutil.rmtree(self.parts_dir, ignore_errors=True)

    def clear(self) -> None:
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self.path.unlink(missing_ok=True)
