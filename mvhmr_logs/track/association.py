"""Which person in one camera is which in another, before any camera pose is known: the first
round of a self-calibrated rig with several people in view (``--mode self-calibrated --max-people N``).

Input per camera, over the same F frames: every person it detected (2D keypoints). The reference
camera is the one with the most keypoints. For each other camera, every pairing of a reference
person with one of that camera's people in the same frame is a candidate, and the keypoints of all
candidates go into one essential-matrix fit (OpenCV, RANSAC): over frames of people moving about,
one relative pose explains the right pairings and no single one the wrong ones, so the wrong ones
are its outliers. Each frame's people are then paired by least total epipolar distance (Hungarian,
gated at ``GATE_PX``). Two people alike in build and pose can explain each other: a camera facing
the reference across them sees the right pairings as the reference's camera turned about the people
would see the swapped ones, and RANSAC may settle on the swap. So up to ``HYPOTHESES`` essential
matrices are fitted, each to the candidates the ones before left out, and the one whose pairings lie
closest to their epipolar lines (median) wins: on the two-person test scene the swap the first fit
found for the opposite camera left 4.5 px, the right pairing 1.9 px. Epipolar distance cannot tell
apart two people on the same epipolar line; such pairings are few, the rig's robust adjustment
outweighs them, and the pipeline's second round pairs everyone again by triangulation on the
recovered rig (``PeopleTracker``).

The result is one slot per reference person and frame: that person's detection index in each
camera that has a partner for it, the correspondences ``recover_rig`` takes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from mvhmr_logs.track.observations import MIN_SHARED_POINTS, RANSAC_PX, normalised, undistorted_observations
from mvhmr_logs.types import CameraModel

GATE_PX = 3 * RANSAC_PX  # a pairing whose keypoints lie further than this from their epipolar lines is none
MIN_PAIR_POINTS = 5  # keypoints two detections must share to be paired
HYPOTHESES = 3  # essential matrices tried per camera, each on the candidates the ones before left


@dataclass
class Slot:
    """One person in one frame: ``persons`` camera → index of their detection in that frame."""

    frame: int
    persons: dict[str, int]


def associate_people(
    cameras: Mapping[str, CameraModel],
    people: Mapping[str, Sequence[np.ndarray]],
    min_confidence: float = 0.5,
) -> tuple[str, list[Slot]]:
    """(reference camera, slots) for ``people`` camera → per frame ``[P, K, 3]`` pixels (distorted)
    and confidence of the P people detected (P may be 0); every camera lists the same F frames."""
    names = sorted(people)
    counts = {c: [len(p) for p in people[c]] for c in names}
    points = {c: _flat(people[c]) for c in names}
    obs = {
        c: undistorted_observations(cameras, {c: points[c]}, min_confidence) for c in names if len(points[c])
    }
    K = next(p.shape[1] for c in names for p in people[c] if len(p))
    xn, ok, focal = {}, {}, {}
    for c, (uv, seen, intrinsics) in obs.items():
        xn[c] = normalised(uv[c], intrinsics[c]).reshape(-1, K, 2)
        ok[c] = seen[c].reshape(-1, K)
        focal[c] = float(intrinsics[c][0, 0])
    reference = max(obs, key=lambda c: int(ok[c].sum()))
    starts = {c: np.concatenate([[0], np.cumsum(counts[c])]) for c in names}
    slots = [
        Slot(f, {reference: i}) for f in range(len(counts[reference])) for i in range(counts[reference][f])
    ]
    for c in sorted(obs):
        if c == reference:
            continue
        pairs = _pair_with_reference(xn, ok, starts, reference, c, (focal[reference] + focal[c]) / 2)
        for slot in slots:
            j = pairs.get((slot.frame, slot.persons[reference]))
            if j is not None:
                slot.persons[c] = j
    return reference, slots


def _flat(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Every frame's people stacked ``[sum P, K, 3]`` (in frame order)."""
    arrays = [np.asarray(p, dtype=np.float64) for p in frames if len(p)]
    return np.concatenate(arrays) if arrays else np.zeros((0, 0, 3))


def _pair_with_reference(
    xn: Mapping[str, np.ndarray],
    ok: Mapping[str, np.ndarray],
    starts: Mapping[str, np.ndarray],
    reference: str,
    other: str,
    focal: float,
) -> dict[tuple[int, int], int]:
    """(frame, reference person) → ``other``'s person under the best of up to ``HYPOTHESES``
    essential matrices fitted to the candidate pairings' keypoints; no entry where the camera has no
    partner for that person."""
    rows = []  # (frame, reference person, other person, keypoint)
    for f in range(len(starts[reference]) - 1):
        for i in range(starts[reference][f], starts[reference][f + 1]):
            for j in range(starts[other][f], starts[other][f + 1]):
                for k in np.flatnonzero(ok[reference][i] & ok[other][j]):
                    rows.append((f, i, j, k))
    if len(rows) < MIN_SHARED_POINTS:
        return {}
    r = np.asarray(rows)
    a, b = xn[reference][r[:, 1], r[:, 3]], xn[other][r[:, 2], r[:, 3]]
    best: tuple[float, dict[tuple[int, int], int]] = (np.inf, {})
    fit = np.ones(len(r), dtype=bool)
    for _ in range(HYPOTHESES):
        if fit.sum() < MIN_SHARED_POINTS:
            break
        E, inliers = cv2.findEssentialMat(
            a[fit], b[fit], np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=RANSAC_PX / focal
        )
        if E is None:
            break
        distance_px = focal * _epipolar_distance(E[:3], a, b)
        cost, pairs = _pairs_under(distance_px, r, starts, reference, other)
        if cost < best[0]:
            best = (cost, pairs)
        fit[np.flatnonzero(fit)[inliers.ravel() > 0]] = False  # the next hypothesis: what this one left
    return best[1]


def _pairs_under(
    distance_px: np.ndarray,
    r: np.ndarray,
    starts: Mapping[str, np.ndarray],
    reference: str,
    other: str,
) -> tuple[float, dict[tuple[int, int], int]]:
    """Each frame's pairing by least total epipolar distance (``distance_px`` per candidate row), and
    the median distance over the rows of the pairs made (inf when none)."""
    pairs: dict[tuple[int, int], int] = {}
    paired = []
    for f in np.unique(r[:, 0]):
        refs = np.arange(starts[reference][f], starts[reference][f + 1])
        mine = np.arange(starts[other][f], starts[other][f + 1])
        cost = np.full((len(refs), len(mine)), np.inf)
        in_frame = r[:, 0] == f
        rows = {
            (p, q): distance_px[in_frame & (r[:, 1] == i) & (r[:, 2] == j)]
            for p, i in enumerate(refs)
            for q, j in enumerate(mine)
        }
        for (p, q), d in rows.items():
            if len(d) >= MIN_PAIR_POINTS:
                cost[p, q] = float(np.median(d))
        chosen, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
        for p, q in zip(chosen, cols, strict=True):
            if cost[p, q] <= GATE_PX:
                pairs[(int(f), int(refs[p] - starts[reference][f]))] = int(mine[q] - starts[other][f])
                paired.append(rows[(p, q)])
    return (float(np.median(np.concatenate(paired))) if paired else np.inf), pairs


def _epipolar_distance(E: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean distance (normalised image units) of ``b`` from the epipolar lines of ``a`` and of ``a``
    from those of ``b``, for normalised points ``[N, 2]``."""
    ah, bh = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    lines_b, lines_a = ah @ E.T, bh @ E
    algebraic = np.abs((bh * lines_b).sum(1))
    return 0.5 * algebraic * (1 / np.hypot(*lines_b[:, :2].T) + 1 / np.hypot(*lines_a[:, :2].T))
