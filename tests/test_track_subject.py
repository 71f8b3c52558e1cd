"""One person among everyone in view (``--max-people 1``, track/subject.py): everyone is told apart
first, the rule picks one, the same one is followed while they are tracked, and a change is said."""

from __future__ import annotations

import json

import pytest
from test_track_people import CAMERAS, _everyone, _frame, _who

from mvhmr_logs.errors import ConfigError
from mvhmr_logs.settings import load_options
from mvhmr_logs.track.trackers import make_tracker


def _run(tracker, frames):
    return [_who(tracker.update(det, CAMERAS)) for det in frames]


def test_the_person_in_the_most_views_is_followed_and_a_bystander_never_taken() -> None:
    # true person 1 in every view, person 0 (nearer the rig's middle) in two only
    present = {c: ([0, 1] if i < 2 else [1]) for i, c in enumerate(CAMERAS)}
    seen = _run(make_tracker(1, True), [_frame(f, present) for f in range(10)])
    assert all(list(s.values()) == [1] for s in seen)  # one person per frame set, always the same
    for det in (make_tracker(1, True).update(_frame(0, present), CAMERAS),):
        (only,) = det.values()
        assert sum(only.subject(c) is not None for c in only.per_camera) == len(CAMERAS)


def test_central_picks_the_person_nearest_the_rig_middle_and_an_id_picks_that_person() -> None:
    frames = [_frame(f, _everyone([1, 0])) for f in range(6)]
    central = _run(make_tracker(1, True, subject="central"), frames)
    assert all(list(s.values()) == [0] for s in central)  # person 0 starts at the rig's centre
    auto = _who(make_tracker(None, True).update(frames[0], CAMERAS))
    wanted = next(pid for pid, true in auto.items() if true == 1)
    by_id = _run(make_tracker(1, True, subject=wanted), frames)
    assert all(s == {wanted: 1} for s in by_id)


def test_losing_the_subject_changes_person_only_with_a_switch_recorded() -> None:
    tracker = make_tracker(1, True)
    both = {c: ([0, 1] if i < 2 else [0]) for i, c in enumerate(CAMERAS)}  # person 0 the most seen
    frames = [_frame(f, both if f < 4 else _everyone([1])) for f in range(45)]
    assert all(s == {0: 0} for s in _run(tracker, frames[:4]))
    assert tracker.take_events().subject_switches == []
    later = _run(tracker, frames[4:])
    (switch,) = tracker.take_events().subject_switches
    assert switch["from"] == 0 and switch["to"] == 1 and switch["frame_index"] > 4
    assert all(s == {} for s in later[: switch["frame_index"] - 4])  # nobody until the subject is given up
    assert all(s == {1: 1} for s in later[switch["frame_index"] - 4:])


def test_the_subject_survives_a_resume() -> None:
    frames = [_frame(f, _everyone([0, 1])) for f in range(8)]
    tracker = make_tracker(1, True, subject="largest")
    before = _run(tracker, frames[:4])
    resumed = make_tracker(1, True, subject="largest")
    resumed.restore(json.loads(json.dumps(tracker.state())))
    assert _run(resumed, frames[4:]) == _run(tracker, frames[4:]) == before[:4]


@pytest.mark.parametrize("flags, needle", [
    ({"subject": "central"}, "--subject chooses the one person of --max-people 1"),
    ({"max_people": "1", "subject": "tallest"}, "--subject must be an integer or one of visible"),
    ({"max_people": "many"}, "--max-people must be an integer or auto, got 'many'"),
])
def test_bad_people_settings_are_one_line_errors(flags, needle) -> None:
    with pytest.raises(ConfigError, match=needle):
        load_options("x.mcap", flags)


def test_people_settings_read_as_numbers_or_words() -> None:
    auto, three, one = (load_options("x.mcap", f) for f in ({}, {"max_people": "3"}, {"max_people": 1}))
    assert (auto.max_people, auto.people_limit, auto.people_per_view) == ("auto", None, 6)
    assert (three.people_limit, one.people_limit, one.subject) == (3, 1, "visible")
    assert load_options("x.mcap", {"max_people": "1", "subject": "2"}).subject == 2
