"""Detection quality on a real calibrated recording: do our detections triangulate tightly?

Runs the embedded BlazePose on every view of every frame set, then compares
two ways of using its output:

- ``plain``: per-view BlazePose as it comes (first person per view, no
  subject selection, no left/right swap fixing);
- ``ours``: the same detections through ``SubjectSelector`` (subject
  selection across views and time, whole-body swap fixing);
- ``ours_uncalibrated_selection``: the same, the selector not told the
  calibration (time and 3D world landmarks only); evaluated with it.

For each, every frame's subject is triangulated (weighted DLT, keypoints
with confidence > ``--conf``) from all views that have it, with the
recording's calibration; reported per view: the mean reprojection error of
those keypoints (undistorted pixels of this file's images) and the share of
frame sets where the subject was found. Also the swaps corrected per view.
PNGs of a few frames (plain | ours, left side red) go to ``--draw-dir``.

    python tools/detect_quality.py ../shared/data/pose2sim_single_foxglove.mcap

The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from mvhmr_logs.body.sides import left_right_pairs
from mvhmr_logs.detect import make_detector
from mvhmr_logs.geometry.projection import camera_tensors, projection_matrix, undistort_pixels
from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.types import CameraModel, Detections


def reprojection_errors(dets: list[Detections], cameras: dict[str, CameraModel], conf: float
                        ) -> dict[str, list[float]]:
    """Per view, the reprojection errors (px) of its subject's keypoints with confidence > ``conf``."""
    geo = {}
    for name, cam in cameras.items():
        t = camera_tensors(cam, dtype=torch.float64)
        geo[name] = (t, projection_matrix(t["K"], t["R"], t["t"]))
    errors: dict[str, list[float]] = {c: [] for c in cameras}
    for det in dets:
        views = [c for c in cameras if det.subject(c) is not None]
        if len(views) < 2:
            continue
        P = torch.stack([geo[v][1] for v in views])
        kps = [det.subject(v).keypoints for v in views]
        x = torch.stack([undistort_pixels(torch.as_tensor(k[:, :2], dtype=torch.float64),
                                          geo[v][0]["K"], geo[v][0]["D"], geo[v][0]["model"])
                         for k, v in zip(kps, views, strict=True)])
        w = torch.as_tensor(np.stack([k[:, 2] > conf for k in kps]), dtype=torch.float64)
        tri = triangulate(P, x, w)
        res = tri.residual_px.numpy()
        ok = tri.valid.numpy()
        for i, v in enumerate(views):
            sel = ok & (w[i].numpy() > 0)
            errors[v].extend(res[i, sel].tolist())
    return errors


def summarise(dets: list[Detections], cameras: dict[str, CameraModel], conf: float) -> dict[str, dict]:
    errors = reprojection_errors(dets, cameras, conf)
    out = {}
    for c in cameras:
        e = np.array(errors[c])
        present = sum(1 for d in dets if c in d.per_camera)
        found = sum(1 for d in dets if d.subject(c) is not None)
        out[c] = {"mean_px": round(float(e.mean()), 2) if e.size else None,
                  "median_px": round(float(np.median(e)), 2) if e.size else None,
                  "keypoints": int(e.size),
                  "subject_found": round(found / max(present, 1), 3)}
    return out


def draw(image_rgb: np.ndarray, det_person, names: tuple[str, ...], label: str) -> np.ndarray:
    """Keypoints and left/right pairs on a BGR copy: left side red, right side blue, others green."""
    out = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    cv2.putText(out, label, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
    if det_person is None:
        return out
    kp = det_person.keypoints
    pairs = left_right_pairs(names)
    left = {i for i, _ in pairs}
    right = {j for _, j in pairs}
    for i, (x, y, c) in enumerate(kp):
        colour = (0, 0, 255) if i in left else (255, 0, 0) if i in right else (0, 255, 0)
        cv2.circle(out, (int(round(x)), int(round(y))), 5 if c > 0.8 else 3, colour, -1)
    for i, j in pairs:
        cv2.line(out, tuple(int(v) for v in kp[i, :2]), tuple(int(v) for v in kp[j, :2]), (0, 255, 255), 1)
    x0, y0, x1, y1 = det_person.bbox_xyxy.astype(int)
    cv2.rectangle(out, (x0, y0), (x1, y1), (255, 255, 255), 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mcap", type=Path)
    parser.add_argument("--conf", type=float, default=0.8)
    parser.add_argument("--max-people", type=int, default=2)
    parser.add_argument("--draw-dir", type=Path, default=Path("/tmp/detect_quality"))
    parser.add_argument("--draw-frames", type=int, nargs="*", default=None,
                        help="frame indices to draw (default: frame 0 and the first 3 with a corrected swap)")
    args = parser.parse_args()

    rec = open_recording(args.mcap, IngestOptions(min_views=1))
    cameras = dict(rec.cameras)
    detector = make_detector("blazepose", max_people=args.max_people)
    selector = SubjectSelector(detector.keypoint_names)
    blind = SubjectSelector(detector.keypoint_names)  # the same, not told the calibration
    uncalibrated = {c: dataclasses.replace(m, R_world_to_cam=None, t_world_to_cam=None)
                    for c, m in cameras.items()}
    framesets, plain, ours, ours_blind, swap_frames = [], [], [], [], []
    decisions_agree = 0
    t0 = time.perf_counter()
    for fs in rec.iter_framesets():
        det = detector.detect(fs)
        before = dict(selector.stats.swaps_by_camera)
        before_blind = dict(blind.stats.swaps_by_camera)
        ours.append(selector.update(det, fs.cameras))
        ours_blind.append(blind.update(det, {c: uncalibrated[c] for c in fs.cameras}))
        plain.append(det)
        framesets.append(fs)
        step = {c: selector.stats.swaps_by_camera.get(c, 0) - before.get(c, 0) for c in cameras}
        step_blind = {c: blind.stats.swaps_by_camera.get(c, 0) - before_blind.get(c, 0) for c in cameras}
        decisions_agree += step == step_blind
        if any(step.values()):
            swap_frames.append(fs.frame_index)
    seconds = time.perf_counter() - t0

    report = {"frames": len(framesets), "conf": args.conf, "seconds": round(seconds, 1),
              "plain": summarise(plain, cameras, args.conf), "ours": summarise(ours, cameras, args.conf),
              "ours_uncalibrated_selection": summarise(ours_blind, cameras, args.conf),
              "uncalibrated_swaps_by_camera": dict(sorted(blind.stats.swaps_by_camera.items())),
              "uncalibrated_frames_deciding_as_calibrated": decisions_agree,
              "swaps_corrected": selector.stats.swaps_corrected,
              "swaps_by_camera": dict(sorted(selector.stats.swaps_by_camera.items())),
              "part_swaps_corrected": selector.stats.part_swaps_corrected,
              "part_swaps_by_camera": dict(sorted(selector.stats.part_swaps_by_camera.items())),
              "swap_frames": swap_frames}
    print(f"{len(framesets)} frame sets, {len(cameras)} views, {seconds:.1f} s")
    print(f"{'view':8s} {'plain mean/median px':>22s} {'ours mean/median px':>22s} "
          f"{'found plain/ours':>18s} {'swaps':>6s}")
    for c in cameras:
        p, o = report["plain"][c], report["ours"][c]
        print(f"{c:8s} {p['mean_px']:>10} / {p['median_px']:<9} {o['mean_px']:>10} / {o['median_px']:<9} "
              f"{p['subject_found']:>8} / {o['subject_found']:<7} {report['swaps_by_camera'].get(c, 0):>6}")

    args.draw_dir.mkdir(parents=True, exist_ok=True)
    wanted = args.draw_frames if args.draw_frames is not None else [0, *swap_frames[:3]]
    index = {fs.frame_index: k for k, fs in enumerate(framesets)}
    for f in wanted:
        if f not in index:
            continue
        k = index[f]
        fs = framesets[k]
        rows = []
        for c in fs.camera_names:
            image = fs.images[c].decode()
            a = draw(image, plain[k].subject(c), detector.keypoint_names, f"{c} plain")
            b = draw(image, ours[k].subject(c), detector.keypoint_names, f"{c} ours")
            rows.append(np.hstack([a, b]))
        height = min(r.shape[0] for r in rows)
        grid = np.hstack([r[:height] for r in rows])
        grid = cv2.resize(grid, (grid.shape[1] // 2, grid.shape[0] // 2), interpolation=cv2.INTER_AREA)
        path = args.draw_dir / f"frame{f:04d}.png"
        cv2.imwrite(str(path), grid)
        print(f"drew {path}")
    print(f"whole-body swaps corrected: {report['swaps_corrected']} {report['swaps_by_camera']}; "
          f"arms/legs-only: {report['part_swaps_corrected']} {report['part_swaps_by_camera']}")
    blind_px = {c: v["mean_px"] for c, v in report["ours_uncalibrated_selection"].items()}
    print(f"selection without calibration: swaps {report['uncalibrated_swaps_by_camera']}, same decisions "
          f"as calibrated in {decisions_agree}/{len(framesets)} frame sets, mean px {blind_px}")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
