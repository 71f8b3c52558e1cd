"""PeopleTracker: several people across calibrated views and time, each under a person id of its own."""

from __future__ import annotations

import json

import numpy as np
from pipeline_scene import project, ring_cameras

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.track.people import PeopleTracker
from mvhmr_logs.track.selection import SelectionConfig
from mvhmr_logs.types import Detections, PersonDetection

LAYOUT = "blazepose33"
NAMES = get_layout(LAYOUT).names
CAMERAS = ring_cameras()


def _figure(seed: int) -> np.ndarray:
    """A person-sized cloud of 33 keypoints (world metres, feet at z = 0), centred on x = y = 0."""
    rng = np.random.default_rng(seed)
    x, y, z = rng.uniform(-0.2, 0.2, 33), rng.uniform(-0.15, 0.15, 33), rng.uniform(0, 1.7, 33)
    return np.column_stack([x, y, z])


# three people: where each stands at frame 0 and how far they walk per frame (m)
PEOPLE = [
    (_figure(1), np.array([0.0, 0.0, 0.0]), np.array([0.03, 0.0, 0.0])),
    (_figure(2), np.array([0.1, -0.9, 0.0]), np.array([-0.04, 0.0, 0.0])),
    (_figure(3), np.array([-0.6, 0.8, 0.0]), np.array([0.0, -0.02, 0.0])),
    (_figure(1), np.array([0.0, 0.3, 0.0]), np.array([0.03, 0.0, 0.0])),  # person 0's twin, close beside
]


def _points(person: int, frame: int) -> np.ndarray:
    figure, start, step = PEOPLE[person]
    return figure + start + frame * step


def _frame(frame: int, present: dict[str, list[int]], seed: int = 0) -> Detections:
    """Detections of the ``present[camera]`` people, listed in a random order per view."""
    rng = np.random.default_rng(seed + 100 * frame)
    per_camera = {}
    for camera, people in present.items():
        persons = []
        for person in rng.permutation(people):
            uv = project(CAMERAS[camera], _points(int(person), frame)) + rng.normal(0, 0.5, (33, 2))
            keypoints = np.column_stack([uv, np.full(33, 0.9)])
            box = np.concatenate([uv.min(axis=0), uv.max(axis=0)])
            persons.append(PersonDetection(box, keypoints, LAYOUT, 0.9, None, int(person)))
        per_camera[camera] = tuple(persons)
    return Detections(frame_index=frame, per_camera=per_camera)


def _everyone(people: list[int]) -> dict[str, list[int]]:
    return {camera: list(people) for camera in CAMERAS}


def _who(found: dict[int, Detections]) -> dict[int, int]:
    """Person id → the true person it holds (the detections' track id), checked the same in every view."""
    out = {}
    for pid, det in found.items():
        truth = {det.subject(c).track_id for c in det.per_camera if det.subject(c) is not None}
        assert len(truth) == 1, f"person {pid} mixes true people {truth}"
        out[pid] = truth.pop()
    return out


def test_people_keep_their_ids_whatever_order_the_views_list_them() -> None:
    tracker = PeopleTracker(NAMES, max_people=2)
    seen = []
    for frame in range(12):
        found = tracker.update(_frame(frame, _everyone([0, 1])), CAMERAS)
        assert sorted(found) == [0, 1]
        assert all(sum(d.subject(c) is not None for c in d.per_camera) == 4 for d in found.values())
        seen.append(_who(found))
    assert all(s == seen[0] for s in seen)
    assert sorted(seen[0].values()) == [0, 1]


def test_no_more_than_max_people_and_a_newcomer_takes_the_next_id() -> None:
    capped = PeopleTracker(NAMES, max_people=2)
    roomy = PeopleTracker(NAMES, max_people=3)
    for frame in range(8):
        people = [0, 1] if frame < 4 else [0, 1, 2]
        found = capped.update(_frame(frame, _everyone(people)), CAMERAS)
        assert sorted(found) == [0, 1]
        found = roomy.update(_frame(frame, _everyone(people)), CAMERAS)
        assert sorted(found) == ([0, 1] if frame < 4 else [0, 1, 2])
        if frame >= 4:
            assert _who(found)[2] == 2


def test_a_person_seen_in_one_view_only_is_no_newcomer() -> None:
    tracker = PeopleTracker(NAMES, max_people=3)
    present = _everyone([0])
    present["cam02"] = [0, 2]
    found = tracker.update(_frame(0, present), CAMERAS)
    assert list(found) == [0] and _who(found) == {0: 0}


def test_a_person_hidden_in_one_view_leaves_the_other_persons_detection_to_them() -> None:
    """Two alike people 0.3 m apart, each within the other's gate. When cam01 sees only one of them, the
    detection goes to its own person, whichever id is served first."""
    tracker = PeopleTracker(NAMES, max_people=2)
    first = _who(tracker.update(_frame(0, _everyone([0, 3])), CAMERAS))
    low, high = min(first), max(first)  # the lower id is hidden: a greedy pairing in id order would steal
    for frame in range(1, 8):
        present = _everyone([0, 3])
        if 3 <= frame < 6:
            present["cam01"] = [first[high]]
        found = tracker.update(_frame(frame, present), CAMERAS)
        assert _who(found) == first, f"frame {frame}"
        if 3 <= frame < 6:
            assert found[low].subject("cam01") is None
            assert found[high].subject("cam01").track_id == first[high]


def test_a_short_absence_keeps_the_id_a_long_one_gives_a_new_one() -> None:
    config = SelectionConfig(max_lost_frames=3)
    tracker = PeopleTracker(NAMES, max_people=2, config=config)
    ids: dict[int, list[int | None]] = {0: [], 1: []}  # true person → their id, frame by frame
    for frame in range(16):
        gone = 3 <= frame < 5 or 8 <= frame < 13  # 2 frames, then 5 (> max_lost_frames)
        who = _who(tracker.update(_frame(frame, _everyone([0] if gone else [0, 1])), CAMERAS))
        for person, history in ids.items():
            history.append(next((pid for pid, p in who.items() if p == person), None))
    assert len(set(ids[0])) == 1  # always there, always the same id
    first = ids[1][0]
    assert first is not None and first != ids[0][0]
    assert ids[1][:3] == [first] * 3 and ids[1][3:5] == [None, None] and ids[1][5:8] == [first] * 3
    assert ids[1][13:] == [2, 2, 2]  # ids are never reused


def test_state_carries_the_ids_over_a_restart() -> None:
    straight = PeopleTracker(NAMES, max_people=3)
    frames = [_frame(f, _everyone([0, 1] if f < 7 else [0, 1, 2])) for f in range(10)]
    for det in frames[:5]:
        straight.update(det, CAMERAS)
    resumed = PeopleTracker(NAMES, max_people=3)
    resumed.restore(json.loads(json.dumps(straight.state())))
    for det in frames[5:]:
        a, b = straight.update(det, CAMERAS), resumed.update(det, CAMERAS)
        assert _who(a) == _who(b)
    assert sorted(_who(b)) == [0, 1, 2]


def test_a_second_reading_inside_someone_in_every_view_is_no_newcomer() -> None:
    # the detector's second "person" made of part of person 0's body (their lower half, shrunk towards
    # its middle): two views agree on it, but in each it lies inside person 0's box
    part = _points(0, 0)[:16] * np.array([0.6, 0.6, 0.5]) + np.array([0.0, 0.0, 0.2])
    frame = _frame(0, _everyone([0]))
    per_camera = {}
    for camera, persons in frame.per_camera.items():
        uv = np.tile(project(CAMERAS[camera], part), (3, 1))[:33]
        box = np.concatenate([uv.min(axis=0), uv.max(axis=0)])
        ghost = PersonDetection(box, np.column_stack([uv, np.full(33, 0.9)]), LAYOUT, 0.9, None, 9)
        per_camera[camera] = (*persons, ghost)
    found = PeopleTracker(NAMES, max_people=6).update(Detections(0, per_camera), CAMERAS)
    assert list(_who(found).values()) == [0]


def test_two_readings_sharing_a_head_coincide_and_a_twin_beside_does_not() -> None:
    from mvhmr_logs.track.people import _coincides

    person, twin = _points(0, 0), _points(3, 0)  # the twin: the same figure 0.3 m aside
    chimera = np.concatenate([person[:11], _points(2, 0)[11:]])  # person 0's 11 face points, a body elsewhere
    assert _coincides(chimera, [twin, person]) and _coincides(person, [chimera])
    assert not _coincides(twin, [person, _points(2, 0)]) and not _coincides(None, [person])
    unseen = np.where(np.arange(33)[:, None] < 11, np.nan, person)  # no face: the body alone decides
    assert _coincides(unseen, [person]) and not _coincides(unseen, [chimera])
