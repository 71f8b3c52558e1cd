"""Subject selection and left/right swap fixing on a synthetic 4-camera scene with a bystander."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mvhmr_logs.body.sides import facing_direction, flip_permutation, left_right_pairs, swapped
from mvhmr_logs.detect.blazepose import BLAZEPOSE33_NAMES
from mvhmr_logs.detect.synthpose import SYNTHPOSE52_NAMES
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.types import CameraModel, Detections, PersonDetection

NAMES = BLAZEPOSE33_NAMES
FLIP = flip_permutation(NAMES)

# A standing body facing +x in a z-up world (its left is +y), metres; right arm raised, left leg forward.
_HALF = {  # name without side → (x, |y|, z); right side gets y < 0
    "eye_inner": (0.09, 0.015, 1.66), "eye": (0.09, 0.03, 1.66), "eye_outer": (0.085, 0.045, 1.66),
    "ear": (0.0, 0.075, 1.63), "shoulder": (0.0, 0.18, 1.45), "elbow": (0.05, 0.22, 1.17),
    "wrist": (0.15, 0.22, 0.95), "pinky": (0.2, 0.23, 0.88), "index": (0.21, 0.2, 0.87),
    "thumb": (0.19, 0.18, 0.9), "hip": (0.0, 0.1, 0.92), "knee": (0.05, 0.11, 0.5),
    "ankle": (0.0, 0.12, 0.08), "heel": (-0.05, 0.12, 0.03), "foot_index": (0.15, 0.13, 0.02),
}
_RIGHT_ARM_UP = {"elbow": (0.05, -0.42, 1.5), "wrist": (0.1, -0.55, 1.75), "pinky": (0.12, -0.6, 1.83),
                 "index": (0.1, -0.58, 1.85), "thumb": (0.13, -0.55, 1.82)}
_LEFT_LEG_FORWARD = {"knee": (0.3, 0.11, 0.52), "ankle": (0.35, 0.12, 0.1), "heel": (0.3, 0.12, 0.04),
                     "foot_index": (0.5, 0.13, 0.03)}


def body_points(t: float, origin: np.ndarray) -> np.ndarray:
    """(33, 3) world points of the body at time ``t`` (s), standing at ``origin``."""
    points = np.zeros((33, 3))
    for i, name in enumerate(NAMES):
        if name == "nose":
            p = (0.1, 0.0, 1.62)
        elif name.startswith("mouth_"):
            p = (0.09, 0.025 if name.endswith("left") else -0.025, 1.57)
        else:
            side, part = name.split("_", 1)
            x, y, z = _HALF[part]
            p = (x, y, z) if side == "left" else (x, -y, z)
            if side == "right" and part in _RIGHT_ARM_UP:
                p = _RIGHT_ARM_UP[part]
            if side == "left" and part in _LEFT_LEG_FORWARD:
                p = _LEFT_LEG_FORWARD[part]
        points[i] = p
    swing = 0.1 * np.sin(2 * np.pi * t)
    points[[15, 17, 19, 21], 0] += swing  # the left hand swings a little
    return points + origin + np.array([0.2 * t, 0.0, 0.0])


def ring_cameras(n: int = 4, radius: float = 3.5) -> dict[str, CameraModel]:
    cameras = {}
    for k in range(n):
        angle = 2 * np.pi * k / n + 0.3
        centre = np.array([radius * np.cos(angle), radius * np.sin(angle), 1.6])
        forward = np.array([0.0, 0.0, 1.0]) - centre
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])
        K = np.array([[800.0, 0, 270.0], [0, 800.0, 480.0], [0, 0, 1]])
        cameras[f"cam{k + 1:02d}"] = CameraModel(f"cam{k + 1:02d}", 540, 960, K, R_world_to_cam=R,
                                                 t_world_to_cam=-R @ centre)
    return cameras


def view_of(points: np.ndarray, camera: CameraModel, track_id: int) -> PersonDetection:
    cam = points @ camera.R_world_to_cam.T + camera.t_world_to_cam
    uv = cam[:, :2] / cam[:, 2:3] @ camera.K[:2, :2].T + camera.K[:2, 2]
    hips = (cam[23] + cam[24]) / 2
    keypoints = np.concatenate([uv, np.full((33, 1), 0.95)], axis=1)
    box = np.concatenate([uv.min(axis=0) - 5, uv.max(axis=0) + 5])
    return PersonDetection(box, keypoints, "blazepose33", 0.99, cam - hips, track_id)


SUBJECT_AT = np.array([0.0, 0.0, 0.0])
BYSTANDER_AT = np.array([-1.0, 1.2, 0.0])  # off to one side, 0.75 scale: smaller in every view


def scene(frames: int = 30, *, swap: dict[str, range] | None = None, hide: dict[str, range] | None = None,
          bystander_scale: float = 0.75):
    """(cameras, detections per frame, truth per frame) with the bystander wherever it is in view."""
    cameras = ring_cameras()
    swap, hide = swap or {}, hide or {}
    dets, truth = [], []
    for f in range(frames):
        t = f / 30
        subject = body_points(t, SUBJECT_AT)
        bystander = body_points(0.0, np.zeros(3)) * bystander_scale + BYSTANDER_AT
        per_camera, true_views = {}, {}
        for name, camera in cameras.items():
            person = view_of(subject, camera, 1)
            true_views[name] = person
            if name in swap and f in swap[name]:
                person = swapped(person, NAMES)  # what a mirrored BlazePose answer looks like
            other = view_of(bystander, camera, 2)
            centre = (other.bbox_xyxy[:2] + other.bbox_xyxy[2:]) / 2
            persons = [other] if 0 < centre[0] < camera.width and 0 < centre[1] < camera.height else []
            if not (name in hide and f in hide[name]):
                persons.insert(f % 2 if persons else 0, person)  # the subject is not always listed first
            per_camera[name] = tuple(persons)
        dets.append(Detections(f, per_camera))
        truth.append(true_views)
    return cameras, dets, truth


def _uncalibrated(cameras: dict[str, CameraModel]) -> dict[str, CameraModel]:
    return {k: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None) for k, c in cameras.items()}


@pytest.mark.parametrize("calibrated", [True, False])
def test_subject_followed_bystander_never_taken_swaps_fixed(calibrated: bool) -> None:
    swap = {"cam02": range(10, 21), "cam04": range(25, 27)}
    hide = {"cam01": range(5, 8)}
    cameras, dets, truth = scene(swap=swap, hide=hide)
    use = cameras if calibrated else _uncalibrated(cameras)
    selector = SubjectSelector(NAMES)
    for det, true_views in zip(dets, truth, strict=True):
        out = selector.update(det, use)
        for name in cameras:
            subject = out.subject(name)
            if name in hide and det.frame_index in hide[name]:
                assert subject is None, (name, det.frame_index)  # the bystander did not take over
                assert out.per_camera[name] == ()
                continue
            assert subject is not None, (name, det.frame_index)
            np.testing.assert_allclose(subject.keypoints, true_views[name].keypoints, atol=1e-9,
                                       err_msg=f"{name} frame {det.frame_index}")
            assert [p.track_id for p in out.per_camera[name]] == [p.track_id for p in sorted(
                det.per_camera[name], key=lambda p: p.track_id)]  # subject first, bystander kept after
    assert selector.stats.swaps_corrected == 11 + 2
    assert selector.stats.swaps_by_camera == {"cam02": 11, "cam04": 2}
    assert selector.stats.subject_found["cam01"] == 30 - 3


def test_swap_fix_restores_world_landmarks() -> None:
    cameras, dets, truth = scene(frames=1)
    true = truth[0]["cam02"]
    mirrored = swapped(true, NAMES)
    f_true = facing_direction(true.world_landmarks_m, NAMES)
    f_mirror = facing_direction(mirrored.world_landmarks_m, NAMES)
    assert f_true @ f_mirror < -0.9  # a mirrored answer faces the other way
    back = swapped(mirrored, NAMES)
    np.testing.assert_allclose(back.keypoints, true.keypoints)
    np.testing.assert_allclose(back.world_landmarks_m, true.world_landmarks_m, atol=1e-9)


def test_whole_rig_mirrored_at_once_is_caught_by_3d_continuity() -> None:
    every = {name: range(12, 14) for name in ring_cameras()}
    cameras, dets, truth = scene(frames=16, swap=every)
    selector = SubjectSelector(NAMES)
    for det, true_views in zip(dets, truth, strict=True):
        out = selector.update(det, cameras)
        for name in cameras:
            np.testing.assert_allclose(out.subject(name).keypoints, true_views[name].keypoints, atol=1e-9)
    assert selector.stats.swaps_corrected == 8


@pytest.mark.parametrize("calibrated", [True, False])
def test_a_restored_selector_goes_on_as_the_uninterrupted_one(calibrated: bool) -> None:
    """A resume restores the selector from the last finished chunk's JSON record: the frame sets
    after it select as if the run had never stopped (calibrated: the whole rig mirrored at once, which
    only the memory of the frames before can catch)."""
    every = {name: range(12, 14) for name in ring_cameras()}
    cameras, dets, truth = scene(frames=16, swap=every)
    use = cameras if calibrated else _uncalibrated(cameras)
    whole = SubjectSelector(NAMES)
    expected = [whole.update(det, use) for det in dets]
    first = SubjectSelector(NAMES)
    for det in dets[:12]:
        first.update(det, use)
    resumed = SubjectSelector(NAMES)
    resumed.restore(json.loads(json.dumps(first.state())))
    cold = SubjectSelector(NAMES)
    for det, out in zip(dets[12:], expected[12:], strict=True):
        again, fresh = resumed.update(det, use), cold.update(det, use)
        for name in cameras:
            np.testing.assert_array_equal(again.subject(name).keypoints, out.subject(name).keypoints)
            if calibrated:  # (without calibration the views' shapes decide the sides, frame by frame)
                true = truth[det.frame_index][name].keypoints
                np.testing.assert_array_equal(out.subject(name).keypoints, true)
                # without the memory the mirrored rig is taken as it is
                assert not np.allclose(fresh.subject(name).keypoints, out.subject(name).keypoints)


def test_first_frame_picks_the_subject_without_history() -> None:
    cameras, dets, _ = scene(frames=1)
    for use in (cameras, _uncalibrated(cameras)):
        out = SubjectSelector(NAMES).update(dets[0], use)
        assert all(out.subject(name).track_id == 1 for name in cameras)


def test_calibrated_first_frame_prefers_cross_view_agreement_over_size() -> None:
    """A big bystander seen in 3 views loses to the subject seen (consistently) in 4."""
    cameras, dets, _ = scene(frames=1, bystander_scale=1.4)
    out = SubjectSelector(NAMES).update(dets[0], cameras)
    assert all(out.subject(name).track_id == 1 for name in cameras)
    # without calibration only size and centrality are left, and the bystander is bigger in cam02
    plain = SubjectSelector(NAMES).update(dets[0], _uncalibrated(cameras))
    assert plain.subject("cam02").track_id == 2


def test_no_swap_fixing_when_disabled() -> None:
    cameras, dets, truth = scene(frames=12, swap={"cam02": range(10, 12)})
    selector = SubjectSelector(NAMES, fix_swaps=False)
    outs = [selector.update(d, cameras) for d in dets]
    assert selector.stats.swaps_corrected == 0
    np.testing.assert_allclose(outs[11].subject("cam02").keypoints, truth[11]["cam02"].keypoints[FLIP])


def test_flip_permutation_spellings() -> None:
    assert FLIP[NAMES.index("left_wrist")] == NAMES.index("right_wrist")
    assert FLIP[0] == 0  # nose
    assert FLIP[NAMES.index("mouth_left")] == NAMES.index("mouth_right")
    # the body room's synthpose52 names, and HF's id2label spelling of the COCO part
    hf = ("Nose", "L_Eye", "R_Eye", "L_Ear", "R_Ear", "L_Shoulder", "R_Shoulder", "L_Elbow", "R_Elbow",
          "L_Wrist", "R_Wrist", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle")
    for names in (SYNTHPOSE52_NAMES, hf + SYNTHPOSE52_NAMES[17:]):
        flip = flip_permutation(names)
        idx = {n: i for i, n in enumerate(names)}
        for a, b in ((names[1], names[2]), ("lshoulder", "rshoulder"), ("l_ASIS", "r_ASIS"),
                     ("l_calc", "r_calc"), (names[11], names[12])):
            assert flip[idx[a]] == idx[b] and flip[idx[b]] == idx[a]
        for single in (names[0], "sternum", "C7", "L2", "T11", "T6"):
            assert flip[idx[single]] == idx[single]
        pairs = left_right_pairs(names)
        assert len(pairs) == 23
        assert all(names[i][0] in "lL" for i, _ in pairs)


def test_unknown_layout_still_selects_without_pairing() -> None:
    cameras, dets, truth = scene(frames=3, swap={"cam02": range(2, 3)})
    selector = SubjectSelector(())  # e.g. keypoints from the log in a layout nobody named
    outs = [selector.update(d, cameras) for d in dets]
    assert all(o.subject(n).track_id == 1 for o in outs for n in cameras)
    assert selector.stats.swaps_corrected == 0


def test_arms_only_mirror_is_fixed_with_calibration() -> None:
    from mvhmr_logs.body.sides import part_flips

    arms = part_flips(NAMES)["arms"]
    cameras, dets, truth = scene(frames=6)
    # cam03 mirrors only its arms in frame 4 (the raised arm comes out as the left one)
    bad = dets[4].per_camera["cam03"]
    subject = next(p for p in bad if p.track_id == 1)
    mirrored = dataclasses.replace(subject, keypoints=subject.keypoints[arms])
    persons = tuple(mirrored if p is subject else p for p in bad)
    dets[4] = Detections(4, {**dets[4].per_camera, "cam03": persons})
    selector = SubjectSelector(NAMES)
    for det, true_views in zip(dets, truth, strict=True):
        out = selector.update(det, cameras)
        np.testing.assert_allclose(out.subject("cam03").keypoints, true_views["cam03"].keypoints, atol=1e-9)
    assert selector.stats.part_swaps_by_camera == {"cam03": 1}
    assert selector.stats.swaps_corrected == 0


def test_uncalibrated_views_check_each_others_sides_from_the_first_frame() -> None:
    """No history yet: the 3D shapes of the other views say which view is mirrored."""
    cameras, dets, truth = scene(frames=3, swap={"cam03": range(0, 3)})
    selector = SubjectSelector(NAMES)
    for det, true_views in zip(dets, truth, strict=True):
        out = selector.update(det, _uncalibrated(cameras))
        np.testing.assert_allclose(out.subject("cam03").keypoints, true_views["cam03"].keypoints, atol=1e-9)
    assert selector.stats.swaps_by_camera == {"cam03": 3}


def _symmetric_stance(frames: int, noise_m: float, seed: int = 0):
    """A body standing with arms and legs at its sides (its mirror image is itself), seen by the ring
    without calibration: exact 2D keypoints, world landmarks with ``noise_m`` of per-view noise."""
    rng = np.random.default_rng(seed)
    points = np.array([(0.1, 0.0, 1.62) if n == "nose" else
                       (0.09, 0.025 if n.endswith("left") else -0.025, 1.57) if n.startswith("mouth_") else
                       np.multiply(_HALF[n.split("_", 1)[1]], (1, 1 if n.startswith("left") else -1, 1))
                       for n in NAMES])
    cameras = ring_cameras()
    dets = []
    for f in range(frames):
        per_camera = {}
        for name, camera in cameras.items():
            person = view_of(points, camera, 1)
            noisy = person.world_landmarks_m + rng.normal(0.0, noise_m, person.world_landmarks_m.shape)
            per_camera[name] = (dataclasses.replace(person, world_landmarks_m=noisy),)
        dets.append(Detections(f, per_camera))
    return _uncalibrated(cameras), dets


def test_uncalibrated_views_keep_the_detectors_sides_when_shapes_cannot_tell() -> None:
    """A mirror image nearly equal to the body (a symmetric stance; a gait's double support) leaves
    the labellings' shape costs within the landmarks' noise: the detector's own labels stand."""
    from mvhmr_logs.track.selection import SelectionConfig

    cameras, dets = _symmetric_stance(frames=20, noise_m=0.02)
    selector = SubjectSelector(NAMES)
    for det in dets:
        out = selector.update(det, cameras)
        for name in cameras:
            np.testing.assert_array_equal(out.subject(name).keypoints, det.subject(name).keypoints)
    assert selector.stats.swaps_corrected == 0
    # without the margin the noise decides, and views get mirrored
    loose = SubjectSelector(NAMES, SelectionConfig(shape_margin_m=0.0))
    for det in dets:
        loose.update(det, cameras)
    assert loose.stats.swaps_corrected > 0


def test_a_view_that_sees_only_someone_else_is_left_out_not_fused() -> None:
    """Each view's detector reports one person: three views the subject, one a neighbour 1.2 m beside
    them (a detector finding the dominant person per view, as in the corpus's three_side_by_side).
    Some camera pairs agree with the neighbour along their epipolar lines; the three subject views do
    not, so the neighbour's view is dropped instead of being fused into a body of neither."""
    cameras = ring_cameras()
    subject, neighbour = body_points(0.0, SUBJECT_AT), body_points(0.0, np.array([0.0, 1.2, 0.0]))
    # cam01 and cam03 look across the gap between the two (cam02 and cam04 along it: there the neighbour
    # hides the subject, and the two agree in the image)
    for wrong in (("cam01",), ("cam03",)):
        selector = SubjectSelector(NAMES)
        for f in range(3):
            per_camera = {
                name: (view_of(neighbour if name in wrong else subject, camera, 2 if name in wrong else 1),)
                for name, camera in cameras.items()
            }
            out = selector.update(Detections(f, per_camera), cameras)
            chosen = {name: out.subject(name).track_id for name in cameras if out.subject(name) is not None}
            assert set(chosen.values()) == {1}, (wrong, f, chosen)
            assert set(chosen) == set(cameras) - set(wrong), (wrong, f, chosen)
