"""The temporal term: one person's consecutive frame sets in a TTA batch, tied by joint acceleration.

Ours, not the paper's (which fits every frame alone). For a frame set ``f`` whose person was also
fitted at the frame sets just before (``p``) and after (``n``) it, the world-frame acceleration of
each skeleton joint of the virtual body is

    a = 2 ((X_n − X_f) / Δt_n − (X_f − X_p) / Δt_p) / (Δt_p + Δt_n)        (m/s²)

from the stamps' intervals, and the term is the mean over joints of ‖a‖ · Δt_ref² (metres: the
second difference the same acceleration makes at ``REFERENCE_INTERVAL_S``), smoothed at zero like
every other norm of ``losses.py``. Weighted by physical acceleration, one weight means the same at
6 and at 60 frames per second; not squared, a real swing of the arms costs in proportion, so it is
damped less than a squared penalty would. Frames further apart than ``TTAConfig.temporal_max_gap_s``
are not linked (off across gaps). The previous frame set may lie before the batch (the end of the
chunk before, ``anchors``): its joints are then constants.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

REFERENCE_INTERVAL_S = 1.0 / 30.0
SCALE_M = 0.01  # squared metres over this: 1 cm of second difference costs 1 cm


@dataclass
class TemporalLinks:
    """Which frames of a TTA batch follow one another (one person's consecutive frame sets).

    ``prev`` / ``next`` ``[F]`` int64: the position of the same person's previous / next frame set
    among the batch's ``F`` frames followed by the ``anchors`` (``F + a`` is anchor ``a``), −1 where
    none; ``dt_prev`` / ``dt_next`` ``[F]`` seconds between the stamps (0 where none); ``anchors``
    ``[A, J, 3]`` world metres, constant joints of frame sets before the batch; ``centres`` ``[F]``
    bool, the frames the term is centred on (default: every frame with both neighbours).
    """

    prev: torch.Tensor
    next: torch.Tensor
    dt_prev: torch.Tensor
    dt_next: torch.Tensor
    anchors: torch.Tensor
    centres: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> TemporalLinks:
        centres = None if self.centres is None else self.centres.to(device)
        moved = (x.to(device) for x in (self.prev, self.next, self.dt_prev, self.dt_next, self.anchors))
        return TemporalLinks(*moved, centres=centres)

    def subset(self, keep: Sequence[int]) -> TemporalLinks:
        """The links among the frames ``keep`` (positions, ascending; every tied frame and its
        neighbours among them), renumbered; the anchors stay after them."""
        F = self.prev.shape[0]
        where = torch.full((F + self.anchors.shape[0],), -1, dtype=torch.int64)
        where[torch.as_tensor(list(keep), dtype=torch.int64)] = torch.arange(len(keep))
        where[F:] = len(keep) + torch.arange(self.anchors.shape[0])
        idx = torch.as_tensor(list(keep), dtype=torch.int64)
        tied = self.tied[idx]

        def renumbered(x: torch.Tensor) -> torch.Tensor:
            out = torch.where(x[idx] >= 0, where[x[idx].clamp_min(0)], -1)
            assert bool((out[tied] >= 0).all()), "a tied frame's neighbour was left out"
            return out

        return TemporalLinks(
            renumbered(self.prev),
            renumbered(self.next),
            self.dt_prev[idx],
            self.dt_next[idx],
            self.anchors,
            tied,
        )

    @property
    def tied(self) -> torch.Tensor:
        """``[F]`` bool: the frames the term is centred on (both neighbours, and a centre)."""
        both = (self.prev >= 0) & (self.next >= 0)
        return both if self.centres is None else both & self.centres

    @property
    def any(self) -> bool:
        """Whether the term is not zero everywhere."""
        return bool(self.tied.any())


def link_frames(
    persons: Sequence[int],
    frame_indices: Sequence[int],
    timestamps_ns: Sequence[int],
    max_gap_s: float,
    before: dict[int, tuple[int, np.ndarray]] | None = None,
    num_joints: int = 0,
) -> TemporalLinks:
    """The links of a batch whose frame ``f`` is ``persons[f]`` at ``frame_indices[f]`` stamped
    ``timestamps_ns[f]``: each person's frames in stamp order, neighbours no more than ``max_gap_s``
    apart. ``before``: person → (stamp ns, joints ``[J, 3]`` world metres) of that person's last frame
    set before the batch, the first frame's previous one when close enough."""
    F = len(persons)
    prev = np.full(F, -1, dtype=np.int64)
    nxt = np.full(F, -1, dtype=np.int64)
    dt_prev = np.zeros(F)
    dt_next = np.zeros(F)
    anchors: list[np.ndarray] = []
    stamps = np.asarray(timestamps_ns, dtype=np.int64)
    for person in sorted(set(persons)):
        order = sorted(
            (f for f in range(F) if persons[f] == person), key=lambda f: (stamps[f], frame_indices[f])
        )
        if before and person in before:
            stamp, joints = before[person]
            gap = (stamps[order[0]] - stamp) * 1e-9
            if 0 < gap <= max_gap_s:
                prev[order[0]], dt_prev[order[0]] = F + len(anchors), gap
                anchors.append(np.asarray(joints, dtype=np.float64))
        for a, b in zip(order, order[1:], strict=False):
            gap = (stamps[b] - stamps[a]) * 1e-9
            if 0 < gap <= max_gap_s:
                nxt[a], dt_next[a] = b, gap
                prev[b], dt_prev[b] = a, gap
    J = anchors[0].shape[0] if anchors else num_joints
    return TemporalLinks(
        prev=torch.as_tensor(prev),
        next=torch.as_tensor(nxt),
        dt_prev=torch.as_tensor(dt_prev, dtype=torch.float32),
        dt_next=torch.as_tensor(dt_next, dtype=torch.float32),
        anchors=torch.as_tensor(np.stack(anchors) if anchors else np.zeros((0, J, 3)), dtype=torch.float32),
    )


def acceleration_term(joints: torch.Tensor, links: TemporalLinks) -> torch.Tensor:
    """Mean over joints of ‖a‖ · Δt_ref² (metres) per frame ``[F]`` for joints ``[F, J, 3]`` world
    metres (module docstring); 0 for a frame without both neighbours."""
    every = joints if links.anchors.shape[0] == 0 else torch.cat([joints, links.anchors.to(joints.dtype)], 0)
    both = links.tied
    p = every[links.prev.clamp_min(0)]
    n = every[links.next.clamp_min(0)]
    dtp = links.dt_prev.to(joints.dtype).clamp_min(1e-6)[:, None, None]
    dtn = links.dt_next.to(joints.dtype).clamp_min(1e-6)[:, None, None]
    accel = 2.0 * ((n - joints) / dtn - (joints - p) / dtp) / (dtp + dtn)
    second = accel * REFERENCE_INTERVAL_S**2
    value = (second * second).sum(-1).mean(-1) / SCALE_M

    return torch.where(both, value, torch.zeros_like(value))


def smooth_positions(H: np.ndarray, g: np.ndarray, links: TemporalLinks, weight: float) -> np.ndarray:
    """Positions ``[F, 3]`` (metres) minimising ``Σ_f (x_fᵀ H_f x_f − 2 g_fᵀ x_f)`` (each frame's own
    least-squares system, ``H`` ``[F, 3, 3]``, ``g`` ``[F, 3]``) plus ``weight`` × Σ_f s_f ‖a_f Δt_ref²‖²,
    ``a_f`` the acceleration of the linked frames (module docstring; ``links`` without anchors) and
    ``s_f = trace(H_f) / 3`` that frame's stiffness, so a ``weight`` of 1 prices a metre of second
    difference like a metre of error in the frame's own fit. One sparse-in-time linear solve (dense
    here: 3F unknowns)."""
    F = H.shape[0]
    A = np.zeros((3 * F, 3 * F))
    b = g.reshape(-1).astype(np.float64).copy()
    for f in range(F):
        A[3 * f : 3 * f + 3, 3 * f : 3 * f + 3] += H[f]
    stiffness = np.trace(H, axis1=1, axis2=2) / 3.0
    prev, nxt = links.prev.numpy(), links.next.numpy()
    dtp, dtn = links.dt_prev.double().numpy(), links.dt_next.double().numpy()
    eye = np.eye(3)
    tied = links.tied.numpy()
    for f in range(F):
        p, n = int(prev[f]), int(nxt[f])
        if not tied[f] or p >= F or n >= F:
            continue
        c_n = 2.0 / (dtn[f] * (dtp[f] + dtn[f]))
        c_p = 2.0 / (dtp[f] * (dtp[f] + dtn[f]))
        coeffs = {p: c_p, f: -(c_p + c_n), n: c_n}
        w = weight * stiffness[f] * REFERENCE_INTERVAL_S**4
        for i, ci in coeffs.items():
            for j, cj in coeffs.items():
                A[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] += w * ci * cj * eye
    return np.linalg.solve(A, b).reshape(F, 3)
