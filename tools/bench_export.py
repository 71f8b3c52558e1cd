"""Time ``mvhmr-logs export`` of a finished run to every format, beside the run's own ``process`` time.

    python tools/bench_export.py RUN_DIR [--formats trc,c3d,amass,bvh,glb,mcap,opensim] [--repeat 1]

What ``process --export ALL`` adds at the end of a run: one read of ``tracks.parquet``, one load
of the body model, then each format (``mcap`` twice: alone and ``--with-input``, which copies the
recording in). ``opensim`` is left out when OpenSim is not installed. The process time is
``run.json``'s ``timings_s.wall_this_run`` (a resumed run's: its last part only). Prints a line
per format, then one JSON line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--formats", default="trc,c3d,amass,bvh,glb,mcap,opensim")
    args = ap.parse_args()
    from mvhmr_logs.interop import ExportOptions, _Context, _export
    from mvhmr_logs.interop.tracks import load_run

    formats = [f for f in args.formats.split(",") if f]
    if "opensim" in formats and importlib.util.find_spec("opensim") is None:
        formats.remove("opensim")
        print("opensim: not installed, left out")
    run_json = json.loads((args.run_dir / "run.json").read_text())
    process_s = float(run_json["timings_s"]["wall_this_run"])
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        t0 = time.perf_counter()
        run = load_run(args.run_dir)
        ctx = _Context(run, ExportOptions())
        ctx.body  # noqa: B018 - load it once, as process --export does
        times["read + body model"] = time.perf_counter() - t0
        for fmt in formats:
            t = time.perf_counter()
            _export(ctx, fmt, out / ("opensim" if fmt == "opensim" else f"x.{fmt}"))
            times[fmt] = time.perf_counter() - t
        if "mcap" in formats:
            with_input = _Context(run, ExportOptions(with_input=True))
            with_input._body = ctx.body
            t = time.perf_counter()
            _export(with_input, "mcap", out / "with_input.mcap")
            times["mcap --with-input"] = time.perf_counter() - t
    total = sum(times.values())
    rows = sum(p.num_frames for p in run.people)
    for name, sec in times.items():
        print(f"{name:20s} {sec:7.2f} s")
    print(
        f"{'all':20s} {total:7.2f} s  = {100 * total / process_s:.1f} % of process's {process_s:.0f} s "
        f"({rows} rows)"
    )
    print(
        json.dumps(
            {
                "run": str(args.run_dir),
                "rows": rows,
                "process_s": round(process_s, 2),
                "export_s": {k: round(v, 3) for k, v in times.items()},
                "export_total_s": round(total, 2),
                "fraction_of_process": round(total / process_s, 4),
            }
        )
    )


if __name__ == "__main__":
    main()
