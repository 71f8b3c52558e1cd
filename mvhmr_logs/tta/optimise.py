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

from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.geometry.rotations import rotmat_to_sixd, sixd_to_rotmat
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.fused import OUTPUT_LAYOUT, fuse
from mvhmr_logs.tta.init import INIT_STRATEGIES, VirtualInit, init_virtual
from mvhmr_logs.tta.losses import GRAPHS, TERM_NAMES, VIEW_TERMS, VIRTUAL_TERMS, BodyQuantities
from mvhmr_logs.tta.output import TTAResult
from mvhmr_logs.tta.problem import TTAProblem
from mvhmr_logs.tta.schedule import clip_per_frame, clipped_step, decay_factor, warmup_factor
from mvhmr_logs.tta.temporal import TemporalLinks
from mvhmr_logs.tta.warm import WarmStart

__all__ = ["MODES", "OUTPUT_LAYOUT", "VIRTUAL_COMPONENTS", "clip_per_frame", "run_tta", "warmup_factor"]

MODES = ("calibrated", "calibration-free")
VIRTUAL_COMPONENTS = ("pose", "pose+orient", "pose+orient+shape")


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


@dataclass
class _VirtualView:
    """The virtual view's state Θ_0: 6D orientation ``[F, 6]`` (body→world, or per view ``[F, V, 6]``
    calibration-free), 6D pose ``[F, J, 6]``, shape ``[F, S]``, and with L_virtual_2d its root's world
    position ``[F, 3]`` metres (else None); ``used`` whether it is optimised and fused at all."""

    orient6: torch.Tensor
    pose6: torch.Tensor
    shape: torch.Tensor
    root: torch.Tensor | None
    used: bool

    @property
    def params(self) -> list[torch.Tensor]:
        """The tensors the virtual step optimises."""
        candidates = (self.orient6, self.pose6, self.shape, self.root)
        return [p for p in candidates if p is not None and p.requires_grad]

    def values(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        return self.orient6, self.pose6, self.shape, self.root

    def body(self, prob: TTAProblem) -> BodyQuantities:
        return prob.virtual(*self.values())


def run_tta(
    backbone: Backbone,
    body_model: BodyModel,
    batch: TTABatch,
    config: TTAConfig | None = None,
    mode: str = "calibrated",
    device: torch.device | str = "cpu",
    reference_camera: str | None = None,
    start: WarmStart | None = None,
    links: TemporalLinks | None = None,
) -> TTAResult:
    """Multi-view test-time adaptation of ``F`` frames at once → the fused body per frame.

    ``mode``: ``"calibrated"`` (world frame; needs extrinsics on at least one present view per
    frame) or ``"calibration-free"`` (extrinsics never read; the output is in the frame of
    ``reference_camera``, default the first present view in ``batch.view_names`` order).
    ``start``: warm starting values (``tta/warm.py``; None: every frame starts cold).
    ``links``: which frames follow one another, for the temporal term (``weights.temporal`` > 0).
    Without links every frame is optimised independently: a batch gives the result of per-frame runs.
    """
    config = config or TTAConfig()
    _check_config(config, mode)
    calibrated = mode == "calibrated"
    body_model = body_model.to(device)
    batch = _views_used(batch.to(device), config, calibrated, device)
    prob = TTAProblem(backbone, body_model, batch, config, calibrated, links)
    _check_extrinsics(prob)
    start = None if start is None else start.to(device)

    # The backbones' per-view states Θ_i: the optimised part and the constants.
    state0 = {k: v.detach().clone() for k, v in batch.state.items()}
    trainable = backbone.trainable_state(state0)
    params = {
        k: (v if start is None else start.view_start(k, v)).clone().requires_grad_(True)
        for k, v in trainable.items()
    }
    const = {k: v for k, v in state0.items() if k not in trainable}
    with torch.no_grad():
        q0 = prob.views(state0, prob.all_layouts)
    init_err = prob.reprojection_px(q0.keypoints, batch.K_view)

    q_start = q0
    if start is not None:
        with torch.no_grad():
            q_start = prob.views({**const, **{k: v.detach() for k, v in params.items()}}, prob.all_layouts)
    virtual = _init_virtual_view(prob, q0, q_start, start)
    traces = _alternate(prob, q0, const, params, virtual)

    with torch.no_grad():
        qT = prob.views({**const, **{k: v.detach() for k, v in params.items()}}, prob.all_layouts)
        lv_T = prob.view_terms(qT, q0)
        if virtual.used:
            lvi_T = prob.virtual_terms(virtual.body(prob), qT)
            orient6, pose6, shape = virtual.orient6.detach(), virtual.pose6.detach(), virtual.shape.detach()
        else:  # no virtual view: the views' bodies after TTA, averaged
            lvi_T = torch.zeros(batch.num_frames, len(VIRTUAL_TERMS), device=device)
            fused = _averaged(prob, qT)
            orient6, pose6, shape = fused.orient_6d, fused.pose_6d, fused.shape
        loss_final = lv_T.sum(-1) + lvi_T.sum(-1)
        views_err = prob.reprojection_px(qT.keypoints, batch.K_view)
        root = None if virtual.root is None else virtual.root.detach()
        # tied over time, the optimised position is the output (a solve per frame would undo the tie)
        out = fuse(prob, qT, orient6, pose6, shape, reference_camera, root, keep_root=prob.links is not None)
        final_state = {f"view.{k}": params[k].detach() for k in params}
        for name, value in zip(("orient6", "pose6", "shape"), (orient6, pose6, shape), strict=True):
            final_state[f"virtual.{name}"] = value
    return _result(
        mode, prob, backbone, out, qT, init_err=init_err, views_err=views_err, loss_final=loss_final,
        traces=traces, final_state=final_state,
    )


def _views_used(batch: TTABatch, config: TTAConfig, calibrated: bool, device: torch.device | str) -> TTABatch:
    """``batch`` with the views ``config.views`` leaves out masked, and without extrinsics when not
    ``calibrated``; raises ``InputError`` for a frame with no view left."""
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
    return batch


def _check_extrinsics(prob: TTAProblem) -> None:
    """Calibrated runs need extrinsics on at least one present view of every frame."""
    if prob.calibrated and not bool(prob.orient_mask.any(1).all()):
        f = int((~prob.orient_mask.any(1)).nonzero()[0, 0])
        raise InputError(
            f"frame {int(prob.batch.frame_indices[f])}: calibrated TTA needs extrinsics for at least "
            "one view (use calibration-free mode)"
        )


def _averaged(prob: TTAProblem, q: BodyQuantities) -> VirtualInit:
    """The views' bodies ``q`` fused by plain averaging (``init_virtual``'s ``averaged``)."""
    b = prob.batch
    return init_virtual(q.orient, q.pose, q.shape, prob.mask, b.R_world_to_cam, prob.orient_mask, "averaged",
                        prob.calibrated)


def _init_virtual_view(
    prob: TTAProblem, q0: BodyQuantities, q_start: BodyQuantities, start: WarmStart | None
) -> _VirtualView:
    """Θ_0 initialised from the views' initial bodies ``q0`` (``config.init_strategy``), or where
    ``start`` says so from its values; with L_virtual_2d its root placed in the world from the views' starting
    bodies ``q_start``, which also sets that term's per-view scales."""
    config = prob.config
    used = config.use_virtual_view and config.init_strategy != "none"
    vinit = init_virtual(
        q0.orient,
        q0.pose,
        q0.shape,
        prob.mask,
        prob.batch.R_world_to_cam,
        prob.orient_mask,
        "averaged" if config.init_strategy == "none" else config.init_strategy,
        prob.calibrated,
    )
    orient6, pose6, shape = vinit.orient_6d, vinit.pose_6d, vinit.shape
    if start is not None and used:
        orient6 = rotmat_to_sixd(sixd_to_rotmat(start.virtual_start("orient6", orient6)))
        pose6 = rotmat_to_sixd(sixd_to_rotmat(start.virtual_start("pose6", pose6)))
        shape = start.virtual_start("shape", shape)
    comps = config.virtual_components.split("+")
    v_orient = orient6.clone().requires_grad_(used and "orient" in comps)
    v_pose = pose6.clone().requires_grad_(used and "pose" in comps)
    v_shape = shape.clone().requires_grad_(used and "shape" in comps)
    v_root = None
    if prob.virtual_2d:
        with torch.no_grad():
            v_root = prob.placed_root(v_orient, v_pose, v_shape, q_start)
        prob.scale_world_terms(v_root)
        v_root.requires_grad_(config.steps > 0)
    return _VirtualView(v_orient, v_pose, v_shape, v_root, used)


def _alternate(
    prob: TTAProblem,
    q0: BodyQuantities,
    const: dict[str, torch.Tensor],
    params: dict[str, torch.Tensor],
    virtual: _VirtualView,
) -> torch.Tensor:
    """The alternating loop (module docstring): ``config.steps`` per-view steps on ``params`` and as
    many virtual steps on ``virtual``, both in place. Returns the loss traces ``[F, steps, terms]``
    (``TERM_NAMES`` order) of each step's objective before its update."""
    config, T = prob.config, prob.config.steps
    view_params, v_params = list(params.values()), virtual.params
    opt = torch.optim.Adam(view_params, lr=config.lr) if view_params and T > 0 else None
    opt_v = torch.optim.Adam(v_params, lr=config.lr_virtual) if v_params and T > 0 else None
    n_view = len(VIEW_TERMS)
    traces = torch.zeros(prob.batch.num_frames, T, len(TERM_NAMES), device=prob.mask.device)
    for it in range(T + 1):
        last = it == T
        qv = None
        if opt_v is not None and 1 <= it < T:  # both halves need grads: one body evaluation for both
            q, qv = prob.views_and_virtual({**const, **params}, *virtual.values())
        else:
            with torch.set_grad_enabled(not last):
                q = prob.views({**const, **params})
        with torch.set_grad_enabled(not last):
            lv = prob.view_terms(q, q0)
        loss = lv.sum() if not last else None
        if not last:
            traces[:, it, :n_view] = lv.detach()
        if opt_v is not None and it >= 1:  # step it - 1's virtual half, against the views it updated
            lvi = prob.virtual_terms(virtual.body(prob) if qv is None else qv, q)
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
            lr = config.lr * warmup_factor(it, config.warmup_steps) * decay_factor(it, T, config.lr_decay)
            clipped_step(opt, view_params, config.clip_grad_norm, lr)
        if opt_v is not None and it >= 1:
            lr_v = config.lr_virtual * warmup_factor(it - 1, config.warmup_steps) * decay_factor(
                it - 1, T, config.lr_decay
            )
            clipped_step(opt_v, v_params, config.clip_grad_norm, lr_v)
    return traces


def _result(
    mode: str,
    prob: TTAProblem,
    backbone: Backbone,
    out: dict,
    qT: BodyQuantities,
    *,
    init_err: torch.Tensor,
    views_err: torch.Tensor,
    loss_final: torch.Tensor,
    traces: torch.Tensor,
    final_state: dict[str, torch.Tensor],
) -> TTAResult:
    """The run's outputs on the host (the one copy from the device)."""
    batch, body_model, config = prob.batch, prob.body, prob.config
    frame_names = out.pop("frame_of_reference")
    system = out.pop("reference_system")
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
        steps=config.steps,
        frame_steps=np.full(batch.num_frames, config.steps, dtype=np.int64),
        final_state={k: v.cpu().numpy() for k, v in final_state.items()},
        reference_system=None if system is None else {k: v.detach().cpu().numpy() for k, v in system.items()},
        body_model=body_model.name,
        info={"component": backbone.component, "graph": config.graph, "init_strategy": config.init_strategy},
    )
