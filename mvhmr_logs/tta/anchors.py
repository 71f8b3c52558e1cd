"""Where a chunk's anchors go, and where the temporal term applies: both read from the 2D.

An anchor is a frame set fitted cold (``tta/sequence.py``); the frame sets between two anchors start
from the blend of their fits, so they must look, in the cameras, like the straight-line blend of
the anchors' 2D. ``place_anchors`` puts each next anchor as far on as that holds; ``smooth_centres``
marks the frame sets whose 2D lies near the blend of their neighbours', where the temporal term ties.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.config import TTAConfig
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.temporal import TemporalLinks
from mvhmr_logs.tta.warm import Converged


def place_anchors(
    persons: Sequence[int],
    frames: np.ndarray,
    stamps: np.ndarray,
    before: Mapping[int, Converged],
    config: TTAConfig,
    seen: Observed2D,
) -> list[int]:
    """The frame positions fitted cold (module docstring, 1.), in position order. Per person and run
    of frame sets without a gap: the first (unless the fit before the chunk is close), then each next
    anchor as far on as the 2D allows, at most ``warm_every`` frames: every frame set between two
    anchors must look, in every view that sees it, like the straight-line blend of the anchors' 2D
    (90 % of its points within ``warm_motion`` box sides), so a fast swing of the arms gets anchors
    close together and a slow walk few. The last frame set of a run is an anchor, so every other
    lies between two fits."""
    max_gap_ns = config.temporal_max_gap_s * 1e9
    out: list[int] = []
    for person in sorted(set(persons)):
        track = track_positions(persons, frames, stamps, person)
        runs: list[list[int]] = [[track[0]]]
        for a, b in zip(track, track[1:], strict=False):
            (runs[-1].append(b) if stamps[b] - stamps[a] <= max_gap_ns else runs.append([b]))
        for n, run in enumerate(runs):
            carried = before.get(person) if n == 0 else None
            if carried is not None and stamps[run[0]] - carried.timestamp_ns > max_gap_ns:
                carried = None
            start: int | Converged = carried if carried is not None else run[0]
            i = -1 if carried is not None else 0
            if carried is None:
                out.append(run[0])
            while i < len(run) - 1:
                j = i + 1
                while j + 1 < len(run) and _blends(seen, start, run, i, j + 1, frames, config):
                    j += 1
                out.append(run[j])
                start, i = run[j], j
    return sorted(out)


def _blends(
    seen: Observed2D,
    start: int | Converged,
    run: Sequence[int],
    i: int,
    j: int,
    frames: np.ndarray,
    config: TTAConfig,
) -> bool:
    """Whether ``run[j]`` may be the next anchor after ``start`` (``run[i]``, or the carried fit when
    ``i`` is −1): no more than ``warm_every`` frames on, and every frame set between them close to
    the straight-line blend of the two's 2D (``place_anchors``)."""
    f_start = start.frame_index if isinstance(start, Converged) else int(frames[start])
    f_end = int(frames[run[j]])
    if f_end - f_start > max(config.warm_every, 1):
        return False
    ends = (seen.of(start), seen.of(run[j]))
    for k in run[i + 1 : j]:
        w = (int(frames[k]) - f_start) / max(f_end - f_start, 1)
        if not seen.close_to_blend(seen.of(k), ends, w, config.warm_motion):
            return False
    return True


@dataclass
class Observed2D:
    """The batch's 2D points by camera: ``uv`` ``[F, V, K, 2]`` px, ``weight`` ``[F, V, K]``, ``scale``
    ``[F, V]`` px (the subject's box side), ``names`` the view slots."""

    uv: np.ndarray
    weight: np.ndarray
    scale: np.ndarray
    names: tuple[str, ...]

    def of(self, f: int | Converged) -> dict[str, np.ndarray]:
        """One frame set's (or a carried fit's) points by camera, ``[K, 4]``: u, v, weight, box side."""
        if isinstance(f, Converged):
            return f.seen
        out = {}
        for v, cam in enumerate(self.names):
            if self.weight[f, v].any():
                side = np.full((self.uv.shape[2], 1), self.scale[f, v])
                out[cam] = np.concatenate([self.uv[f, v], self.weight[f, v][:, None], side], axis=1)
        return out

    @staticmethod
    def close_to_blend(
        points: dict[str, np.ndarray],
        ends: tuple[dict[str, np.ndarray], dict[str, np.ndarray]],
        w: float,
        tolerance: float,
    ) -> bool:
        """90 % of the points of every camera seen at both ends within ``tolerance`` box sides of
        their blend ``(1 − w) a + w b`` (median over those cameras); True where none is."""
        errors = []
        for cam, p in points.items():
            a, b = ends[0].get(cam), ends[1].get(cam)
            if a is None or b is None or len(a) != len(p) or len(b) != len(p):
                continue
            both = (p[:, 2] > 0) & (a[:, 2] > 0) & (b[:, 2] > 0)
            if both.sum() < 3:
                continue
            blend = (1 - w) * a[both, :2] + w * b[both, :2]
            d = np.linalg.norm(p[both, :2] - blend, axis=1) / max(float(p[0, 3]), 1.0)
            errors.append(float(np.quantile(d, 0.9)))
        return not errors or float(np.median(errors)) <= tolerance


def observed_2d(batch: TTABatch) -> Observed2D:
    """The batch's kept 2D points (confidence above none; every group joined) on the host."""
    if not batch.groups:
        F, V = batch.num_frames, batch.num_views
        return Observed2D(np.zeros((F, V, 0, 2)), np.zeros((F, V, 0)), np.ones((F, V)), batch.view_names)
    uv = torch.cat([g.uv for g in batch.groups], dim=2).cpu().numpy().astype(np.float64)
    conf = torch.cat([g.conf for g in batch.groups], dim=2).cpu().numpy().astype(np.float64)
    weight = conf * batch.view_mask.cpu().numpy()[..., None]
    return Observed2D(uv, weight, batch.kp_scale.cpu().numpy().astype(np.float64), batch.view_names)


def smooth_centres(
    links: TemporalLinks,
    seen: Observed2D,
    frames: np.ndarray,
    persons: Sequence[int],
    before: Mapping[int, Converged],
    config: TTAConfig,
) -> np.ndarray:
    """``[F]`` bool: the frames whose 2D lies near the straight-line blend of their neighbours' (the
    ``warm_motion`` test of ``_anchors``): the temporal term is centred there only, so a fast swing
    is fitted to what the cameras see, not smoothed away."""
    F = len(persons)
    out = np.zeros(F, dtype=bool)
    for f in range(F):
        p, n = int(links.prev[f]), int(links.next[f])
        if p < 0 or n < 0:
            continue
        if p >= F:  # the fit before the chunk
            fit = before[persons[f]]
            start, f_start = fit.seen, fit.frame_index
        else:
            start, f_start = seen.of(p), int(frames[p])
        w = (int(frames[f]) - f_start) / max(int(frames[n]) - f_start, 1)
        out[f] = seen.close_to_blend(seen.of(f), (start, seen.of(n)), w, config.warm_motion)
    return out


def track_positions(persons: Sequence[int], frames: np.ndarray, stamps: np.ndarray, person: int) -> list[int]:
    """The positions of ``person``'s frames, in stamp order."""
    return sorted(
        (f for f in range(len(persons)) if persons[f] == person), key=lambda f: (stamps[f], frames[f])
    )
