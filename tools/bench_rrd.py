"""Benchmark run.rrd's merging: the geometric schedule against rebuilding it after every chunk.

    python tools/bench_rrd.py [--chunks 48 96] [--frames-per-chunk 16] [--cameras 4]

Writes the same synthetic chunks (per frame and camera a 320x180 JPEG thumbnail, the
detected and fitted 2D keypoints, a 17-joint skeleton; about what ``--rrd-images thumb``
logs) through ``RrdWriter`` twice per run length, interleaved:

  * rebuild: ``run.rrd`` rebuilt from every part after every chunk (the first version's rule);
  * geometric: the writer's own schedule (``MERGE_FRACTION`` of the merged chunks, then merge).

Reported per run length: seconds spent in ``rerun rrd merge`` (wall) for each, their
ratio, and the seconds per chunk of each over the second half of the run (rebuilding
grows with the run; the schedule stays flat). Both outputs are checked to hold the same
rows. The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mvhmr_logs.export.rrd import BodyVisual, FrameVisual, RrdWriter, rows_per_entity  # noqa: E402
from mvhmr_logs.export.schema import coco17_names  # noqa: E402
from mvhmr_logs.ingest.sample import ring_cameras  # noqa: E402


class _TimedWriter(RrdWriter):
    """Counts the wall time of every ``rerun rrd merge`` call; ``rebuild`` forgets what run.rrd
    holds before each chunk's merge, so every merge starts from all the parts."""

    def __init__(self, *args, rebuild: bool, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.rebuild = rebuild
        self.merge_s: list[float] = []  # per chunk
        merge_files = self.parts._merge_files

        def timed_merge_files(files) -> None:
            t = time.perf_counter()
            merge_files(files)
            self._chunk_merge_s = getattr(self, "_chunk_merge_s", 0.0) + time.perf_counter() - t

        self.parts._merge_files = timed_merge_files

    def end_chunk(self) -> None:
        if self.rebuild:
            self.parts._merged_count = None
        self._chunk_merge_s = 0.0
        super().end_chunk()
        self.merge_s.append(self._chunk_merge_s)


def _run(out: Path, chunks: int, per_chunk: int, cameras: dict, rebuild: bool) -> tuple[list[float], float]:
    rng = np.random.default_rng(0)
    writer = _TimedWriter(
        out,
        cameras=cameras,
        joint_names=coco17_names(),
        faces=None,
        images="thumb",
        recording_id="bench",
        rebuild=rebuild,
    )
    writer.write_header()
    noise = rng.integers(0, 255, (180, 320, 3), dtype=np.uint8)
    for c in range(chunks):
        writer.begin_chunk(c)
        for f in range(c * per_chunk, (c + 1) * per_chunk):
            image = cv2.GaussianBlur(np.roll(noise, f, axis=1), (5, 5), 0)
            writer.log_frame(
                FrameVisual(
                    frame_index=f,
                    timestamp_ns=1_700_000_000_000_000_000 + f * 16_666_667,
                    images={name: image for name in cameras},
                    detected={name: np.c_[rng.uniform(0, 180, (17, 2)), np.ones(17)] for name in cameras},
                    fitted={name: rng.uniform(0, 180, (17, 2)) for name in cameras},
                    bodies=[BodyVisual(0, "world", rng.normal(size=(17, 3)))],
                )
            )
        writer.end_chunk()
    t = time.perf_counter()
    writer.finish()
    return writer.merge_s, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--chunks", type=int, nargs="+", default=[48, 96])
    ap.add_argument("--frames-per-chunk", type=int, default=16)
    ap.add_argument("--cameras", type=int, default=4)
    args = ap.parse_args()
    cameras = {c.name: c for c in ring_cameras(args.cameras, width=320, height=180)}
    figures: dict[str, dict[str, float]] = {}
    for n in args.chunks:
        row: dict[str, float] = {}
        held = []
        with tempfile.TemporaryDirectory() as tmp:
            for label, rebuild in (("rebuild", True), ("geometric", False)):
                out = Path(tmp) / label
                per_chunk, final = _run(out, n, args.frames_per_chunk, cameras, rebuild)
                row[f"{label}_merge_s"] = round(sum(per_chunk) + final, 2)
                row[f"{label}_s_per_chunk_second_half"] = round(float(np.mean(per_chunk[n // 2 :])), 4)
                row[f"{label}_rrd_mb"] = round((out / "run.rrd").stat().st_size / 1e6, 1)
                held.append(rows_per_entity(out / "run.rrd"))
        if held[0] != held[1]:
            raise SystemExit(f"{n} chunks: the two run.rrd files hold different rows")
        row["rebuild_over_geometric"] = round(row["rebuild_merge_s"] / max(row["geometric_merge_s"], 1e-9), 2)
        figures[f"{n}_chunks"] = row
        print(f"{n} chunks: {row}", flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
