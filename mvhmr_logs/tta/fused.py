"""The fused body in its output frame after TTA: orientation, the translation solve, joints, mesh and
the per-view reprojection errors.

Calibrated runs place the fused body in the world so that its keypoints reproject onto every
calibrated camera's observations; calibration-free runs solve its position in every view's own
frame (for the per-view errors) and keep the reference view's (``reference_views``) as the output.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import InputError
from mvhmr_logs.geometry.rotations import sixd_to_rotmat
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.losses import BodyQuantities, project
from mvhmr_logs.tta.problem import TTAProblem
from mvhmr_logs.tta.translation import normal_equations, rays_from_pixels, solve_translation

OUTPUT_LAYOUT = "coco17"


class _Placed(NamedTuple):
    """The fused body at zero translation against the observations: its points ``P`` ``[F, K, 3]``
    (every group's, ``TTAProblem.observations``), their observations ``uv`` ``[F, V, K, 2]`` px and
    weights ``w`` ``[F, V, K]``, its root joint ``root0`` ``[F, 3]``."""

    P: torch.Tensor
    uv: torch.Tensor
    w: torch.Tensor
    root0: torch.Tensor


def reference_views(batch: TTABatch, reference_camera: str | None) -> torch.Tensor:
    """Per frame the view slot of the reference camera: ``reference_camera`` where present, else the
    first present slot in ``view_names`` order (never depends on extrinsics) → ``[F]`` int64."""
    mask = batch.view_mask
    order = torch.arange(batch.num_views, device=mask.device)
    first = torch.where(mask, order, torch.full_like(order, batch.num_views)).min(1).values
    if reference_camera is None:
        return first
    if reference_camera not in batch.view_names:
        raise InputError(f"reference camera {reference_camera!r} is not among the views {batch.view_names}")
    r = batch.view_names.index(reference_camera)
    return torch.where(mask[:, r], torch.full_like(first, r), first)


def joint_names(body_model: BodyModel) -> tuple[str, ...]:
    """The names of ``joints3d``: ``OUTPUT_LAYOUT``'s keypoints, the root joint, the posed joints."""
    from mvhmr_logs.body.keypoints import get_layout  # noqa: PLC0415

    root = getattr(body_model, "root_joint_name", "root")
    return tuple(get_layout(OUTPUT_LAYOUT).names) + (root,) + tuple(body_model.body_pose_joint_names)


def fuse(
    prob: TTAProblem,
    qT: BodyQuantities,
    orient6: torch.Tensor,
    pose6: torch.Tensor,
    shape: torch.Tensor,
    reference_camera: str | None,
    root: torch.Tensor | None = None,
    keep_root: bool = False,
) -> dict:
    """The fused body in its output frame: orientation, translation solve, joints, mesh, reprojection.

    ``root`` ``[F, 3]`` world metres: the optimised root position of L_virtual_2d, the starting
    point of the (calibrated) translation solve; else the views' robust root position is. With
    ``keep_root`` (and ``root``) the body is put at ``root`` as it is, not solved again."""
    batch, body = prob.batch, prob.body
    F = batch.num_frames
    pose = sixd_to_rotmat(pose6)
    layouts = tuple(dict.fromkeys([OUTPUT_LAYOUT, *prob.all_layouts]))
    if prob.calibrated:
        orient = sixd_to_rotmat(orient6)  # [F, 3, 3] body→world
        names = ["world"] * F
    else:
        ref = reference_views(batch, reference_camera)
        orient_views = sixd_to_rotmat(orient6)  # [F, V, 3, 3]
        orient = orient_views[torch.arange(F, device=shape.device), ref]
        names = [batch.view_names[int(i)] for i in ref.cpu()]
    zero = torch.zeros(F, 3, dtype=shape.dtype, device=shape.device)
    placed = body(orient, pose, shape, zero, rotation="rotmat", layouts=layouts, vertex_ids=())
    root0 = placed.joints[:, 0]

    uv, w, P = prob.observations(dict(placed.keypoints))
    at_zero = _Placed(P, uv, w, root0)
    if prob.calibrated:
        transl, solved, err = _place_in_world(prob, qT, at_zero, root, keep_root and root is not None)
        system = None
    else:
        transl, solved, err, system = _place_in_reference_view(prob, qT, at_zero, orient_views, orient, ref)
    final = body(orient, pose, shape, transl, rotation="rotmat", layouts=(OUTPUT_LAYOUT,), vertex_ids=None)
    joints3d = torch.cat([final.keypoints[OUTPUT_LAYOUT], final.joints], dim=1)
    return {
        "frame_of_reference": names,
        "global_orient": orient,
        "body_pose": pose,
        "shape": shape,
        "transl": transl,
        "joints3d": joints3d,
        "joint_names": joint_names(body),
        "vertices": final.vertices,
        "reprojection_error_px": err,
        "translation_solved": solved,
        "reference_system": system,
    }


def _place_in_world(
    prob: TTAProblem, qT: BodyQuantities, at_zero: _Placed, root: torch.Tensor | None, keep_root: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Calibrated: the world translation ``[F, 3]`` of the body ``at_zero``, whether it was solved
    ``[F]`` (or, ``keep_root``, put at ``root``), and the calibrated views' pixel errors ``[F, V]``."""
    batch = prob.batch
    P, uv, w, root0 = at_zero
    R, tc, Kc = batch.R_world_to_cam, batch.t_world_to_cam, batch.K_cam
    prior_root = prob.world_roots(qT) if root is None else root
    if keep_root:
        transl, solved = prior_root - root0, torch.ones_like(root0[:, 0], dtype=torch.bool)
    else:
        transl, solved = prob.world_translation(P, uv, w, prior_root - root0)
    wm = w * prob.orient_mask[..., None].to(w.dtype)
    X = P + transl[:, None]
    cam_pts = (R[:, :, None] @ X[:, None, :, :, None])[..., 0] + tc[:, :, None]  # [F, V, K, 3]
    return transl, solved, _pixel_error(cam_pts, Kc, uv, wm)


def _place_in_reference_view(
    prob: TTAProblem,
    qT: BodyQuantities,
    at_zero: _Placed,
    orient_views: torch.Tensor,
    orient: torch.Tensor,
    ref: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """Calibration-free: the fused body ``at_zero`` (in the reference view's orientation ``orient``)
    solved in every view's own frame (``orient_views``; for the per-view errors ``[F, V]``), the
    reference view's ``ref`` ``[F]`` kept as the translation ``[F, 3]``; and that view's least-squares
    system of the root position at its solution (``TTAResult.reference_system``), where a temporal
    smoothing of the position starts (tta/sequence.py)."""
    batch = prob.batch
    P, uv, w, root0 = at_zero
    F, V, Kn = batch.num_frames, batch.num_views, P.shape[1]
    ar = torch.arange(F, device=P.device)
    Kv = batch.K_view
    eye = torch.eye(3, dtype=P.dtype, device=P.device)
    rel = orient_views @ orient.transpose(-1, -2)[:, None]  # rotates the reference body into view i
    P_views = (rel[:, :, None] @ (P - root0[:, None])[:, None, ..., None])[..., 0]  # [F, V, K, 3] root-rel.
    prior = qT.root - 0.0
    t_views, ok = solve_translation(
        P_views.reshape(F * V, Kn, 3),
        eye.expand(F * V, Kn, 3, 3),
        torch.zeros(F * V, Kn, 3, dtype=P.dtype, device=P.device),
        rays_from_pixels(uv, Kv).reshape(F * V, Kn, 2),
        w.reshape(F * V, Kn),
        prior.reshape(F * V, 3),
    )
    t_views, ok = t_views.reshape(F, V, 3), ok.reshape(F, V)
    cam_pts = P_views + t_views[:, :, None]
    err = _pixel_error(cam_pts, Kv, uv, w)
    H, g = normal_equations(
        P_views[ar, ref], eye.expand(F, Kn, 3, 3), torch.zeros(F, Kn, 3, dtype=P.dtype, device=P.device),
        rays_from_pixels(uv, Kv)[ar, ref], w[ar, ref], t_views[ar, ref],
    )
    system = {"H": H, "g": g, "root": t_views[ar, ref]}
    return t_views[ar, ref] - root0, ok[ar, ref], err, system


def _pixel_error(cam_pts: torch.Tensor, K: torch.Tensor, uv: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Mean pixel distance ``[F, V]`` of projected ``cam_pts`` ``[F, V, K, 3]`` to ``uv`` where ``w`` > 0."""
    err = torch.linalg.vector_norm(project(cam_pts, K) - uv, dim=-1)
    den = w.sum(-1)
    return torch.where(den > 0, (err * w).sum(-1) / den.clamp_min(1.0), torch.full_like(den, float("nan")))
