"""Our tracks beside Pose2Sim's on the shared recording (a peer's results, not ground truth).

    python tools/compare_pose2sim.py pose2sim_single_foxglove.mvhmr/tracks.parquet
        [--trc FILE.trc ...] [--person ID]

The shared recording is Pose2Sim's ``Demo_SinglePerson``; its repository kept Pose2Sim's own 3D
keypoints for it (``../shared/reference/pose2sim_demo_outputs/``: OpenPose BODY_25B 2D, DLT,
then a 10 Hz Butterworth filter in the ``filt_butterworth`` file). For the 13 joints both tools
name (nose, shoulders, elbows, wrists, hips, knees, ankles), after pairing frames at the shift of
least median distance (the files' rows match the frame sets to about ±1 frame):

- per joint, the median distance, split into bias and scatter (``mvhmr_logs.eval.peer``);
- bone lengths over time (mean and standard deviation, mm): a body does not stretch;
- knee and elbow flexion from three points, the same way for both (degrees): the RMS difference
  and each tool's range;
- per joint, the median acceleration (m/s²): jitter.

Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mvhmr_logs.eval.peer import (
    BODY25B_TO_COCO,
    acceleration,
    best_frame_offset,
    flexion_deg,
    joint_agreement,
    segment_lengths,
)
from mvhmr_logs.eval.trc import pose2sim_to_world, read_trc

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "pose2sim_demo_outputs"
DEFAULT_TRC = (
    REFERENCE / "S00_P00_T01_BalancingTrial_0-100.trc",
    REFERENCE / "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc",
)
NAMES = tuple(BODY25B_TO_COCO.values())


def our_joints(tracks: Path, person: int | None) -> tuple[np.ndarray, int]:
    """``[T, 13, 3]`` world metres by frame set index (NaN where no row) of one person; the person."""
    table = pq.read_table(tracks)
    meta = table.schema.metadata or {}
    names = json.loads(meta[b"joint_names"])
    rows = table.select(["frame_index", "person_id", "joints3d", "frame_of_reference"]).to_pylist()
    if not rows:
        raise SystemExit(f"{tracks}: no track rows")
    if rows[0]["frame_of_reference"] != "world":
        raise SystemExit(f"{tracks}: tracks are in {rows[0]['frame_of_reference']!r}, not the world frame")
    ids = [r["person_id"] for r in rows]
    if person is None:
        person = max(set(ids), key=ids.count)
    rows = [r for r in rows if r["person_id"] == person]
    if not rows:
        raise SystemExit(f"{tracks}: no rows of person {person}; its people are {sorted(set(ids))}")
    out = np.full((max(r["frame_index"] for r in rows) + 1, len(NAMES), 3), np.nan)
    cols = [names.index(n) for n in NAMES]
    for r in rows:
        out[r["frame_index"]] = np.asarray(r["joints3d"], dtype=np.float64)[cols]
    return out, person


def their_joints(trc: Path) -> tuple[np.ndarray, float]:
    """``[T, 13, 3]`` world metres by frame set index (row ``Frame# - 1``), and the file's rate (Hz)."""
    markers = read_trc(trc)
    missing = [m for m in BODY25B_TO_COCO if m not in markers.names]
    if missing:
        raise SystemExit(f"{trc}: no marker(s) {', '.join(missing)}")
    out = np.full((int(markers.frame_numbers.max()), len(NAMES), 3), np.nan)
    for j, m in enumerate(BODY25B_TO_COCO):
        out[markers.frame_numbers - 1, j] = pose2sim_to_world(markers.marker(m))
    return out, markers.rate_hz


def compare(ours: np.ndarray, theirs: np.ndarray, rate_hz: float) -> dict:
    """The figures of one peer file against our tracks (see the module docstring)."""
    shift, a, b = best_frame_offset(ours, theirs)
    agreement = joint_agreement(a, b, NAMES)
    both = np.isfinite(a).all((-1, -2)) & np.isfinite(b).all((-1, -2))
    seg_a, seg_b = segment_lengths(a[both], NAMES), segment_lengths(b[both], NAMES)
    flex_a, flex_b = flexion_deg(a[both], NAMES), flexion_deg(b[both], NAMES)
    acc_a, acc_b = acceleration(a, rate_hz), acceleration(b, rate_hz)
    distances = np.linalg.norm(a - b, axis=-1)
    return {
        "frame_shift": shift,
        "frames": int(both.sum()),
        "median_mm": round(float(np.nanmedian(distances)) * 1000.0, 1),
        "joints": {
            n: {
                "median_mm": round(g.median_mm, 1),
                "bias_mm": round(g.bias_mm, 1),
                "scatter_mm": round(g.scatter_mm, 1),
            }
            for n, g in agreement.items()
        },
        "segments_mm": {
            s: {
                "ours": [round(float(seg_a[s].mean()), 1), round(float(seg_a[s].std()), 1)],
                "theirs": [round(float(seg_b[s].mean()), 1), round(float(seg_b[s].std()), 1)],
            }
            for s in seg_a
        },
        "flexion_deg": {
            j: {
                "rms_difference": round(float(np.sqrt(np.mean((flex_a[j] - flex_b[j]) ** 2))), 1),
                "ours_range": [round(float(flex_a[j].min()), 1), round(float(flex_a[j].max()), 1)],
                "theirs_range": [round(float(flex_b[j].min()), 1), round(float(flex_b[j].max()), 1)],
            }
            for j in flex_a
        },
        "acceleration_m_s2": {
            n: {"ours": round(float(acc_a[j]), 2), "theirs": round(float(acc_b[j]), 2)}
            for j, n in enumerate(NAMES)
        },
    }


def print_report(name: str, figures: dict) -> None:
    print(
        f"\n## {name}: frame shift {figures['frame_shift']:+d}, {figures['frames']} frame sets, "
        f"median distance {figures['median_mm']} mm"
    )
    print("| joint | median mm | bias mm | scatter mm | acceleration m/s² ours / theirs |")
    print("|---|---|---|---|---|")
    for n, g in figures["joints"].items():
        acc = figures["acceleration_m_s2"][n]
        cells = [g["median_mm"], g["bias_mm"], g["scatter_mm"], f"{acc['ours']} / {acc['theirs']}"]
        print(f"| {n} | " + " | ".join(str(c) for c in cells) + " |")
    print("| segment | ours mean ± sd mm | theirs mean ± sd mm |")
    print("|---|---|---|")
    for s, g in figures["segments_mm"].items():
        print(f"| {s} | {g['ours'][0]} ± {g['ours'][1]} | {g['theirs'][0]} ± {g['theirs'][1]} |")
    print("| flexion | RMS difference ° | ours range ° | theirs range ° |")
    print("|---|---|---|---|")
    for j, g in figures["flexion_deg"].items():
        print(f"| {j} | {g['rms_difference']} | {g['ours_range']} | {g['theirs_range']} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tracks", type=Path, help="tracks.parquet of a calibrated run")
    parser.add_argument("--trc", type=Path, action="append", help="a Pose2Sim .trc file (repeatable)")
    parser.add_argument(
        "--person", type=int, default=None, help="person_id (default: the one with most rows)"
    )
    args = parser.parse_args()
    ours, person = our_joints(args.tracks, args.person)
    results = {"tracks": str(args.tracks), "person_id": person, "peers": {}}
    for trc in args.trc or DEFAULT_TRC:
        theirs, rate_hz = their_joints(trc)
        figures = compare(ours, theirs, rate_hz)
        print_report(trc.name, figures)
        results["peers"][trc.name] = figures
    print(json.dumps(results))


if __name__ == "__main__":
    main()
