"""How well ``blazepose-fit`` explains its own inputs on a real recording, and how fast it is.

For every frame set: BlazePose detections (``make_detector("blazepose")``),
subject selection with left/right swap fixing (``SubjectSelector``, as the
pipeline runs it), then the per-view body fit (``BlazePoseFitBackbone.estimate_batch``). Per view:

- 2D reprojection error (px, distorted image): fitted ``blazepose33`` keypoints
  projected with the camera's K and distortion vs the detected 2D landmarks
  with confidence > ``--conf`` (0.8);
- 3D landmark agreement (mm): fitted keypoints vs BlazePose's world landmarks
  (in the camera frame the fit uses), both relative to the hip centre;
- a multi-view check the fit never sees: fitted keypoints taken to the world
  frame with the extrinsics vs the DLT triangulation of the four views'
  detections (mm, hip-centred), next to the same figure for BlazePose's raw
  world landmarks (is the fit a better monocular 3D estimate than its prior?);
- an axes check of the world landmarks: the angle of the rotation that best
  aligns them with the triangulation, as the detector gives them and as the
  fit uses them (turned onto the ray through the person);
- ms per frame set for the fit, batched (``--batch-frames``) and one by one,
  as wall time and as this process's CPU time (on a shared, loaded machine the
  CPU time with ``--threads 1`` is the better estimate of an idle machine's wall time).

Last line: one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from mvhmr_logs.backbones.blazepose_fit import L_HIP, LAYOUT, R_HIP, BlazePoseFitBackbone
from mvhmr_logs.body import load_body_model
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.detect import make_detector
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.geometry.projection import project_points, undistort_pixels
from mvhmr_logs.geometry.rotations import geodesic_angle
from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.types import CameraModel, Detections, FrameSet, ViewEstimate

DEFAULT_MCAP = (
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pose2sim_single_foxglove.mcap"
)


def _hip_centred(x: np.ndarray) -> np.ndarray:
    return x - 0.5 * (x[..., L_HIP : L_HIP + 1, :] + x[..., R_HIP : R_HIP + 1, :])


def fitted_keypoints_cam(backbone: BlazePoseFitBackbone, est: ViewEstimate) -> np.ndarray:
    """``[33, 3]`` camera-frame metres of the estimate's decoded body."""
    d = backbone.decode({k: v[None] for k, v in est.state.items()})
    with torch.no_grad():
        out = backbone.body_model(
            d.global_orient, d.body_pose, d.shape, d.transl, layouts=[LAYOUT], vertex_ids=()
        )
    return out.keypoints[LAYOUT][0].double().numpy()


def triangulated_world(cameras: dict[str, CameraModel], det: Detections, conf: float) -> np.ndarray | None:
    """``[33, 3]`` world metres (NaN where fewer than 2 confident views)."""
    names = [c for c in cameras if det.subject(c) is not None]
    if len(names) < 2:
        return None
    P, x, w = [], [], []
    for c in names:
        cam, kp = cameras[c], det.subject(c).keypoints
        K = torch.as_tensor(cam.K, dtype=torch.float64)
        D = torch.as_tensor(cam.D, dtype=torch.float64) if len(cam.D) else None
        x.append(
            undistort_pixels(torch.as_tensor(kp[:, :2], dtype=torch.float64), K, D, cam.distortion_model)
        )
        P.append(torch.as_tensor(cam.P(), dtype=torch.float64))
        w.append(torch.as_tensor((kp[:, 2] > conf).astype(np.float64)))
    tri = triangulate(torch.stack(P), torch.stack(x), torch.stack(w))
    X = tri.points.numpy().copy()
    X[~tri.valid.numpy()] = np.nan
    return X


def _misalignment_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation that best aligns hip-centred points ``a`` onto ``b`` (axes check)."""
    R = similarity_procrustes(torch.as_tensor(a), torch.as_tensor(b), scaling=False).R
    return math.degrees(float(geodesic_angle(R, torch.eye(3, dtype=R.dtype))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap", nargs="?", type=Path, default=DEFAULT_MCAP)
    ap.add_argument("--frames", type=int, default=0, help="first N frame sets only (0 = all)")
    ap.add_argument("--batch-frames", type=int, default=10)
    ap.add_argument(
        "--single-frames", type=int, default=5, help="frame sets also fitted one by one, for timing"
    )
    ap.add_argument("--conf", type=float, default=0.8)
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    rec = open_recording(args.mcap, IngestOptions())
    detector = make_detector("blazepose")
    selector = SubjectSelector(get_layout(LAYOUT).names)  # subject and left/right swaps, as the pipeline does
    framesets: list[FrameSet] = []
    detections: list[Detections] = []
    t0 = time.perf_counter()
    for fs in rec.iter_framesets():
        if args.frames and len(framesets) >= args.frames:
            break
        framesets.append(fs)
        detections.append(selector.update(detector.detect(fs), fs.cameras))
    detect_s = time.perf_counter() - t0

    body = load_body_model("anny")
    backbone = BlazePoseFitBackbone(body)
    backbone.estimate_batch(framesets[:1], detections[:1])  # warm-up (lazy buffers, allocator)

    estimates: list[list[ViewEstimate]] = []
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(0, len(framesets), args.batch_frames):
        estimates += backbone.estimate_batch(
            framesets[i : i + args.batch_frames], detections[i : i + args.batch_frames]
        )
    batched_ms = 1e3 * (time.perf_counter() - t0) / len(framesets)
    batched_cpu_ms = 1e3 * (time.process_time() - c0) / len(framesets)
    n_single = min(args.single_frames, len(framesets))
    t0, c0 = time.perf_counter(), time.process_time()
    for fs, det in zip(framesets[:n_single], detections[:n_single], strict=True):
        backbone.estimate(fs, det)
    single_ms = 1e3 * (time.perf_counter() - t0) / max(n_single, 1)
    single_cpu_ms = 1e3 * (time.process_time() - c0) / max(n_single, 1)
    views_per_frame = sum(len(e) for e in estimates) / len(estimates)

    cams = sorted(rec.cameras)
    err2d = {c: [] for c in cams}
    err3d = {c: [] for c in cams}
    mv_fit = {c: [] for c in cams}
    mv_prior = {c: [] for c in cams}
    axes_used = {c: [] for c in cams}
    axes_raw = {c: [] for c in cams}
    for fs, det, ests in zip(framesets, detections, estimates, strict=True):
        X_tri = triangulated_world(dict(fs.cameras), det, args.conf)
        for est in ests:
            cam = fs.cameras[est.camera]
            kp_det = det.per_camera[est.camera][est.person_id].keypoints
            X = fitted_keypoints_cam(backbone, est)
            D = torch.as_tensor(cam.D, dtype=torch.float64) if len(cam.D) else None
            uv = project_points(
                torch.as_tensor(X), torch.as_tensor(cam.K, dtype=torch.float64), D, cam.distortion_model
            ).numpy()
            ok = kp_det[:, 2] > args.conf
            err2d[est.camera] += list(np.linalg.norm(uv[ok] - kp_det[ok, :2], axis=-1))
            if est.landmarks3d_m is not None:
                err3d[est.camera] += list(1e3 * np.linalg.norm(_hip_centred(X) - est.landmarks3d_m, axis=-1))
            if X_tri is not None and cam.has_extrinsics:
                R, t = cam.R_world_to_cam, cam.t_world_to_cam
                tri_cam = _hip_centred(X_tri @ R.T + t)
                good = np.isfinite(tri_cam).all(-1)
                mv_fit[est.camera] += list(1e3 * np.linalg.norm((_hip_centred(X) - tri_cam)[good], axis=-1))
                if est.landmarks3d_m is not None:
                    mv_prior[est.camera] += list(
                        1e3 * np.linalg.norm((est.landmarks3d_m - tri_cam)[good], axis=-1)
                    )
                    raw = det.per_camera[est.camera][est.person_id].world_landmarks_m
                    axes_used[est.camera].append(_misalignment_deg(est.landmarks3d_m[good], tri_cam[good]))
                    axes_raw[est.camera].append(_misalignment_deg(raw[good], tri_cam[good]))

    def stats(v: list[float]) -> dict[str, float]:
        a = np.asarray(v, dtype=np.float64)
        a = a[np.isfinite(a)]
        if a.size == 0:
            return {"mean": float("nan"), "median": float("nan"), "n": 0}
        return {"mean": round(float(a.mean()), 2), "median": round(float(np.median(a)), 2), "n": int(a.size)}

    per_view = {
        c: {
            "reproj_px": stats(err2d[c]),
            "landmarks3d_mm": stats(err3d[c]),
            "vs_triangulated_mm": stats(mv_fit[c]),
            "prior_vs_triangulated_mm": stats(mv_prior[c]),
            "prior_rotation_to_triangulated_deg": stats(axes_used[c]),
            "raw_world_landmarks_rotation_to_triangulated_deg": stats(axes_raw[c]),
        }
        for c in cams
    }
    print(f"{len(framesets)} frame sets, {views_per_frame:.2f} views each; detection {detect_s:.1f} s")
    header = ("camera", "reproj px mean/med", "3D lm mm mean/med", "fit vs tri mm", "prior vs tri")
    print(f"{header[0]:8} {header[1]:>20} {header[2]:>20} {header[3]:>16} {header[4]:>14}")
    for c in cams:
        v = per_view[c]
        print(
            f"{c:8} {v['reproj_px']['mean']:>10.2f}/{v['reproj_px']['median']:<9.2f}"
            f"{v['landmarks3d_mm']['mean']:>10.1f}/{v['landmarks3d_mm']['median']:<9.1f}"
            f"{v['vs_triangulated_mm']['median']:>12.1f}{v['prior_vs_triangulated_mm']['median']:>14.1f}"
        )
    for c in cams:
        v = per_view[c]
        print(
            f"{c}: world landmarks vs triangulation, best-rotation angle (median): as detected "
            f"{v['raw_world_landmarks_rotation_to_triangulated_deg']['median']:.1f} deg, "
            f"as fitted (ray-aligned) "
            f"{v['prior_rotation_to_triangulated_deg']['median']:.1f} deg"
        )
    print(
        f"fit per frame set: batched ({args.batch_frames} frames/batch) {batched_ms:.0f} ms wall, "
        f"{batched_cpu_ms:.0f} ms CPU; one by one {single_ms:.0f} ms wall, {single_cpu_ms:.0f} ms CPU; "
        f"{args.threads} threads"
    )
    print(
        json.dumps(
            {
                "recording": str(args.mcap),
                "frame_sets": len(framesets),
                "views_per_frame": round(views_per_frame, 2),
                "conf_threshold": args.conf,
                "per_view": per_view,
                "all_views": {
                    "reproj_px": stats(sum(err2d.values(), [])),
                    "landmarks3d_mm": stats(sum(err3d.values(), [])),
                    "vs_triangulated_mm": stats(sum(mv_fit.values(), [])),
                    "prior_vs_triangulated_mm": stats(sum(mv_prior.values(), [])),
                },
                "ms_per_frameset_batched": round(batched_ms, 1),
                "ms_per_frameset_single": round(single_ms, 1),
                "cpu_ms_per_frameset_batched": round(batched_cpu_ms, 1),
                "cpu_ms_per_frameset_single": round(single_cpu_ms, 1),
                "batch_frames": args.batch_frames,
                "threads": args.threads,
                "fit_steps": backbone.settings.steps,
            }
        )
    )


if __name__ == "__main__":
    main()
