"""TTA over time: a chunk's frame sets fitted from warm starts, and tied by the temporal term.

The paper fits every frame set alone from the backbone's cold estimate, 200 steps each. Here, per
person, in stamp order:

1. **Anchors** are fitted cold with ``steps``: the person's first frame set with nothing converged
   before it (within ``temporal_max_gap_s``), then each next one as far on as the 2D allows, at most
   ``warm_every`` frames, and the last before a gap or the chunk's end (``anchors.place_anchors``).
   They are few where the motion is smooth, and fitted in one batch.
2. **Every other frame set starts warm** (``tta/warm.py``): from the converged fits of the anchors
   either side of it, interpolated by frame index (or the one side there is), the virtual body
   placed from the frame set's own 2D, and runs ``warm_steps`` (at most ``steps``). The converged
   fit of the person's last frame set before the chunk (``Converged``, the chunk record's) counts as
   an anchor, so a chunk boundary, a resumed run and a distributed share whose chunk before is done
   all start warm (a share whose chunk before is still being fitted elsewhere starts cold).
3. With the temporal term on (``weights.temporal`` > 0), each frame whose 2D lies near the straight
   blend of its neighbours' (``anchors.smooth_centres``) is tied to them, the last frame set before
   the chunk included (as constant joints), and the second batch also holds the anchors among those
   frames and their neighbours (from their converged fit). Calibration-free runs, whose fused body
   has no world position to tie, tie instead each person's position in the reference camera after
   the fit: one linear solve over the chunk of every frame's own position system plus the
   acceleration penalty (``temporal.smooth_positions``).

With ``warm_steps`` 0 and the temporal term off this is ``run_tta`` itself, frame for frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.tta.anchors import observed_2d, place_anchors, smooth_centres, track_positions
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.optimise import run_tta
from mvhmr_logs.tta.output import TTAResult, combine_frames
from mvhmr_logs.tta.problem import places_virtual_body
from mvhmr_logs.tta.temporal import link_frames, smooth_positions
from mvhmr_logs.tta.warm import Converged, WarmStart

VIEW_PREFIX, VIRTUAL_PREFIX = "view.", "virtual."
SKELETON_FROM = 17  # joints3d: the 17 COCO keypoints, then the skeleton joints (tta/fused.py)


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
    before = dict(before or {})
    result = _fit(models, batch, config, persons, stamps, before)
    if mode != "calibrated" and config.weights.temporal > 0 and result.reference_system is not None:
        _smooth_positions(result, persons, timestamps_ns, config)
    return result, _last_fits(result, batch, persons, stamps, before)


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
) -> TTAResult:
    """``fit_sequence``'s result before the calibration-free smoothing; ``models``: backbone, body
    model, mode, device."""
    backbone, body_model, mode, device = models
    F = batch.num_frames
    frames = batch.frame_indices.cpu().numpy().astype(np.int64)
    tied = ties_over_time(config, mode)
    if config.warm_steps <= 0 and not tied:
        return run_tta(backbone, body_model, batch, config, mode=mode, device=device)
    max_gap_ns = config.temporal_max_gap_s * 1e9
    before = {p: c for p, c in before.items() if p in set(persons)}
    seen = observed_2d(batch)
    anchors = place_anchors(persons, frames, stamps, before, config, seen)
    if config.warm_steps <= 0:  # tied only: every frame cold, in one batch
        anchors = list(range(F))
    links = None
    if tied:  # every frame in the second batch, each tied where the 2D says its motion is smooth
        near = {p: (c.timestamp_ns, c.joints) for p, c in before.items()}
        links = link_frames(persons, frames.tolist(), stamps.tolist(), config.temporal_max_gap_s, near)
        links.centres = torch.as_tensor(smooth_centres(links, seen, frames, persons, before, config))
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
        return cold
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
    return result


def ties_over_time(config: TTAConfig, mode: str) -> bool:
    """Whether the temporal term applies: on, calibrated, with L_virtual_2d's placed virtual body."""
    return config.weights.temporal > 0 and places_virtual_body(config, mode == "calibrated")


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
    seen = observed_2d(batch)
    for person in sorted(set(persons)):
        last = track_positions(persons, frames, stamps, person)[-1]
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
