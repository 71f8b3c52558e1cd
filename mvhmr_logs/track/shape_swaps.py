"""Uncalibrated views with 3D world landmarks: which side is which, from the bodies' shapes."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from mvhmr_logs.body.sides import swapped
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.track.views import SelectionConfig, ViewMemory, view_cost
from mvhmr_logs.types import PersonDetection


def fix_swaps_by_shape(
    picks: dict[str, PersonDetection], names: Sequence[str], memories: Mapping[str, ViewMemory],
    config: SelectionConfig,
) -> tuple[dict[str, PersonDetection], list[str]]:
    """Sides of uncalibrated views from their 3D world landmarks: one body, seen from V places
    (returns the picks and the views mirrored).

    Every view's landmarks are the same body up to a rotation, and a
    mirrored answer is not (its raised arm is the other one): each
    labelling is scored by the rigid-alignment residual summed over view
    pairs plus each view's recent-history cost (which also settles a
    labelling against its all-mirrored twin, equal in shape); with no
    history, fewer mirrored views win. Each view pair a labelling
    mirrors (one view of it or both) against the detector's labels costs
    ``shape_margin_m``: a gait's mirror image is nearly the same body
    (the left leg forward becomes the right one forward), so a small
    shape gain is noise (what a mirrored view gains, measured:
    docs/notes/code-figures.md).
    """
    views = [v for v, p in picks.items() if p.world_landmarks_m is not None]
    if len(views) < 2 or len(views) > 9:
        return picks, []
    options = {v: (picks[v], swapped(picks[v], names)) for v in views}
    pairs = list(itertools.combinations(range(len(views)), 2))
    x, y, w = [], [], []
    for a, b in pairs:
        for fa in (0, 1):
            for fb in (0, 1):
                pa, pb = options[views[a]][fa], options[views[b]][fb]
                x.append(pa.world_landmarks_m)
                y.append(pb.world_landmarks_m)
                w.append(np.minimum(pa.keypoints[:, 2], pb.keypoints[:, 2]) >= config.min_confidence)
    xt, yt = torch.as_tensor(np.stack(x)), torch.as_tensor(np.stack(y))
    wt = torch.as_tensor(np.stack(w), dtype=torch.float64) + 0.05  # occluded points count a little
    aligned = similarity_procrustes(xt, yt, wt, scaling=False).apply(xt)
    err = ((torch.linalg.norm(aligned - yt, dim=-1) * wt).sum(-1) / wt.sum(-1)).numpy().reshape(-1, 2, 2)
    # Each view's recent history (2D keypoints, facing) as a cost per side, in metres of shape
    # residual per unit; a labelling with fewer mirrored views wins exact ties.
    history = np.zeros((len(views), 2))
    for i, v in enumerate(views):
        memory = memories.get(v)
        if memory is not None:
            history[i] = [view_cost(options[v][flag], memory, names, config) for flag in (0, 1)]
    combos = np.array(list(itertools.product((0, 1), repeat=len(views))))
    cost = np.array([sum(err[k, c[a], c[b]] + config.shape_margin_m * (c[a] | c[b])
                         for k, (a, b) in enumerate(pairs))
                     + config.shape_history_m * history[np.arange(len(views)), c].sum()
                     + 1e-6 * c.sum() for c in combos])
    choice = combos[int(np.argmin(cost))]
    out, mirrored = dict(picks), []
    for v, flag in zip(views, choice, strict=True):
        if flag:
            out[v] = options[v][1]
            mirrored.append(v)
    return out, mirrored
