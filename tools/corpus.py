"""Run ``mvhmr-logs process`` (default flags) over the corpus and print one table.

    python tools/corpus.py [RECORDING ...] [--corpus-dir corpus/] [--out corpus_runs/] [--no-heldout]
        [--heldout-every N]

With no recording named, the corpus is the two shared real recordings (``../shared/data``) and every
``*.mcap`` in ``--corpus-dir`` (``tools/make_corpus.py`` renders them, ground truth beside each as
``<stem>.truth.json``). Per recording, each ``process`` runs as a user would run it (a subprocess,
no flags but ``-o``), and the table gives:

- frame sets read, track rows, people found (distinct person ids);
- coverage: with ground truth, the least share of a true person's frame sets that has a row for
  them; without, the share of frame sets with a row;
- id switches (rows whose id is not their true person's usual one; ground truth only);
- MPJPE / PA-MPJPE (mm, root-aligned, per true person; ``eval/demo.py``'s ``score_people``);
- per camera the in-sample reprojection (median px of the fused body, run.json) and, where the run
  tracked one person and the rig has 4 cameras or more, the held-out-camera gap (tracks minus DLT
  of the other cameras, median px; ``tools/heldout_camera.py``, which runs ``process`` once per
  camera left out): by default on the recordings without ground truth (the real ones), whose only
  check it is (``--heldout-with-truth`` for all);
- wall seconds per frame set, the run's warnings, and whether it ended in a traceback.

The last line is one JSON object: ``{"recordings": [{"name", "framesets", "rows", "people",
"coverage", "id_switches", "tracebacks", "heldout_gap_px": {camera: gap}, "mpjpe_mm",
"pa_mpjpe_mm", "s_per_frameset", "warnings"}]}`` (null where a figure does not apply).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from mvhmr_logs.eval.corpus import read_truth

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
REAL = ("pose2sim_single_foxglove.mcap", "caliscope_4cam_ros2.mcap")
HELDOUT_MIN_CAMERAS = 4


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("recordings", nargs="*", type=Path)
    parser.add_argument("--corpus-dir", type=Path, default=Path("corpus"))
    parser.add_argument("--out", type=Path, default=Path("corpus_runs"))
    parser.add_argument("--no-heldout", action="store_true", help="skip the held-out-camera check")
    parser.add_argument(
        "--heldout-with-truth",
        action="store_true",
        help="run the held-out-camera check on recordings with ground truth too (default: only without)",
    )
    parser.add_argument("--heldout-every", type=int, default=1, help="held-out check on every N-th frame set")
    args = parser.parse_args()
    recordings = list(args.recordings) or [
        *(SHARED / n for n in REAL if (SHARED / n).is_file()),
        *sorted(args.corpus_dir.glob("*.mcap")),
    ]
    if not recordings:
        parser.error(f"no recordings: name some, or render the corpus into {args.corpus_dir}")
    body = None
    results = []
    for path in recordings:
        truth = read_truth(path)
        if truth is not None and body is None:
            from mvhmr_logs.body import load_body_model

            body = load_body_model(truth["body_model"])
        heldout = not args.no_heldout and (truth is None or args.heldout_with_truth)
        result = run_one(path, args.out / path.stem, truth, body, heldout, args.heldout_every)
        print(json.dumps(result), flush=True)
        results.append(result)
    print_table(results)
    print(json.dumps({"recordings": [_public(r) for r in results]}))


def run_one(
    path: Path, out: Path, truth: dict | None, body: Any, heldout: bool, heldout_every: int
) -> dict[str, Any]:
    """One recording's row of the table (see the module docstring)."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mvhmr_logs.cli", "process", str(path), "-o", str(out), "--overwrite"],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    row: dict[str, Any] = {
        "name": path.stem,
        "exit_code": proc.returncode,
        "tracebacks": int("Traceback (most recent call last)" in proc.stderr),
        "error": proc.stderr.strip().splitlines()[-1] if proc.returncode else None,
        "framesets": None,
        "rows": None,
        "people": None,
        "coverage": None,
        "id_switches": None,
        "mpjpe_mm": None,
        "pa_mpjpe_mm": None,
        "reprojection_median_px": {},
        "heldout_gap_px": None,
        "s_per_frameset": None,
        "warnings": [],
    }
    run_json = out / "run.json"
    if not run_json.is_file():
        return row
    run = json.loads(run_json.read_text())
    read = run["framesets"]["read"]
    row.update(
        framesets=read,
        rows=run["rows"],
        s_per_frameset=round(wall / read, 3) if read else None,
        warnings=list(run.get("warnings", [])),
        reprojection_median_px={c: v["median_px"] for c, v in run["reprojection_error_px_per_view"].items()},
    )
    tracks = pq.read_table(out / "tracks.parquet", columns=["frame_index", "person_id"]).to_pylist()
    row["people"] = len({r["person_id"] for r in tracks})
    if truth is not None:
        row.update(_scored(out / "tracks.parquet", truth, body))
    elif read:
        row["coverage"] = round(len({r["frame_index"] for r in tracks}) / read, 3)
    cameras = run.get("ingest", {}).get("cameras", {})
    if heldout and len(cameras) >= HELDOUT_MIN_CAMERAS:
        row["heldout_gap_px"] = _heldout(path, out / "heldout", heldout_every)
    return row


def _scored(tracks_path: Path, truth: dict, body: Any) -> dict[str, Any]:
    from mvhmr_logs.eval.demo import score_people

    scores = score_people(tracks_path, truth, body)
    people = [truth["frames"], *truth.get("other_people", [])]
    coverage = [p["frames"] / max(len(frames), 1) for p, frames in zip(scores["people"], people, strict=True)]
    def mm(value: float) -> float | None:  # NaN: no row was that person's
        return round(value, 1) if np.isfinite(value) else None

    return {
        "coverage": round(min(coverage), 3),
        "id_switches": scores["id_switches"],
        "mpjpe_mm": [mm(p["mpjpe_mm"]) for p in scores["people"]],
        "pa_mpjpe_mm": [mm(p["pa_mpjpe_mm"]) for p in scores["people"]],
    }


def _heldout(path: Path, out: Path, every: int) -> dict[str, float | None] | None:
    """Held-out camera → tracks minus DLT (median px), from tools/heldout_camera.py."""
    tool = Path(__file__).with_name("heldout_camera.py")
    proc = subprocess.run(
        [sys.executable, str(tool), str(path), "--out", str(out), "--every", str(every)],
        capture_output=True,
        text=True,
    )
    report = out / "heldout.json"
    if proc.returncode or not report.is_file():
        return None
    table = json.loads(report.read_text())["coco17"]
    return {
        cam: (
            round(r["tracks_median_px"] - r["dlt_median_px"], 2)
            if r["tracks_median_px"] is not None and r["dlt_median_px"] is not None
            else None
        )
        for cam, r in table.items()
    }


def _public(row: dict[str, Any]) -> dict[str, Any]:
    keys = (
        "name", "framesets", "rows", "people", "coverage", "id_switches", "tracebacks", "heldout_gap_px",
        "mpjpe_mm", "pa_mpjpe_mm", "s_per_frameset", "warnings",
    )
    return {k: row[k] for k in keys}


def print_table(results: list[dict[str, Any]]) -> None:
    print(
        "| recording | frame sets | rows | people | coverage | id switches | MPJPE / PA-MPJPE mm "
        "| in-sample px per camera | held-out gap px per camera | s / frame set | warnings | traceback |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        errors = (
            ", ".join(f"{m} / {p}" for m, p in zip(r["mpjpe_mm"], r["pa_mpjpe_mm"], strict=True))
            if r["mpjpe_mm"] is not None
            else "-"
        )
        reproj = " ".join(f"{c} {v:.1f}" for c, v in sorted(r["reprojection_median_px"].items())) or "-"
        held = sorted((r["heldout_gap_px"] or {}).items())
        gaps = " ".join(f"{c} {v:+.2f}" if v is not None else f"{c} -" for c, v in held) or "-"
        print(
            f"| {r['name']} | {r['framesets']} | {r['rows']} | {r['people']} | {r['coverage']} "
            f"| {r['id_switches'] if r['id_switches'] is not None else '-'} | {errors} | {reproj} | {gaps} "
            f"| {r['s_per_frameset']} | {len(r['warnings'])} | {'yes' if r['tracebacks'] else 'no'} |"
        )


if __name__ == "__main__":
    main()
