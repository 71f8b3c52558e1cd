"""Our OpenSim joint angles (``export RUN --to opensim``) beside Pose2Sim's own IK of the same footage.

    python tools/compare_opensim_ik.py RUN_DIR [--theirs ../shared/reference/pose2sim_demo_outputs/X.mot]

Matches frames by index: ours from the run's tracks (the .mot's time 0 is the first row's frame),
Pose2Sim's ``time * 60`` (its rows are frame sets 1/60 s apart, frame n at n/60 s). Prints the RMS
and mean difference per angle (degrees) for the hip, knee and elbow flexions, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ANGLES = ("hip_flexion_r", "hip_flexion_l", "knee_angle_r", "knee_angle_l", "elbow_flex_r", "elbow_flex_l")
REFERENCE = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "reference"
    / "pose2sim_demo_outputs"
    / "S00_P00_T01_BalancingTrial_filt_butterworth_0-100_body25b.mot"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--theirs", type=Path, default=REFERENCE)
    ap.add_argument("--fps", type=float, default=60.0)
    args = ap.parse_args()
    import pyarrow.parquet as pq

    from mvhmr_logs.interop.opensim import read_storage as read_mot

    frames = np.asarray(pq.read_table(args.run_dir / "tracks.parquet").column("frame_index").to_pylist())
    stamps = np.asarray(pq.read_table(args.run_dir / "tracks.parquet").column("timestamp_ns").to_pylist())
    first = int(frames[np.argmin(stamps)])
    ours_names, ours = read_mot(args.run_dir / "opensim" / "ik.mot")
    their_names, theirs = read_mot(args.theirs)
    ours_frame = np.round(ours[:, 0] * args.fps).astype(int) + first
    their_frame = np.round(theirs[:, 0] * args.fps).astype(int)
    common = np.intersect1d(ours_frame, their_frame)
    out = {"frames": int(len(common)), "theirs": args.theirs.name, "angles_deg": {}}
    for name in ANGLES:
        a = ours[np.searchsorted(ours_frame, common), ours_names.index(name)]
        b = theirs[np.searchsorted(their_frame, common), their_names.index(name)]
        d = a - b
        out["angles_deg"][name] = {
            "rms": round(float(np.sqrt(np.mean(d**2))), 2),
            "mean": round(float(d.mean()), 2),
        }
        print(
            f"{name:16s} RMS {np.sqrt(np.mean(d**2)):6.2f} deg  mean {d.mean():+6.2f} deg  "
            f"(ours {a.mean():6.1f}, theirs {b.mean():6.1f})"
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
