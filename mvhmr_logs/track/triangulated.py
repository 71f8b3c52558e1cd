"""Calibrated views (extrinsics known): which person is the subject and which side is which, judged
by how well the views' keypoints triangulate (see ``track/selection.py`` for the method).

``geo`` maps each view to its ``ViewGeometry``; ``flip`` is the layout's left/right permutation.
Residuals are pixels (undistorted), relative costs are in box heights.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
import torch

from mvhmr_logs.body.sides import swapped
from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.track.views import SelectionConfig, ViewGeometry, box_height, size_centrality
from mvhmr_logs.types import PersonDetection

Picks = dict[str, PersonDetection]
Geometry = Mapping[str, ViewGeometry]


def batch_residuals(P: torch.Tensor, x: torch.Tensor, conf: np.ndarray, min_confidence: float) -> np.ndarray:
    """``P`` (C, V, 3, 4), undistorted ``x`` (C, V, K, 2), ``conf`` (C, V, K) → (C,) residuals (px)."""
    w = torch.as_tensor((conf >= min_confidence).astype(np.float64))
    tri = triangulate(P, x, w)
    nan = torch.full_like(tri.residual_px, float("nan"))
    res = torch.where(tri.valid[:, None, :], tri.residual_px, nan)
    per_view = torch.nanmedian(res, dim=-1).values  # (C, V)
    return torch.nan_to_num(per_view, nan=1e6).mean(dim=-1).numpy()


def residuals(views: list[str], keypoints: np.ndarray, geo: Geometry, min_confidence: float) -> np.ndarray:
    """Mean over views of the median reprojection residual (px), per labelling.

    ``keypoints`` (C, V, K, 3) → (C,).
    """
    P = torch.stack([geo[v].P for v in views])  # (V, 3, 4)
    x = torch.stack([geo[v].undistort(keypoints[:, i, :, :2]) for i, v in enumerate(views)], dim=1)
    return batch_residuals(P.expand(len(keypoints), -1, -1, -1), x, keypoints[..., 2], min_confidence)


def triangulate_picks(picks: Picks, geo: Geometry, min_confidence: float) -> np.ndarray:
    """(K, 3) world points of the picked persons' keypoints, NaN where fewer than two views saw one."""
    views = list(picks)
    P = torch.stack([geo[v].P for v in views])
    x = torch.stack([geo[v].undistort(picks[v].keypoints[None, :, :2])[0] for v in views])
    w = torch.as_tensor(np.stack([(picks[v].keypoints[:, 2] >= min_confidence)
                                  .astype(np.float64) for v in views]))
    tri = triangulate(P, x, w)
    points = tri.points.numpy().copy()
    points[~tri.valid.numpy()] = np.nan
    return points


def without_other_people(picks: Picks, geo: Geometry, flip: np.ndarray, config: SelectionConfig) -> Picks:
    """With three views or more whose triangulation some view's person is off (median reprojection
    error above ``track_gate_rel`` box heights, the better of as is and mirrored), drop the view whose
    removal leaves the others agreeing best, and again while three or more remain: someone standing
    beside the subject, along the epipolar lines of a camera pair, agrees with the subject in that pair
    (the depth absorbs it), and fusing the two gives a body of neither."""
    picks = dict(picks)
    while len(picks) >= 3 and disagreement(picks, geo, flip, config) > config.track_gate_rel:
        rest = {view: disagreement({v: p for v, p in picks.items() if v != view}, geo, flip, config)
                for view in picks}
        del picks[min(rest, key=lambda view: rest[view])]
    return picks


def disagreement(picks: Picks, geo: Geometry, flip: np.ndarray, config: SelectionConfig) -> float:
    """The largest reprojection error (box heights) of a view's person on the views' triangulation."""
    points = triangulate_picks(picks, geo, config.min_confidence)
    errors = [
        min(geo[view].reprojection_rel(points, kp, config.min_confidence)
            for kp in (person.keypoints, person.keypoints[flip]))
        for view, person in picks.items()
    ]
    finite = [e for e in errors if np.isfinite(e)]
    return max(finite) if finite else 0.0


def select_by_agreement(candidates: Mapping[str, list[PersonDetection]], geo: Geometry, flip: np.ndarray,
                        config: SelectionConfig) -> Picks:
    """The person agreeing with the most other views (two-view triangulation residual, as is or
    mirrored), ties to size and centrality, and each other view's person agreeing with that one."""
    views = list(candidates)
    flat = [(v, p) for v in views for p in candidates[v]]
    cost = _pair_costs(flat, geo, flip, config.min_confidence)
    support = []
    for a, (va, pa) in enumerate(flat):
        agreeing: dict[str, float] = {}
        for b, (vb, _) in enumerate(flat):
            if vb != va and cost[a, b] < config.agree_rel:
                agreeing[vb] = min(agreeing.get(vb, np.inf), cost[a, b])
        support.append((len(agreeing), size_centrality(pa, geo[va].camera), a))
    _, _, seed = max(support)
    seed_view, seed_person = flat[seed]
    picks = {seed_view: seed_person}
    for v in views:
        if v == seed_view:
            continue
        options = [(cost[seed, b], flat[b][1]) for b in range(len(flat)) if flat[b][0] == v]
        best = min(options, key=lambda o: o[0])
        if best[0] < config.agree_rel * 2:
            picks[v] = best[1]
    return picks


def _pair_costs(flat: Sequence[tuple[str, PersonDetection]], geo: Geometry, flip: np.ndarray,
                min_confidence: float) -> np.ndarray:
    """(N, N) two-view residual / box height of every cross-view pair of ``flat``, inf elsewhere."""
    n = len(flat)
    cost = np.full((n, n), np.inf)
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n) if flat[a][0] != flat[b][0]]
    if pairs:
        # Every cross-view pair, as is and with the second person mirrored, in one batch.
        P, x, w = [], [], []
        for a, b in pairs:
            (va, pa), (vb, pb) = flat[a], flat[b]
            for kb in (pb.keypoints, pb.keypoints[flip]):
                P.append(torch.stack([geo[va].P, geo[vb].P]))
                xa, xb = geo[va].undistort(pa.keypoints[:, :2]), geo[vb].undistort(kb[:, :2])
                x.append(torch.stack([xa, xb]))
                w.append(np.stack([pa.keypoints[:, 2], kb[:, 2]]))
        residual = batch_residuals(torch.stack(P), torch.stack(x), np.stack(w), min_confidence).reshape(-1, 2)
        for (a, b), r in zip(pairs, residual, strict=True):
            height = max(box_height(flat[a][1]), box_height(flat[b][1]), 1.0)
            cost[a, b] = cost[b, a] = float(r.min()) / height
    return cost


def labelled(picks: Picks, views: list[str], combos: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """(C, V, K, 3) keypoints of ``picks`` with view v mirrored where ``combos[c, v]``."""
    return np.stack([[picks[v].keypoints[flip] if flag else picks[v].keypoints
                      for v, flag in zip(views, row, strict=True)] for row in combos])


def best_labelling(picks: Picks, geo: Geometry, flip: np.ndarray, min_confidence: float) -> np.ndarray:
    """(V,) which views of ``picks`` to mirror for the lowest residual, the first view as is: a
    labelling and its all-flipped twin triangulate the same (mirrored) body equally well."""
    views = list(picks)
    if len(views) <= 9:
        rests = itertools.product((False, True), repeat=len(views) - 1)
        combos = np.array([(False, *rest) for rest in rests])
        residual = residuals(views, labelled(picks, views, combos, flip), geo, min_confidence)
        return combos[int(np.argmin(residual))]
    # many views: flip one view at a time while it helps
    best = np.zeros(len(views), dtype=bool)
    current = residuals(views, labelled(picks, views, best[None], flip), geo, min_confidence)[0]
    for i in range(1, len(views)):
        trial = best.copy()
        trial[i] = True
        value = residuals(views, labelled(picks, views, trial[None], flip), geo, min_confidence)[0]
        if value < current:
            best, current = trial, value
    return best


def continuity(views: list[str], keypoints: np.ndarray, geo: Geometry, points3d: np.ndarray | None,
               min_confidence: float) -> float:
    """Mean relative reprojection error of ``keypoints`` (V, K, 3) on the previous 3D subject (0 without)."""
    if points3d is None:
        return 0.0
    return float(np.mean([geo[v].reprojection_rel(points3d, keypoints[i], min_confidence)
                          for i, v in enumerate(views)]))


def fix_swaps_calibrated(picks: Picks, geo: Geometry, names: Sequence[str], flip: np.ndarray,
                         points3d: np.ndarray | None, min_confidence: float) -> tuple[Picks, list[str]]:
    """``picks`` with whole-body left/right swaps undone, and the views mirrored."""
    views = list(picks)
    best = best_labelling(picks, geo, flip, min_confidence)
    twins = np.stack([best, ~best])
    keypoints = labelled(picks, views, twins, flip)
    # The previous 3D subject decides when it clearly does (the whole body mirrored in every
    # view at once), else the labelling with fewer swapped views.
    fits = [continuity(views, keypoints[i], geo, points3d, min_confidence) for i in range(2)]
    lo, hi = sorted(range(2), key=lambda i: fits[i])
    if fits[hi] > 2.0 * fits[lo] + 0.02:
        choice = twins[lo]
    else:
        choice = twins[min(range(2), key=lambda i: (int(twins[i].sum()), fits[i]))]
    out, mirrored = {}, []
    for v, s in zip(views, choice, strict=True):
        if s:
            out[v] = swapped(picks[v], names)
            mirrored.append(v)
        else:
            out[v] = picks[v]
    return out, mirrored


def fix_part_swaps(picks: Picks, geo: Geometry, parts: Mapping[str, np.ndarray],
                   config: SelectionConfig) -> tuple[Picks, str | None]:
    """Mirror only the arms or only the legs of a view when that alone fits the others far better;
    returns the picks and the view mirrored so (None when none).

    BlazePose sometimes mirrors one limb pair and not the rest; with the
    whole-body labelling settled, each (view, part) alternative is tried
    against the other views as they are, all in one batch.
    """
    if not parts:
        return picks, None
    views = list(picks)
    base = np.stack([picks[v].keypoints for v in views])
    best, best_gain = None, config.part_gain
    for part, perm in parts.items():
        idx = np.nonzero(perm != np.arange(len(perm)))[0]  # judged on the part's own points
        trials = [base[:, idx]]
        for i in range(len(views)):
            trial = base.copy()
            trial[i] = base[i][perm]
            trials.append(trial[:, idx])
        residual = residuals(views, np.stack(trials), geo, config.min_confidence)
        gain = residual[1:] / max(float(residual[0]), 1e-9)
        i = int(np.argmin(gain))
        if gain[i] < best_gain:
            best, best_gain = (i, views[i], part, perm), float(gain[i])
    if best is None:
        return picks, None
    _, v, part, perm = best
    person = picks[v]
    world = person.world_landmarks_m[perm] if person.world_landmarks_m is not None else None
    picks = dict(picks)
    picks[v] = replace(person, keypoints=person.keypoints[perm], world_landmarks_m=world)
    return picks, v
