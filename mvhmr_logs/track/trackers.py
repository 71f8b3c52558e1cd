"""The trackers behind ``Tracker``, and ``make_tracker``, the one place that picks between them.

Posed cameras (recorded or recovered extrinsics): everyone in view is told apart in 3D first
(``PeopleTracker``), then either everyone up to a limit is handed on (``PeopleTracking``) or one of
them (``OneOfPeople``, ``--max-people 1``, track/subject.py). Without camera poses nothing says which
detection in one view is which in another: one subject (``SubjectSelector``, id 0), each view
following one person over time (``SubjectTracker``), the frame sets with several people in a view
counted so that the run can say so."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvhmr_logs.settings.process import AUTO_PEOPLE
from mvhmr_logs.track.association import associate_people
from mvhmr_logs.track.base import Sample, Tracker, TrackingEvents
from mvhmr_logs.track.people import PeopleTracker
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.track.stitching import ENDS_KEY, SEGMENT_KEY, person_ends
from mvhmr_logs.track.subject import OnePerson
from mvhmr_logs.types import BodyTrackRow, CameraModel, Detections, FrameSet


class SubjectTracker(Tracker[SubjectSelector]):
    """One subject, always person id 0: subject selection across views and time, left/right swaps
    undone (track/selection.py)."""

    def __init__(self) -> None:
        super().__init__()
        self.crowded_framesets = 0  # frame sets with several people in a view, since take_events

    def _make(self, names: Sequence[str]) -> SubjectSelector:
        return SubjectSelector(names)

    def _track(
        self, inner: SubjectSelector, detections: Detections, cameras: Mapping[str, CameraModel]
    ) -> dict[int, Detections]:
        self.crowded_framesets += any(len(ps) > 1 for ps in detections.per_camera.values())
        return {0: inner.update(detections, cameras)}

    def take_events(self) -> TrackingEvents:
        events, self.crowded_framesets = TrackingEvents(crowded_framesets=self.crowded_framesets), 0
        return events

    def _nobody(self, detections: Detections) -> dict[int, Detections]:
        return {0: detections}

    def sample_people(
        self, sample: Sample, cameras: Mapping[str, CameraModel], posed: bool, min_confidence: float
    ) -> list[tuple[FrameSet, Detections]]:
        selector = SubjectSelector(sample.names)
        return [(fs, selector.update(det, cameras)) for fs, det in sample.raw]


class PeopleTracking(Tracker[Any]):
    """Up to ``max_people`` people under their own ids (track/people.py); calibrated views only."""

    several_people = True

    def __init__(self, max_people: int) -> None:
        super().__init__()
        self.max_people = max_people

    def _make(self, names: Sequence[str]) -> PeopleTracker | OnePerson:
        return PeopleTracker(names, self.max_people)

    def _track(
        self, inner: PeopleTracker | OnePerson, detections: Detections, cameras: Mapping[str, CameraModel]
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


class OneOfPeople(PeopleTracking):
    """Everyone in view tracked (up to ``max_people``), one of them handed on: the person ``rule``
    picks (track/subject.py), under the id the people tracker gave them."""

    def __init__(self, rule: int | str, max_people: int) -> None:
        super().__init__(max_people)
        self.rule = rule

    def _make(self, names: Sequence[str]) -> OnePerson:
        return OnePerson(names, self.rule, self.max_people)

    def take_events(self) -> TrackingEvents:
        inner = self._inner
        return TrackingEvents(subject_switches=inner.take_switches() if inner is not None else [])


def make_tracker(
    limit: int | None, posed: bool, subject: int | str = "visible", up_to: int = AUTO_PEOPLE
) -> Tracker[Any]:
    """The run's tracker. ``posed``: the fit's cameras have extrinsics (else one subject, each view
    following one person); ``limit``: ``--max-people`` (None: auto, everyone up to ``up_to``; 1: the
    person ``subject`` picks, everyone up to ``up_to`` tracked to tell them apart)."""
    if not posed:
        return SubjectTracker()
    if limit == 1:
        return OneOfPeople(subject, up_to)
    return PeopleTracking(limit if limit is not None else up_to)


def stitching_info(tracker: Tracker[Any], segment: Mapping[str, Any], rows: Sequence[BodyTrackRow]) -> dict:
    """What a chunk record needs for the owner to stitch ids across tracking segments (nothing for a
    tracker of one subject): the segment, and each person's first and last row."""
    if not tracker.several_people:
        return {}
    return {SEGMENT_KEY: dict(segment), ENDS_KEY: person_ends(rows)}
