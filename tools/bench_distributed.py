"""Benchmark ``process --workers N`` against one process on a real recording, same machine, same run.

    python tools/bench_distributed.py RECORDING [--workers 2] [--executor processes] [--end S] [--repeats 1]
        [--max-people N] [--batch-frames N]

Runs ``process`` on RECORDING (all flags at their defaults but the ones below) into fresh folders,
alternating one process (torch on all cores) and N workers (``--worker-threads`` cores / N each),
``--repeats`` times each. Reported: wall seconds of each run, the ratio one process / N workers
(above 1: the workers are faster), the landmark calibration's share (done once, before the workers
start), the two runs' mean reprojection error, and how far apart their joints are (median and
largest, per joint, over the rows that moved at all). A chunk's fit does not depend on which
process ran it, but every worker starts BlazePose's tracking afresh at its share's first frame set
(the chunk before it is another worker's, not fitted yet, where a resumed run takes up the state
saved with the chunk before), and the tracked crops then take another path: the keypoints of later shares
differ by a few pixels, which the fit carries into the joints. With ``--detector log`` the two runs
agree to float rounding. With ``--max-people N`` > 1 the rows are paired by frame set and person id,
and ``person_ids_equal`` says whether the workers' stitched ids (track/stitching.py) are one process's.
The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mvhmr_logs.distributed import process  # noqa: E402
from mvhmr_logs.settings import ProcessOptions  # noqa: E402


def _run(recording: Path, out: Path, **kw) -> tuple[float, dict]:
    options = ProcessOptions(input=recording, out_dir=out, quiet=True, overwrite=True, **kw)
    t = time.perf_counter()
    result = process(options)
    return time.perf_counter() - t, result.run


def _joints(out: Path) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """``joints3d`` ``[rows, joints, 3]`` metres, ``reprojection_error_px`` ``[rows]`` and the rows'
    (frame index, person id), in frame then person order."""
    table = pq.read_table(
        out / "tracks.parquet", columns=["frame_index", "person_id", "joints3d", "reprojection_error_px"]
    )
    frames, people = table.column("frame_index").to_numpy(), table.column("person_id").to_numpy()
    order = np.lexsort((people, frames))
    joints = np.asarray(table.column("joints3d").to_pylist(), dtype=np.float64)[order]
    keys = [(int(frames[i]), int(people[i])) for i in order]
    return joints, table.column("reprojection_error_px").to_numpy()[order], keys


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("recording", type=Path)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--executor", default="processes")
    parser.add_argument("--end", type=float, default=None, help="seconds from the start (default: all)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--max-people", type=int, default=1)
    parser.add_argument("--batch-frames", type=int, default=None, help="frame sets per chunk")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    common = {"end_s": args.end, "max_people": args.max_people}
    if args.batch_frames is not None:
        common["batch_frames"] = args.batch_frames
    one, many, calib = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            wall, run = _run(args.recording, Path(tmp) / "one", **common)
            one.append(wall)
            print(f"repeat {r}: one process {wall:.1f} s ({run['rows']} rows)", flush=True)
            wall, run = _run(
                args.recording,
                Path(tmp) / "many",
                workers=args.workers,
                executor=args.executor,
                worker_threads=max(1, cores // args.workers),
                **common,
            )
            many.append(wall)
            calib.append((run.get("landmark_calibration") or {}).get("seconds", 0.0))
            print(
                f"repeat {r}: {args.workers} workers {wall:.1f} s, of it landmark calibration "
                f"{calib[-1]:.1f} s",
                flush=True,
            )
        (a, err_a, keys_a), (b, err_b, keys_b) = _joints(Path(tmp) / "one"), _joints(Path(tmp) / "many")
        apart_mm = np.linalg.norm(a - b, axis=-1) * 1000 if a.shape == b.shape else np.full((1, 1), np.nan)
    moved = apart_mm.max(axis=1) > 1e-3  # rows the workers' runs did not reproduce to float rounding
    figures = {
        "cores": cores,
        "workers": args.workers,
        "executor": args.executor,
        "one_process_s": round(statistics.median(one), 2),
        "workers_s": round(statistics.median(many), 2),
        "ratio": round(statistics.median(one) / statistics.median(many), 3),
        "landmark_calibration_s": round(statistics.median(calib), 2),
        "rows_moved": int(moved.sum()),
        "joints_apart_median_mm": round(float(np.median(apart_mm[moved])) if moved.any() else 0.0, 3),
        "joints_apart_max_mm": round(float(apart_mm.max()), 3),
        "reprojection_px_one_process": round(float(np.nanmean(err_a)), 3),
        "reprojection_px_workers": round(float(np.nanmean(err_b)), 3),
        "rows_equal": a.shape == b.shape,
        "max_people": args.max_people,
        "person_ids_equal": keys_a == keys_b,
    }
    print(
        f"one process / {args.workers} workers: {figures['ratio']:.2f}x; {figures['rows_moved']} rows moved, "
        f"joints apart by {figures['joints_apart_median_mm']:.2f} mm median "
        f"({figures['joints_apart_max_mm']:.1f} max); "
        f"reprojection {figures['reprojection_px_one_process']:.2f} / "
        f"{figures['reprojection_px_workers']:.2f} px"
    )
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
