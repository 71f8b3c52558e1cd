"""Benchmark a batch of short recordings as one ``process`` command against one ``process`` call each.

    python tools/bench_batch.py [RECORDING] [--files 8] [--end 0.2] [--every 1] [--workers 1]
        [--executor processes] [--ray-address ADDR] [--out DIR]

Makes ``--files`` short recordings (links to RECORDING, default the shared one, each processed over
its first ``--end`` seconds), then in the same run: ``mvhmr-logs process DIR/`` once (the batch:
Python, torch and the models loaded once) and ``mvhmr-logs process FILE`` once per recording (each a
fresh command, as a shell loop runs them). Reported: the wall seconds of both, their ratio
(separate / batch; above 1: the batch is faster), and whether every recording's tracks.parquet is
the same table both ways. With ``--workers N --executor ray`` the batch spreads its recordings over
a Ray cluster (``--ray-address``; docs/cluster.md). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "pose2sim_single_foxglove.mcap"


def _cli() -> list[str]:
    return [sys.executable, "-c", "from mvhmr_logs.cli import main; main()"]


def _timed(command: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {' '.join(command)}\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", nargs="?", default=str(SHARED))
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--end", type=float, default=0.2, help="seconds of each recording processed")
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--executor", default="processes")
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--out", default=None, help="working folder (default: a temporary one)")
    args = ap.parse_args()
    work = Path(args.out or tempfile.mkdtemp(prefix="bench-batch-"))
    inputs = work / "recordings"
    inputs.mkdir(parents=True, exist_ok=True)
    for k in range(args.files):
        link = inputs / f"take{k:02d}.mcap"
        if not link.exists():
            os.symlink(Path(args.recording).resolve(), link)
    common = ["--end", str(args.end), "--every", str(args.every), "--quiet", "--overwrite"]
    batch_flags = ["--workers", str(args.workers), "--executor", args.executor]
    if args.ray_address:
        batch_flags += ["--ray-address", args.ray_address]
    batch_s = _timed([*_cli(), "process", str(inputs), "-o", str(work / "batch"), *common, *batch_flags])
    separate_s = 0.0
    for link in sorted(inputs.glob("*.mcap")):
        out = work / "separate" / f"{link.stem}.mvhmr"
        separate_s += _timed([*_cli(), "process", str(link), "-o", str(out), *common])
    same, rows = True, 0
    for link in sorted(inputs.glob("*.mcap")):
        a = pq.read_table(work / "batch" / f"{link.stem}.mvhmr" / "tracks.parquet")
        b = pq.read_table(work / "separate" / f"{link.stem}.mvhmr" / "tracks.parquet")
        same &= a.equals(b)
        rows += a.num_rows
    statuses = [f["status"] for f in json.loads((work / "batch" / "batch.json").read_text())["files"]]
    print(f"batch: {batch_s:.1f} s; {args.files} separate calls: {separate_s:.1f} s; "
          f"ratio {separate_s / batch_s:.2f}; same tracks: {same}", file=sys.stderr)
    print(json.dumps({
        "recording": str(args.recording), "files": args.files, "end_s": args.end, "every": args.every,
        "workers": args.workers, "executor": args.executor, "rows": rows, "statuses": statuses,
        "batch_s": round(batch_s, 2), "separate_s": round(separate_s, 2),
        "ratio_separate_over_batch": round(separate_s / batch_s, 3), "same_tracks": bool(same),
    }))


if __name__ == "__main__":
    main()
