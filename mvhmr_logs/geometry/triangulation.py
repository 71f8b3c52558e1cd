"""Confidence-weighted linear (DLT) triangulation, batched torch, invariant to the world frame.

Inputs are undistorted pixels (see ``projection.undistort_pixels``) and
``P = K [R | t]`` world→pixel matrices, so points come out in the world frame,
metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch

from mvhmr_logs.geometry.projection import camera_tensors, undistort_pixels
from mvhmr_logs.types import CameraModel


class Triangulation(NamedTuple):
    """``points`` ``[..., K, 3]``; ``valid`` ``[..., K]`` (at least ``min_views`` weighted views);
    ``residual_px`` ``[..., V, K]`` reprojection distance per view, pixels (NaN where the weight is 0)."""

    points: torch.Tensor
    valid: torch.Tensor
    residual_px: torch.Tensor


def triangulate_dlt(P: torch.Tensor, x: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted linear triangulation, the same whatever the world frame.

    ``P`` ``[..., V, 3, 4]``, ``x`` ``[..., V, K, 2]`` pixels, ``w`` ``[..., V, K]``
    confidences (>= 0; None = all ones) → ``[..., K, 3]``. Each view contributes
    the two DLT rows ``x P_3 - P_1`` and ``y P_3 - P_2``: planes through the
    camera centre that hold the pixel's ray. Each row is scaled so that its
    residual is the point's distance to that plane in metres (its normal part
    to unit length), times the view's weight, and the point is the weighted
    least-squares solution of those distances (3x3 normal equations, float64).

    Why not the homogeneous SVD solution with whole rows normalised: there the
    translation part of each row sets the view's influence, so moving the
    world origin moves the points (docs/notes/heldout-camera.md, the baseline).
    A residual in metres at the point is also the detector's own noise model:
    its errors scale with the person's size in the image, not with pixels. Points with fewer than two
    weighted views come out finite but meaningless (see :func:`triangulate`).
    """
    out_dtype = x.dtype
    P = P.to(torch.float64)
    x = x.to(torch.float64)
    if w is None:
        w = torch.ones(x.shape[:-1], dtype=torch.float64, device=x.device)
    w = w.to(torch.float64)
    P = P.unsqueeze(-3)  # [..., V, 1, 3, 4]
    rows_x = x[..., 0:1] * P[..., 2, :] - P[..., 0, :]  # [..., V, K, 4]
    rows_y = x[..., 1:2] * P[..., 2, :] - P[..., 1, :]
    rows = torch.stack([rows_x, rows_y], dim=-2)  # [..., V, K, 2, 4]
    rows = rows / torch.linalg.norm(rows[..., :3], dim=-1, keepdim=True).clamp_min(1e-12)
    rows = rows * w[..., None, None]
    n, d = rows[..., :3], rows[..., 3]  # unit normals (weighted) and offsets: n·X + d = 0
    M = torch.einsum("...vkri,...vkrj->...kij", n, n)  # [..., K, 3, 3]
    b = -torch.einsum("...vkri,...vkr->...ki", n, d)
    # A tiny ridge keeps unseen or single-view points finite; it is far below any real view's weight.
    trace = M.diagonal(dim1=-2, dim2=-1).sum(-1)
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    M = M + (1e-12 * trace + 1e-30)[..., None, None] * eye
    X = torch.linalg.solve(M, b.unsqueeze(-1)).squeeze(-1)
    return X.to(out_dtype)


def reprojection_residual(P: torch.Tensor, X: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Pixel distance ``[..., V, K]`` from ``x`` ``[..., V, K, 2]`` to ``X`` ``[..., K, 3]`` through ``P``."""
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], dim=-1).unsqueeze(-3)  # [..., 1, K, 4]
    proj = Xh @ P.transpose(-1, -2)  # [..., V, K, 3]
    uv = proj[..., :2] / proj[..., 2:3]
    return torch.linalg.norm(uv - x, dim=-1)


def triangulate(
    P: torch.Tensor, x: torch.Tensor, w: torch.Tensor | None = None, min_views: int = 2
) -> Triangulation:
    """:func:`triangulate_dlt` plus validity and per-view reprojection residuals (shapes as there)."""
    if w is None:
        w = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device)
    X = triangulate_dlt(P, x, w)
    seen = w > 0
    valid = seen.sum(dim=-2) >= min_views
    res = reprojection_residual(P.to(X.dtype), X, x)
    res = torch.where(seen, res, torch.full_like(res, float("nan")))
    return Triangulation(points=X, valid=valid, residual_px=res)


def reject_inconsistent_views(
    P: torch.Tensor, x: torch.Tensor, w: torch.Tensor, max_residual_px: torch.Tensor, min_views: int = 2
) -> torch.Tensor:
    """``w`` with the views that disagree with the others zeroed, point by point.

    While a point's worst reprojection residual over its weighted views exceeds that view's
    ``max_residual_px`` and more than ``min_views`` views are left, the view whose removal leaves the
    others agreeing best (the least worst residual of a leave-one-out triangulation) is dropped, and
    the point triangulated again: Pose2Sim's camera exclusion, one camera at a time. (Dropping the
    view of largest residual instead fails: one wrong view pulls the point so that a good view can
    show the largest residual.) With ``min_views`` views left nothing can say which one is wrong, so
    they stay. Shapes as in :func:`triangulate`; ``max_residual_px`` broadcasts to ``[..., V, K]``.
    """
    V = P.shape[-3]
    P64, x64 = P.to(torch.float64), x.to(torch.float64)
    limit = torch.as_tensor(max_residual_px, dtype=torch.float64, device=x.device).expand(w.shape)
    keep_others = 1.0 - torch.eye(V, dtype=torch.float64, device=x.device)[..., None]  # [Vd, V, 1]
    w = w.clone()
    for _ in range(max(0, V - min_views)):
        seen = w > 0
        X = triangulate_dlt(P64, x64, w)
        over = torch.where(seen, reprojection_residual(P64, X, x64) - limit, -torch.inf).amax(dim=-2)
        todo = (over > 0) & (seen.sum(dim=-2) > min_views)  # [..., K]
        if not bool(todo.any()):
            break
        # Leave each view out in turn: [..., Vd, V, K] weights, the others' worst residual per dropped view.
        w_loo = w.to(torch.float64).unsqueeze(-3) * keep_others
        X_loo = triangulate_dlt(P64.unsqueeze(-4), x64.unsqueeze(-4), w_loo)
        res_loo = reprojection_residual(P64.unsqueeze(-4), X_loo, x64.unsqueeze(-4)) - limit.unsqueeze(-3)
        worst = torch.where(w_loo > 0, res_loo, -torch.inf).amax(dim=-2)  # [..., Vd, K]
        worst = torch.where(seen, worst, torch.inf)
        drop = worst.argmin(dim=-2, keepdim=True)  # [..., 1, K]
        hit = torch.zeros_like(seen).scatter_(-2, drop, todo.unsqueeze(-2))
        w = torch.where(hit, torch.zeros_like(w), w)
    return w


def triangulate_keypoints(
    cameras: Mapping[str, CameraModel], keypoints: Mapping[str, np.ndarray], min_confidence: float
) -> np.ndarray:
    """World points ``[K, 3]`` (metres, NaN where fewer than two views saw the point) from one frame.

    ``keypoints`` maps a camera name to its ``[K, 3]`` detections (pixel x, y in
    the distorted image, confidence); cameras without extrinsics are ignored.
    A view counts for a point when its confidence is at least
    ``min_confidence``, weighted by that confidence.
    """
    names = [c for c in keypoints if cameras[c].has_extrinsics]
    if len(names) < 2:
        k = len(next(iter(keypoints.values()))) if keypoints else 0
        return np.full((k, 3), np.nan)
    P, x, w = [], [], []
    for c in names:
        cam = camera_tensors(cameras[c], dtype=torch.float64)
        kp = torch.as_tensor(np.asarray(keypoints[c]), dtype=torch.float64)
        x.append(undistort_pixels(kp[:, :2], cam["K"], cam["D"], str(cam["model"])))
        conf = torch.nan_to_num(kp[:, 2])
        w.append(torch.where(conf >= min_confidence, conf, torch.zeros_like(conf)))
        P.append(cam["K"] @ torch.cat([cam["R"], cam["t"].reshape(3, 1)], dim=1))
    tri = triangulate(torch.stack(P), torch.stack(x), torch.stack(w), min_views=2)
    points = tri.points.numpy().copy()
    points[~tri.valid.numpy()] = np.nan
    return points
