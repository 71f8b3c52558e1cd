"""The alternating test-time optimiser (paper Sec. 3.3/3.5, supplementary Sec. 2).

Per step ``t``: the per-view optimisable state Θ_i is updated with
L_2d + L_con + L_reg, then the virtual view Θ_0 with L_virtual_con against the
just-updated views. Both use Adam (a per-element update, so frames in a batch
never couple), a linear learning-rate warm-up over ``warmup_steps`` and
gradient-norm clipping at ``clip_grad_norm`` computed **per frame** (the norm
of all of one frame's gradients in that group, as ``clip_grad_norm_`` would on
a single-frame run).

The alternation costs no extra body evaluations: the per-view bodies at the
start of step ``t + 1`` are exactly those "after the per-view update of step
``t``" that the virtual update of step ``t`` needs, so iteration ``k`` of the
loop evaluates the views once, takes the virtual half-step of step ``k − 1``
against them (detached) and the per-view half-step of step ``k``; the two
objectives share no variables, so one backward gives both gradients.

Loss traces are written into a device tensor ``[F, steps, terms]`` and copied
to the host once at the end; nothing in the loop synchronises with the host.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.geometry.projection import projection_matrix
from mvhmr_logs.geometry.rotations import sixd_to_rotmat
from mvhmr_logs.geometry.triangulation import reject_inconsistent_views
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.init import INIT_STRATEGIES, init_virtual
from mvhmr_logs.tta.losses import (
    GRAPHS,
    TERM_NAMES,
    VIEW_TERMS,
    VIRTUAL_TERMS,
    BodyQuantities,
    project,
    view_losses,
    virtual_losses,
)
from mvhmr_logs.tta.output import TTAResult
from mvhmr_logs.tta.translation import rays_from_pixels, robust_combination, solve_translation
from mvhmr_logs.tta.vertices import consistency_vertex_ids

MODES = ("calibrated", "calibration-free")
VIRTUAL_COMPONENTS = ("pose", "pose+orient", "pose+orient+shape")
OUTPUT_LAYOUT = "coco17"


def clip_per_frame(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale each frame's gradients (dim 0 of every tensor) so their joint L2 norm is ≤ ``max_norm``.

    Same rule as ``torch.nn.utils.clip_grad_norm_`` (coefficient ``max_norm / (norm + 1e-6)``,
    capped at 1) applied to every frame separately. Returns the per-frame norms ``[F]`` before clipping.
    """
    grads = [p.grad for p in params if p.grad is not None]
    F = grads[0].shape[0]
    # Accumulated in float64: the reduction order of a row may depend on the batch size, and
    # one ulp in the coefficient, amplified over 200 Adam steps, would break batch == per-frame.
    sq = torch.zeros(F, dtype=torch.float64, device=grads[0].device)
    for g in grads:
        sq = sq + g.reshape(F, -1).double().pow(2).sum(1)
    norm = sq.sqrt()
    coef = (max_norm / (norm + 1e-6)).clamp(max=1.0).to(grads[0].dtype)
    for g in grads:
        g.mul_(coef.reshape((F,) + (1,) * (g.dim() - 1)))
    return norm.to(grads[0].dtype)


def warmup_factor(step: int, warmup_steps: int) -> float:
    """Linear warm-up: ``(step + 1) / warmup_steps`` for the first ``warmup_steps`` steps, then 1."""
    if warmup_steps <= 0:
        return 1.0
    return min(1.0, (step + 1) / warmup_steps)


def _check_config(config: TTAConfig, mode: str) -> None:
    if mode not in MODES:
        raise ConfigError(f"unknown TTA mode {mode!r}; choose calibrated or calibration-free")
    if config.graph not in GRAPHS:
        raise ConfigError(f"unknown consistency graph {config.graph!r}; choose full or star")
    if config.init_strategy not in INIT_STRATEGIES:
        raise ConfigError(
            f"unknown init strategy {config.init_strategy!r}; choose {', '.join(INIT_STRATEGIES)}"
        )
    if config.virtual_components not in VIRTUAL_COMPONENTS:
        raise ConfigError(
            f"unknown virtual components {config.virtual_components!r}; "
            f"choose {', '.join(VIRTUAL_COMPONENTS)}"
        )
    if config.view_outlier < 0:
        raise ConfigError(f"TTA view_outlier must be ≥ 0 (box sides; 0 = off), got {config.view_outlier}")
    if config.steps < 0:
        raise ConfigError(f"TTA steps must be ≥ 0, got {config.steps}")


class _Problem:
    """The fixed parts of one TTA run: masks, observations, the evaluation of bodies."""

    def __init__(
        self, backbone: Backbone, body_model: BodyModel, batch: TTABatch, config: TTAConfig, calibrated: bool
    ):
        self.backbone, self.body, self.batch, self.config, self.calibrated = (
            backbone,
            body_model,
            batch,
            config,
            calibrated,
        )
        self.mask = batch.view_mask
        self.orient_mask = batch.view_mask & batch.has_extrinsics if calibrated else batch.view_mask
        thr = config.confidence_threshold
        self.groups = [
            (g.layout, g.term, g.uv, ((g.conf > thr) & self.mask[..., None]).to(g.uv.dtype))
            for g in batch.groups
        ]
        if calibrated and config.view_outlier > 0:
            self.groups = self._without_inconsistent_views(self.groups, config.view_outlier)
        self.loss_layouts = [
            layout
            for layout, term, _, _ in self.groups
            if (config.use_keypoints if term == "kp" else config.use_anatomical)
        ]
        self.all_layouts = [layout for layout, _, _, _ in self.groups]
        # Our calibrated L_virtual_2d: the virtual body, placed in the world at ``v_root``, seen by
        # every camera with extrinsics.
        self.virtual_2d = (
            calibrated
            and config.weights.virtual_2d > 0
            and config.use_virtual_view
            and config.init_strategy != "none"
        )
        has_ext = self.orient_mask[..., None].to(batch.kp_scale.dtype)
        # L_virtual_2d's per-view scales (px), set by scale_world_terms once the subject is placed; the
        # box sides stay where a view has no extrinsics (its weights are zero there).
        self.world_scale = batch.kp_scale
        self.world_groups = [
            (layout, term, uv, w * has_ext)
            for layout, term, uv, w in self.groups
            if layout in self.loss_layouts
        ]
        # The factor on the virtual view's consistency terms per frame [F]: config.virtual_con_triangulated
        # where L_virtual_2d sees the subject in two calibrated cameras or more, else the paper's 1.
        seen = torch.zeros_like(self.mask)
        for _, _, _, w in self.world_groups:
            seen = seen | (w > 0).any(-1)
        triangulated = (seen.sum(1) >= 2) & self.virtual_2d
        self.virtual_tie = torch.where(
            triangulated, torch.full_like(batch.kp_scale[:, 0], config.virtual_con_triangulated), 1.0
        )
        needs_verts = config.use_consistency or config.use_regulariser or config.use_virtual_view
        if not needs_verts:
            self.vertex_ids: torch.Tensor | None | tuple = ()
        elif config.vertex_subset and config.vertex_subset > 0:
            self.vertex_ids = consistency_vertex_ids(body_model, config.vertex_subset).to(
                batch.view_mask.device
            )
        else:
            self.vertex_ids = None

    def _without_inconsistent_views(
        self, groups: list[tuple[str, str, torch.Tensor, torch.Tensor]], max_residual: float
    ) -> list[tuple[str, str, torch.Tensor, torch.Tensor]]:
        """``groups`` with each point's calibrated views that disagree with the others' triangulation
        by more than ``max_residual`` box sides dropped (``reject_inconsistent_views``)."""
        b = self.batch
        P = projection_matrix(b.K_cam, b.R_world_to_cam, b.t_world_to_cam)
        calibrated = self.orient_mask[..., None].to(b.kp_scale.dtype)
        limit = (max_residual * b.kp_scale)[..., None].to(torch.float64)
        out = []
        for layout, term, uv, w in groups:
            kept = reject_inconsistent_views(P, uv, w * calibrated, limit)
            out.append((layout, term, uv, torch.where(calibrated > 0, kept.to(w.dtype), w)))
        return out

    def views(self, state: dict[str, torch.Tensor], layouts: Sequence[str] | None = None) -> BodyQuantities:
        """Decode and pose every view ``[F, V, ...]``: camera-frame keypoints, body-frame vertices."""
        dec = self.backbone.decode(state)
        out = self.body(
            dec.global_orient,
            dec.body_pose,
            dec.shape,
            dec.transl,
            rotation="rotmat",
            layouts=tuple(self.loss_layouts if layouts is None else layouts),
            vertex_ids=self.vertex_ids,
        )
        verts = None
        if out.vertices is not None:
            # R^T (v − root): root-relative, body frame (row-vector form).
            verts = (out.vertices - out.joints[..., :1, :]) @ dec.global_orient
        orient_world = (
            self.batch.R_world_to_cam.transpose(-1, -2) @ dec.global_orient if self.calibrated else None
        )
        return BodyQuantities(
            orient=dec.global_orient,
            orient_world=orient_world,
            pose=dec.body_pose,
            shape=dec.shape,
            verts=verts,
            keypoints=dict(out.keypoints),
            transl=dec.transl,
            root=out.joints[..., 0, :],
        )

    def virtual(
        self,
        orient6: torch.Tensor,
        pose6: torch.Tensor,
        shape: torch.Tensor,
        root: torch.Tensor | None = None,
    ) -> BodyQuantities:
        """The virtual view's body-frame vertices (identity orientation, zero translation) and, for
        L_virtual_2d, its keypoints in the world with the root joint at ``root`` ``[F, 3]`` metres."""
        pose = sixd_to_rotmat(pose6)
        orient = sixd_to_rotmat(orient6)
        F = pose.shape[0]
        verts = None
        keypoints: dict[str, torch.Tensor] = {}
        with_kp = self.virtual_2d and root is not None
        if self.vertex_ids != () or with_kp:
            eye = torch.eye(3, dtype=pose.dtype, device=pose.device).expand(F, 3, 3)
            out = self.body(
                eye,
                pose,
                shape,
                None,
                rotation="rotmat",
                layouts=tuple(self.loss_layouts) if with_kp else (),
                vertex_ids=self.vertex_ids,
            )
            root_body = out.joints[:, :1, :]
            if out.vertices is not None:
                verts = out.vertices - root_body
            if with_kp:
                keypoints = {
                    name: (kp - root_body) @ orient.transpose(-1, -2) + root[:, None]
                    for name, kp in out.keypoints.items()
                }
        return BodyQuantities(
            orient=orient,
            orient_world=orient if self.calibrated else None,
            pose=pose,
            shape=shape,
            verts=verts,
            keypoints=keypoints,
        )

    def view_terms(self, q: BodyQuantities, q0: BodyQuantities) -> torch.Tensor:
        groups = [g for g in self.groups if g[0] in self.loss_layouts]
        return view_losses(
            q,
            q0,
            view_mask=self.mask,
            orient_mask=self.orient_mask,
            K=self.batch.K_view,
            groups=groups,
            kp_scale=self.batch.kp_scale,
            config=self.config,
            calibrated=self.calibrated,
        )

    def scale_world_terms(self, root: torch.Tensor) -> None:
        """L_virtual_2d's per-view scales ``[F, V]`` px for a subject whose root is at ``root`` ``[F, 3]``
        (world metres): each camera's pixels per metre at the subject (focal length over depth) times
        the subject's size in metres (the calibrated views' mean box side over their pixels per
        metre). A residual then counts by the distance it means at the body, in fractions of the
        body's size (the per-view 2D terms' crop units, so ``virtual_2d`` and ``kp`` stay comparable),
        whatever each camera's distance and resolution, as in the triangulation
        (``geometry/triangulation.py``): a detector's errors grow with the person's size in the image.

        Why not every camera's pixel alike: on the shared recording a pixel least-squares triangulation
        predicts held-out cameras worse than the metre one (mean 11.02 against 10.91 px); for the tracks
        the two weightings are within the run-to-run noise (tools/heldout_camera.py).
        """
        b = self.batch
        depth = (b.R_world_to_cam @ root[:, None, :, None])[..., 0][..., 2] + b.t_world_to_cam[..., 2]
        px_per_m = b.K_cam[..., 0, 0] / depth.clamp_min(0.1)
        ext = self.orient_mask.to(px_per_m.dtype)
        size_m = (b.kp_scale / px_per_m * ext).sum(1, keepdim=True) / ext.sum(1, keepdim=True).clamp_min(1.0)
        self.world_scale = torch.where(self.orient_mask, px_per_m * size_m, self.world_scale)

    def virtual_terms(self, qv: BodyQuantities, q: BodyQuantities) -> torch.Tensor:
        return virtual_losses(
            qv,
            q,
            view_mask=self.mask,
            orient_mask=self.orient_mask,
            config=self.config,
            calibrated=self.calibrated,
            world_groups=self.world_groups,
            cameras=(self.batch.R_world_to_cam, self.batch.t_world_to_cam, self.batch.K_cam),
            kp_scale=self.world_scale,
            tie=self.virtual_tie,
        )

    def observations(self, keypoints: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """Every group's observations against one body's points per frame: uv ``[F, V, K, 2]``,
        weight ``[F, V, K]``, points ``[F, K, 3]`` (``keypoints`` layout → ``[F, K_layout, 3]``)."""
        F, V = self.batch.num_frames, self.batch.num_views
        obs = [(uv, w, keypoints[layout]) for layout, _, uv, w in self.groups]
        dev, dt = self.batch.kp_scale.device, self.batch.kp_scale.dtype
        if not obs:
            return (
                torch.zeros(F, V, 0, 2, device=dev, dtype=dt),
                torch.zeros(F, V, 0, device=dev, dtype=dt),
                torch.zeros(F, 0, 3, device=dev, dtype=dt),
            )
        return (
            torch.cat([o[0] for o in obs], dim=2),
            torch.cat([o[1] for o in obs], dim=2),
            torch.cat([o[2] for o in obs], dim=1),
        )

    def world_translation(
        self, points: torch.Tensor, uv: torch.Tensor, w: torch.Tensor, t_prior: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The world translation ``[F, 3]`` that puts ``points`` ``[F, K, 3]`` (world frame, zero
        translation) onto the observations of every camera with extrinsics, and whether it was solved."""
        batch = self.batch
        F, V, Kn = batch.num_frames, batch.num_views, points.shape[1]
        R, tc, Kc = batch.R_world_to_cam, batch.t_world_to_cam, batch.K_cam
        wm = w * self.orient_mask[..., None].to(w.dtype)
        return solve_translation(
            points[:, None].expand(F, V, Kn, 3).reshape(F, V * Kn, 3),
            R[:, :, None].expand(F, V, Kn, 3, 3).reshape(F, V * Kn, 3, 3),
            tc[:, :, None].expand(F, V, Kn, 3).reshape(F, V * Kn, 3),
            rays_from_pixels(uv, Kc).reshape(F, V * Kn, 2),
            wm.reshape(F, V * Kn),
            t_prior,
        )

    def world_roots(self, q: BodyQuantities) -> torch.Tensor:
        """Robust combination ``[F, 3]`` of the views' root joints moved to the world (calibrated)."""
        R, tc = self.batch.R_world_to_cam, self.batch.t_world_to_cam
        roots_world = (R.transpose(-1, -2) @ (q.root - tc)[..., None])[..., 0]
        return robust_combination(roots_world, self.orient_mask)

    def placed_root(
        self, orient6: torch.Tensor, pose6: torch.Tensor, shape: torch.Tensor, q: BodyQuantities
    ) -> torch.Tensor:
        """World position ``[F, 3]`` of the root joint of the virtual body (calibrated) placed by
        ``world_translation``; the starting point of L_virtual_2d's ``root``."""
        orient, pose = sixd_to_rotmat(orient6), sixd_to_rotmat(pose6)
        zero = torch.zeros(orient.shape[0], 3, dtype=shape.dtype, device=shape.device)
        placed = self.body(
            orient, pose, shape, zero, rotation="rotmat", layouts=tuple(self.all_layouts), vertex_ids=()
        )
        uv, w, P = self.observations(dict(placed.keypoints))
        root0 = placed.joints[:, 0]
        transl, _ = self.world_translation(P, uv, w, self.world_roots(q) - root0)
        return root0 + transl

    def reprojection_px(self, keypoints_cam: dict[str, torch.Tensor], K: torch.Tensor) -> torch.Tensor:
        """Mean pixel error ``[F, V]`` over kept observations of every group (NaN where none)."""
        num = torch.zeros_like(self.batch.kp_scale)
        den = torch.zeros_like(self.batch.kp_scale)
        for layout, _, uv, w in self.groups:
            err = torch.linalg.vector_norm(project(keypoints_cam[layout], K) - uv, dim=-1)
            num = num + (err * w).sum(-1)
            den = den + w.sum(-1)
        return torch.where(den > 0, num / den.clamp_min(1.0), torch.full_like(num, float("nan")))


def _reference_views(batch: TTABatch, reference_camera: str | None) -> torch.Tensor:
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


def run_tta(
    backbone: Backbone,
    body_model: BodyModel,
    batch: TTABatch,
    config: TTAConfig | None = None,
    mode: str = "calibrated",
    device: torch.device | str = "cpu",
    reference_camera: str | None = None,
) -> TTAResult:
    """Multi-view test-time adaptation of ``F`` frames at once → the fused body per frame.

    ``mode``: ``"calibrated"`` (world frame; needs extrinsics on at least one present view per
    frame) or ``"calibration-free"`` (extrinsics never read; the output is in the frame of
    ``reference_camera``, default the first present view in ``batch.view_names`` order).
    Every frame is optimised independently: a batch gives the result of per-frame runs.
    """
    config = config or TTAConfig()
    _check_config(config, mode)
    calibrated = mode == "calibrated"
    body_model = body_model.to(device)
    batch = batch.to(device)
    if config.views is not None:
        unknown = set(config.views) - set(batch.view_names)
        if unknown:
            raise ConfigError(
                f"TTA views {sorted(unknown)} are not among the batch's views {batch.view_names}"
            )
        batch = batch.drop_views([n for n in batch.view_names if n not in set(config.views)])
    if not bool(batch.view_mask.any(1).all()):
        f = int((~batch.view_mask.any(1)).nonzero()[0, 0])
        raise InputError(f"frame {int(batch.frame_indices[f])}: no view left for TTA")
    if not calibrated:
        # Calibration-free: nothing downstream may read the extrinsics.
        batch.R_world_to_cam = torch.eye(3, device=device).expand_as(batch.R_world_to_cam).contiguous()
        batch.t_world_to_cam = torch.zeros_like(batch.t_world_to_cam)
        batch.has_extrinsics = torch.zeros_like(batch.has_extrinsics)
    prob = _Problem(backbone, body_model, batch, config, calibrated)
    if calibrated and not bool(prob.orient_mask.any(1).all()):
        f = int((~prob.orient_mask.any(1)).nonzero()[0, 0])
        raise InputError(
            f"frame {int(batch.frame_indices[f])}: calibrated TTA needs extrinsics for at least one view "
            "(use calibration-free mode)"
        )
    F, T = batch.num_frames, config.steps

    state0 = {k: v.detach().clone() for k, v in batch.state.items()}
    trainable = backbone.trainable_state(state0)
    params = {k: v.clone().requires_grad_(True) for k, v in trainable.items()}
    const = {k: v for k, v in state0.items() if k not in trainable}
    with torch.no_grad():
        q0 = prob.views(state0, prob.all_layouts)
    init_err = prob.reprojection_px(q0.keypoints, batch.K_view)

    use_virtual = config.use_virtual_view and config.init_strategy != "none"
    vinit = init_virtual(
        q0.orient,
        q0.pose,
        q0.shape,
        prob.mask,
        batch.R_world_to_cam,
        prob.orient_mask,
        "averaged" if config.init_strategy == "none" else config.init_strategy,
        calibrated,
    )
    comps = config.virtual_components.split("+")
    v_orient = vinit.orient_6d.clone().requires_grad_(use_virtual and "orient" in comps)
    v_pose = vinit.pose_6d.clone().requires_grad_(use_virtual and "pose" in comps)
    v_shape = vinit.shape.clone().requires_grad_(use_virtual and "shape" in comps)
    v_root = None
    if prob.virtual_2d:
        with torch.no_grad():
            v_root = prob.placed_root(v_orient, v_pose, v_shape, q0)
        prob.scale_world_terms(v_root)
        v_root.requires_grad_(T > 0)
    v_params = [p for p in (v_orient, v_pose, v_shape, v_root) if p is not None and p.requires_grad]

    view_params = list(params.values())
    opt = torch.optim.Adam(view_params, lr=config.lr) if view_params and T > 0 else None
    opt_v = torch.optim.Adam(v_params, lr=config.lr_virtual) if v_params and T > 0 else None
    n_view = len(VIEW_TERMS)
    traces = torch.zeros(F, T, len(TERM_NAMES), device=device)
    clip = config.clip_grad_norm

    q = q0
    lv = None
    for it in range(T + 1):
        last = it == T
        with torch.set_grad_enabled(not last):
            q = prob.views({**const, **params})
            lv = prob.view_terms(q, q0)
        loss = lv.sum() if not last else None
        if not last:
            traces[:, it, :n_view] = lv.detach()
        if opt_v is not None and it >= 1:
            lvi = prob.virtual_terms(prob.virtual(v_orient, v_pose, v_shape, v_root), q)
            traces[:, it - 1, n_view:] = lvi.detach()
            loss = lvi.sum() if loss is None else loss + lvi.sum()
        if loss is None:
            break
        if opt is not None and not last:
            opt.zero_grad(set_to_none=False)
        if opt_v is not None:
            opt_v.zero_grad(set_to_none=False)
        if loss.requires_grad:
            loss.backward()
        if opt is not None and not last:
            if clip is not None:
                clip_per_frame(view_params, clip)
            for g in opt.param_groups:
                g["lr"] = config.lr * warmup_factor(it, config.warmup_steps)
            opt.step()
        if opt_v is not None and it >= 1:
            if clip is not None:
                clip_per_frame(v_params, clip)
            for g in opt_v.param_groups:
                g["lr"] = config.lr_virtual * warmup_factor(it - 1, config.warmup_steps)
            opt_v.step()

    with torch.no_grad():
        state_T = {**const, **{k: v.detach() for k, v in params.items()}}
        qT = prob.views(state_T, prob.all_layouts)
        lv_T = prob.view_terms(qT, q0)
        if use_virtual:
            lvi_T = prob.virtual_terms(prob.virtual(v_orient, v_pose, v_shape, v_root), qT)
            orient6, pose6, shape = v_orient.detach(), v_pose.detach(), v_shape.detach()
        else:
            lvi_T = torch.zeros(F, len(VIRTUAL_TERMS), device=device)
            fused = init_virtual(
                qT.orient,
                qT.pose,
                qT.shape,
                prob.mask,
                batch.R_world_to_cam,
                prob.orient_mask,
                "averaged",
                calibrated,
            )
            orient6, pose6, shape = fused.orient_6d, fused.pose_6d, fused.shape
        loss_final = lv_T.sum(-1) + lvi_T.sum(-1)
        views_err = prob.reprojection_px(qT.keypoints, batch.K_view)
        out = _finalise(
            prob, qT, orient6, pose6, shape, reference_camera, None if v_root is None else v_root.detach()
        )

    frame_names = out.pop("frame_of_reference")
    host = {k: v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v for k, v in out.items()}
    return TTAResult(
        mode=mode,
        frame_indices=batch.frame_indices.cpu().numpy(),
        view_names=batch.view_names,
        view_mask=batch.view_mask.cpu().numpy(),
        frame_of_reference=frame_names,
        global_orient=host["global_orient"],
        body_pose=host["body_pose"],
        shape=host["shape"],
        transl=host["transl"],
        joints3d=host["joints3d"],
        joint_names=host["joint_names"],
        vertices=host["vertices"].astype(np.float32),
        faces=body_model.faces.detach().cpu().numpy(),
        views_global_orient=qT.orient.cpu().numpy(),
        views_body_pose=qT.pose.cpu().numpy(),
        views_shape=qT.shape.cpu().numpy(),
        views_transl=qT.transl.cpu().numpy(),
        reprojection_error_px=host["reprojection_error_px"],
        views_reprojection_error_px=views_err.cpu().numpy(),
        init_reprojection_error_px=init_err.cpu().numpy(),
        loss_final=loss_final.cpu().numpy(),
        traces=traces.cpu().numpy(),
        term_names=TERM_NAMES,
        translation_solved=host["translation_solved"],
        steps=T,
        body_model=body_model.name,
        info={"component": backbone.component, "graph": config.graph, "init_strategy": config.init_strategy},
    )


def _joint_names(body_model: BodyModel) -> tuple[str, ...]:
    from mvhmr_logs.body.keypoints import get_layout  # noqa: PLC0415

    root = getattr(body_model, "root_joint_name", "root")
    return tuple(get_layout(OUTPUT_LAYOUT).names) + (root,) + tuple(body_model.body_pose_joint_names)


def _finalise(
    prob: _Problem,
    qT: BodyQuantities,
    orient6: torch.Tensor,
    pose6: torch.Tensor,
    shape: torch.Tensor,
    reference_camera: str | None,
    root: torch.Tensor | None = None,
) -> dict:
    """The fused body in its output frame: orientation, translation solve, joints, mesh, reprojection.

    ``root`` ``[F, 3]`` world metres: the optimised root position of L_virtual_2d, the starting
    point of the (calibrated) translation solve; else the views' robust root position is."""
    batch, body = prob.batch, prob.body
    F, V = batch.num_frames, batch.num_views
    ar = torch.arange(F, device=shape.device)
    pose = sixd_to_rotmat(pose6)
    layouts = tuple(dict.fromkeys([OUTPUT_LAYOUT, *prob.all_layouts]))
    if prob.calibrated:
        orient = sixd_to_rotmat(orient6)  # [F, 3, 3] body→world
        names = ["world"] * F
    else:
        ref = _reference_views(batch, reference_camera)
        orient_views = sixd_to_rotmat(orient6)  # [F, V, 3, 3]
        orient = orient_views[ar, ref]
        names = [batch.view_names[int(i)] for i in ref.cpu()]
    zero = torch.zeros(F, 3, dtype=shape.dtype, device=shape.device)
    placed = body(orient, pose, shape, zero, rotation="rotmat", layouts=layouts, vertex_ids=())
    root0 = placed.joints[:, 0]

    uv, w, P = prob.observations(dict(placed.keypoints))  # [F, V, K, 2], [F, V, K], [F, K, 3]
    Kn = P.shape[1]
    if prob.calibrated:
        R, tc, Kc = batch.R_world_to_cam, batch.t_world_to_cam, batch.K_cam
        prior_root = prob.world_roots(qT) if root is None else root
        transl, solved = prob.world_translation(P, uv, w, prior_root - root0)
        wm = w * prob.orient_mask[..., None].to(w.dtype)
        X = P + transl[:, None]
        cam_pts = (R[:, :, None] @ X[:, None, :, :, None])[..., 0] + tc[:, :, None]  # [F, V, K, 3]
        err = _pixel_error(cam_pts, Kc, uv, wm)
    else:
        Kv = batch.K_view
        ref = _reference_views(batch, reference_camera)
        eye = torch.eye(3, dtype=P.dtype, device=P.device)
        # Solve the fused body's position in every view's own frame (for the per-view errors),
        # then keep the reference view's solution as the output translation.
        rel = orient_views @ orient.transpose(-1, -2)[:, None]  # rotates the reference body into view i
        P_views = (rel[:, :, None] @ (P - root0[:, None])[:, None, ..., None])[
            ..., 0
        ]  # [F, V, K, 3] root-rel.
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
        transl = t_views[ar, ref] - root0
        solved = ok[ar, ref]
    final = body(orient, pose, shape, transl, rotation="rotmat", layouts=(OUTPUT_LAYOUT,), vertex_ids=None)
    joints3d = torch.cat([final.keypoints[OUTPUT_LAYOUT], final.joints], dim=1)
    return {
        "frame_of_reference": names,
        "global_orient": orient,
        "body_pose": pose,
        "shape": shape,
        "transl": transl,
        "joints3d": joints3d,
        "joint_names": _joint_names(body),
        "vertices": final.vertices,
        "reprojection_error_px": err,
        "translation_solved": solved,
    }


def _pixel_error(cam_pts: torch.Tensor, K: torch.Tensor, uv: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Mean pixel distance ``[F, V]`` of projected ``cam_pts`` ``[F, V, K, 3]`` to ``uv`` where ``w`` > 0."""
    err = torch.linalg.vector_norm(project(cam_pts, K) - uv, dim=-1)
    den = w.sum(-1)
    return torch.where(den > 0, (err * w).sum(-1) / den.clamp_min(1.0), torch.full_like(den, float("nan")))
