"""Self-calibration check: on a calibrated recording, how close are the poses ``--mode self-calibrated``
recovers from the person (ignoring the recording's extrinsics) to the recording's own, and its tracks to
a calibrated run's?

Reports, per camera: the angle (degrees) between the recovered and the recorded rotation relative to
the reference camera, and the camera centre's distance (m) from the recorded one, as recovered and
after the one scale that best fits all centres (the recovered scale comes from the person's build, see
``mvhmr_logs/calib/rig.py``); then, when a calibrated run's folder is given, the median distance
(mm) between its joints and the self-calibrated run's after the one similarity transform that best
maps the second onto the first over all rows (so a scale error shows in the scale, not the distance).

    python tools/self_calibration_check.py capture.mcap --out selfcal/ [--calibrated capture.mvhmr/]
        [--end S] [--steps N] [--subject-height M]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from mvhmr_logs.calib.rig import Rig, poses_in_frame_of
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.pipeline import RIG_FILE, process
from mvhmr_logs.settings import ProcessOptions


def compare_rigs(rig: Rig, cameras: dict) -> dict:
    """Per camera: rotation error (deg), centre error (m) as recovered and after the best common scale."""
    true_centres, centres, angles = {}, {}, {}
    for name, (R_true, t_true) in poses_in_frame_of(cameras, rig.reference).items():
        cos = (np.trace(R_true.T @ rig.rotations[name]) - 1) / 2
        angles[name] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        true_centres[name] = -R_true.T @ t_true
        centres[name] = -rig.rotations[name].T @ rig.translations[name]
    names = sorted(cameras)
    a = np.stack([centres[n] for n in names])
    b = np.stack([true_centres[n] for n in names])
    scale = float((a * b).sum() / max((a * a).sum(), 1e-12))
    return {
        "reference": rig.reference,
        "scale_true_over_recovered": round(scale, 3),
        "cameras": {
            n: {
                "rotation_error_deg": round(angles[n], 2),
                "centre_error_m": round(float(np.linalg.norm(centres[n] - true_centres[n])), 3),
                "centre_error_scaled_m": round(
                    float(np.linalg.norm(scale * centres[n] - true_centres[n])), 3
                ),
                "distance_from_reference_m": round(float(np.linalg.norm(true_centres[n])), 2),
            }
            for n in names
        },
    }


def compare_tracks(self_calibrated: Path, calibrated: Path) -> dict:
    """Median joint distance (mm) after the best similarity over all shared rows, and its scale."""
    rows_a = {(r["frame_index"], r["person_id"]): r for r in pq.read_table(self_calibrated).to_pylist()}
    rows_b = {(r["frame_index"], r["person_id"]): r for r in pq.read_table(calibrated).to_pylist()}
    keys = sorted(set(rows_a) & set(rows_b))
    a = np.concatenate([np.asarray(rows_a[k]["joints3d"]) for k in keys])
    b = np.concatenate([np.asarray(rows_b[k]["joints3d"]) for k in keys])
    fit = similarity_procrustes(torch.as_tensor(a), torch.as_tensor(b))
    aligned = fit.apply(torch.as_tensor(a)).numpy()
    return {
        "rows": len(keys),
        "similarity_scale": round(float(fit.scale), 3),
        "median_joint_distance_mm": round(float(np.median(np.linalg.norm(aligned - b, axis=1))) * 1000, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("recording", type=Path)
    parser.add_argument("--out", type=Path, default=Path("selfcal"))
    parser.add_argument(
        "--calibrated", type=Path, default=None, help="a calibrated run's folder to compare with"
    )
    parser.add_argument("--end", type=float, default=None, help="seconds from the start (default: all)")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--subject-height", type=float, default=None, help="metres (process's flag)")
    args = parser.parse_args()
    result = process(
        ProcessOptions(
            input=args.recording,
            out_dir=args.out,
            mode="self-calibrated",
            end_s=args.end,
            steps=args.steps,
            subject_height_m=args.subject_height,
            rrd_images="none",
            quiet=True,
        )
    )
    cameras = dict(open_recording(args.recording, IngestOptions()).cameras)
    summary = {"rig": compare_rigs(Rig.load(args.out / RIG_FILE), cameras)}
    summary["reprojection_error_px_per_view"] = result.run.get("reprojection_error_px_per_view")
    if args.calibrated is not None:
        summary["tracks"] = compare_tracks(args.out / "tracks.parquet", args.calibrated / "tracks.parquet")
    (args.out / "self_calibration_check.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
