"""Pinhole projection with OpenCV distortion models, batched torch.

Conventions (types.py): camera frame OpenCV (x right, y down, z forward),
``x_cam = R_world_to_cam @ x_world + t_world_to_cam``, metres; pixel
coordinates put the centre of the top-left pixel at (0, 0). ``K`` is
``[..., 3, 3]`` (skew ``K[0, 1]`` honoured); ``D`` is ``[..., n]`` in OpenCV
order for the model:

* ``"none"``: no distortion (``D`` ignored);
* ``"plumb_bob"``: k1 k2 p1 p2 [k3] (``cv2.projectPoints``);
* ``"rational_polynomial"``: k1 k2 p1 p2 k3 k4 k5 k6 [s1 s2 s3 s4] (thin prism optional);
* ``"equidistant"``: k1 k2 k3 k4 (``cv2.fisheye.projectPoints``).

Everything is differentiable and broadcasts ``K``/``D``/``R``/``t`` against the
points' leading dims ``[...]`` (points are ``[..., N, 3]`` or ``[..., N, 2]``).
"""

from __future__ import annotations

import numpy as np
import torch

from mvhmr_logs.types import CameraModel

DISTORTION_MODELS = ("none", "plumb_bob", "rational_polynomial", "equidistant")
_N_COEFFS = {"plumb_bob": 5, "rational_polynomial": 12, "equidistant": 4}
_MIN_DEPTH_M = 1e-6
# Normalised radius (x/z, y/z) beyond which the polynomial lens models are extended linearly: far
# outside any image they mean nothing, and a point near the camera plane would overflow float32
# through r^6 (its loss, and the gradient of every view batched with it, would become NaN).
_MAX_POLYNOMIAL_RADIUS = 3.0


def _check_model(model: str) -> None:
    if model not in DISTORTION_MODELS:
        raise ValueError(f"unknown distortion model {model!r}; use one of {DISTORTION_MODELS}")


def _coeffs(D: torch.Tensor | None, model: str, like: torch.Tensor) -> torch.Tensor | None:
    """``D`` padded with zeros to the model's full length, ``[..., 1, n]`` for broadcasting over N."""
    if model == "none" or D is None:
        return None
    D = torch.as_tensor(D, dtype=like.dtype, device=like.device)
    n = _N_COEFFS[model]
    if D.shape[-1] > n:
        extra = D[..., n:]
        if bool((extra != 0).any()):
            raise ValueError(f"{model} takes at most {n} coefficients, got {D.shape[-1]} (non-zero extras)")
        D = D[..., :n]
    if D.shape[-1] < n:
        D = torch.cat([D, D.new_zeros(*D.shape[:-1], n - D.shape[-1])], dim=-1)
    if D.abs().max() == 0:
        return None
    return D.unsqueeze(-2)


def distort_normalized(xy: torch.Tensor, D: torch.Tensor | None, model: str) -> torch.Tensor:
    """Undistorted normalised image coordinates ``[..., N, 2]`` (x/z, y/z) → distorted ones.

    plumb_bob / rational_polynomial: points beyond ``_MAX_POLYNOMIAL_RADIUS`` (72° off the axis) are
    distorted as their image on that circle, pushed out radially by the same ratio, so that every
    finite input gives a finite output."""
    _check_model(model)
    c = _coeffs(D, model, xy)
    if c is None:
        return xy
    if model == "equidistant":
        return _distort_equidistant(xy, c)
    r2 = xy[..., 0] * xy[..., 0] + xy[..., 1] * xy[..., 1]
    limit2 = _MAX_POLYNOMIAL_RADIUS**2
    # exactly 1 inside the circle, so those points are distorted as by the plain polynomial, bit for bit
    ratio = torch.where(r2 > limit2, torch.sqrt(limit2 / r2.clamp_min(limit2)), torch.ones_like(r2))
    return _distort_polynomial(xy * ratio.unsqueeze(-1), c, model) / ratio.unsqueeze(-1)


def _distort_equidistant(xy: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    r2 = xy[..., 0] * xy[..., 0] + xy[..., 1] * xy[..., 1]
    r = torch.sqrt(r2.clamp_min(1e-24))
    theta = torch.atan(r)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (c[..., 0] + t2 * (c[..., 1] + t2 * (c[..., 2] + t2 * c[..., 3]))))
    # theta_d / r -> 1 as r -> 0; the clamp above keeps the gradient finite at the centre
    scale = torch.where(r2 > 1e-24, theta_d / r, torch.ones_like(r))
    return xy * scale.unsqueeze(-1)


def _distort_polynomial(xy: torch.Tensor, c: torch.Tensor, model: str) -> torch.Tensor:
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = (c[..., i] for i in range(5))
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if model == "rational_polynomial":
        k4, k5, k6 = c[..., 5], c[..., 6], c[..., 7]
        radial = radial / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    if model == "rational_polynomial":
        s1, s2, s3, s4 = c[..., 8], c[..., 9], c[..., 10], c[..., 11]
        xd = xd + r2 * (s1 + s2 * r2)
        yd = yd + r2 * (s3 + s4 * r2)
    return torch.stack([xd, yd], dim=-1)


def normalized_to_pixels(xy: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Normalised ``[..., N, 2]`` → pixels with ``K`` ``[..., 3, 3]``."""
    K = torch.as_tensor(K, dtype=xy.dtype, device=xy.device).unsqueeze(-3)
    u = K[..., 0, 0] * xy[..., 0] + K[..., 0, 1] * xy[..., 1] + K[..., 0, 2]
    v = K[..., 1, 1] * xy[..., 1] + K[..., 1, 2]
    return torch.stack([u, v], dim=-1)


def pixels_to_normalized(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixels ``[..., N, 2]`` → normalised coordinates (inverse of :func:`normalized_to_pixels`)."""
    K = torch.as_tensor(K, dtype=uv.dtype, device=uv.device).unsqueeze(-3)
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (uv[..., 0] - K[..., 0, 2] - K[..., 0, 1] * y) / K[..., 0, 0]
    return torch.stack([x, y], dim=-1)


def project_points(
    X_cam: torch.Tensor,
    K: torch.Tensor,
    D: torch.Tensor | None = None,
    model: str = "none",
) -> torch.Tensor:
    """Camera-frame points ``[..., N, 3]`` metres → pixels ``[..., N, 2]`` (distorted image).

    Depths below 1 µm are clamped so that points behind the camera stay
    finite (they land far off the image); mask them with ``X_cam[..., 2] > 0``.
    """
    z = X_cam[..., 2:3].clamp_min(_MIN_DEPTH_M)
    xy = X_cam[..., :2] / z
    return normalized_to_pixels(distort_normalized(xy, D, model), K)


def world_to_camera(X_world: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``R [..., 3, 3] @ X + t [..., 3]`` for points ``[..., N, 3]``."""
    R = torch.as_tensor(R, dtype=X_world.dtype, device=X_world.device)
    t = torch.as_tensor(t, dtype=X_world.dtype, device=X_world.device)
    return X_world @ R.transpose(-1, -2) + t.unsqueeze(-2)


def camera_to_world(X_cam: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`world_to_camera`: ``R^T (X - t)``."""
    R = torch.as_tensor(R, dtype=X_cam.dtype, device=X_cam.device)
    t = torch.as_tensor(t, dtype=X_cam.dtype, device=X_cam.device)
    return (X_cam - t.unsqueeze(-2)) @ R


def project_world(
    X_world: torch.Tensor,
    K: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    D: torch.Tensor | None = None,
    model: str = "none",
) -> torch.Tensor:
    """World points ``[..., N, 3]`` → pixels ``[..., N, 2]`` through ``R, t`` then ``K, D``."""
    return project_points(world_to_camera(X_world, R, t), K, D, model)


def undistort_normalized(
    xy_d: torch.Tensor, D: torch.Tensor | None, model: str, iterations: int = 20
) -> torch.Tensor:
    """Distorted normalised coordinates ``[..., N, 2]`` → undistorted (inverse of :func:`distort_normalized`).

    plumb_bob / rational_polynomial: the fixed-point iteration of
    ``cv2.undistortPoints`` (exact for moderate distortion). equidistant:
    Newton on ``theta_d = theta (1 + k1 theta^2 + ...)`` as ``cv2.fisheye.undistortPoints``.
    """
    _check_model(model)
    c = _coeffs(D, model, xy_d)
    if c is None:
        return xy_d
    if model == "equidistant":
        theta_d = torch.linalg.norm(xy_d, dim=-1).clamp(max=np.pi / 2)
        theta = theta_d.clone()
        for _ in range(iterations):
            t2 = theta * theta
            k1, k2, k3, k4 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
            poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
            dpoly = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + 9 * t2 * k4)))
            theta = theta - (theta * poly - theta_d) / dpoly
        ratio = torch.tan(theta) / theta_d.clamp_min(1e-12)
        scale = torch.where(theta_d > 1e-12, ratio, torch.ones_like(theta))
        return xy_d * scale.unsqueeze(-1)
    xy = xy_d
    for _ in range(iterations):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        k1, k2, p1, p2, k3 = (c[..., i] for i in range(5))
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if model == "rational_polynomial":
            radial = radial / (1 + r2 * (c[..., 5] + r2 * (c[..., 6] + r2 * c[..., 7])))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        if model == "rational_polynomial":
            dx = dx + r2 * (c[..., 8] + c[..., 9] * r2)
            dy = dy + r2 * (c[..., 10] + c[..., 11] * r2)
        xy = torch.stack([(xy_d[..., 0] - dx) / radial, (xy_d[..., 1] - dy) / radial], dim=-1)
    return xy


def undistort_pixels(
    uv: torch.Tensor,
    K: torch.Tensor,
    D: torch.Tensor | None = None,
    model: str = "none",
    iterations: int = 20,
) -> torch.Tensor:
    """Pixels of the distorted image ``[..., N, 2]`` → pixels of the ideal pinhole image (same ``K``)."""
    if model == "none" or D is None:
        return uv
    xy = undistort_normalized(pixels_to_normalized(uv, K), D, model, iterations)
    return normalized_to_pixels(xy, K)


def camera_tensors(
    camera: CameraModel, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> dict[str, torch.Tensor | str | None]:
    """A ``CameraModel``'s calibration as tensors: ``K``, ``D``, ``model``, ``R``, ``t``.

    ``D`` is None without distortion, ``R``/``t`` None without extrinsics.
    """

    def tt(a: np.ndarray | None) -> torch.Tensor | None:
        if a is None:
            return None
        return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype, device=device)

    has_d = camera.distortion_model != "none" and camera.D is not None and len(camera.D) > 0
    return {
        "K": tt(camera.K),
        "D": tt(camera.D) if has_d else None,
        "model": camera.distortion_model,
        "R": tt(camera.R_world_to_cam),
        "t": tt(camera.t_world_to_cam),
    }


def projection_matrix(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``K [R | t]`` ``[..., 3, 4]`` (maps world points to undistorted pixels)."""
    return K @ torch.cat([R, t.unsqueeze(-1)], dim=-1)


def look_at(
    center_world: np.ndarray, target_world: np.ndarray, up_world: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World→camera ``R`` (3, 3) and ``t`` (3,) of an OpenCV camera at ``center_world`` looking at
    ``target_world`` with image y pointing along -``up_world`` (default world z up)."""
    up = np.array([0.0, 0.0, 1.0]) if up_world is None else np.asarray(up_world, dtype=np.float64)
    c = np.asarray(center_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight down/up: any horizontal x
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c
