"""What ``run_tta`` hands back: one ``TTAResult`` per batch, host-side numpy arrays."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np


@dataclass
class TTAResult:
    """The fused body (the virtual view) and the adapted per-view bodies of ``F`` frames.

    Frame and units: metres; ``frame_of_reference[f]`` is ``"world"`` (calibrated mode) or the
    name of the camera whose frame the fused body is expressed in (calibration-free).

    Virtual view, per frame ``[F, ...]``: ``global_orient`` ``[F, 3, 3]`` body→frame of reference,
    ``body_pose`` ``[F, J, 3, 3]`` local rotations (``body_pose_joint_names`` order), ``shape``
    ``[F, S]``, ``transl`` ``[F, 3]`` metres (the body model's ``transl`` in that frame).
    ``joints3d`` ``[F, N, 3]`` in the frame of reference, named by ``joint_names`` (the coco17
    keypoints first, then the skeleton joints, root first); ``vertices`` ``[F, n_vertices, 3]``
    float32 (the full mesh, same frame; ``faces`` ``[T, 3]``).

    Per view ``[F, V, ...]`` (``view_names`` slots, ``view_mask`` where present): the adapted
    per-view parameters ``views_global_orient`` (body→that camera), ``views_body_pose``,
    ``views_shape``, ``views_transl`` (that camera's frame); reprojection errors, mean pixel
    distance over observations with confidence above the threshold (NaN where none):
    ``reprojection_error_px`` of the fused body projected into each camera,
    ``views_reprojection_error_px`` of each adapted per-view body, and
    ``init_reprojection_error_px`` of the per-view predictions before TTA.

    ``loss_final`` ``[F]`` the total weighted objective at the last state; ``traces``
    ``[F, steps, len(term_names)]`` the weighted value of every term at every step (the per-view
    terms at the state before that step's update, the virtual terms of that step's virtual
    update); ``translation_solved`` ``[F]`` whether the fused translation came from the
    reprojection solve (else from the median of the views).

    ``frame_steps`` ``[F]`` the steps each frame ran (``steps`` for all in one run; a warm-started
    sequence mixes them, and ``traces`` is NaN past a frame's steps); ``final_state`` the optimised
    values per frame (``view.<trainable state entry>`` ``[F, V, ...]``, ``virtual.orient6`` /
    ``.pose6`` / ``.shape``), which later frame sets start warm from (``tta/sequence.py``);
    ``reference_system`` (calibration-free) the reference view's least-squares system of the fused
    body's root position at its solution: ``H`` ``[F, 3, 3]``, ``g`` ``[F, 3]``, ``root`` ``[F, 3]`` m.
    """

    mode: str
    frame_indices: np.ndarray
    view_names: tuple[str, ...]
    view_mask: np.ndarray
    frame_of_reference: list[str]
    global_orient: np.ndarray
    body_pose: np.ndarray
    shape: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    joint_names: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    views_global_orient: np.ndarray
    views_body_pose: np.ndarray
    views_shape: np.ndarray
    views_transl: np.ndarray
    reprojection_error_px: np.ndarray
    views_reprojection_error_px: np.ndarray
    init_reprojection_error_px: np.ndarray
    loss_final: np.ndarray
    traces: np.ndarray
    term_names: tuple[str, ...]
    translation_solved: np.ndarray
    steps: int
    body_model: str
    info: dict[str, Any] = field(default_factory=dict)
    frame_steps: np.ndarray | None = None
    final_state: dict[str, np.ndarray] = field(default_factory=dict)
    reference_system: dict[str, np.ndarray] | None = None

    @property
    def num_frames(self) -> int:
        return int(self.frame_indices.shape[0])

    def steps_of(self, f: int) -> int:
        """The TTA steps frame position ``f`` ran."""
        return int(self.steps if self.frame_steps is None else self.frame_steps[f])

    def traces_of(self, f: int) -> np.ndarray:
        """Frame position ``f``'s loss traces ``[steps_of(f), terms]``."""
        return self.traces[f, : self.steps_of(f)]

    def views_used(self, f: int) -> tuple[str, ...]:
        """The camera names that contributed to frame position ``f``."""
        return tuple(n for n, on in zip(self.view_names, self.view_mask[f], strict=True) if on)

    def mean_reprojection_error_px(self, f: int) -> float:
        """Mean over present views of ``reprojection_error_px`` for frame position ``f`` (NaN if none)."""
        e = self.reprojection_error_px[f][self.view_mask[f]]
        e = e[np.isfinite(e)]
        return float(e.mean()) if e.size else float("nan")


# Fields without a leading frame dimension: the same for every frame of a result.
_SHARED = ("mode", "view_names", "joint_names", "faces", "term_names", "steps", "body_model", "info")


def combine_frames(parts: Sequence[tuple[TTAResult, Sequence[int]]], num_frames: int) -> TTAResult:
    """One result of ``num_frames`` frames from ``parts``: result ``r`` gives frame positions
    ``positions`` (its frame ``i`` is position ``positions[i]``); later parts win where they overlap.
    All parts share their view slots; traces are padded with NaN to the longest."""
    first = parts[0][0]
    longest = max(r.traces.shape[1] for r, _ in parts)
    out: dict[str, Any] = {}
    for f in fields(TTAResult):
        if f.name in _SHARED or f.name in ("final_state", "reference_system"):
            continue
        if f.name == "frame_of_reference":
            names: list[str] = [""] * num_frames
            for r, pos in parts:
                for i, p in enumerate(pos):
                    names[p] = r.frame_of_reference[i]
            out[f.name] = names
            continue
        arrays = [(_frame_array(r, f.name, longest), pos) for r, pos in parts]
        proto = arrays[0][0]
        fill = np.nan if proto.dtype.kind == "f" else 0
        full = np.full((num_frames, *proto.shape[1:]), fill, dtype=proto.dtype)
        for a, pos in arrays:
            full[np.asarray(pos, dtype=np.int64)] = a
        out[f.name] = full
    keys = set(first.final_state).intersection(*(r.final_state for r, _ in parts))
    final_state = {}
    for k in keys:
        proto = first.final_state[k]
        full = np.zeros((num_frames, *proto.shape[1:]), dtype=proto.dtype)
        for r, pos in parts:
            full[np.asarray(pos, dtype=np.int64)] = r.final_state[k]
        final_state[k] = full
    systems = None
    if all(r.reference_system is not None for r, _ in parts):
        systems = {}
        for k, proto in first.reference_system.items():  # type: ignore[union-attr]
            full = np.zeros((num_frames, *proto.shape[1:]), dtype=proto.dtype)
            for r, pos in parts:
                full[np.asarray(pos, dtype=np.int64)] = r.reference_system[k]  # type: ignore[index]
            systems[k] = full
    return replace(first, **out, final_state=final_state, reference_system=systems)


def _frame_array(result: TTAResult, name: str, steps: int) -> np.ndarray:
    if name == "frame_steps":
        if result.frame_steps is None:
            return np.full(result.num_frames, result.steps, dtype=np.int64)
        return result.frame_steps
    a = np.asarray(getattr(result, name))
    if name == "traces" and a.shape[1] < steps:
        pad = np.full((a.shape[0], steps - a.shape[1], a.shape[2]), np.nan, dtype=a.dtype)
        a = np.concatenate([a, pad], axis=1)
    return a
