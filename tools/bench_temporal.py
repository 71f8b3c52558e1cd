"""Old defaults against new, side by side in one run: time per frame set, accuracy and jitter.

    python tools/bench_temporal.py [RECORDING ...] [--corpus-dir corpus60/] [--out bench_temporal/]
        [--heldout] [--calibration-free-frames 48] [--only NAME,NAME]

"Old" is the run as it was before TTA used time, the settings that turn each part off: every frame set
fitted cold (``warm_steps = 0``), no temporal term (``weights.temporal = 0``), the paper's constant
learning rate (``lr_decay = 0``), detection not overlapped (``--no-overlap``), 32 frame sets per chunk.
"New" is ``process`` with no flags. Both run as a user runs them (a subprocess each, one after the
other, on the same machine), so the time ratio compares like with like.

Per recording: wall seconds per frame set; with ground truth (``tools/make_corpus.py --frames 60``
renders ≥ 60-frame sequences), MPJPE and PA-MPJPE (mm, per true person, ``eval/demo.py``'s
``score_people``) and the acceleration error (mm per frame², the mean over joints and frame triplets
of ``|Δ²pred − Δ²truth|``, rows matched to their true person as MPJPE matches them); without, the
median joint acceleration (m/s², ``eval/peer.py``) beside Pose2Sim's filtered keypoints' for the
shared recording. ``--heldout`` adds the held-out-camera gap (``tools/heldout_camera.py``, old and
new) on the shared recording; ``--calibration-free-frames N`` compares calibration-free tracks of the
shared recording's first N frame sets with the calibrated ones (one similarity for the whole
sequence, median joint distance, mm), old and new.

The last line is one JSON object: ``{"sequences": [{"name", "s_per_frameset_old", "s_per_frameset_new",
"mpjpe_old_mm", "mpjpe_new_mm", "accel_err_old", "accel_err_new", ...}], "time_ratio",
"jitter_ratio", ...}``, the ratios new / old over all sequences (time: total wall over total frame
sets; jitter: mean acceleration error over the sequences with ground truth).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import torch

from mvhmr_logs.eval.corpus import read_truth
from mvhmr_logs.eval.peer import acceleration
from mvhmr_logs.geometry.procrustes import similarity_procrustes

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
SHARED_RECORDING = SHARED / "data" / "pose2sim_single_foxglove.mcap"
POSE2SIM_FILTERED = (
    SHARED / "reference" / "pose2sim_demo_outputs" / "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc"
)
OLD_TOML = """[tta]
warm_steps = 0
lr_decay = 0.0
[tta.weights]
temporal = 0.0
"""
OLD_FLAGS = ("--no-overlap", "--batch-frames", "32")


def process(path: Path, out: Path, old: bool, extra: tuple[str, ...] = ()) -> tuple[float, dict[str, Any]]:
    """``mvhmr-logs process`` as a user runs it → (wall seconds, run.json)."""
    flags: list[str] = []
    if old:
        out.mkdir(parents=True, exist_ok=True)
        toml = out.parent / "old.toml"
        toml.write_text(OLD_TOML)
        flags = ["--config", str(toml), *OLD_FLAGS]
    cmd = [
        sys.executable,
        "-m",
        "mvhmr_logs.cli",
        "process",
        str(path),
        "-o",
        str(out),
        "--overwrite",
        "--quiet",
        *flags,
        *extra,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(
            f"{path}: process failed ({proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}"
        )
    return wall, json.loads((out / "run.json").read_text())


def truth_errors(tracks: Path, truth: dict, body: Any) -> dict[str, Any]:
    """MPJPE, PA-MPJPE and the acceleration error (mm) per true person, rows matched as score_people does."""
    from mvhmr_logs.eval.demo import matched_rows, score_people

    scores = score_people(tracks, truth, body)
    people = [truth["frames"], *truth.get("other_people", [])]
    matched: list[dict[int, tuple[np.ndarray, np.ndarray]]] = [{} for _ in people]
    for k, row, pred, gt in matched_rows(pq.read_table(tracks).to_pylist(), truth, body):
        matched[k][row["frame_index"]] = (pred, gt)
    accel = []
    for rows in matched:
        errs = []
        for f in sorted(rows):
            if f - 1 in rows and f + 1 in rows:
                p = rows[f + 1][0] - 2 * rows[f][0] + rows[f - 1][0]
                g = rows[f + 1][1] - 2 * rows[f][1] + rows[f - 1][1]
                errs.append(float(np.linalg.norm(p - g, axis=-1).mean()) * 1000)
        accel.append(float(np.mean(errs)) if errs else float("nan"))
    return {
        "mpjpe_mm": [round(p["mpjpe_mm"], 2) for p in scores["people"]],
        "pa_mpjpe_mm": [round(p["pa_mpjpe_mm"], 2) for p in scores["people"]],
        "accel_err_mm": [round(a, 2) for a in accel],
    }


def median_acceleration(tracks: Path) -> float:
    """The median over joints of each joint's median acceleration (m/s²) of the main person's skeleton."""
    sys.path.insert(0, str(ROOT / "tools"))
    from compare_pose2sim import our_joints

    joints, _ = our_joints(tracks, None)
    return float(np.nanmedian(acceleration(joints, frame_rate_hz(tracks))))


def frame_rate_hz(tracks: Path) -> float:
    """The recording's frame sets per second, from the rows' stamps (median step per frame index)."""
    rows = pq.read_table(tracks, columns=["frame_index", "timestamp_ns"]).to_pylist()
    stamps = dict(sorted((r["frame_index"], r["timestamp_ns"]) for r in rows))
    f, t = np.asarray(list(stamps)), np.asarray(list(stamps.values()), dtype=np.float64)
    return float(1e9 / np.median(np.diff(t) / np.diff(f)))


def pose2sim_acceleration() -> float | None:
    if not POSE2SIM_FILTERED.is_file():
        return None
    sys.path.insert(0, str(ROOT / "tools"))
    from compare_pose2sim import their_joints

    joints, rate = their_joints(POSE2SIM_FILTERED)
    return float(np.nanmedian(acceleration(joints, rate)))


def calibration_free_distance(free: Path, calibrated: Path) -> float:
    """Median joint distance (mm) of the calibration-free tracks mapped onto the calibrated ones by one
    similarity for the whole sequence (the frames both have)."""
    a = {
        r["frame_index"]: np.asarray(r["joints3d"])
        for r in pq.read_table(free).to_pylist()
        if r["person_id"] == 0
    }
    b = {
        r["frame_index"]: np.asarray(r["joints3d"])
        for r in pq.read_table(calibrated).to_pylist()
        if r["person_id"] == 0
    }
    both = sorted(set(a) & set(b))
    x = torch.as_tensor(np.concatenate([a[f] for f in both]))
    y = torch.as_tensor(np.concatenate([b[f] for f in both]))
    moved = similarity_procrustes(x, y).apply(x)
    return float(torch.linalg.vector_norm(moved - y, dim=-1).median()) * 1000


def heldout_gaps(path: Path, out: Path, old: bool) -> dict[str, float | None]:
    """Held-out camera → tracks minus DLT (median px), tools/heldout_camera.py with old or new settings."""
    cmd = [sys.executable, str(ROOT / "tools" / "heldout_camera.py"), str(path), "--out", str(out)]
    if old:
        toml = out.parent / "old.toml"
        toml.parent.mkdir(parents=True, exist_ok=True)
        toml.write_text(OLD_TOML)
        cmd += ["--config", str(toml), "--batch-frames", "32"]  # overlap changes no figure, only time
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{path}: heldout_camera.py failed: {proc.stderr.strip().splitlines()[-1:]}")
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    return {c: v["gap_px"] for c, v in last["coco17"].items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("recordings", nargs="*", type=Path)
    ap.add_argument("--corpus-dir", type=Path, default=Path("corpus60"))
    ap.add_argument("--out", type=Path, default=Path("bench_temporal"))
    ap.add_argument("--only", default="", help="comma-separated recording stems")
    ap.add_argument("--heldout", action="store_true")
    ap.add_argument("--calibration-free-frames", type=int, default=0)
    args = ap.parse_args()
    recordings = list(args.recordings) or [
        *([SHARED_RECORDING] if SHARED_RECORDING.is_file() else []),
        *sorted(args.corpus_dir.glob("*.mcap")),
    ]
    if args.only:
        keep = set(args.only.split(","))
        recordings = [r for r in recordings if r.stem in keep]
    body = None
    sequences = []
    totals: dict[str, float] = defaultdict(float)
    for path in recordings:
        truth = read_truth(path)
        if truth is not None and body is None:
            from mvhmr_logs.body import load_body_model

            body = load_body_model(truth["body_model"])
        row: dict[str, Any] = {"name": path.stem}
        for tag, old in (("old", True), ("new", False)):
            out = args.out / path.stem / tag
            wall, run = process(path, out, old)
            read = run["framesets"]["read"]
            totals[f"wall_{tag}"] += wall
            totals[f"framesets_{tag}"] += read
            row[f"s_per_frameset_{tag}"] = round(wall / read, 3)
            row[f"tta_s_{tag}"] = round(run["timings_s"].get("tta", 0.0), 1)
            row[f"detect_s_{tag}"] = round(run["timings_s"].get("detect", 0.0), 1)
            tracks = out / "tracks.parquet"
            if truth is not None:
                e = truth_errors(tracks, truth, body)
                row[f"mpjpe_{tag}_mm"] = e["mpjpe_mm"]
                row[f"pa_mpjpe_{tag}_mm"] = e["pa_mpjpe_mm"]
                row[f"accel_err_{tag}"] = e["accel_err_mm"]
            else:
                row[f"median_accel_{tag}_m_s2"] = round(median_acceleration(tracks), 2)
        if truth is None and path == SHARED_RECORDING:
            theirs = pose2sim_acceleration()
            row["median_accel_pose2sim_filtered_m_s2"] = None if theirs is None else round(theirs, 2)
            if args.heldout:
                for tag, old in (("old", True), ("new", False)):
                    row[f"heldout_gap_{tag}_px"] = heldout_gaps(
                        path, args.out / path.stem / f"heldout_{tag}", old
                    )
            if args.calibration_free_frames:
                end = f"{args.calibration_free_frames / 60.0 - 1e-3:.4f}"
                for tag, old in (("old", True), ("new", False)):
                    base = args.out / path.stem / f"cf_{tag}"
                    process(path, base / "calibrated", old, ("--end", end))
                    process(path, base / "free", old, ("--end", end, "--mode", "calibration-free"))
                    row[f"calibration_free_mm_{tag}"] = round(
                        calibration_free_distance(
                            base / "free" / "tracks.parquet", base / "calibrated" / "tracks.parquet"
                        ),
                        1,
                    )
        print(json.dumps(row), flush=True)
        sequences.append(row)
    with_truth = [s for s in sequences if "accel_err_old" in s]
    jitter_old = [a for s in with_truth for a in s["accel_err_old"] if np.isfinite(a)]
    jitter_new = [a for s in with_truth for a in s["accel_err_new"] if np.isfinite(a)]
    time_ratio = (totals["wall_new"] / totals["framesets_new"]) / (
        totals["wall_old"] / totals["framesets_old"]
    )
    summary = {
        "sequences": sequences,
        "time_ratio": round(time_ratio, 3),
        "jitter_ratio": round(float(np.mean(jitter_new) / np.mean(jitter_old)), 3) if jitter_old else None,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
