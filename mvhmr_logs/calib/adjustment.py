"""Bundle adjustment of a rig recovered from a person (step 2 of calib/rig.py): the cameras' poses
(the reference's fixed) and one 3D point per frame and keypoint, refined together.

The points reproject onto the detections (undistorted pixels, soft-L1 loss past ``ROBUST_PX``) and
the segments the person keeps at one length keep the bodies' lengths (``LENGTH_PX_PER_M``), by
``scipy.optimize.least_squares`` with an analytic sparse Jacobian (rotation vectors' exact
derivative, Gallego & Yezzi 2015). Metres, pixels, world→camera poses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.track.observations import undistorted_observations
from mvhmr_logs.types import CameraModel

MIN_POINT_VIEWS = 2
ROBUST_PX = 8.0
LENGTH_PX_PER_M = 100.0  # a segment 1 cm off its length costs as much as 1 px of reprojection


@dataclass(frozen=True)
class _Problem:
    """The adjustment's observations: per observation its camera slot (-1: the fixed reference), its
    point slot, its undistorted pixel and the camera's K; per segment pair its two point slots and
    length (m); the reference's fixed pose."""

    cam_of: np.ndarray
    pt_of: np.ndarray
    target_uv: np.ndarray
    Ks: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    target_len: np.ndarray
    n_cam: int
    R_ref: np.ndarray
    t_ref: np.ndarray

    @property
    def n_obs(self) -> int:
        return len(self.pt_of)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rotation vectors [C, 3], rotations [C+1, 3, 3] and translations [C+1, 3] (the reference
        last, so index -1 finds it), points [P, 3]."""
        cams = x[: self.n_cam].reshape(-1, 6)
        rot = np.concatenate(
            [Rotation.from_rotvec(cams[:, :3]).as_matrix().reshape(-1, 3, 3), self.R_ref[None]]
        )
        trn = np.concatenate([cams[:, 3:], self.t_ref[None]])
        return cams[:, :3], rot, trn, x[self.n_cam :].reshape(-1, 3)

    def projected(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        omega, rot, trn, P = self.unpack(x)
        X = P[self.pt_of]
        Y = np.einsum("nij,nj->ni", rot[self.cam_of], X) + trn[self.cam_of]
        return omega, rot, X, Y

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Reprojection residuals (px, u and v per observation), then segment length residuals."""
        _, _, X, Y = self.projected(x)
        Ks = self.Ks
        z = np.maximum(Y[:, 2], 1e-6)
        u = Ks[:, 0, 0] * Y[:, 0] / z + Ks[:, 0, 1] * Y[:, 1] / z + Ks[:, 0, 2]
        v = Ks[:, 1, 1] * Y[:, 1] / z + Ks[:, 1, 2]
        out = [np.stack([u, v], -1) - self.target_uv]
        P = x[self.n_cam :].reshape(-1, 3)
        d = np.linalg.norm(P[self.pa] - P[self.pb], axis=-1)
        return np.concatenate([out[0].reshape(-1), LENGTH_PX_PER_M * (d - self.target_len)])

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        """The sparse Jacobian of ``residuals`` at ``x``."""
        omega, rot, X, Y = self.projected(x)
        cam_of, pt_of, n_cam, n_obs = self.cam_of, self.pt_of, self.n_cam, self.n_obs
        z = np.maximum(Y[:, 2], 1e-6)
        fx, sk, fy = self.Ks[:, 0, 0], self.Ks[:, 0, 1], self.Ks[:, 1, 1]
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
        self._segment_jacobian(x, rows, cols, vals)
        shape = (2 * n_obs + len(self.pa), len(x))
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)

    def _segment_jacobian(self, x: np.ndarray, rows: list, cols: list, vals: list) -> None:
        """Append the segment residuals' entries (d length / d point, both ends) to the triplets."""
        P = x[self.n_cam :].reshape(-1, 3)
        pa, pb, n_cam = self.pa, self.pb, self.n_cam
        diff = P[pa] - P[pb]
        unit = LENGTH_PX_PER_M * diff / np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), 1e-9)
        seg_rows = 2 * self.n_obs + np.arange(len(pa))
        for k in range(3):
            rows += [seg_rows, seg_rows]
            cols += [n_cam + 3 * pa + k, n_cam + 3 * pb + k]
            vals += [unit[:, k], -unit[:, k]]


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
    errors (px).
    """
    names = sorted(detections)
    moving = [c for c in names if c != reference]
    F, K = np.asarray(detections[names[0]]).shape[:2]
    uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
    X0 = triangulate_observations(names, intrinsics, uv, ok, R, t)
    point_ok = np.isfinite(X0).all(-1)
    point_ids = np.flatnonzero(point_ok)
    problem, counts = _problem(names, moving, reference, uv, ok, intrinsics, point_ok, R, t, F, K,
                               segments, lengths)
    x0 = np.concatenate(
        [np.concatenate([Rotation.from_matrix(R[c]).as_rotvec(), t[c]]) for c in moving]
        + [X0[point_ids].reshape(-1)]
    )
    # typical step sizes (rad, m, m): least_squares' "jac" scaling starves the cameras, whose columns
    # are by far the largest, and then stops with them where they started
    scales = np.concatenate(
        [np.tile([0.01] * 3 + [0.05] * 3, len(moving)), np.full(3 * len(point_ids), 0.02)]
    )
    fit = least_squares(
        problem.residuals, x0, jac=problem.jacobian, loss="soft_l1", f_scale=ROBUST_PX, x_scale=scales
    )
    _, rot, trn, P = problem.unpack(fit.x)
    Rs = {c: rot[i] for i, c in enumerate(moving)} | {reference: problem.R_ref}
    ts = {c: trn[i] for i, c in enumerate(moving)} | {reference: problem.t_ref}
    points = np.full_like(X0, np.nan)
    points[point_ids] = P
    err = np.linalg.norm(problem.residuals(fit.x)[: 2 * problem.n_obs].reshape(-1, 2), axis=1)
    errors = dict(zip(names, np.split(err, np.cumsum(counts)[:-1]), strict=True))
    return Rs, ts, points.reshape(F, K, 3), errors


def _problem(
    names: Sequence[str],
    moving: Sequence[str],
    reference: str,
    uv: Mapping[str, np.ndarray],
    ok: Mapping[str, np.ndarray],
    intrinsics: Mapping[str, np.ndarray],
    point_ok: np.ndarray,
    R: Mapping[str, np.ndarray],
    t: Mapping[str, np.ndarray],
    F: int,
    K: int,
    segments: Sequence[tuple[int, int]],
    lengths: np.ndarray | None,
) -> tuple[_Problem, list[int]]:
    """The adjustment's observations of the points ``point_ok`` (flattened ``[F*K]``), and how many
    each camera of ``names`` has."""
    point_ids = np.flatnonzero(point_ok)
    slot = np.full(point_ok.shape[0], -1)
    slot[point_ids] = np.arange(len(point_ids))
    cam_of, pt_of, target_uv, Ks = [], [], [], []
    for c in names:
        ids = np.flatnonzero(ok[c] & point_ok)
        cam_of.append(np.full(len(ids), moving.index(c) if c != reference else -1))
        pt_of.append(slot[ids])
        target_uv.append(uv[c][ids])
        Ks.append(np.broadcast_to(intrinsics[c], (len(ids), 3, 3)))
    counts = [len(x) for x in pt_of]
    pairs = np.array(
        [(f * K + i, f * K + j, s) for f in range(F) for s, (i, j) in enumerate(segments)], dtype=int
    ).reshape(-1, 3)
    pairs = pairs[point_ok[pairs[:, 0]] & point_ok[pairs[:, 1]]]
    problem = _Problem(
        cam_of=np.concatenate(cam_of),
        pt_of=np.concatenate(pt_of),
        target_uv=np.concatenate(target_uv),
        Ks=np.concatenate(Ks),
        pa=slot[pairs[:, 0]],
        pb=slot[pairs[:, 1]],
        target_len=np.asarray(lengths if lengths is not None else [], dtype=np.float64)[pairs[:, 2]],
        n_cam=6 * len(moving),
        R_ref=np.asarray(R[reference], dtype=np.float64),
        t_ref=np.asarray(t[reference], dtype=np.float64),
    )
    return problem, counts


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


def triangulate_observations(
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
