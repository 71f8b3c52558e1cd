"""The one tracker interface: make_tracker picks the tracker once; they answer update / state /
restore the same way, learn the layout from the first person they see, and take a state restored
before that. With posed cameras everyone is told apart first, whatever the limit."""

from __future__ import annotations

import json

from test_track_people import CAMERAS, _everyone, _frame, _who

from mvhmr_logs.track.people import PeopleTracker
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.track.subject import OnePerson
from mvhmr_logs.track.trackers import (
    OneOfPeople,
    PeopleTracking,
    SubjectTracker,
    make_tracker,
    stitching_info,
)
from mvhmr_logs.types import Detections


def test_make_tracker_tells_people_apart_wherever_the_cameras_are_posed() -> None:
    one, several = make_tracker(1, posed=False), make_tracker(3, posed=True)
    assert isinstance(one, SubjectTracker) and not one.several_people
    assert isinstance(several, PeopleTracking) and several.several_people and several.max_people == 3
    auto, subject = make_tracker(None, posed=True, up_to=6), make_tracker(1, posed=True, subject="central")
    assert type(auto) is PeopleTracking and auto.max_people == 6
    assert isinstance(subject, OneOfPeople) and subject.rule == "central" and subject.max_people == 6
    assert isinstance(make_tracker(None, posed=False), SubjectTracker)
    empty = Detections(frame_index=0, per_camera={c: () for c in CAMERAS})
    assert one.update(empty, CAMERAS) == {0: empty}  # no person yet: the subject, id 0, is nowhere
    assert several.update(empty, CAMERAS) == {}
    assert one.state() is None and several.state() is None  # nothing learned, nothing to carry over


def test_both_trackers_follow_as_the_classes_they_wrap_and_resume_exactly() -> None:
    frames = [_frame(f, _everyone([0, 1])) for f in range(8)]
    trackers = ((make_tracker(1, False), SubjectSelector, SubjectTracker),
                (make_tracker(2, True), PeopleTracker, lambda: PeopleTracking(2)),
                (make_tracker(1, True), OnePerson, lambda: OneOfPeople("visible", 6)))
    for tracker, inner, fresh in trackers:
        for det in frames[:4]:
            tracker.update(det, CAMERAS)
        state = json.loads(json.dumps(tracker.state()))  # what a chunk record carries
        resumed = fresh()
        resumed.restore(state)
        assert resumed.state() == state  # restored before any detection: kept until the layout is known
        for det in frames[4:]:
            a, b = tracker.update(det, CAMERAS), resumed.update(det, CAMERAS)
            assert sorted(a) == sorted(b) and _who(a) == _who(b)
        assert isinstance(resumed._inner, inner)
    people = make_tracker(2, True)
    assert sorted(_who(people.update(frames[0], CAMERAS)).values()) == [0, 1]
    people.restore(None)  # afresh: the ids start again at 0
    assert sorted(people.update(frames[1], CAMERAS)) == [0, 1]


def test_only_several_people_need_stitching() -> None:
    first, later = {"start": 0, "first": True}, {"start": 40, "first": False}
    one, several = make_tracker(1, False), make_tracker(2, True)
    assert one.ids_final(later) and several.ids_final(first) and not several.ids_final(later)
    assert stitching_info(one, later, []) == {}
    assert stitching_info(several, later, []) == {"people_segment": later, "people_ends": {}}


def test_calibration_free_counts_the_frame_sets_it_cannot_tell_people_apart_in() -> None:
    tracker = make_tracker(None, posed=False)
    for f in range(3):
        tracker.update(_frame(f, _everyone([0, 1] if f else [0])), CAMERAS)
    assert tracker.take_events().crowded_framesets == 2
    assert tracker.take_events().crowded_framesets == 0  # taken once
