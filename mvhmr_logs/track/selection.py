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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mvhmr_logs.body.sides import facing_direction, flip_permutation, part_flips, swapped
from mvhmr_logs.track.shape_swaps import fix_swaps_by_shape
from mvhmr_logs.track.state import array_from_json, array_to_json
from mvhmr_logs.track.triangulated import (
    fix_part_swaps,
    fix_swaps_calibrated,
    select_by_agreement,
    triangulate_picks,
    without_other_people,
)
from mvhmr_logs.track.views import (
    SelectionConfig,
    ViewGeometry,
    ViewMemory,
    box_height,
    keypoint_distance_rel,
    same_detection,
    size_centrality,
    view_cost,
)
from mvhmr_logs.types import CameraModel, Detections, PersonDetection

__all__ = ["SelectionConfig", "SelectionStats", "SubjectSelector", "same_detection"]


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
        self._views: dict[str, ViewMemory] = {}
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
            self._views[camera] = ViewMemory(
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
            picked, mirrored = fix_swaps_by_shape(picked, self.names, self._views, self.config)
            for camera in mirrored:
                self._count_swap(camera)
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
        geo = {v: ViewGeometry(cameras[v]) for v in views}
        candidates = {v: list(detections.per_camera[v]) for v in views}
        picks: dict[str, PersonDetection] = {}
        recent = self._recent(frame)
        if recent:
            for v in views:
                costs = self._gated_costs(geo[v], candidates[v], frame)
                if len(costs) and np.isfinite(costs).any():
                    picks[v] = candidates[v][int(np.argmin(costs))]
        if len(picks) < 2 and (self.reacquire or not recent):
            picks = select_by_agreement(candidates, geo, self.flip, self.config)
        if not picks:
            return {}
        if len(picks) >= 2 and self.fix_swaps:
            picks = self._fix_swaps_calibrated(picks, geo)
        picks = without_other_people(picks, geo, self.flip, self.config)
        if len(picks) >= 2:
            self._points3d = triangulate_picks(picks, geo, self.config.min_confidence)
            self._points3d_frame = frame
        return picks

    def match_costs(self, camera: CameraModel, persons: Sequence[PersonDetection], frame: int) -> np.ndarray:
        """Per person in ``camera``: how far (median reprojection error / box height, the better of as
        is and mirrored) it is from the subject's recent 3D keypoints; inf outside the tracking gate,
        or for every person when the subject was not triangulated recently."""
        if not self._recent(frame):
            return np.full(len(persons), np.inf)
        return self._gated_costs(ViewGeometry(camera), persons, frame)

    def _recent(self, frame: int) -> bool:
        return self._points3d is not None and frame - self._points3d_frame <= self.config.max_lost_frames

    def _gated_costs(self, geo: ViewGeometry, persons: Sequence[PersonDetection], frame: int) -> np.ndarray:
        cfg = self.config
        gate = cfg.track_gate_rel + cfg.gate_growth_rel * max(frame - self._points3d_frame - 1, 0)
        costs = np.array([
            min(geo.reprojection_rel(self._points3d, p.keypoints, cfg.min_confidence),
                geo.reprojection_rel(self._points3d, p.keypoints[self.flip], cfg.min_confidence))
            for p in persons
        ])
        return np.where(costs < gate, costs, np.inf)

    def _fix_swaps_calibrated(self, picks: dict[str, PersonDetection],
                              geo: dict[str, ViewGeometry]) -> dict[str, PersonDetection]:
        out, mirrored = fix_swaps_calibrated(
            picks, geo, self.names, self.flip, self._points3d, self.config.min_confidence
        )
        for v in mirrored:
            self._count_swap(v)
        if len(picks) < 3:
            return out
        out, part_view = fix_part_swaps(out, geo, self.parts, self.config)
        if part_view is not None:
            self.stats.part_swaps_corrected += 1
            self.stats.part_swaps_by_camera[part_view] = self.stats.part_swaps_by_camera.get(part_view, 0) + 1
        return out

    # -- per view -------------------------------------------------------------

    def _select_view(self, camera: str, persons: Sequence[PersonDetection], frame: int,
                     model: CameraModel | None, decide_side: bool = True) -> PersonDetection | None:
        cfg = self.config
        memory = self._views.get(camera)
        age = frame - memory.frame_index if memory is not None else None
        if memory is None or age > cfg.max_lost_frames:
            return max(persons, key=lambda p: size_centrality(p, model))
        gate = cfg.track_gate_rel + cfg.gate_growth_rel * max(age - 1, 0)
        best = None
        for person in persons:
            as_is = view_cost(person, memory, self.names, cfg)
            mirrored = swapped(person, self.names)
            flipped = view_cost(mirrored, memory, self.names, cfg)
            distance = min(keypoint_distance_rel(person.keypoints, memory, cfg.min_confidence),
                           keypoint_distance_rel(mirrored.keypoints, memory, cfg.min_confidence))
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
            self._views[camera] = ViewMemory(person.keypoints.copy(), box_height(person), facing, frame)

    def _count_swap(self, camera: str) -> None:
        self.stats.swaps_corrected += 1
        self.stats.swaps_by_camera[camera] = self.stats.swaps_by_camera.get(camera, 0) + 1

    def _count(self, detections: Detections, chosen: dict[str, PersonDetection]) -> None:
        self.stats.frames += 1
        for camera in detections.per_camera:
            self.stats.views_seen[camera] = self.stats.views_seen.get(camera, 0) + 1
            if camera in chosen:
                self.stats.subject_found[camera] = self.stats.subject_found.get(camera, 0) + 1
