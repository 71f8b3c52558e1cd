"""Follow one subject across views and time, and undo whole-body left/right swaps.

Single-view detectors see bystanders, and BlazePose mirrors a body whose face
it cannot see (it takes a front view for a back view: the 2D labels swap
sides and its 3D world landmarks face the other way). ``SubjectSelector``
runs after the detector, frame by frame:

Calibrated views (extrinsics known, at least two with persons):
  1. *Which person.* With a 3D subject from a recent frame, each view takes
     the person whose keypoints best match its reprojection; otherwise the
     person agreeing with the most other views (two-view triangulation
     residual) wins, ties going to size and centrality, and each other view
     takes its person agreeing with that one.
  2. *Which side.* Every labelling (each view as is or mirrored) is
     triangulated, all in one batch; the lowest mean per-view median
     residual wins. A labelling and its all-mirrored twin fit equally well:
     the previous 3D subject picks between them when it clearly prefers one
     (every view mirrored at once), else the one with fewer mirrored views.
     Then an arms-only or legs-only mirror of one view is undone when it
     alone fits the other views far better (BlazePose sometimes mirrors
     one limb pair only).
Other views (no calibration, or the only calibrated one with a person):
  1. the person closest to this view's previous subject (keypoints, box
     height normalised), or, with none recent, the largest and most central;
  2. with two or more such views carrying 3D world landmarks: every
     labelling is scored by how well the views' metric 3D bodies agree
     after a rigid rotation (a mirrored answer is a different body: its
     raised arm is the other one) plus each view's history cost (below);
     with one view only: swapped when the mirrored labelling is closer to
     the previous frame, counting the 2D keypoints and the facing direction
     of the 3D world landmarks (a mirrored BlazePose body faces the other
     way; a side-on facing is no reference).

A person too far from the tracked subject is never taken: the view has no
subject for that frame rather than a bystander. ``Detections`` leave with
the subject first; views without one carry no persons.
"""

from __future__ import annotations

import functools
import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
import torch

from mvhmr_logs.detect.state import array_from_json, array_to_json
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.geometry.projection import camera_tensors, projection_matrix
from mvhmr_logs.geometry.triangulation import triangulate
from mvhmr_logs.types import CameraModel, Detections, PersonDetection

_MIRROR_PATTERNS = (
    (re.compile(r"left"), "right"), (re.compile(r"right"), "left"),
    (re.compile(r"Left"), "Right"), (re.compile(r"Right"), "Left"),
    (re.compile(r"^L_"), "R_"), (re.compile(r"^R_"), "L_"),
    (re.compile(r"^l_"), "r_"), (re.compile(r"^r_"), "l_"),
    (re.compile(r"^l(?=[a-z])"), "r"), (re.compile(r"^r(?=[a-z])"), "l"),
)


def flip_permutation(names: Sequence[str]) -> np.ndarray:
    """Index array mapping each keypoint to its left/right mirror (itself when unpaired).

    Understands ``left_x``/``right_x``, ``L_x``/``R_x``, ``l_x``/``r_x`` and
    ``lx``/``rx`` spellings; a name counts as paired only when its mirror is
    in ``names``.
    """
    return _flip(tuple(names)).copy()


@functools.lru_cache(maxsize=32)
def _flip(names: tuple[str, ...]) -> np.ndarray:
    index = {n: i for i, n in enumerate(names)}
    out = np.arange(len(names))
    for i, name in enumerate(names):
        for pattern, repl in _MIRROR_PATTERNS:
            if pattern.search(name):
                mirror = pattern.sub(repl, name, count=1)
                if mirror in index and mirror != name:
                    out[i] = index[mirror]
                    break
    if not np.array_equal(out[out], np.arange(len(names))):
        raise ValueError("left/right pairing of the keypoint names is not an involution")
    return out


def swapped(person: PersonDetection, names: Sequence[str]) -> PersonDetection:
    """``person`` with left and right exchanged.

    The 2D labels swap; the world landmarks (a mirrored body facing the wrong
    way) are reflected through the body's frontal plane, then relabelled, so
    that they face the other way with the same silhouette.
    """
    flip = flip_permutation(names)
    world = person.world_landmarks_m
    if world is not None:
        f = facing_direction(world, names)
        if f is not None:
            world = world - 2.0 * np.outer(world @ f, f)
        world = world[flip]
    return replace(person, keypoints=person.keypoints[flip], world_landmarks_m=world)


_PART_PATTERNS = {
    "arms": re.compile(r"shoulder|elbow|wrist|pinky|(?<!foot_)index|thumb|hand|finger", re.IGNORECASE),
    "legs": re.compile(r"hip|knee|ankle|heel|foot|toe|calc|meta|ASIS|PSIS", re.IGNORECASE),
}


def part_flips(names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per body part (``arms``, ``legs``), the permutation mirroring only that part's pairs."""
    flip = flip_permutation(names)
    out = {}
    for part, pattern in _PART_PATTERNS.items():
        perm = np.arange(len(names))
        for i, j in enumerate(flip):
            if j != i and pattern.search(names[i]) and pattern.search(names[int(j)]):
                perm[i] = j
        if (perm != np.arange(len(names))).any():
            out[part] = perm
    return out


def _side(name: str) -> str | None:
    """'L' or 'R' when ``name`` is a left or right keypoint by its spelling."""
    if re.search(r"left|Left|^L_|^l_|^l(?=[a-z])", name):
        return "L"
    if re.search(r"right|Right|^R_|^r_|^r(?=[a-z])", name):
        return "R"
    return None


def left_right_pairs(names: Sequence[str]) -> list[tuple[int, int]]:
    """(left index, right index) of every mirrored pair, in the order of the left names."""
    flip = flip_permutation(names)
    return [(i, int(flip[i])) for i, n in enumerate(names) if flip[i] != i and _side(n) == "L"]


def facing_direction(world_m: np.ndarray, names: Sequence[str]) -> np.ndarray | None:
    """Unit facing direction ``up × right`` of 3D landmarks (K, 3) in a right-handed frame, or None.

    ``up`` = shoulder centre − hip centre and ``right`` = the left→right
    shoulder and hip vectors summed, when the layout names them; otherwise
    the first half of the pairs (head end, by listing order) against the
    second half.
    """
    pairs = left_right_pairs(names)
    if len(pairs) < 2:
        return None
    torso = [pq for pq in pairs if re.search(r"shoulder|hip", names[pq[0]], re.IGNORECASE)
             and not re.search(r"ASIS|PSIS", names[pq[0]])]
    shoulders = [pq for pq in torso if "houlder" in names[pq[0]]]
    hips = [pq for pq in torso if re.search(r"hip", names[pq[0]], re.IGNORECASE)]
    if shoulders and hips:
        top, bottom, used = shoulders[:1], hips[:1], shoulders[:1] + hips[:1]
    else:
        half = len(pairs) // 2
        top, bottom, used = pairs[:half], pairs[half:], pairs

    def centre(group: list[tuple[int, int]]) -> np.ndarray:
        return np.mean([(world_m[i] + world_m[j]) / 2 for i, j in group], axis=0)

    up = centre(top) - centre(bottom)
    right = np.sum([world_m[j] - world_m[i] for i, j in used], axis=0)
    f = np.cross(up, right)
    norm = float(np.linalg.norm(f))
    return f / norm if np.isfinite(norm) and norm > 1e-9 else None


@dataclass(frozen=True)
class SelectionConfig:
    """Gates and weights of ``SubjectSelector`` (relative ones are in subject box heights)."""

    min_confidence: float = 0.5          # keypoints used for geometry
    agree_rel: float = 0.06              # two views agree below this residual / box height
    track_gate_rel: float = 0.25         # a person this far from the tracked subject is not it
    gate_growth_rel: float = 0.03        # the gate widens per frame the subject was not seen
    max_lost_frames: int = 30            # after this, re-acquire by size and centrality
    facing_weight: float = 0.5           # uncalibrated swap cost: 2D distance + this × facing angle / π
    decisive_depth: float = 0.3          # a facing counts as reference when |its depth component| ≥ this
    shape_history_m: float = 0.15        # uncalibrated views: metres of shape residual per unit history cost
    part_gain: float = 0.7               # calibrated: mirror one part when the residual drops below this ×
    swap_margin: float = 0.02            # uncalibrated: the mirrored labelling must win by this much
    shape_margin_m: float = 0.04         # uncalibrated views: shape residual (m) a view pair must gain per
                                         # view of it mirrored against the detector's labels


@dataclass
class _ViewMemory:
    keypoints: np.ndarray
    box_height: float
    facing: np.ndarray | None  # the last decisive facing (camera frame), not side-on; see _remember
    frame_index: int


@dataclass
class SelectionStats:
    frames: int = 0
    swaps_corrected: int = 0
    swaps_by_camera: dict[str, int] = field(default_factory=dict)
    part_swaps_corrected: int = 0        # arms-only or legs-only mirrors (calibrated)
    part_swaps_by_camera: dict[str, int] = field(default_factory=dict)
    subject_found: dict[str, int] = field(default_factory=dict)
    views_seen: dict[str, int] = field(default_factory=dict)


class SubjectSelector:
    """Stateful subject selection and swap fixing over a sequence of ``Detections``.

    ``names`` are the keypoint names of the detections' layout (for the
    left/right pairing). Call :meth:`update` once per frame set in time order;
    :meth:`reset` at discontinuities.
    """

    def __init__(self, names: Sequence[str], config: SelectionConfig = SelectionConfig(), *,
                 fix_swaps: bool = True, reacquire: bool = True) -> None:
        self.names = tuple(names)
        self.flip = flip_permutation(self.names)
        self.parts = part_flips(self.names)
        self.config = config
        self.fix_swaps = fix_swaps
        # False: while its 3D subject is recent, never fall back to whoever the views agree on
        # (several selectors share a frame: a newcomer is another selector's, not this one's)
        self.reacquire = reacquire
        self.stats = SelectionStats()
        self.reset()

    def reset(self) -> None:
        self._views: dict[str, _ViewMemory] = {}
        self._points3d: np.ndarray | None = None
        self._points3d_frame = -(10**9)

    # -- public ---------------------------------------------------------------

    @property
    def subject_points3d(self) -> np.ndarray | None:
        """The subject's last triangulated keypoints (K, 3), world metres, NaN where unseen; or None."""
        return self._points3d

    @property
    def subject_frame(self) -> int:
        """The frame index of ``subject_points3d`` (far in the past when there is none)."""
        return self._points3d_frame

    def state(self) -> dict[str, Any]:
        """Everything ``update`` remembers between frame sets (each view's last subject, the last 3D
        keypoints), JSON-ready, for ``restore``."""
        views = {
            camera: {
                "keypoints": array_to_json(m.keypoints),
                "box_height": m.box_height,
                "facing": None if m.facing is None else array_to_json(m.facing),
                "frame": m.frame_index,
            }
            for camera, m in self._views.items()
        }
        points = None if self._points3d is None else array_to_json(self._points3d)
        return {"views": views, "points3d": points, "frame": self._points3d_frame}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Go on from ``state`` (what ``state`` gave): the next ``update`` selects as this one would have."""
        self.reset()
        for camera, m in state["views"].items():
            facing = None if m["facing"] is None else array_from_json(m["facing"])
            self._views[camera] = _ViewMemory(
                array_from_json(m["keypoints"]), float(m["box_height"]), facing, int(m["frame"])
            )
        if state["points3d"] is not None:
            self._points3d = array_from_json(state["points3d"])
        self._points3d_frame = int(state["frame"])

    def seed(self, points3d: np.ndarray, frame: int) -> None:
        """Follow the subject whose keypoints (K, 3, world metres, NaN: unknown) were these at ``frame``."""
        self._points3d = np.asarray(points3d, dtype=np.float64).copy()
        self._points3d_frame = int(frame)

    def update(self, detections: Detections, cameras: Mapping[str, CameraModel]) -> Detections:
        """Subject first in every view where it is found; others after it; no persons elsewhere."""
        frame = detections.frame_index
        count = next((p.keypoints.shape[0] for ps in detections.per_camera.values() for p in ps), None)
        if count is not None and len(self.flip) != count:
            # The names do not describe these keypoints: select without left/right pairing.
            self.names = tuple(f"keypoint{i}" for i in range(count))
            self.flip = np.arange(count)
            self.parts = {}
        calibrated = [c for c, ps in detections.per_camera.items()
                      if ps and c in cameras and cameras[c].has_extrinsics and cameras[c].has_intrinsics]
        chosen: dict[str, PersonDetection] = {}
        if len(calibrated) >= 2:
            chosen.update(self._select_calibrated(detections, cameras, calibrated, frame))
        others = {c: ps for c, ps in detections.per_camera.items()
                  if ps and c not in chosen and not (c in calibrated and len(calibrated) >= 2)}
        # Two or more such views with 3D landmarks: their body shapes check each other's sides.
        by_shape = self.fix_swaps and sum(
            any(p.world_landmarks_m is not None for p in ps) for ps in others.values()) >= 2
        picked: dict[str, PersonDetection] = {}
        for camera, persons in others.items():
            person = self._select_view(camera, persons, frame, cameras.get(camera), decide_side=not by_shape)
            if person is not None:
                picked[camera] = person
        if by_shape:
            picked = self._fix_swaps_by_shape(picked)
        chosen.update(picked)
        self._remember(chosen, frame)
        self._count(detections, chosen)
        out: dict[str, tuple[PersonDetection, ...]] = {}
        for camera, persons in detections.per_camera.items():
            subject = chosen.get(camera)
            if subject is None:
                out[camera] = ()
            else:
                out[camera] = (subject, *[p for p in persons if not same_detection(p, subject)])
        return Detections(frame_index=frame, per_camera=out)

    # -- calibrated -----------------------------------------------------------

    def _select_calibrated(self, detections: Detections, cameras: Mapping[str, CameraModel],
                           views: list[str], frame: int) -> dict[str, PersonDetection]:
        geo = {v: _ViewGeometry(cameras[v]) for v in views}
        candidates = {v: list(detections.per_camera[v]) for v in views}
        picks: dict[str, PersonDetection] = {}
        recent = self._recent(frame)
        if recent:
            for v in views:
                costs = self._gated_costs(geo[v], candidates[v], frame)
                if len(costs) and np.isfinite(costs).any():
                    picks[v] = candidates[v][int(np.argmin(costs))]
        if len(picks) < 2 and (self.reacquire or not recent):
            picks = self._select_by_agreement(candidates, geo)
        if not picks:
            return {}
        if len(picks) >= 2 and self.fix_swaps:
            picks = self._fix_swaps_calibrated(picks, geo)
        picks = self._without_other_people(picks, geo)
        if len(picks) >= 2:
            self._points3d = self._triangulate(picks, geo)
            self._points3d_frame = frame
        return picks

    def _without_other_people(self, picks: dict[str, PersonDetection],
                              geo: dict[str, _ViewGeometry]) -> dict[str, PersonDetection]:
        """With three views or more whose triangulation some view's person is off (median reprojection
        error above ``track_gate_rel`` box heights, the better of as is and mirrored), drop the view whose
        removal leaves the others agreeing best, and again while three or more remain: someone standing
        beside the subject, along the epipolar lines of a camera pair, agrees with the subject in that pair
        (the depth absorbs it), and fusing the two gives a body of neither."""
        picks = dict(picks)
        while len(picks) >= 3 and self._disagreement(picks, geo) > self.config.track_gate_rel:
            rest = {view: self._disagreement({v: p for v, p in picks.items() if v != view}, geo)
                    for view in picks}
            del picks[min(rest, key=lambda view: rest[view])]
        return picks

    def _disagreement(self, picks: dict[str, PersonDetection], geo: dict[str, _ViewGeometry]) -> float:
        """The largest reprojection error (box heights) of a view's person on the views' triangulation."""
        points = self._triangulate(picks, geo)
        errors = [
            min(geo[view].reprojection_rel(points, kp, self.config.min_confidence)
                for kp in (person.keypoints, person.keypoints[self.flip]))
            for view, person in picks.items()
        ]
        finite = [e for e in errors if np.isfinite(e)]
        return max(finite) if finite else 0.0

    def match_costs(self, camera: CameraModel, persons: Sequence[PersonDetection], frame: int) -> np.ndarray:
        """Per person in ``camera``: how far (median reprojection error / box height, the better of as
        is and mirrored) it is from the subject's recent 3D keypoints; inf outside the tracking gate,
        or for every person when the subject was not triangulated recently."""
        if not self._recent(frame):
            return np.full(len(persons), np.inf)
        return self._gated_costs(_ViewGeometry(camera), persons, frame)

    def _recent(self, frame: int) -> bool:
        return self._points3d is not None and frame - self._points3d_frame <= self.config.max_lost_frames

    def _gated_costs(self, geo: _ViewGeometry, persons: Sequence[PersonDetection], frame: int) -> np.ndarray:
        cfg = self.config
        gate = cfg.track_gate_rel + cfg.gate_growth_rel * max(frame - self._points3d_frame - 1, 0)
        costs = np.array([
            min(geo.reprojection_rel(self._points3d, p.keypoints, cfg.min_confidence),
                geo.reprojection_rel(self._points3d, p.keypoints[self.flip], cfg.min_confidence))
            for p in persons
        ])
        return np.where(costs < gate, costs, np.inf)

    def _select_by_agreement(self, candidates: dict[str, list[PersonDetection]],
                             geo: dict[str, _ViewGeometry]) -> dict[str, PersonDetection]:
        cfg = self.config
        views = list(candidates)
        flat = [(v, p) for v in views for p in candidates[v]]
        n = len(flat)
        cost = np.full((n, n), np.inf)
        pairs = [(a, b) for a in range(n) for b in range(a + 1, n) if flat[a][0] != flat[b][0]]
        if pairs:
            # Every cross-view pair, as is and with the second person mirrored, in one batch.
            P, x, w = [], [], []
            for a, b in pairs:
                (va, pa), (vb, pb) = flat[a], flat[b]
                for kb in (pb.keypoints, pb.keypoints[self.flip]):
                    P.append(torch.stack([geo[va].P, geo[vb].P]))
                    xa, xb = geo[va].undistort(pa.keypoints[:, :2]), geo[vb].undistort(kb[:, :2])
                    x.append(torch.stack([xa, xb]))
                    w.append(np.stack([pa.keypoints[:, 2], kb[:, 2]]))
            residual = self._batch_residuals(torch.stack(P), torch.stack(x), np.stack(w)).reshape(-1, 2)
            for (a, b), r in zip(pairs, residual, strict=True):
                height = max(_box_height(flat[a][1]), _box_height(flat[b][1]), 1.0)
                cost[a, b] = cost[b, a] = float(r.min()) / height
        support = []
        for a, (va, pa) in enumerate(flat):
            agreeing = {}
            for b, (vb, _) in enumerate(flat):
                if vb != va and cost[a, b] < cfg.agree_rel:
                    agreeing[vb] = min(agreeing.get(vb, np.inf), cost[a, b])
            support.append((len(agreeing), _size_centrality(pa, geo[va].camera), a))
        _, _, seed = max(support)
        seed_view, seed_person = flat[seed]
        picks = {seed_view: seed_person}
        for v in views:
            if v == seed_view:
                continue
            options = [(cost[seed, b], flat[b][1]) for b in range(n) if flat[b][0] == v]
            best = min(options, key=lambda o: o[0])
            if best[0] < cfg.agree_rel * 2:
                picks[v] = best[1]
        return picks

    def _fix_swaps_calibrated(self, picks: dict[str, PersonDetection],
                              geo: dict[str, _ViewGeometry]) -> dict[str, PersonDetection]:
        views = list(picks)
        # A labelling and its all-flipped twin triangulate the same (mirrored) body equally well:
        # search with the first view as is, then choose between the best one and its twin.
        if len(views) <= 9:
            rests = itertools.product((False, True), repeat=len(views) - 1)
            combos = np.array([(False, *rest) for rest in rests])
            residual = self._residuals(views, self._labelled(picks, views, combos), geo)
            best = combos[int(np.argmin(residual))]
        else:  # many views: flip one view at a time while it helps
            best = np.zeros(len(views), dtype=bool)
            current = self._residuals(views, self._labelled(picks, views, best[None]), geo)[0]
            for i in range(1, len(views)):
                trial = best.copy()
                trial[i] = True
                value = self._residuals(views, self._labelled(picks, views, trial[None]), geo)[0]
                if value < current:
                    best, current = trial, value
        twins = np.stack([best, ~best])
        keypoints = self._labelled(picks, views, twins)
        # The previous 3D subject decides when it clearly does (the whole body mirrored in every
        # view at once), else the labelling with fewer swapped views.
        continuity = [self._continuity(views, keypoints[i], geo) for i in range(2)]
        lo, hi = sorted(range(2), key=lambda i: continuity[i])
        if continuity[hi] > 2.0 * continuity[lo] + 0.02:
            choice = twins[lo]
        else:
            choice = twins[min(range(2), key=lambda i: (int(twins[i].sum()), continuity[i]))]
        out = {}
        for v, s in zip(views, choice, strict=True):
            if s:
                out[v] = swapped(picks[v], self.names)
                self._count_swap(v)
            else:
                out[v] = picks[v]
        return self._fix_part_swaps(out, geo) if len(views) >= 3 else out

    def _fix_part_swaps(self, picks: dict[str, PersonDetection],
                        geo: dict[str, _ViewGeometry]) -> dict[str, PersonDetection]:
        """Mirror only the arms or only the legs of a view when that alone fits the others far better.

        BlazePose sometimes mirrors one limb pair and not the rest; with the
        whole-body labelling settled, each (view, part) alternative is tried
        against the other views as they are, all in one batch.
        """
        if not self.parts:
            return picks
        views = list(picks)
        base = np.stack([picks[v].keypoints for v in views])
        best, best_gain = None, self.config.part_gain
        for part, perm in self.parts.items():
            idx = np.nonzero(perm != np.arange(len(perm)))[0]  # judged on the part's own points
            trials = [base[:, idx]]
            for i in range(len(views)):
                trial = base.copy()
                trial[i] = base[i][perm]
                trials.append(trial[:, idx])
            residual = self._residuals(views, np.stack(trials), geo)
            gain = residual[1:] / max(float(residual[0]), 1e-9)
            i = int(np.argmin(gain))
            if gain[i] < best_gain:
                best, best_gain = (i, views[i], part, perm), float(gain[i])
        if best is None:
            return picks
        _, v, part, perm = best
        person = picks[v]
        world = person.world_landmarks_m[perm] if person.world_landmarks_m is not None else None
        picks = dict(picks)
        picks[v] = replace(person, keypoints=person.keypoints[perm], world_landmarks_m=world)
        self.stats.part_swaps_corrected += 1
        self.stats.part_swaps_by_camera[v] = self.stats.part_swaps_by_camera.get(v, 0) + 1
        return picks

    def _labelled(self, picks: dict[str, PersonDetection], views: list[str],
                  combos: np.ndarray) -> np.ndarray:
        """(C, V, K, 3) keypoints of ``picks`` with view v mirrored where ``combos[c, v]``."""
        return np.stack([[picks[v].keypoints[self.flip] if flag else picks[v].keypoints
                          for v, flag in zip(views, row, strict=True)] for row in combos])

    def _continuity(self, views: list[str], keypoints: np.ndarray, geo: dict[str, _ViewGeometry]) -> float:
        if self._points3d is None:
            return 0.0
        conf = self.config.min_confidence
        return float(np.mean([geo[v].reprojection_rel(self._points3d, keypoints[i], conf)
                              for i, v in enumerate(views)]))

    def _residuals(self, views: list[str], keypoints: np.ndarray,
                   geo: dict[str, _ViewGeometry]) -> np.ndarray:
        """Mean over views of the median reprojection residual (px), per labelling.

        ``keypoints`` (C, V, K, 3) → (C,).
        """
        P = torch.stack([geo[v].P for v in views])  # (V, 3, 4)
        x = torch.stack([geo[v].undistort(keypoints[:, i, :, :2]) for i, v in enumerate(views)], dim=1)
        return self._batch_residuals(P.expand(len(keypoints), -1, -1, -1), x, keypoints[..., 2])

    def _batch_residuals(self, P: torch.Tensor, x: torch.Tensor, conf: np.ndarray) -> np.ndarray:
        """``P`` (C, V, 3, 4), undistorted ``x`` (C, V, K, 2), ``conf`` (C, V, K) → (C,) residuals (px)."""
        w = torch.as_tensor((conf >= self.config.min_confidence).astype(np.float64))
        tri = triangulate(P, x, w)
        nan = torch.full_like(tri.residual_px, float("nan"))
        res = torch.where(tri.valid[:, None, :], tri.residual_px, nan)
        per_view = torch.nanmedian(res, dim=-1).values  # (C, V)
        return torch.nan_to_num(per_view, nan=1e6).mean(dim=-1).numpy()

    def _triangulate(self, picks: dict[str, PersonDetection], geo: dict[str, _ViewGeometry]) -> np.ndarray:
        views = list(picks)
        P = torch.stack([geo[v].P for v in views])
        x = torch.stack([geo[v].undistort(picks[v].keypoints[None, :, :2])[0] for v in views])
        w = torch.as_tensor(np.stack([(picks[v].keypoints[:, 2] >= self.config.min_confidence)
                                      .astype(np.float64) for v in views]))
        tri = triangulate(P, x, w)
        points = tri.points.numpy().copy()
        points[~tri.valid.numpy()] = np.nan
        return points

    # -- per view -------------------------------------------------------------

    def _select_view(self, camera: str, persons: Sequence[PersonDetection], frame: int,
                     model: CameraModel | None, decide_side: bool = True) -> PersonDetection | None:
        cfg = self.config
        memory = self._views.get(camera)
        age = frame - memory.frame_index if memory is not None else None
        if memory is None or age > cfg.max_lost_frames:
            return max(persons, key=lambda p: _size_centrality(p, model))
        gate = cfg.track_gate_rel + cfg.gate_growth_rel * max(age - 1, 0)
        best = None
        for person in persons:
            as_is = self._view_cost(person, memory)
            mirrored = swapped(person, self.names)
            flipped = self._view_cost(mirrored, memory)
            distance = min(_keypoint_distance_rel(person.keypoints, memory, cfg.min_confidence),
                           _keypoint_distance_rel(mirrored.keypoints, memory, cfg.min_confidence))
            if distance >= gate:
                continue
            use_flip = decide_side and self.fix_swaps and flipped + cfg.swap_margin < as_is
            candidate = (min(as_is, flipped), mirrored if use_flip else person, use_flip)
            if best is None or candidate[0] < best[0]:
                best = candidate
        if best is None:
            return None
        if best[2]:
            self._count_swap(camera)
        return best[1]

    def _fix_swaps_by_shape(self, picks: dict[str, PersonDetection]) -> dict[str, PersonDetection]:
        """Sides of uncalibrated views from their 3D world landmarks: one body, seen from V places.

        Every view's landmarks are the same body up to a rotation, and a
        mirrored answer is not (its raised arm is the other one): each
        labelling is scored by the rigid-alignment residual summed over view
        pairs plus each view's recent-history cost (which also settles a
        labelling against its all-mirrored twin, equal in shape); with no
        history, fewer mirrored views win. Each view pair a labelling
        mirrors (one view of it or both) against the detector's labels costs
        ``shape_margin_m``: a gait's mirror image is nearly the same body
        (the left leg forward becomes the right one forward), so a small
        shape gain is noise. On the shared recording a view BlazePose
        mirrored gains 0.10-0.14 m per pair with it; on a rendered gait
        (``mvhmr-logs demo``, BlazePose right in every view) a labelling
        mirroring two views won by about 0.01 m per pair, and the history then
        carried every view mirrored.
        """
        views = [v for v, p in picks.items() if p.world_landmarks_m is not None]
        if len(views) < 2 or len(views) > 9:
            return picks
        options = {v: (picks[v], swapped(picks[v], self.names)) for v in views}
        pairs = list(itertools.combinations(range(len(views)), 2))
        x, y, w = [], [], []
        for a, b in pairs:
            for fa in (0, 1):
                for fb in (0, 1):
                    pa, pb = options[views[a]][fa], options[views[b]][fb]
                    x.append(pa.world_landmarks_m)
                    y.append(pb.world_landmarks_m)
                    w.append(np.minimum(pa.keypoints[:, 2], pb.keypoints[:, 2]) >= self.config.min_confidence)
        xt, yt = torch.as_tensor(np.stack(x)), torch.as_tensor(np.stack(y))
        wt = torch.as_tensor(np.stack(w), dtype=torch.float64) + 0.05  # occluded points count a little
        aligned = similarity_procrustes(xt, yt, wt, scaling=False).apply(xt)
        err = ((torch.linalg.norm(aligned - yt, dim=-1) * wt).sum(-1) / wt.sum(-1)).numpy().reshape(-1, 2, 2)
        # Each view's recent history (2D keypoints, facing) as a cost per side, in metres of shape
        # residual per unit; a labelling with fewer mirrored views wins exact ties.
        history = np.zeros((len(views), 2))
        for i, v in enumerate(views):
            memory = self._views.get(v)
            if memory is not None:
                history[i] = [self._view_cost(options[v][flag], memory) for flag in (0, 1)]
        combos = np.array(list(itertools.product((0, 1), repeat=len(views))))
        cost = np.array([sum(err[k, c[a], c[b]] + self.config.shape_margin_m * (c[a] | c[b])
                             for k, (a, b) in enumerate(pairs))
                         + self.config.shape_history_m * history[np.arange(len(views)), c].sum()
                         + 1e-6 * c.sum() for c in combos])
        choice = combos[int(np.argmin(cost))]
        out = dict(picks)
        for v, flag in zip(views, choice, strict=True):
            if flag:
                out[v] = options[v][1]
                self._count_swap(v)
        return out

    def _view_cost(self, person: PersonDetection, memory: _ViewMemory) -> float:
        cost = _keypoint_distance_rel(person.keypoints, memory, self.config.min_confidence)
        if person.world_landmarks_m is not None and memory.facing is not None:
            facing = facing_direction(person.world_landmarks_m, self.names)
            if facing is not None:
                angle = float(np.arccos(np.clip(facing @ memory.facing, -1.0, 1.0)))
                cost += self.config.facing_weight * angle / np.pi
        return cost

    # -- bookkeeping ----------------------------------------------------------

    def _remember(self, chosen: dict[str, PersonDetection], frame: int) -> None:
        # A side-on body (facing across the viewing ray) looks the same mirrored: its facing is no
        # reference, and the last decisive one is kept so that a mirror right after it is caught.
        for camera, person in chosen.items():
            facing = (facing_direction(person.world_landmarks_m, self.names)
                      if person.world_landmarks_m is not None else None)
            previous = self._views.get(camera)
            if facing is None or abs(float(facing[2])) < self.config.decisive_depth:
                facing = previous.facing if previous is not None else None
            self._views[camera] = _ViewMemory(person.keypoints.copy(), _box_height(person), facing, frame)

    def _count_swap(self, camera: str) -> None:
        self.stats.swaps_corrected += 1
        self.stats.swaps_by_camera[camera] = self.stats.swaps_by_camera.get(camera, 0) + 1

    def _count(self, detections: Detections, chosen: dict[str, PersonDetection]) -> None:
        self.stats.frames += 1
        for camera in detections.per_camera:
            self.stats.views_seen[camera] = self.stats.views_seen.get(camera, 0) + 1
            if camera in chosen:
                self.stats.subject_found[camera] = self.stats.subject_found.get(camera, 0) + 1


class _ViewGeometry:
    """One calibrated camera: undistortion (OpenCV, memoised) and ``P = K [R | t]``."""

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        t = camera_tensors(camera, dtype=torch.float64)
        self.P = projection_matrix(t["K"], t["R"], t["t"])
        self._P = self.P.numpy()
        self._K = np.asarray(camera.K, dtype=np.float64)
        self._D = np.asarray(camera.D, dtype=np.float64) if t["D"] is not None else None
        self._model = camera.distortion_model
        self._memo: dict[bytes, np.ndarray] = {}

    def _undistort_rows(self, row: np.ndarray) -> np.ndarray:
        if self._D is None or self._model == "none":
            return row
        pts = row.reshape(-1, 1, 2)
        if self._model == "equidistant":
            out = cv2.fisheye.undistortPoints(pts, self._K, self._D[:4], P=self._K)
        else:
            out = cv2.undistortPoints(pts, self._K, self._D, P=self._K)
        return out.reshape(-1, 2)

    def undistort(self, xy: np.ndarray) -> torch.Tensor:
        """(..., K, 2) distorted pixels → undistorted pixels (tensor).

        Memoised per point set: the swap search asks for the same few sets
        (each person, as is and mirrored) many times per frame.
        """
        xy = np.asarray(xy, dtype=np.float64)
        rows = xy.reshape(-1, *xy.shape[-2:])
        out = []
        for row in rows:
            key = row.tobytes()
            if key not in self._memo:
                self._memo[key] = self._undistort_rows(row)
            out.append(self._memo[key])
        return torch.as_tensor(np.stack(out).reshape(*xy.shape))

    def reprojection_rel(self, points3d: np.ndarray, keypoints: np.ndarray, min_conf: float) -> float:
        """Median distance of ``keypoints`` (K, 3) to the projection of ``points3d`` (K, 3) / their height."""
        ok = (keypoints[:, 2] >= min_conf) & np.isfinite(points3d).all(axis=1)
        if ok.sum() < 3:
            return np.inf
        Xh = np.concatenate([points3d[ok], np.ones((int(ok.sum()), 1))], axis=1) @ self._P.T
        if bool((Xh[:, 2] <= 0).any()):
            return np.inf
        uv = Xh[:, :2] / Xh[:, 2:]
        seen = self.undistort(keypoints[:, :2]).numpy()[ok]
        height = float(np.ptp(keypoints[ok, 1]))
        return float(np.median(np.linalg.norm(uv - seen, axis=1))) / max(height, 1.0)


def _box_height(person: PersonDetection) -> float:
    return float(person.bbox_xyxy[3] - person.bbox_xyxy[1])


def _size_centrality(person: PersonDetection, camera: CameraModel | None) -> float:
    """Box area relative to the image times closeness of its centre to the image centre.

    Without the image size (no camera model) only the pixel area counts.
    """
    box = person.bbox_xyxy
    area = float((box[2] - box[0]) * (box[3] - box[1]))
    if camera is None or camera.width <= 0 or camera.height <= 0:
        return area
    centre = np.array([(box[0] + box[2]) / 2 / camera.width, (box[1] + box[3]) / 2 / camera.height])
    closeness = 1.0 - min(float(np.linalg.norm(centre - 0.5)) / 0.7071, 1.0)
    return area / (camera.width * camera.height) * closeness


def _keypoint_distance_rel(keypoints: np.ndarray, memory: _ViewMemory, min_conf: float) -> float:
    ok = (keypoints[:, 2] >= min_conf) & (memory.keypoints[:, 2] >= min_conf)
    if ok.sum() < 3:
        ok = np.ones(len(keypoints), dtype=bool)
    d = np.linalg.norm(keypoints[ok, :2] - memory.keypoints[ok, :2], axis=1)
    return float(np.median(d)) / max(memory.box_height, 1.0)


def same_detection(a: PersonDetection, b: PersonDetection) -> bool:
    """Whether ``b`` is ``a``, or ``a`` relabelled (mirrored sides keep the box and track id)."""
    return a.track_id == b.track_id and np.allclose(a.bbox_xyxy, b.bbox_xyxy)
