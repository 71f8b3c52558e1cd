"""The virtual view's translation, solved so that its keypoints reproject onto the 2D observations.

The paper's virtual view carries no translation of its own (its losses are
root-relative); its output position comes "from the views". Per-view
monocular depth is the least reliable part of a single-view estimate (a few
centimetres of scale error is decimetres of depth), so instead of averaging
the views' translations we solve for the translation ``t`` that makes the
virtual body's keypoints ``P_k + t`` project onto the detected points in every
camera that saw them: with the normalised ray ``m = K⁻¹ (u, v, 1)`` of an
observation in camera ``c`` (extrinsics ``R_c``, ``t_c``), the pinhole
constraint ``x_c / z_c = m_x``, ``y_c / z_c = m_y`` with ``(x_c, y_c, z_c) =
R_c (P_k + t) + t_c`` is linear in ``t``:

    (R_c[0] − m_x R_c[2]) · t = −(R_c[0] − m_x R_c[2]) · P_k − (t_c,x − m_x t_c,z)   (and y)

Each equation is weighted by confidence / depth (so residuals are image-plane
errors) and by a Huber weight on the residual's size at the body (metres: the
equation's own residual, ``HUBER_M``), so that a camera's resolution changes
nothing (as in L_virtual_2d and the triangulation); a few re-weighted
least-squares rounds converge (3x3 normal equations per frame, batched). When a
frame has too few observations the robust combination of the views' own
translations (coordinate-wise median of the per-view root positions) is used.
"""

from __future__ import annotations

import torch

HUBER_M = 0.03  # about 8 px for a person 3.5 m from a 900 px focal length
MIN_EQUATIONS = 6


def solve_translation(
    points: torch.Tensor,
    R: torch.Tensor,
    t_cam: torch.Tensor,
    rays: torch.Tensor,
    weight: torch.Tensor,
    t_prior: torch.Tensor,
    iters: int = 4,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The translation ``t`` ``[B, 3]`` (metres, common frame) and whether it was solvable ``[B]``.

    ``points`` ``[B, N, 3]`` the body's keypoints in the common frame with zero translation;
    ``R`` ``[B, N, 3, 3]``, ``t_cam`` ``[B, N, 3]`` the common→camera transform of each
    observation's camera; ``rays`` ``[B, N, 2]`` normalised image coordinates; ``weight``
    ``[B, N]`` (0 = unobserved); ``t_prior`` ``[B, 3]`` the starting point and the fallback.
    Computed in float64; returns the dtype of ``points``.
    """
    dt = points.dtype
    system = _System(points, R, t_cam, rays, weight)
    t = t_prior.double()
    ok = system.n_eq >= MIN_EQUATIONS
    for _ in range(iters):
        H, g = system.normal_equations(t)
        t_new = torch.linalg.solve(H, g[..., None])[..., 0]
        t = torch.where(ok[:, None], t_new, t)
    finite = torch.isfinite(t).all(-1)
    ok = ok & finite
    t = torch.where(ok[:, None], t, t_prior.double())
    return t.to(dt), ok


def normal_equations(
    points: torch.Tensor,
    R: torch.Tensor,
    t_cam: torch.Tensor,
    rays: torch.Tensor,
    weight: torch.Tensor,
    t: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The re-weighted least-squares system ``H t = g`` (``[B, 3, 3]``, ``[B, 3]``, float64) at ``t``
    (arguments as ``solve_translation``'s): what one more round would solve, so that a caller can add
    terms of its own (the temporal smoothing of calibration-free positions, ``tta/temporal.py``)."""
    return _System(points, R, t_cam, rays, weight).normal_equations(t.double())


class _System:
    """The linear pinhole constraints of the module docstring, in float64."""

    def __init__(
        self,
        points: torch.Tensor,
        R: torch.Tensor,
        t_cam: torch.Tensor,
        rays: torch.Tensor,
        weight: torch.Tensor,
    ) -> None:
        P, Rd, tc, m, w = (x.double() for x in (points, R, t_cam, rays, weight))
        a_x = Rd[..., 0, :] - m[..., 0:1] * Rd[..., 2, :]  # [B, N, 3]
        a_y = Rd[..., 1, :] - m[..., 1:2] * Rd[..., 2, :]
        self.A = torch.stack([a_x, a_y], dim=-2)  # [B, N, 2, 3]
        c = torch.stack([tc[..., 0] - m[..., 0] * tc[..., 2], tc[..., 1] - m[..., 1] * tc[..., 2]], dim=-1)
        self.b = -(self.A @ P[..., None])[..., 0] - c  # [B, N, 2]
        self.P, self.R, self.tc, self.w = P, Rd, tc, w
        self.n_eq = 2 * (w > 0).sum(-1)
        self.eye = torch.eye(3, dtype=self.A.dtype, device=self.A.device)

    def normal_equations(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        A, b = self.A, self.b
        x_cam = (self.R @ (self.P + t[:, None])[..., None])[..., 0] + self.tc  # [B, N, 3]
        z = x_cam[..., 2].clamp_min(0.05)
        r_m = (A @ t[:, None, :, None])[..., 0] - b  # [B, N, 2], ≈ z · normalised error: metres
        r_m = torch.linalg.vector_norm(r_m, dim=-1)
        huber = (HUBER_M / r_m.clamp_min(1e-12)).clamp(max=1.0)
        wi = (self.w * huber / (z * z))[..., None, None]  # squared weight of each equation
        H = (A.transpose(-1, -2) @ (wi * A)).sum(1)  # [B, 3, 3]
        g = (A.transpose(-1, -2) @ (wi[..., 0] * b)[..., None])[..., 0].sum(1)  # [B, 3]
        scale = H.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-30)
        H = H + 1e-9 * scale[:, None, None] * self.eye
        return H, g


def rays_from_pixels(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Undistorted pixels ``[..., P, 2]`` → normalised image coordinates with ``K`` ``[..., 3, 3]``."""
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy, s = K[..., 0, 2, None], K[..., 1, 2, None], K[..., 0, 1, None]
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - s * y) / fx
    return torch.stack([x, y], dim=-1)


def robust_combination(points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Coordinate-wise median over dim 1 of ``points`` ``[F, V, 3]`` where ``mask`` ``[F, V]``."""
    nan = torch.full_like(points, float("nan"))
    x = torch.where(mask[..., None], points, nan)
    med = x.nanmedian(dim=1).values
    return torch.nan_to_num(med, nan=0.0)
