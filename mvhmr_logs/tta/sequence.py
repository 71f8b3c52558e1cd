"""TTA over time: a chunk's frame sets fitted from warm starts, and tied by the temporal term.

The paper fits every frame set alone from the backbone's cold estimate, 200 steps each. Here, per
person, in stamp order:

1. **Anchors** are fitted cold with ``steps``: the person's first frame set with nothing converged
   before it (within ``temporal_max_gap_s``), then the first one at least ``warm_every`` frames
   after the last anchor. They are few, and fitted in one batch.
2. **Every other frame set starts warm** (``tta/warm.py``): from the converged fits of the anchors
   either side of it, interpolated by frame index (or the one side there is), the virtual body
   placed from the frame set's own 2D, and runs ``warm_steps`` (at most ``steps``). The converged
   fit of the person's last frame set before the chunk (``Converged``, the chunk record's) counts as
   an anchor, so a chunk boundary, a resumed run and a distributed share whose chunk before is done
   all start warm (a share whose chunk before is still being fitted elsewhere starts cold).
3. With the temporal term on (``weights.temporal`` > 0), each frame whose 2D lies near the straight
   blend of its neighbours' (``_smooth_centres``) is tied to them, the last frame set before the
   chunk included (as constant joints), and the second batch also holds the anchors among those
   frames and their neighbours (from their converged fit). Calibration-free runs, whose fused body
   has no world position to tie, tie instead each person's position in the reference camera after
   the fit: one linear solve over the chunk of every frame's own position system plus the
   acceleration penalty (``temporal.smooth_positions``).

With ``warm_steps`` 0 and the temporal term off this is ``run_tta`` itself, frame for frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.optimise import run_tta
from mvhmr_logs.tta.output import TTAResult, combine_frames
from mvhmr_logs.tta.temporal import TemporalLinks, link_frames, smooth_positions
from mvhmr_logs.tta.warm import WarmStart

VIEW_PREFIX, VIRTUAL_PREFIX = "view.", "virtual."
SKELETON_FROM = 17  # joints3d: the 17 COCO keypoints, then the skeleton joints (tta/fused.py)


@dataclass
class Converged:
    """One person's converged fit at one frame set, what the frame sets after it start from.

    ``frame_index``, ``timestamp_ns``: the frame set's; ``views``: camera → the optimised value of
    each trainable state entry of that view (one view's arrays); ``virtual``: the virtual view's
    optimised values (``orient6``: ``[6]`` body→world, or camera → ``[6]`` calibration-free, under
    ``orient6.<camera>``; ``pose6`` ``[J, 6]``; ``shape`` ``[S]``); ``joints`` ``[J, 3]`` the fused
    skeleton joints in the output frame (the temporal term's constant neighbour), metres; ``seen``:
    camera → the 2D points fitted there ``[K, 4]`` (u, v px, weight, the subject's box side px), what
    the next chunk's anchors are placed by (``_anchors``).
    """

    frame_index: int
    timestamp_ns: int
    views: dict[str, dict[str, np.ndarray]]
    virtual: dict[str, np.ndarray]
    joints: np.ndarray
    seen: dict[str, np.ndarray] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "frame_index": self.frame_index,
            "timestamp_ns": self.timestamp_ns,
            "views": {c: {k: v.tolist() for k, v in s.items()} for c, s in self.views.items()},
            "virtual": {k: v.tolist() for k, v in self.virtual.items()},
            "joints": self.joints.tolist(),
            "seen": {c: v.tolist() for c, v in self.seen.items()},
        }

    @staticmethod
    def from_json(d: Mapping[str, Any]) -> Converged:
        return Converged(
            frame_index=int(d["frame_index"]),
            timestamp_ns=int(d["timestamp_ns"]),
            views={
                c: {k: np.asarray(v, dtype=np.float32) for k, v in s.items()} for c, s in d["views"].items()
            },
            virtual={k: np.asarray(v, dtype=np.float32) for k, v in d["virtual"].items()},
            joints=np.asarray(d["joints"], dtype=np.float64),
            seen={c: np.asarray(v, dtype=np.float64) for c, v in d.get("seen", {}).items()},
        )


def carry_to_json(carry: Mapping[int, Converged]) -> dict[str, Any]:
    """A person id → ``Converged`` map as JSON (a chunk record's)."""
    return {str(p): c.to_json() for p, c in carry.items()}


def carry_from_json(d: Mapping[str, Any] | None) -> dict[int, Converged]:
    return {int(p): Converged.from_json(c) for p, c in (d or {}).items()}


def fit_sequence(
    backbone: Backbone,
    body_model: BodyModel,
    batch: TTABatch,
    config: TTAConfig,
    *,
    persons: Sequence[int],
    timestamps_ns: Sequence[int],
    mode: str = "calibrated",
    device: torch.device | str = "cpu",
    before: Mapping[int, Converged] | None = None,
) -> tuple[TTAResult, dict[int, Converged]]:
    """TTA of a chunk whose frame ``f`` is person ``persons[f]`` stamped ``timestamps_ns[f]`` (module
    docstring) → the result (frame ``f`` as in ``batch``) and, per person, the converged fit of their
    last frame set, which the next chunk starts from. ``before``: that of the chunk before."""
    stamps = np.asarray(timestamps_ns, dtype=np.int64)
    models = (backbone, body_model, mode, device)
    result, fits = _fit(models, batch, config, persons, stamps, dict(before or {}))
    if mode != "calibrated" and config.weights.temporal > 0 and result.reference_system is not None:
        _smooth_positions(result, persons, timestamps_ns, config)
        fits = _last_fits(result, batch, persons, stamps, fits)
    return result, fits


def _smooth_positions(
    result: TTAResult, persons: Sequence[int], timestamps_ns: Sequence[int], config: TTAConfig
) -> None:
    """Calibration-free, in place: each person's root positions in one reference camera tied over time
    (``temporal.smooth_positions``, weight ``weights.temporal``); the fused bodies move with them."""
    system = result.reference_system
    assert system is not None
    refs = sorted(set(result.frame_of_reference))
    keys = [
        persons[f] * len(refs) + refs.index(result.frame_of_reference[f]) for f in range(result.num_frames)
    ]
    links = link_frames(keys, result.frame_indices.tolist(), list(timestamps_ns), config.temporal_max_gap_s)
    if not links.any:
        return
    moved = smooth_positions(system["H"], system["g"], links, config.weights.temporal)
    shift = (moved - system["root"]).astype(result.transl.dtype)
    result.transl = result.transl + shift
    result.joints3d = result.joints3d + shift[:, None]
    result.vertices = result.vertices + shift[:, None].astype(result.vertices.dtype)
    system["root"] = moved


def _fit(
    models: tuple[Backbone, BodyModel, str, torch.device | str],
    batch: TTABatch,
    config: TTAConfig,
    persons: Sequence[int],
    stamps: np.ndarray,
    before: dict[int, Converged],
) -> tuple[TTAResult, dict[int, Converged]]:
    """``fit_sequence`` but the calibration-free smoothing; ``models``: backbone, body model, mode, device."""
    backbone, body_model, mode, device = models
    F = batch.num_frames
    frames = batch.frame_indices.cpu().numpy().astype(np.int64)
    tied = ties_over_time(config, mode)
    if config.warm_steps <= 0 and not tied:
        result = run_tta(backbone, body_model, batch, config, mode=mode, device=device)
        return result, _last_fits(result, batch, persons, stamps, before)
    max_gap_ns = config.temporal_max_gap_s * 1e9
    carried = before
    before = {p: c for p, c in before.items() if p in set(persons)}
    seen = _observed(batch)
    anchors = _anchors(persons, frames, stamps, before, config, seen)
    if config.warm_steps <= 0:  # tied only: every frame cold, in one batch
        anchors = list(range(F))
    links = None
    if tied:  # every frame in the second batch, each tied where the 2D says its motion is smooth
        near = {p: (c.timestamp_ns, c.joints) for p, c in before.items()}
        links = link_frames(persons, frames.tolist(), stamps.tolist(), config.temporal_max_gap_s, near)
        links.centres = torch.as_tensor(_smooth_centres(links, seen, frames, persons, before, config))
        if not links.any:  # a fast swing in every frame set: nothing to tie
            tied, links = False, None
    cold = (
        run_tta(backbone, body_model, batch.select(anchors), config, mode=mode, device=device)
        if anchors
        else None
    )
    second = [f for f in range(F) if f not in set(anchors)]
    if links is not None:  # and the anchors the term ties, or ties to
        tied_frames = links.tied.nonzero()[:, 0].tolist()
        near_tied = {int(x) for f in tied_frames for x in (links.prev[f], links.next[f]) if 0 <= int(x) < F}
        second = sorted(set(second) | set(tied_frames) | near_tied)
        links = links.subset(second)
    if not second:
        assert cold is not None
        return cold, _last_fits(cold, batch, persons, stamps, carried)
    start = _warm_start(batch, second, anchors, cold, persons, frames, stamps, before, max_gap_ns)
    # never more steps warm than cold (a --steps below warm_steps)
    warm_config = (
        config.with_overrides(steps=min(config.warm_steps, config.steps)) if config.warm_steps > 0 else config
    )
    warm = run_tta(
        backbone,
        body_model,
        batch.select(second),
        warm_config,
        mode=mode,
        device=device,
        start=start,
        links=links,
    )
    parts: list[tuple[TTAResult, Sequence[int]]] = [] if cold is None else [(cold, anchors)]
    parts.append((warm, second))
    result = combine_frames(parts, F)
    if tied and cold is not None:  # the tied anchors ran both: their steps and traces are the two runs'
        _append_runs(result, cold, anchors, warm, second)
    return result, _last_fits(result, batch, persons, stamps, carried)


def ties_over_time(config: TTAConfig, mode: str) -> bool:
    """Whether the temporal term applies: on, calibrated, with L_virtual_2d's placed virtual body."""
    return (
        config.weights.temporal > 0
        and mode == "calibrated"
        and config.weights.virtual_2d > 0
        and config.use_virtual_view
        and config.init_strategy != "none"
    )


def _anchors(
    persons: Sequence[int],
    frames: np.ndarray,
    stamps: np.ndarray,
    before: Mapping[int, Converged],
    config: TTAConfig,
    seen: _Observed,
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
        track = _track(persons, frames, stamps, person)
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
    seen: _Observed,
    start: int | Converged,
    run: Sequence[int],
    i: int,
    j: int,
    frames: np.ndarray,
    config: TTAConfig,
) -> bool:
    """Whether ``run[j]`` may be the next anchor after ``start`` (``run[i]``, or the carried fit when
    ``i`` is −1): no more than ``warm_every`` frames on, and every frame set between them close to
    the straight-line blend of the two's 2D (``_anchors``)."""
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
class _Observed:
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


def _observed(batch: TTABatch) -> _Observed:
    """The batch's kept 2D points (confidence above none; every group joined) on the host."""
    if not batch.groups:
        F, V = batch.num_frames, batch.num_views
        return _Observed(np.zeros((F, V, 0, 2)), np.zeros((F, V, 0)), np.ones((F, V)), batch.view_names)
    uv = torch.cat([g.uv for g in batch.groups], dim=2).cpu().numpy().astype(np.float64)
    conf = torch.cat([g.conf for g in batch.groups], dim=2).cpu().numpy().astype(np.float64)
    weight = conf * batch.view_mask.cpu().numpy()[..., None]
    return _Observed(uv, weight, batch.kp_scale.cpu().numpy().astype(np.float64), batch.view_names)


def _smooth_centres(
    links: TemporalLinks,
    seen: _Observed,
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


def _track(persons: Sequence[int], frames: np.ndarray, stamps: np.ndarray, person: int) -> list[int]:
    """The positions of ``person``'s frames, in stamp order."""
    return sorted(
        (f for f in range(len(persons)) if persons[f] == person), key=lambda f: (stamps[f], frames[f])
    )


def _warm_start(
    batch: TTABatch,
    second: Sequence[int],
    anchors: Sequence[int],
    cold: TTAResult | None,
    persons: Sequence[int],
    frames: np.ndarray,
    stamps: np.ndarray,
    before: Mapping[int, Converged],
    max_gap_ns: float,
) -> WarmStart:
    """Where the frames ``second`` start: for each, its person's anchors (or the fit before the chunk)
    either side, interpolated by frame index; per view where that view was fitted."""
    names = batch.view_names
    fits: dict[int, list[tuple[int, int, Converged]]] = {}  # person → (frame, stamp, fit), frame order
    for p, c in before.items():
        fits.setdefault(p, []).append((c.frame_index, c.timestamp_ns, c))
    if cold is not None:
        for i, f in enumerate(anchors):
            fit = _converged(cold, i, names, int(stamps[f]))
            fits.setdefault(persons[f], []).append((int(frames[f]), int(stamps[f]), fit))
    for p in fits:
        fits[p].sort(key=lambda t: (t[1], t[0]))
    proto = _proto(batch, cold, before)
    n, V = len(second), batch.num_views
    view = {k: np.zeros((n, V, *s)) for k, s in proto["view"].items()}
    view_mask = np.zeros((n, V), dtype=bool)
    virtual = {k: np.zeros((n, *s)) for k, s in proto["virtual"].items()}
    frame_mask = np.zeros(n, dtype=bool)
    for row, f in enumerate(second):
        sides = _sides(fits.get(persons[f], []), int(frames[f]), int(stamps[f]), max_gap_ns)
        for v, cam in enumerate(names):
            seen = [(fit, w) for fit, w in sides if cam in fit.views]
            total = sum(w for _, w in seen)
            if not seen or total <= 0:
                continue
            view_mask[row, v] = True
            for k in view:  # a view fitted at one side only takes that side's whole
                view[k][row, v] = sum(w * fit.views[cam][k] for fit, w in seen) / total
        usable = [(fit, w) for fit, w in sides if _has_virtual(fit, names)]
        total = sum(w for _, w in usable)
        if usable and total > 0:
            frame_mask[row] = True
            for k in virtual:
                virtual[k][row] = sum(w * _virtual_of(fit, k, names) for fit, w in usable) / total
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return WarmStart(
        {k: t(a) for k, a in view.items()},
        torch.as_tensor(view_mask),
        t(virtual["orient6"]),
        t(virtual["pose6"]),
        t(virtual["shape"]),
        torch.as_tensor(frame_mask),
    )


def _has_virtual(fit: Converged, names: Sequence[str]) -> bool:
    """Whether a fit's virtual view can start this batch's (calibration-free: every view's orientation)."""
    if "pose6" not in fit.virtual:
        return False
    return "orient6" in fit.virtual or all(f"orient6.{c}" in fit.virtual for c in names)


def _sides(
    fits: Sequence[tuple[int, int, Converged]], frame: int, stamp: int, max_gap_ns: float
) -> list[tuple[Converged, float]]:
    """The converged fits either side of ``frame`` (within the gap), with their interpolation weights."""
    before = [t for t in fits if t[0] <= frame and stamp - t[1] <= max_gap_ns]
    after = [t for t in fits if t[0] > frame and t[1] - stamp <= max_gap_ns]
    a = before[-1] if before else None
    b = after[0] if after else None
    if a is not None and b is not None and b[0] > a[0]:
        w = (frame - a[0]) / (b[0] - a[0])
        return [(a[2], 1.0 - w), (b[2], w)]
    if a is not None:
        return [(a[2], 1.0)]
    if b is not None:
        return [(b[2], 1.0)]
    return []


def _virtual_of(fit: Converged, key: str, names: Sequence[str]) -> np.ndarray:
    """A fit's virtual value ``key`` in the batch's layout (per view slot for a per-view orient)."""
    if key == "orient6" and "orient6" not in fit.virtual:
        return np.stack([fit.virtual[f"orient6.{c}"] for c in names])
    return fit.virtual[key]


def _proto(batch: TTABatch, cold: TTAResult | None, before: Mapping[int, Converged]) -> dict[str, dict]:
    """The per-frame shapes of the view and virtual starts (from a result, else a carried fit)."""
    if cold is not None:
        c = cold.final_state
        return {
            "view": {k[len(VIEW_PREFIX) :]: c[k].shape[2:] for k in c if k.startswith(VIEW_PREFIX)},
            "virtual": {k[len(VIRTUAL_PREFIX) :]: c[k].shape[1:] for k in c if k.startswith(VIRTUAL_PREFIX)},
        }
    fit = next(iter(before.values()))
    some_view = next(iter(fit.views.values()), {})
    orient = (6,) if "orient6" in fit.virtual else (batch.num_views, 6)
    virtual = {"orient6": orient, "pose6": fit.virtual["pose6"].shape, "shape": fit.virtual["shape"].shape}
    return {"view": {k: v.shape for k, v in some_view.items()}, "virtual": virtual}


def _converged(result: TTAResult, f: int, names: Sequence[str], stamp: int) -> Converged:
    """Frame ``f`` of ``result`` as a ``Converged`` fit (its present views only)."""
    c = result.final_state
    views = {
        cam: {k[len(VIEW_PREFIX) :]: np.asarray(c[k][f, v]) for k in c if k.startswith(VIEW_PREFIX)}
        for v, cam in enumerate(names)
        if result.view_mask[f, v]
    }
    virtual: dict[str, np.ndarray] = {}
    for k in c:
        if not k.startswith(VIRTUAL_PREFIX):
            continue
        name, value = k[len(VIRTUAL_PREFIX) :], np.asarray(c[k][f])
        if name == "orient6" and value.ndim == 2:  # calibration-free: one per view
            for v, cam in enumerate(names):
                if result.view_mask[f, v]:
                    virtual[f"orient6.{cam}"] = value[v]
        else:
            virtual[name] = value
    joints = np.asarray(result.joints3d[f, SKELETON_FROM:], dtype=np.float64)
    return Converged(int(result.frame_indices[f]), stamp, views, virtual, joints)


def _last_fits(
    result: TTAResult,
    batch: TTABatch,
    persons: Sequence[int],
    stamps: np.ndarray,
    before: Mapping[int, Converged],
) -> dict[int, Converged]:
    """Per person the converged fit of their last frame set (``before``'s for people not in the batch)."""
    out = dict(before)
    frames = np.asarray(result.frame_indices)
    seen = _observed(batch)
    for person in sorted(set(persons)):
        last = _track(persons, frames, stamps, person)[-1]
        out[person] = _converged(result, last, batch.view_names, int(stamps[last]))
        out[person].seen = seen.of(last)
    return out


def _append_runs(
    result: TTAResult, cold: TTAResult, anchors: Sequence[int], warm: TTAResult, second: Sequence[int]
) -> None:
    """In place: the steps and traces of the anchors in ``second`` are their cold run's followed by
    the warm one's."""
    where = {f: i for i, f in enumerate(second)}
    total = cold.traces.shape[1] + warm.traces.shape[1]
    traces = np.full(
        (result.num_frames, max(total, result.traces.shape[1]), result.traces.shape[2]),
        np.nan,
        dtype=result.traces.dtype,
    )
    traces[:, : result.traces.shape[1]] = result.traces
    steps = np.asarray(result.frame_steps).copy()
    for i, f in enumerate(anchors):
        if f not in where:
            continue
        j = where[f]
        traces[f, : cold.steps] = cold.traces[i]
        traces[f, cold.steps : cold.steps + warm.steps] = warm.traces[j]
        traces[f, cold.steps + warm.steps :] = np.nan
        steps[f] = cold.steps + warm.steps
    result.traces, result.frame_steps = traces, steps
