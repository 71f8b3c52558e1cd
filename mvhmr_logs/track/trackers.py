"""The two trackers behind ``Tracker``, and ``make_tracker``, the one place that picks between them:
one subject (``SubjectSelector``, id 0) or up to ``max_people`` people (``PeopleTracker``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvhmr_logs.track.association import associate_people
from mvhmr_logs.track.base import Sample, Tracker
from mvhmr_logs.track.people import PeopleTracker
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.track.stitching import ENDS_KEY, SEGMENT_KEY, person_ends
from mvhmr_logs.types import BodyTrackRow, CameraModel, Detections, FrameSet


class SubjectTracker(Tracker[SubjectSelector]):
    """One subject, always person id 0: subject selection across views and time, left/right swaps
    undone (track/selection.py)."""

    def _make(self, names: Sequence[str]) -> SubjectSelector:
        return SubjectSelector(names)

    def _track(
        self, inner: SubjectSelector, detections: Detections, cameras: Mapping[str, CameraModel]
    ) -> dict[int, Detections]:
        return {0: inner.update(detections, cameras)}

    def _nobody(self, detections: Detections) -> dict[int, Detections]:
        return {0: detections}

    def sample_people(
        self, sample: Sample, cameras: Mapping[str, CameraModel], posed: bool, min_confidence: float
    ) -> list[tuple[FrameSet, Detections]]:
        selector = SubjectSelector(sample.names)
        return [(fs, selector.update(det, cameras)) for fs, det in sample.raw]


class PeopleTracking(Tracker[PeopleTracker]):
    """Up to ``max_people`` people under their own ids (track/people.py); calibrated views only."""

    several_people = True

    def __init__(self, max_people: int) -> None:
        super().__init__()
        self.max_people = max_people

    def _make(self, names: Sequence[str]) -> PeopleTracker:
        return PeopleTracker(names, self.max_people)

    def _track(
        self, inner: PeopleTracker, detections: Detections, cameras: Mapping[str, CameraModel]
    ) -> dict[int, Detections]:
        return inner.update(detections, cameras)

    def _nobody(self, detections: Detections) -> dict[int, Detections]:
        return {}

    def sample_people(
        self, sample: Sample, cameras: Mapping[str, CameraModel], posed: bool, min_confidence: float
    ) -> list[tuple[FrameSet, Detections]]:
        """Posed: everyone by triangulation (``PeopleTracker``, each frame set on its own); else
        everyone paired across the cameras by epipolar geometry (track/association.py)."""
        raw, keep = sample.raw, sample.keep
        if posed:
            return [
                (fs, people)
                for fs, det in raw
                for people in PeopleTracker(sample.names, self.max_people).update(det, cameras).values()
            ]

        def everyone(det: Detections, camera: str) -> np.ndarray:  # [P, len(keep), 3]
            found = [np.asarray(p.keypoints)[keep] for p in det.per_camera.get(camera, ())]
            return np.asarray(found).reshape(-1, len(keep), 3)

        people = {c: [everyone(det, c) for _, det in raw] for c in cameras}
        _, slots = associate_people(cameras, people, min_confidence)
        return [
            (
                raw[slot.frame][0],
                Detections(
                    raw[slot.frame][1].frame_index,
                    {c: (raw[slot.frame][1].per_camera[c][i],) for c, i in slot.persons.items()},
                ),
            )
            for slot in slots
        ]


def make_tracker(max_people: int) -> Tracker[Any]:
    """The run's tracker: one subject for ``max_people`` 1, else up to that many people."""
    return PeopleTracking(max_people) if max_people > 1 else SubjectTracker()


def stitching_info(tracker: Tracker[Any], segment: Mapping[str, Any], rows: Sequence[BodyTrackRow]) -> dict:
    """What a chunk record needs for the owner to stitch ids across tracking segments (nothing for a
    tracker of one subject): the segment, and each person's first and last row."""
    if not tracker.several_people:
        return {}
    return {SEGMENT_KEY: dict(segment), ENDS_KEY: person_ends(rows)}
