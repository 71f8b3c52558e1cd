"""The TTA objectives (paper Sec. 3.5 and the supplementary's full formulation).

Every term returns one value per frame ``[F]`` (already multiplied by its λ), so
frames never mix: a batch of F frames has exactly the gradients of F
single-frame runs.

Norms (the paper writes ‖·‖₂ for every term; here is what each one is, and why):

- **2D reprojection** (``kp``, ``ana``): per observed point, the Euclidean
  distance between projected and detected pixel, divided by the subject's
  bounding-box side (crop-normalised units, as the HMR family's 2D losses, so
  the weights do not depend on image resolution); mean over the points with
  confidence > threshold, summed over views. Not squared: a wrong detection
  pulls with bounded force (robust), and the per-point norm is the literal
  ‖·‖₂ of the paper.
- **orientation / pose** (``*_orient``, ``*_pose``): per joint, the Frobenius
  norm of the rotation-matrix difference ‖R_a − R_b‖_F (the chordal distance,
  2√2·sin(angle/2), monotone in the geodesic angle and free of the 6D
  representation's non-uniqueness); mean over joints.
- **shape** (``*_betas``): the Euclidean norm of the shape-vector difference.
- **vertices** (``*_vertice``): per vertex, the Euclidean distance in metres
  between root-relative meshes in the body frame (global orientation and
  translation removed, so the term measures pose and shape only and is the same
  in both modes; orientation has its own term); mean over the vertex subset
  (MPVPE-like).

All norms are smoothed as ``sqrt(‖x‖² + ε²) − ε`` (ε small against the
quantity's scale) so the gradient is defined at zero, where the regulariser
starts. The consistency graph is either ``full`` (sum over ordered pairs
``i ≠ j`` of present views, as the paper writes it) or ``star`` (each view
against the arithmetic mean of the present views, the supplementary's O(N)
variant). The virtual-view terms compare the virtual view with each present
view and are built from detached per-view quantities, so their gradient
reaches only the virtual view. Our calibrated ``virtual_2d`` term is the 2D
reprojection above for the virtual body placed in the world, summed over every
camera with extrinsics, each camera's pixels scaled to the distance they mean at
the subject (``TTAProblem.scale_world_terms`` in ``problem.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from mvhmr_logs.config import LossWeights, TTAConfig
from mvhmr_logs.errors import ConfigError

VIEW_TERMS = (
    "kp",
    "ana",
    "con_orient",
    "con_pose",
    "con_betas",
    "con_vertice",
    "reg_orient",
    "reg_pose",
    "reg_betas",
    "reg_vertice",
)
VIRTUAL_TERMS = (
    "virtual_orient", "virtual_pose", "virtual_betas", "virtual_vertice", "virtual_2d", "virtual_temporal"
)
TERM_NAMES = VIEW_TERMS + VIRTUAL_TERMS
GRAPHS = ("full", "star")

EPS_ROT = 1e-4  # Frobenius units (≈ 3e-3 degrees)
EPS_SHAPE = 1e-4
EPS_M = 1e-5  # metres
EPS_2D = 1e-5  # crop units


def smooth_norm(x: torch.Tensor, dims: tuple[int, ...], eps: float) -> torch.Tensor:
    """``sqrt(Σ x² + ε²) − ε`` over ``dims``: the Euclidean norm, differentiable at zero."""
    return torch.sqrt((x * x).sum(dims) + eps * eps) - eps


def orient_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """‖R_a − R_b‖_F for ``[..., 3, 3]`` → ``[...]``."""
    return smooth_norm(a - b, (-1, -2), EPS_ROT)


def pose_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean over joints of ‖R_a − R_b‖_F for ``[..., J, 3, 3]`` → ``[...]``."""
    return smooth_norm(a - b, (-1, -2), EPS_ROT).mean(-1)


def shape_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """‖β_a − β_b‖₂ for ``[..., S]`` → ``[...]``."""
    return smooth_norm(a - b, (-1,), EPS_SHAPE)


def vertex_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean per-vertex Euclidean distance, metres, ``[..., n, 3]`` → ``[...]``."""
    return smooth_norm(a - b, (-1,), EPS_M).mean(-1)


@dataclass
class BodyQuantities:
    """What the losses read from a set of bodies ``[F, V, ...]`` (or ``[F, ...]`` for the virtual view).

    ``orient`` body→camera (per view) ``[..., 3, 3]``; ``orient_world`` body→world or None;
    ``pose`` ``[..., J, 3, 3]``; ``shape`` ``[..., S]``; ``verts`` ``[..., n, 3]`` root-relative,
    body frame, metres; ``keypoints`` layout → ``[..., K, 3]`` metres, camera frame;
    ``transl`` ``[..., 3]`` and ``root`` ``[..., 3]`` (the root joint), camera frame, when known;
    ``joints`` ``[F, J, 3]`` the virtual body's skeleton joints in the world (the temporal term's).
    """

    orient: torch.Tensor
    orient_world: torch.Tensor | None
    pose: torch.Tensor
    shape: torch.Tensor
    verts: torch.Tensor | None
    keypoints: dict[str, torch.Tensor]
    transl: torch.Tensor | None = None
    root: torch.Tensor | None = None
    joints: torch.Tensor | None = None

    def detached(self) -> BodyQuantities:
        return BodyQuantities(
            orient=self.orient.detach(),
            orient_world=None if self.orient_world is None else self.orient_world.detach(),
            pose=self.pose.detach(),
            shape=self.shape.detach(),
            verts=None if self.verts is None else self.verts.detach(),
            keypoints={k: v.detach() for k, v in self.keypoints.items()},
        )


def project(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection ``[..., P, 3]`` camera frame → ``[..., P, 2]`` pixels with ``K`` ``[..., 3, 3]``.

    Depth is clamped at 1 mm so a point behind the camera gives a large but finite residual.
    """
    z = points_cam[..., 2:3].clamp_min(1e-3)
    xy = points_cam[..., :2] / z
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    skew = K[..., 0, 1, None]
    u = fx * xy[..., 0] + skew * xy[..., 1] + cx
    v = fy * xy[..., 1] + cy
    return torch.stack([u, v], dim=-1)


def reprojection_term(
    keypoints_cam: torch.Tensor,
    K: torch.Tensor,
    uv: torch.Tensor,
    weight: torch.Tensor,
    scale: torch.Tensor,
) -> torch.Tensor:
    """Σ_views mean_points ‖Π(X) − û‖₂ / scale → ``[F]``.

    ``keypoints_cam`` ``[F, V, K, 3]``, ``K`` ``[F, V, 3, 3]``, ``uv`` ``[F, V, K, 2]``,
    ``weight`` ``[F, V, K]`` (1 for a kept observation, else 0), ``scale`` ``[F, V]`` px.
    """
    r = smooth_norm((project(keypoints_cam, K) - uv) / scale[..., None, None], (-1,), EPS_2D)
    per_view = (r * weight).sum(-1) / weight.sum(-1).clamp_min(1.0)
    return per_view.sum(-1)


def pairwise_term(
    x: torch.Tensor,
    mask: torch.Tensor,
    dist: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    graph: str,
) -> torch.Tensor:
    """Cross-view consistency of ``x`` ``[F, V, ...]`` over present views (``mask`` ``[F, V]``) → ``[F]``.

    ``full``: Σ over ordered pairs i ≠ j of dist(x_i, x_j). ``star``: Σ_i dist(x_i, x̄),
    x̄ the mean of the present views (the supplementary's reference node).
    """
    m = mask.to(x.dtype)
    if graph == "full":
        # Every distance here is symmetric, so the ordered-pair sum is twice the sum over i < j
        # (evaluating V(V-1)/2 differences instead of V²).
        i, j = torch.triu_indices(x.shape[1], x.shape[1], 1, device=x.device)
        d = dist(x[:, i], x[:, j])  # [F, P]
        return 2.0 * (d * m[:, i] * m[:, j]).sum(1)
    if graph == "star":
        w = m.reshape(m.shape + (1,) * (x.dim() - 2))
        mean = (x * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)
        return (dist(x, mean.expand_as(x)) * m).sum(1)
    raise ConfigError(f"unknown consistency graph {graph!r}; choose full or star")


def to_target_term(
    x: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    dist: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
) -> torch.Tensor:
    """Σ over present views of dist(x_i, target_i) → ``[F]`` (``x``, ``target`` ``[F, V, ...]``)."""
    return (dist(x, target) * mask.to(x.dtype)).sum(1)


def view_losses(
    q: BodyQuantities,
    q0: BodyQuantities,
    *,
    view_mask: torch.Tensor,
    orient_mask: torch.Tensor,
    K: torch.Tensor,
    groups: list[tuple[str, str, torch.Tensor, torch.Tensor]],
    kp_scale: torch.Tensor,
    config: TTAConfig,
    calibrated: bool,
) -> torch.Tensor:
    """The per-view objective L_2d + L_con + L_reg, per term: ``[F, len(VIEW_TERMS)]`` (λ applied).

    ``q`` the current per-view bodies ``[F, V, ...]``, ``q0`` the step-0 predictions (constants);
    ``groups``: (layout, "kp"|"ana", uv ``[F, V, K, 2]``, kept-observation weight ``[F, V, K]``).
    ``orient_mask`` ``[F, V]``: views whose world orientation is known (calibrated mode).
    """
    w: LossWeights = config.weights
    F = view_mask.shape[0]
    zero = torch.zeros(F, dtype=q.shape.dtype, device=q.shape.device)
    terms = dict.fromkeys(VIEW_TERMS, zero)
    for layout, term, uv, weight in groups:
        on = config.use_keypoints if term == "kp" else config.use_anatomical
        if not on:
            continue
        lam = w.kp if term == "kp" else w.ana
        terms[term] = terms[term] + lam * reprojection_term(q.keypoints[layout], K, uv, weight, kp_scale)
    if config.use_consistency:
        if calibrated and q.orient_world is not None:
            terms["con_orient"] = w.con_orient * pairwise_term(
                q.orient_world, orient_mask, orient_dist, config.graph
            )
        terms["con_pose"] = w.con_pose * pairwise_term(q.pose, view_mask, pose_dist, config.graph)
        terms["con_betas"] = w.con_betas * pairwise_term(q.shape, view_mask, shape_dist, config.graph)
        if q.verts is not None:
            terms["con_vertice"] = w.con_vertice * pairwise_term(
                q.verts, view_mask, vertex_dist, config.graph
            )
    if config.use_regulariser:
        terms["reg_orient"] = w.reg_orient * to_target_term(q.orient, q0.orient, view_mask, orient_dist)
        terms["reg_pose"] = w.reg_pose * to_target_term(q.pose, q0.pose, view_mask, pose_dist)
        terms["reg_betas"] = w.reg_betas * to_target_term(q.shape, q0.shape, view_mask, shape_dist)
        if q.verts is not None:
            terms["reg_vertice"] = w.reg_vertice * to_target_term(q.verts, q0.verts, view_mask, vertex_dist)
    return torch.stack([terms[k] for k in VIEW_TERMS], dim=-1)


def world_reprojection_term(
    keypoints_world: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    K: torch.Tensor,
    uv: torch.Tensor,
    weight: torch.Tensor,
    scale: torch.Tensor,
) -> torch.Tensor:
    """One body's world points seen by every calibrated camera: Σ_views mean_points ‖Π(R X + t) − û‖₂ / scale.

    ``keypoints_world`` ``[F, K, 3]`` metres; ``R`` ``[F, V, 3, 3]``, ``t`` ``[F, V, 3]`` world→camera;
    ``K``, ``uv``, ``weight``, ``scale`` as in ``reprojection_term`` (``weight`` 0 for views without
    extrinsics) → ``[F]``.
    """
    cam = torch.einsum("fvij,fkj->fvki", R, keypoints_world) + t[:, :, None, :]
    return reprojection_term(cam, K, uv, weight, scale)


def virtual_losses(
    virtual: BodyQuantities,
    views: BodyQuantities,
    *,
    view_mask: torch.Tensor,
    orient_mask: torch.Tensor,
    config: TTAConfig,
    calibrated: bool,
    world_groups: Sequence[tuple[str, str, torch.Tensor, torch.Tensor]] = (),
    cameras: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    kp_scale: torch.Tensor | None = None,
    tie: torch.Tensor | None = None,
    temporal: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_virtual_con (+ our calibrated L_virtual_2d): the virtual view against each present view j
    → ``[F, len(VIRTUAL_TERMS)]`` (λ applied).

    ``virtual``: orient ``[F, 3, 3]`` world (calibrated) or ``[F, V, 3, 3]`` per view
    (calibration-free), pose ``[F, J, 3, 3]``, shape ``[F, S]``, verts ``[F, n, 3]``, and in
    calibrated runs with ``weights.virtual_2d`` > 0 ``keypoints`` layout → ``[F, K, 3]`` world metres;
    ``views``: per-view quantities ``[F, V, ...]``, detached here so no gradient reaches them.
    ``world_groups`` (layout, term, uv ``[F, V, K, 2]``, weight ``[F, V, K]`` zero on views without
    extrinsics), ``cameras`` (R, t world→camera, K_cam) and ``kp_scale`` ``[F, V]`` px feed L_virtual_2d.
    ``tie`` ``[F]``: a factor on the consistency terms (``TTAConfig.virtual_con_triangulated``; None: 1).
    ``temporal`` ``[F]``: the temporal term, unweighted (``tta/temporal.py``; None: 0).
    """
    w = config.weights
    views = views.detached()
    m = view_mask
    if calibrated:
        target = views.orient_world
        orient = to_target_term(virtual.orient[:, None].expand_as(target), target, orient_mask, orient_dist)
    else:
        orient = to_target_term(virtual.orient, views.orient, m, orient_dist)
    pose = to_target_term(virtual.pose[:, None].expand_as(views.pose), views.pose, m, pose_dist)
    shape = to_target_term(virtual.shape[:, None].expand_as(views.shape), views.shape, m, shape_dist)
    if virtual.verts is not None and views.verts is not None:
        verts = to_target_term(virtual.verts[:, None].expand_as(views.verts), views.verts, m, vertex_dist)
    else:
        verts = torch.zeros_like(pose)
    reproj = torch.zeros_like(pose)
    if calibrated and w.virtual_2d > 0 and cameras is not None and virtual.keypoints:
        R, t, K = cameras
        for layout, term, uv, weight in world_groups:
            if config.use_keypoints if term == "kp" else config.use_anatomical:
                reproj = reproj + world_reprojection_term(
                    virtual.keypoints[layout], R, t, K, uv, weight, kp_scale
                )
    if tie is None:
        tie = torch.ones_like(pose)
    return torch.stack(
        [
            tie * w.virtual_orient * orient,
            tie * w.virtual_pose * pose,
            tie * w.virtual_betas * shape,
            tie * w.virtual_vertice * verts,
            w.virtual_2d * reproj,
            torch.zeros_like(pose) if temporal is None else w.temporal * temporal,
        ],
        dim=-1,
    )
