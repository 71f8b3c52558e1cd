"""A camera rig's extrinsics recovered from the person it films (no calibration target, no extrinsics).

Input, per camera, over the same F frames: the person's 2D keypoints (pixels in the distorted
image, confidence; the intrinsics are known) and a single-view body estimate of the same K points
in that camera's frame (metres, NaN where absent), which gives the person's build.

1. **Initial poses.** Every keypoint in every frame is a correspondence between the cameras that
   see it. The reference (the camera with most observations) and the camera sharing most
   keypoints with it get their relative pose from the essential matrix (OpenCV, RANSAC: a
   mislabelled detection is an outlier); each further camera gets its pose by PnP (RANSAC) on the
   points the cameras placed so far triangulate. The scale is then set so that segments the
   person keeps at one length (upper arm, thigh, shoulder width, ...) have the bodies' lengths.
2. **Bundle adjustment.** The cameras' poses (the reference's fixed) and one 3D point per frame and
   keypoint are refined together: the points reproject onto the detections (undistorted pixels,
   soft-L1 loss past ``ROBUST_PX`` so a wrong detection pulls with bounded force) and the
   segments keep the bodies' lengths (``LENGTH_PX_PER_M``), by ``scipy.optimize.least_squares``
   with an analytic sparse Jacobian.

Why in detect/ rather than geometry/: it needs OpenCV's essential-matrix and PnP solvers, and the
geometry room stays free of image libraries; like the subject selection here, it reasons about
cameras from keypoint detections.

The world frame is the reference camera's (OpenCV axes, metres). Angles come from the detections;
the scale from the bodies' build, so the rig is as metric as a single-view fit's idea of the
person's size (a body fitted 5 % too small gives a rig 5 % too small; reprojections do not change).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from mvhmr_logs.errors import InputError, writing_to
from mvhmr_logs.geometry.projection import camera_tensors, undistort_pixels
from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.types import CameraModel

MIN_SHARED_POINTS = 24  # keypoint observations a camera must share with those placed before it
RANSAC_PX = 6.0  # inlier threshold of the essential-matrix and PnP fits
MIN_POINT_VIEWS = 2
ROBUST_PX = 8.0
LENGTH_PX_PER_M = 100.0  # a segment 1 cm off its length costs as much as 1 px of reprojection


@dataclass(frozen=True)
class Rig:
    """World→camera extrinsics (``x_cam = R x_world + t``, metres) recovered from a person.

    The world is ``reference``'s camera frame. ``median_error_px`` camera → median reprojection
    error of the adjusted points in it; ``observations`` camera → keypoint observations it had;
    ``frames`` the frames the rig was solved on.
    """

    reference: str
    rotations: Mapping[str, np.ndarray]
    translations: Mapping[str, np.ndarray]
    median_error_px: Mapping[str, float]
    observations: Mapping[str, int]
    frames: int

    def apply(self, cameras: Mapping[str, CameraModel]) -> dict[str, CameraModel]:
        """``cameras`` with these extrinsics (cameras the rig lacks keep none)."""
        return {
            name: dataclasses.replace(
                camera,
                R_world_to_cam=np.asarray(self.rotations[name]) if name in self.rotations else None,
                t_world_to_cam=np.asarray(self.translations[name]) if name in self.translations else None,
            )
            for name, camera in cameras.items()
        }

    def summary(self) -> dict[str, Any]:
        """What run.json reports: the reference, the frames, each camera's centre and median error."""
        centres = {
            c: [
                round(float(v), 4)
                for v in -np.asarray(self.rotations[c]).T @ np.asarray(self.translations[c])
            ]
            for c in self.rotations
        }
        return {
            "reference": self.reference,
            "frames": self.frames,
            "camera_centres_m": centres,
            "median_error_px": {c: round(float(e), 2) for c, e in self.median_error_px.items()},
            "observations": dict(self.observations),
        }

    def save(self, path: Path) -> None:
        data = {
            **self.summary(),
            "R_world_to_cam": {c: np.asarray(R).tolist() for c, R in self.rotations.items()},
            "t_world_to_cam": {c: np.asarray(t).tolist() for c, t in self.translations.items()},
        }
        with writing_to(path):
            path.write_text(json.dumps(data, indent=1))

    @classmethod
    def load(cls, path: Path) -> Rig:
        data = json.loads(path.read_text())
        return cls(
            reference=data["reference"],
            rotations={c: np.asarray(R, dtype=np.float64) for c, R in data["R_world_to_cam"].items()},
            translations={c: np.asarray(t, dtype=np.float64) for c, t in data["t_world_to_cam"].items()},
            median_error_px=dict(data["median_error_px"]),
            observations=dict(data["observations"]),
            frames=int(data["frames"]),
        )


def poses_in_frame_of(
    cameras: Mapping[str, CameraModel], reference: str
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Calibrated ``cameras``' (R, t) with the world moved into ``reference``'s camera frame: the
    poses a recovered rig with that reference should have (up to its scale)."""
    R0, t0 = cameras[reference].R_world_to_cam, cameras[reference].t_world_to_cam
    return {
        n: (c.R_world_to_cam @ R0.T, c.t_world_to_cam - c.R_world_to_cam @ R0.T @ t0)
        for n, c in cameras.items()
    }


def initial_rig(
    cameras: Mapping[str, CameraModel], detections: Mapping[str, np.ndarray], min_confidence: float
) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(reference, R, t) world→camera up to scale, from the detections alone (step 1): the
    reference and the camera sharing most keypoints with it by the essential matrix (RANSAC), then
    each further camera by PnP (RANSAC) on the points those place. ``detections`` as ``recover_rig``."""
    uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
    xn = {c: normalised(uv[c], intrinsics[c]) for c in uv}
    f_mean = float(np.mean([intrinsics[c][0, 0] for c in uv]))
    threshold = RANSAC_PX / f_mean
    reference = max(sorted(uv), key=lambda c: int(ok[c].sum()))
    R = {reference: np.eye(3)}
    t = {reference: np.zeros(3)}
    others = [c for c in sorted(uv) if c != reference]
    second = max(others, key=lambda c: int((ok[reference] & ok[c]).sum()))
    both = ok[reference] & ok[second]
    _enough(both.sum(), [second], "keypoints seen together with camera " + reference)
    E, mask = cv2.findEssentialMat(
        xn[reference][both], xn[second][both], np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold
    )
    if E is None:
        raise InputError(
            f"camera {second}: no relative pose to camera {reference} fits the person's keypoints"
        )
    _, R2, t2, _ = cv2.recoverPose(E[:3], xn[reference][both], xn[second][both], np.eye(3), mask=mask)
    R[second], t[second] = R2, t2.reshape(3)
    while len(R) < len(uv):
        points = _triangulate(sorted(R), intrinsics, uv, ok, R, t)
        known = np.isfinite(points).all(-1)
        new = max((c for c in others if c not in R), key=lambda c: int((known & ok[c]).sum()))
        use = known & ok[new]
        _enough(use.sum(), [c for c in others if c not in R], "keypoints the placed cameras triangulate")
        found, rvec, tvec, _ = cv2.solvePnPRansac(
            points[use], xn[new][use], np.eye(3), None, reprojectionError=threshold, iterationsCount=200
        )
        if not found:
            raise InputError(f"camera {new}: no pose fits the person's keypoints the other cameras place")
        R[new], t[new] = Rotation.from_rotvec(rvec.reshape(3)).as_matrix(), tvec.reshape(3)
    return reference, R, t


def bundle_adjust(
    cameras: Mapping[str, CameraModel],
    detections: Mapping[str, np.ndarray],
    reference: str,
    R: Mapping[str, np.ndarray],
    t: Mapping[str, np.ndarray],
    min_confidence: float,
    segments: Sequence[tuple[int, int]] = (),
    lengths: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray, dict[str, np.ndarray]]:
    """Refine every camera's pose but ``reference``'s and the points (step 2).

    ``detections`` camera → ``[F, K, 3]`` (distorted pixels, confidence). ``segments`` pairs of
    keypoint indices whose distance is ``lengths`` (metres) in every frame: each adds a residual of
    ``LENGTH_PX_PER_M`` per metre of difference. Returns R, t, the points ``[F, K, 3]`` (world, NaN
    where fewer than two views saw one) and, per camera, its observations' final reprojection
    errors (px). The Jacobian is analytic (rotation vectors' exact derivative, Gallego & Yezzi 2015).
    """
    names = sorted(detections)
    moving = [c for c in names if c != reference]
    F, K = np.asarray(detections[names[0]]).shape[:2]
    uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
    X0 = _triangulate(names, intrinsics, uv, ok, R, t)
    point_ok = np.isfinite(X0).all(-1)
    point_ids = np.flatnonzero(point_ok)
    slot = np.full(X0.shape[0], -1)
    slot[point_ids] = np.arange(len(point_ids))
    # observations: camera slot (-1: the fixed reference), point slot, pixel, intrinsics
    cam_of, pt_of, target_uv, Ks = [], [], [], []
    for c in names:
        ids = np.flatnonzero(ok[c] & point_ok)
        cam_of.append(np.full(len(ids), moving.index(c) if c != reference else -1))
        pt_of.append(slot[ids])
        target_uv.append(uv[c][ids])
        Ks.append(np.broadcast_to(intrinsics[c], (len(ids), 3, 3)))
    counts = [len(x) for x in pt_of]
    cam_of, pt_of = np.concatenate(cam_of), np.concatenate(pt_of)
    target_uv, Ks = np.concatenate(target_uv), np.concatenate(Ks)
    pairs = np.array(
        [(f * K + i, f * K + j, s) for f in range(F) for s, (i, j) in enumerate(segments)], dtype=int
    ).reshape(-1, 3)
    pairs = pairs[point_ok[pairs[:, 0]] & point_ok[pairs[:, 1]]]
    pa, pb = slot[pairs[:, 0]], slot[pairs[:, 1]]
    target_len = np.asarray(lengths if lengths is not None else [], dtype=np.float64)[pairs[:, 2]]
    n_cam, n_obs = 6 * len(moving), len(pt_of)
    R_ref, t_ref = np.asarray(R[reference], dtype=np.float64), np.asarray(t[reference], dtype=np.float64)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rotation vectors [C, 3], rotations [C+1, 3, 3] and translations [C+1, 3] (the reference
        last, so index -1 finds it), points [P, 3]."""
        cams = x[:n_cam].reshape(-1, 6)
        rot = np.concatenate([Rotation.from_rotvec(cams[:, :3]).as_matrix().reshape(-1, 3, 3), R_ref[None]])
        return cams[:, :3], rot, np.concatenate([cams[:, 3:], t_ref[None]]), x[n_cam:].reshape(-1, 3)

    def projected(x: np.ndarray) -> tuple[np.ndarray, ...]:
        omega, rot, trn, P = unpack(x)
        X = P[pt_of]
        Y = np.einsum("nij,nj->ni", rot[cam_of], X) + trn[cam_of]
        return omega, rot, X, Y

    def residuals(x: np.ndarray) -> np.ndarray:
        _, _, X, Y = projected(x)
        z = np.maximum(Y[:, 2], 1e-6)
        u = Ks[:, 0, 0] * Y[:, 0] / z + Ks[:, 0, 1] * Y[:, 1] / z + Ks[:, 0, 2]
        v = Ks[:, 1, 1] * Y[:, 1] / z + Ks[:, 1, 2]
        out = [np.stack([u, v], -1) - target_uv]
        P = x[n_cam:].reshape(-1, 3)
        d = np.linalg.norm(P[pa] - P[pb], axis=-1)
        return np.concatenate([out[0].reshape(-1), LENGTH_PX_PER_M * (d - target_len)])

    def jacobian(x: np.ndarray) -> csr_matrix:
        omega, rot, X, Y = projected(x)
        z = np.maximum(Y[:, 2], 1e-6)
        fx, sk, fy = Ks[:, 0, 0], Ks[:, 0, 1], Ks[:, 1, 1]
        dp = np.zeros((n_obs, 2, 3))  # d(u, v) / dY
        dp[:, 0, 0], dp[:, 0, 1], dp[:, 0, 2] = fx / z, sk / z, -(fx * Y[:, 0] + sk * Y[:, 1]) / z**2
        dp[:, 1, 1], dp[:, 1, 2] = fy / z, -fy * Y[:, 1] / z**2
        Rn = rot[cam_of]
        d_point = dp @ Rn  # [n, 2, 3]
        rows, cols, vals = [], [], []
        base = np.arange(n_obs) * 2
        for r in range(2):
            for k in range(3):
                rows.append(base + r)
                cols.append(n_cam + 3 * pt_of + k)
                vals.append(d_point[:, r, k])
        moved = cam_of >= 0
        if moved.any():
            w = omega[cam_of[moved]]
            d_rot = _rotvec_jacobian(w, Rn[moved], X[moved])  # d(R X)/dω [m, 3, 3]
            d_cam = np.concatenate([dp[moved] @ d_rot, dp[moved]], axis=-1)  # [m, 2, 6]
            for r in range(2):
                for k in range(6):
                    rows.append(base[moved] + r)
                    cols.append(6 * cam_of[moved] + k)
                    vals.append(d_cam[:, r, k])
        P = x[n_cam:].reshape(-1, 3)
        diff = P[pa] - P[pb]
        unit = LENGTH_PX_PER_M * diff / np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), 1e-9)
        seg_rows = 2 * n_obs + np.arange(len(pairs))
        for k in range(3):
            rows += [seg_rows, seg_rows]
            cols += [n_cam + 3 * pa + k, n_cam + 3 * pb + k]
            vals += [unit[:, k], -unit[:, k]]
        shape = (2 * n_obs + len(pairs), n_cam + 3 * len(point_ids))
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)

    x0 = np.concatenate(
        [np.concatenate([Rotation.from_matrix(R[c]).as_rotvec(), t[c]]) for c in moving]
        + [X0[point_ids].reshape(-1)]
    )
    # typical step sizes (rad, m, m): least_squares' "jac" scaling starves the cameras, whose columns
    # are by far the largest, and then stops with them where they started
    scales = np.concatenate(
        [np.tile([0.01] * 3 + [0.05] * 3, len(moving)), np.full(3 * len(point_ids), 0.02)]
    )
    fit = least_squares(residuals, x0, jac=jacobian, loss="soft_l1", f_scale=ROBUST_PX, x_scale=scales)
    _, rot, trn, P = unpack(fit.x)
    Rs = {c: rot[i] for i, c in enumerate(moving)} | {reference: R_ref}
    ts = {c: trn[i] for i, c in enumerate(moving)} | {reference: t_ref}
    points = np.full_like(X0, np.nan)
    points[point_ids] = P
    err = np.linalg.norm(residuals(fit.x)[: 2 * n_obs].reshape(-1, 2), axis=1)
    errors = dict(zip(names, np.split(err, np.cumsum(counts)[:-1]), strict=True))
    return Rs, ts, points.reshape(F, K, 3), errors


def _rotvec_jacobian(omega: np.ndarray, R: np.ndarray, X: np.ndarray) -> np.ndarray:
    """d(R(ω) X)/dω ``[n, 3, 3]`` for rotation vectors ``omega`` ``[n, 3]`` (R = R(ω) given):
    −R [X]× (ω ωᵀ + (Rᵀ − I)[ω]×) / |ω|², and −[X]× at ω = 0."""
    n2 = (omega**2).sum(-1)[:, None, None]
    out = -_skew(X)
    big = n2[:, 0, 0] > 1e-12
    if big.any():
        w, Rb = omega[big], R[big]
        inner = w[:, :, None] * w[:, None, :] + (Rb.transpose(0, 2, 1) - np.eye(3)) @ _skew(w)
        out[big] = -Rb @ _skew(X[big]) @ inner / n2[big]
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def segment_lengths(body_points: Mapping[str, np.ndarray], segments: Sequence[tuple[int, int]]) -> np.ndarray:
    """Each segment's length (metres): the median over cameras and frames of the bodies' distance
    between its two keypoints (NaN where no body has both)."""
    lengths = []
    for i, j in segments:
        d = np.concatenate([np.linalg.norm(b[:, i] - b[:, j], axis=-1) for b in body_points.values()])
        lengths.append(float(np.nanmedian(d)) if np.isfinite(d).any() else np.nan)
    return np.asarray(lengths)


def metric_scale(points: np.ndarray, segments: Sequence[tuple[int, int]], lengths: np.ndarray) -> float:
    """The factor that gives ``points`` ``[F, K, 3]`` segments of ``lengths`` (median over frames
    and segments, so a point triangulated from a mislabelled detection does not set it)."""
    ratios = [
        lengths[s] / d
        for s, (i, j) in enumerate(segments)
        for d in np.linalg.norm(points[:, i] - points[:, j], axis=-1)
        if np.isfinite(d) and d > 1e-9 and np.isfinite(lengths[s])
    ]
    if not ratios:
        raise InputError("no frame set sees enough of the person to give the recovered rig its scale")
    return float(np.median(ratios))


def recover_rig(
    cameras: Mapping[str, CameraModel],
    detections: Mapping[str, np.ndarray],
    segments: Sequence[tuple[int, int]],
    lengths: np.ndarray,
    min_confidence: float = 0.5,
    initial: Rig | None = None,
) -> Rig:
    """The rig's extrinsics from a person (the module's two steps).

    ``detections`` camera → ``[F, K, 3]`` pixels (distorted) and confidence, confidence 0 where
    unseen; ``segments`` pairs of keypoint indices the person keeps at one distance, ``lengths``
    (metres, NaN: unknown) that distance (``segment_lengths`` of single-view bodies gives it).
    ``initial``: a rig to start the adjustment from (its reference kept) instead of step 1.
    """
    if len(detections) < 2:
        raise InputError("recovering a rig needs at least two cameras that see the person")
    names = sorted(detections)
    F, K = np.asarray(detections[names[0]]).shape[:2]
    if initial is None:
        reference, R, t = initial_rig(cameras, detections, min_confidence)
        uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
        s = metric_scale(_triangulate(names, intrinsics, uv, ok, R, t).reshape(F, K, 3), segments, lengths)
        t = {c: s * v for c, v in t.items()}
    else:
        reference, R, t = initial.reference, dict(initial.rotations), dict(initial.translations)
    known = [(seg, L) for seg, L in zip(segments, lengths, strict=True) if np.isfinite(L)]
    R, t, points, errors = bundle_adjust(
        cameras,
        detections,
        reference,
        R,
        t,
        min_confidence,
        [k for k, _ in known],
        np.array([L for _, L in known]),
    )
    return Rig(
        reference=reference,
        rotations=R,
        translations=t,
        median_error_px={c: float(np.median(e)) if e.size else float("nan") for c, e in errors.items()},
        observations={c: int(e.size) for c, e in errors.items()},
        frames=int(F),
    )


def undistorted_observations(
    cameras: Mapping[str, CameraModel], detections: Mapping[str, np.ndarray], min_confidence: float
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per camera: undistorted pixels ``[F*K, 2]``, which observations count ``[F*K]`` (confidence at
    least ``min_confidence``, finite), and ``K``."""
    uv, ok, intrinsics = {}, {}, {}
    for c in sorted(detections):
        cam = camera_tensors(cameras[c], dtype=torch.float64)
        kp = torch.as_tensor(np.asarray(detections[c], dtype=np.float64)).reshape(-1, 3)
        uv[c] = undistort_pixels(kp[:, :2], cam["K"], cam["D"], str(cam["model"])).numpy()
        ok[c] = (np.nan_to_num(kp[:, 2].numpy()) >= min_confidence) & np.isfinite(uv[c]).all(-1)
        intrinsics[c] = cam["K"].numpy()
    return uv, ok, intrinsics


def normalised(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Undistorted pixels ``[N, 2]`` → normalised image coordinates (NaN kept)."""
    return (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T


def _enough(count: int, cameras: list[str], what: str) -> None:
    if count < MIN_SHARED_POINTS:
        raise InputError(
            f"camera(s) {', '.join(cameras)}: fewer than {MIN_SHARED_POINTS} {what}, too few to place them"
        )


def _triangulate(
    names: list[str],
    intrinsics: Mapping[str, np.ndarray],
    uv: Mapping[str, np.ndarray],
    ok: Mapping[str, np.ndarray],
    R: Mapping[str, np.ndarray],
    t: Mapping[str, np.ndarray],
) -> np.ndarray:
    """DLT of every (flattened) point from the undistorted pixels, NaN where < 2 views saw it."""
    P = torch.as_tensor(np.stack([intrinsics[c] @ np.concatenate([R[c], t[c][:, None]], 1) for c in names]))
    x = torch.as_tensor(np.stack([np.nan_to_num(uv[c]) for c in names]))
    w = torch.as_tensor(np.stack([ok[c].astype(np.float64) for c in names]))
    tri = triangulate(P, x, w, min_views=MIN_POINT_VIEWS)
    points = tri.points.numpy().copy()
    points[~tri.valid.numpy()] = np.nan
    return points
