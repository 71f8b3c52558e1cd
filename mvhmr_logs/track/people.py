"""Follow several people across calibrated views and time, each under its own person id.

``PeopleTracker`` keeps one ``SubjectSelector`` per tracked person. Per frame set:

1. *The tracked.* In every view, the tracked people and the detections are
   paired so that the sum of their distances (each detection against the
   reprojection of a person's last 3D keypoints, within that person's gate, see
   ``SelectionConfig``) is least (``scipy.optimize.linear_sum_assignment``): a
   person hidden behind another leaves the other's detection to them. Each
   person's selector then takes their detections and undoes that person's
   left/right swaps. A tracked
   person never takes someone the views merely agree on (``reacquire=False``),
   so a newcomer is not mistaken for a person who stepped out of view.
2. *Newcomers.* While fewer than ``max_people`` are tracked, the detections left
   over are searched for a person that at least two calibrated views agree on
   (two-view triangulation residual, as the single-subject selector's first
   frame); such a person gets the next unused id, unless in every view they lie
   mostly inside the box of someone found in this frame set, or a quarter of
   their keypoints lie within 0.2 m of that person's (a detector's second reading
   of part of someone's body: two heads are never in one place).
3. *The lost.* A person unseen in two views for more than ``max_lost_frames``
   frame sets is dropped; if they come back, they come back under a new id.

Ids are never reused within a run. ``state`` / ``restore`` carry the tracked
people's last 3D keypoints over a resume, so a resumed run keeps its ids.
Calibrated views only: without extrinsics nothing says which detection in one
view is which in another (a self-calibrated run first recovers the poses from
the people, track/association.py and calib/rig.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvhmr_logs.geometry.boxes import covered_share
from mvhmr_logs.track.selection import SelectionConfig, SubjectSelector, same_detection
from mvhmr_logs.types import CameraModel, Detections, PersonDetection

MIN_VIEWS_NEW = 2  # calibrated views that must agree on a newcomer
UNPAIRABLE = 1e6  # the assignment's cost for a pair outside the person's gate (such pairs are dropped)
INSIDE_OTHER = 0.6  # a newcomer's box this much inside a found person's box, in every view: not a newcomer
SAME_PLACE_M = 0.2  # a newcomer with a quarter of its keypoints this close to someone's: not a newcomer


class PeopleTracker:
    """Up to ``max_people`` people over a sequence of ``Detections`` (call ``update`` in time order).

    ``names``: the keypoint names of the detections' layout (for left/right pairing).
    """

    def __init__(
        self, names: Sequence[str], max_people: int, config: SelectionConfig = SelectionConfig()
    ) -> None:
        if max_people < 1:
            raise ValueError(f"max_people must be at least 1, got {max_people}")
        self.names = tuple(names)
        self.max_people = max_people
        self.config = config
        self._people: dict[int, SubjectSelector] = {}
        self._next_id = 0

    def update(self, detections: Detections, cameras: Mapping[str, CameraModel]) -> dict[int, Detections]:
        """Person id → that person's ``Detections`` (their detection alone in each view that sees them,
        no persons elsewhere), for every person found in this frame set; ascending ids."""
        frame = detections.frame_index
        lost = self.config.max_lost_frames
        for pid in [p for p, s in self._people.items() if frame - s.subject_frame > lost]:
            del self._people[pid]
        pool = {c: list(ps) for c, ps in detections.per_camera.items()}
        found: dict[int, Detections] = {}
        for pid, own in self._assign(frame, pool, cameras).items():
            picks = self._take(self._people[pid], frame, own, cameras)
            _drop_taken(pool, picks)
            if picks:
                found[pid] = self._alone(detections, picks)
        # every leftover person may seed a newcomer; one that no second view agrees on is passed over
        while len(self._people) < self.max_people and _calibrated_views(pool, cameras) >= MIN_VIEWS_NEW:
            selector = SubjectSelector(self.names, self.config, reacquire=False)
            picks = self._take(selector, frame, pool, cameras)
            if not picks:
                break
            _drop_taken(pool, picks)
            if sum(_calibrated(c, cameras) for c in picks) < MIN_VIEWS_NEW:
                continue  # the lone pick is out of the pool: the next candidate's turn
            if _within_others(picks, found.values()) or _coincides(
                selector.subject_points3d, [self._people[p].subject_points3d for p in found]
            ):
                continue  # a second reading of someone found (part of their body): no one new
            pid, self._next_id = self._next_id, self._next_id + 1
            self._people[pid] = selector
            found[pid] = self._alone(detections, picks)
        return dict(sorted(found.items()))

    @property
    def tracked_ids(self) -> set[int]:
        """The ids of the people tracked now (seen recently enough to be followed)."""
        return set(self._people)

    def points_of(self, pid: int) -> np.ndarray | None:
        """Person ``pid``'s last triangulated keypoints (K, 3), world metres, NaN where unseen."""
        selector = self._people.get(pid)
        return None if selector is None else selector.subject_points3d

    def state(self) -> dict[str, Any]:
        """The tracked people (each one's selector memory: last 3D keypoints, world metres, and last
        detection per view) and the next id: JSON-ready, for ``restore``."""
        people = [
            {"id": pid, "selector": selector.state()}
            for pid, selector in sorted(self._people.items())
            if selector.subject_points3d is not None
        ]
        return {"next_id": self._next_id, "people": people}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Carry on from ``state`` (as ``state`` returned it): the same ids for the same people. Also
        takes the records of runs before selectors were saved whole (``points3d`` and ``frame``)."""
        self._people = {}
        for person in state.get("people", ()):
            selector = SubjectSelector(self.names, self.config, reacquire=False)
            if "selector" in person:
                selector.restore(person["selector"])
            else:
                points = np.array(
                    [[np.nan if x is None else x for x in p] for p in person["points3d"]], dtype=float
                )
                selector.seed(points, int(person["frame"]))
            self._people[int(person["id"])] = selector
        self._next_id = max([int(state.get("next_id", 0)), *(p + 1 for p in self._people)])

    # -- internals ------------------------------------------------------------

    def _assign(
        self, frame: int, pool: Mapping[str, list[PersonDetection]], cameras: Mapping[str, CameraModel]
    ) -> dict[int, dict[str, list[PersonDetection]]]:
        """Tracked person id → view → the detection paired with them there (none, or one)."""
        ids = sorted(self._people)
        out: dict[int, dict[str, list[PersonDetection]]] = {pid: {c: [] for c in pool} for pid in ids}
        for camera, persons in pool.items():
            if not persons or not ids or camera not in cameras:
                continue
            costs = np.stack([self._people[pid].match_costs(cameras[camera], persons, frame) for pid in ids])
            finite = np.isfinite(costs)
            rows, cols = linear_sum_assignment(np.where(finite, costs, UNPAIRABLE))
            for r, c in zip(rows, cols, strict=True):
                if finite[r, c]:
                    out[ids[r]][camera] = [persons[c]]
        return out

    @staticmethod
    def _take(
        selector: SubjectSelector,
        frame: int,
        pool: Mapping[str, list[PersonDetection]],
        cameras: Mapping[str, CameraModel],
    ) -> dict[str, PersonDetection]:
        """The selector's pick in each view from ``pool``."""
        chosen = selector.update(
            Detections(frame_index=frame, per_camera={c: tuple(p) for c, p in pool.items()}), cameras
        )
        return {c: p for c in chosen.per_camera if (p := chosen.subject(c)) is not None}

    @staticmethod
    def _alone(detections: Detections, picks: Mapping[str, PersonDetection]) -> Detections:
        return Detections(
            frame_index=detections.frame_index,
            per_camera={c: ((picks[c],) if c in picks else ()) for c in detections.per_camera},
        )


def _within_others(picks: Mapping[str, PersonDetection], others: Iterable[Detections]) -> bool:
    """Whether every view's pick lies mostly (``INSIDE_OTHER`` of its box's area) inside the box of a
    person already found in that view: a newcomer that no view sees apart from someone else."""
    others = list(others)

    def inside(camera: str, person: PersonDetection) -> bool:
        boxes = [o.subject(camera).bbox_xyxy for o in others if o.subject(camera) is not None]
        return any(covered_share(person.bbox_xyxy, box) > INSIDE_OTHER for box in boxes)

    return bool(picks) and all(inside(c, p) for c, p in picks.items())


def _coincides(points3d: np.ndarray | None, others: Iterable[np.ndarray | None]) -> bool:
    """Whether a quarter of the keypoints (K, 3, world metres) lie within ``SAME_PLACE_M`` of the same
    keypoints of someone else: two people's heads, say, are never in one place."""
    if points3d is None:
        return False
    for other in others:
        if other is None:
            continue
        distance = np.linalg.norm(points3d - other, axis=1)
        seen = distance[np.isfinite(distance)]
        if len(seen) >= 4 and np.quantile(seen, 0.25) < SAME_PLACE_M:
            return True
    return False


def _drop_taken(pool: dict[str, list[PersonDetection]], picks: Mapping[str, PersonDetection]) -> None:
    """Take each view's pick out of ``pool`` (in place)."""
    for camera, person in picks.items():
        pool[camera] = [q for q in pool[camera] if not same_detection(q, person)]


def _calibrated(camera: str, cameras: Mapping[str, CameraModel]) -> bool:
    return camera in cameras and cameras[camera].has_extrinsics


def _calibrated_views(pool: Mapping[str, list[PersonDetection]], cameras: Mapping[str, CameraModel]) -> int:
    """How many calibrated views still hold detections in ``pool``."""
    return sum(bool(ps) and _calibrated(c, cameras) for c, ps in pool.items())
