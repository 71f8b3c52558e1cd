"""BlazePose pieces (anchors, ROI maths, decoding, NMS) and the full detector on real frames."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mvhmr_logs.body.sides import facing_direction
from mvhmr_logs.detect import make_detector
from mvhmr_logs.detect.anchors import ssd_anchor_centers
from mvhmr_logs.detect.blazepose import BLAZEPOSE33_NAMES, FLIP_AGREE_CROP_PX, LANDMARK_SIZE, MIRROR_TWIN
from mvhmr_logs.detect.decoding import (
    RawDetection,
    RawLandmarks,
    decode_detections,
    flip_averaged,
    refine_from_heatmap,
    unmirrored,
    weighted_nms,
)
from mvhmr_logs.detect.models import resolve_models_dir
from mvhmr_logs.detect.roi import (
    RotatedRect,
    apply_affine,
    crop,
    crop_to_image_affine,
    letterbox,
    rect_from_alignment_points,
)
from mvhmr_logs.errors import ConfigError, ModelFileError

# Subject boxes (x0, y0, x1, y1) in frame 0, read off the images by eye (generous by ~10 px).
SUBJECT_BOX_FRAME0 = {"cam01": (105, 150, 300, 600), "cam03": (225, 195, 415, 680)}


def test_ssd_anchors_match_the_detector_output() -> None:
    anchors = ssd_anchor_centers()
    assert anchors.shape == (2254, 2)
    np.testing.assert_allclose(anchors[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(anchors[1], anchors[0])  # 2 anchors per location on the stride-8 map
    np.testing.assert_allclose(anchors[2], [1.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(anchors[1568], [0.5 / 14, 0.5 / 14])  # first stride-16 anchor
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7])
    assert np.all((anchors > 0) & (anchors < 1))


def test_rect_from_alignment_points_rotation_and_size() -> None:
    up = rect_from_alignment_points(np.array([100.0, 200.0]), np.array([100.0, 100.0]))
    assert up.rotation == pytest.approx(0.0)
    assert up.size == pytest.approx(2 * 100 * 1.25)
    right = rect_from_alignment_points(np.array([100.0, 200.0]), np.array([150.0, 200.0]))
    assert right.rotation == pytest.approx(math.pi / 2)  # body axis to the right: turn the crop 90°


def test_crop_affine_samples_the_rect() -> None:
    """MediaPipe's sampling: the rect's corner on crop pixel 0, its centre on pixel n / 2."""
    rect = RotatedRect((40.0, 30.0), 20.0, math.pi / 2)
    affine = crop_to_image_affine(rect, 10)
    np.testing.assert_allclose(apply_affine(affine, np.array([[5.0, 5.0]]))[0], [40.0, 30.0])
    # the crop's "up" (v decreasing) points along the rotated axis: +x in the image for 90°
    np.testing.assert_allclose(apply_affine(affine, np.array([[5.0, 0.0]]))[0], [50.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(apply_affine(affine, np.array([[0.0, 0.0]]))[0], [50.0, 20.0], atol=1e-9)
    image = np.zeros((60, 80, 3), np.uint8)
    image[30, 50] = 255  # on the crop's top edge, on its axis: crop pixel (5, 0)
    patch = crop(image, rect, 10)[..., 0]
    assert patch[0, 5] == 255
    assert np.count_nonzero(patch) == 1


def test_letterbox_maps_back_to_image_pixels() -> None:
    image = np.zeros((960, 540, 3), np.uint8)
    image[480:484, 100:104] = 255
    boxed, affine = letterbox(image, 224)
    v, u = np.unravel_index(np.argmax(boxed[..., 0]), boxed.shape[:2])
    back = apply_affine(affine, np.array([[u, v]], float))[0]
    np.testing.assert_allclose(back, [101.5, 481.5], atol=4.5)
    # the 960-px square centred on (270, 480) spans the input: its corner on pixel 0, centre on 112
    np.testing.assert_allclose(apply_affine(affine, np.array([[112.0, 112.0]]))[0], [270.0, 480.0])
    np.testing.assert_allclose(apply_affine(affine, np.array([[0.0, 0.0]]))[0], [-210.0, 0.0])


def test_decode_and_weighted_nms() -> None:
    anchors = ssd_anchor_centers()
    regressors = np.zeros((2254, 12), np.float32)
    logits = np.full(2254, -10.0, np.float32)
    # two neighbouring anchors on one person, one far away
    for index, score, shift in ((300, 3.0, 0.0), (302, 1.0, 2.24), (2000, 2.0, 0.0)):
        logits[index] = score
        regressors[index, :4] = [shift, 0.0, 44.8, 44.8]  # centre offset (px), w, h (px of 224)
        regressors[index, 4:6] = [shift, 22.4]  # keypoint 0: 0.1 below
    hits = decode_detections(regressors, logits, anchors)
    assert len(hits) == 3
    merged = weighted_nms(hits)
    assert len(merged) == 2
    assert merged[0].score == pytest.approx(1 / (1 + math.exp(-3.0)))
    w_hi, w_lo = 1 / (1 + math.exp(-3.0)), 1 / (1 + math.exp(-1.0))
    expected_x = (w_hi * (anchors[300, 0]) + w_lo * (anchors[302, 0] + 0.01)) / (w_hi + w_lo)
    assert merged[0].keypoints[0, 0] == pytest.approx(expected_x, abs=1e-6)
    assert merged[0].box_xyxy[2] - merged[0].box_xyxy[0] == pytest.approx(0.2, abs=1e-6)
    assert weighted_nms([]) == []
    lone = RawDetection(0.9, np.array([0, 0, 0.1, 0.1]), np.ones((4, 2)))
    np.testing.assert_allclose(weighted_nms([lone])[0].keypoints, lone.keypoints)


def test_heatmap_refinement_moves_to_the_peak() -> None:
    heatmap = np.full((64, 64, 2), -10.0)
    rows, cols = np.mgrid[0:64, 0:64]
    heatmap[..., 0] = 8.0 * np.exp(-((cols - 20.3) ** 2 + (rows - 40.0) ** 2) / 2.0) - 4.0
    norm = np.array([[21.5 / 64, 41.0 / 64], [0.5, 0.5]])
    out = refine_from_heatmap(norm, heatmap, kernel_size=7, min_confidence=0.5)
    assert out[0, 0] * 64 == pytest.approx(20.3, abs=0.35)
    assert out[0, 1] * 64 == pytest.approx(40.0, abs=0.35)
    np.testing.assert_allclose(out[1], norm[1])  # no confident window: unchanged


def _landmarks(xy: np.ndarray, seed: int = 0) -> RawLandmarks:
    rng = np.random.default_rng(seed)
    return RawLandmarks(xy=xy, visibility=rng.uniform(size=39), presence=rng.uniform(size=39),
                        world_m=rng.normal(size=(39, 3)), pose_flag=0.9)


def test_a_mirrored_crops_landmarks_go_back_to_their_place_and_side() -> None:
    """What the model finds at pixel u of ``crop[:, ::-1]`` is at pixel n - 1 - u of the crop, and the
    landmark it calls the left wrist is the body's right wrist."""
    n = LANDMARK_SIZE
    patch = np.zeros((n, n))
    patch[170, 40] = 1.0  # (row v, column u): the right wrist, say
    v, u = np.argwhere(patch[:, ::-1])[0]
    left, right = BLAZEPOSE33_NAMES.index("left_wrist"), BLAZEPOSE33_NAMES.index("right_wrist")
    xy = np.random.default_rng(1).uniform(0, n, size=(39, 2))
    xy[left] = (u, v)
    answer = _landmarks(xy)
    back = unmirrored(answer, n, MIRROR_TWIN)
    np.testing.assert_array_equal(back.xy[right], [40.0, 170.0])
    assert back.visibility[right] == answer.visibility[left]
    np.testing.assert_array_equal(back.world_m[right], answer.world_m[left] * [-1.0, 1.0, 1.0])
    nose, centre = BLAZEPOSE33_NAMES.index("nose"), 33  # unpaired: they keep their index
    assert back.xy[nose, 1] == answer.xy[nose, 1] and back.xy[centre, 0] == n - 1 - answer.xy[centre, 0]
    twice = unmirrored(back, n, MIRROR_TWIN)
    for a, b in ((twice.xy, answer.xy), (twice.world_m, answer.world_m), (twice.presence, answer.presence)):
        np.testing.assert_array_equal(a, b)


def test_the_flip_test_averages_only_the_body_points_the_two_answers_agree_on() -> None:
    xy = np.random.default_rng(2).uniform(0, LANDMARK_SIZE, size=(39, 2))
    raw, other = _landmarks(xy, seed=3), _landmarks(xy + 2.0, seed=4)
    far = 7
    other.xy[far] += FLIP_AGREE_CROP_PX  # now 12.8 crop px from raw's: another reading of the body
    out = flip_averaged(raw, other, 33, FLIP_AGREE_CROP_PX)
    body = np.arange(33) != far
    np.testing.assert_allclose(out.xy[:33][body], xy[:33][body] + 1.0)
    for field in ("visibility", "world_m"):
        mean, a, b = (getattr(x, field) for x in (out, raw, other))
        np.testing.assert_allclose(mean[:33][body], 0.5 * (a + b)[:33][body])
    np.testing.assert_array_equal(out.xy[far], raw.xy[far])
    np.testing.assert_array_equal(out.world_m[far], raw.world_m[far])
    # the alignment points place the next crop: raw's, as MediaPipe's tracking has them
    np.testing.assert_array_equal(out.xy[33:], raw.xy[33:])
    assert out.pose_flag == raw.pose_flag


def test_unknown_detector_and_bad_max_people() -> None:
    with pytest.raises(ConfigError, match="unknown detector"):
        make_detector("openpose")
    with pytest.raises(ConfigError, match="max-people"):
        make_detector("blazepose", max_people=0)
    with pytest.raises(ConfigError, match="detector-weights"):
        make_detector("synthpose")


# -- the real models on real frames ---------------------------------------------------------------


@pytest.fixture(scope="module")
def models_dir() -> Path:
    try:
        return resolve_models_dir(fetch_if_missing=False)
    except ModelFileError as error:
        pytest.skip(f"BlazePose model files not available ({error}); run `mvhmr-logs models fetch`")


@pytest.fixture(scope="module")
def first_frames(real_mcap: Path) -> list:
    from mvhmr_logs.ingest import IngestOptions, open_recording

    rec = open_recording(real_mcap, IngestOptions(min_views=1))
    frames = []
    for fs in rec.iter_framesets():
        frames.append(fs)
        if len(frames) == 6:
            break
    return frames


@pytest.mark.shared_data
def test_landmarks_inside_subject_box_and_sides_right(models_dir: Path, first_frames: list) -> None:
    detector = make_detector("blazepose", models_dir=models_dir, num_threads=1)
    det = detector.detect(first_frames[0])
    for camera, (x0, y0, x1, y1) in SUBJECT_BOX_FRAME0.items():
        person = det.subject(camera)
        assert person is not None, camera
        assert person.layout == "blazepose33" and person.keypoints.shape == (33, 3)
        confident = person.keypoints[person.keypoints[:, 2] > 0.5]
        assert len(confident) >= 25
        inside = ((confident[:, 0] >= x0) & (confident[:, 0] <= x1)
                  & (confident[:, 1] >= y0) & (confident[:, 1] <= y1))
        assert inside.all(), (camera, confident[~inside])
        # Left/right from 3D geometry: the labelled body faces cam01 (front view) and turns its
        # back to cam03 (back view); camera frames have z forward, so facing z < 0 means "towards".
        facing = facing_direction(person.world_landmarks_m, BLAZEPOSE33_NAMES)
        assert facing is not None
        expected = -1.0 if camera == "cam01" else 1.0
        assert facing[2] * expected > 0.5, (camera, facing)
        # metric world landmarks: hip-centred, shoulder width of an adult
        world = person.world_landmarks_m
        assert np.linalg.norm((world[23] + world[24]) / 2) < 0.05
        assert 0.2 < np.linalg.norm(world[11] - world[12]) < 0.5


@pytest.mark.shared_data
def test_tracking_skips_the_detector_and_matches_redetection(models_dir: Path, first_frames: list) -> None:
    tracked = make_detector("blazepose", models_dir=models_dir, num_threads=1)
    redetect = make_detector("blazepose", models_dir=models_dir, num_threads=1, tracking=False)
    cams = ["cam01", "cam03"]
    gaps = []
    for fs in first_frames:
        sub = type(fs)(fs.frame_index, fs.timestamp_ns, {c: fs.images[c] for c in cams},
                       {c: fs.cameras[c] for c in cams}, {c: fs.stamps_ns[c] for c in cams}, fs.skew_ns)
        a, b = tracked.detect(sub), redetect.detect(sub)
        for c in cams:
            ka, kb = a.subject(c).keypoints, b.subject(c).keypoints
            ok = (ka[:, 2] > 0.8) & (kb[:, 2] > 0.8)
            gaps.append(np.median(np.linalg.norm(ka[ok, :2] - kb[ok, :2], axis=1)))
    assert tracked.detector_calls == len(cams)  # detected once per camera, tracked after
    assert redetect.detector_calls == len(cams) * len(first_frames)
    assert max(gaps) < 6.0  # pixels: both find the same body
    # a seek (frame index jump) drops the tracks
    later = first_frames[0]
    jumped = type(later)(later.frame_index + 50, later.timestamp_ns, {"cam01": later.images["cam01"]},
                         {"cam01": later.cameras["cam01"]}, {"cam01": 0}, 0)
    calls = tracked.detector_calls
    tracked.detect(jumped)
    assert tracked.detector_calls == calls + 1


@pytest.mark.shared_data
def test_a_restored_detector_tracks_as_the_uninterrupted_one(models_dir: Path, first_frames: list) -> None:
    """A resume restores BlazePose's tracked crops from the last finished chunk's JSON record, and
    detects the next frame sets to the bit as the run that never stopped; started cold it would
    detect the person anew and crop elsewhere."""
    def detector():
        return make_detector("blazepose", models_dir=models_dir, num_threads=1)

    whole = detector()
    expected = [whole.detect(fs) for fs in first_frames]
    first = detector()
    for fs in first_frames[:3]:
        first.detect(fs)
    resumed, cold = detector(), detector()
    resumed.restore(json.loads(json.dumps(first.state())))
    gaps = []
    for fs, out in zip(first_frames[3:], expected[3:], strict=True):
        again, fresh = resumed.detect(fs), cold.detect(fs)
        for camera in fs.camera_names:
            np.testing.assert_array_equal(again.subject(camera).keypoints, out.subject(camera).keypoints)
            cold_xy, warm_xy = fresh.subject(camera).keypoints[:, :2], out.subject(camera).keypoints[:, :2]
            gaps.append(np.abs(cold_xy - warm_xy).max())
    assert resumed.detector_calls == 0 and cold.detector_calls == len(first_frames[0].camera_names)
    assert max(gaps) > 0.5  # pixels: a cold start takes another path


@pytest.mark.shared_data
def test_the_flip_test_reads_the_mirrored_crop_as_the_same_body(models_dir: Path, first_frames: list) -> None:
    """On the real frames the model's answer on the mirrored crop, put back, lies near its answer on
    the crop itself, each side on its side (crossed over they would be a shoulder width apart), and
    the flip test's keypoints are their mean."""
    from mvhmr_logs.detect.roi import crop

    plain = make_detector("blazepose", models_dir=models_dir, num_threads=1, tracking=False)
    detector = make_detector("blazepose", models_dir=models_dir, num_threads=1, tracking=False,
                             flip_test=True)
    fs = first_frames[0]
    gaps, crossed = [], []
    for camera in ("cam01", "cam03", "cam04"):
        image = fs.images[camera].decode()
        rect = detector.detect_persons(image)[0]
        patch = crop(image, rect, LANDMARK_SIZE)
        raw = detector._landmarks_on(patch)
        mirror = unmirrored(detector._landmarks_on(patch[:, ::-1]), LANDMARK_SIZE, MIRROR_TWIN)
        gaps.append(np.linalg.norm(raw.xy[:33] - mirror.xy[:33], axis=1))
        crossed.append(np.linalg.norm(raw.xy[:33] - mirror.xy[:33][MIRROR_TWIN[:33]], axis=1))
        averaged, averaged_px = detector.landmarks_in(image, rect)
        _, plain_px = plain.landmarks_in(image, rect)
        agree = gaps[-1] <= FLIP_AGREE_CROP_PX
        np.testing.assert_allclose(averaged.xy[:33][agree], 0.5 * (raw.xy + mirror.xy)[:33][agree])
        assert 0.1 < np.median(np.linalg.norm(averaged_px[:33] - plain_px[:33], axis=1)) < 4.0
    shoulders = [BLAZEPOSE33_NAMES.index(n) for n in ("left_shoulder", "right_shoulder")]
    assert np.median(np.concatenate(gaps)) < 3.0  # crop pixels (of 256)
    assert np.median(np.stack(crossed)[:, shoulders]) > 5 * np.median(np.concatenate(gaps))


@pytest.mark.shared_data
@pytest.mark.slow
def test_mirrored_front_view_is_caught_on_the_real_recording(models_dir: Path, real_mcap: Path) -> None:
    """cam02 (a front view, face pixelated) is mirrored by BlazePose in many frames from 35 on;
    after selection its world landmarks face the camera in every frame, with or without calibration."""
    import dataclasses

    from mvhmr_logs.ingest import IngestOptions, open_recording
    from mvhmr_logs.track.selection import SubjectSelector

    rec = open_recording(real_mcap, IngestOptions(min_views=1, start_s=0.5, end_s=0.9))
    frames = list(rec.iter_framesets())
    assert len(frames) >= 21
    detector = make_detector("blazepose", models_dir=models_dir, num_threads=1)
    dets = [detector.detect(fs) for fs in frames]
    raw_facing = [facing_direction(d.subject("cam02").world_landmarks_m, BLAZEPOSE33_NAMES)[2] for d in dets]
    assert sum(z > 0 for z in raw_facing) >= 5  # the mirrored answers this test is about
    uncalibrated = {k: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None)
                    for k, c in rec.cameras.items()}
    for cameras in (rec.cameras, uncalibrated):
        selector = SubjectSelector(BLAZEPOSE33_NAMES)
        decisive = right = 0
        for fs, det, raw_z in zip(frames, dets, raw_facing, strict=True):
            before = selector.stats.swaps_corrected
            out = selector.update(det, cameras)
            fixed = selector.stats.swaps_corrected > before
            if abs(raw_z) < 0.3:
                continue  # a side-on answer: its facing says nothing either way
            decisive += 1
            # both front views face their camera (z < 0) once fixed
            faces = [facing_direction(out.subject(c).world_landmarks_m, BLAZEPOSE33_NAMES)[2] < 0
                     for c in ("cam01", "cam02")]
            right += all(faces)
            if cameras is rec.cameras:
                assert fixed == (raw_z > 0) and all(faces), (fs.frame_index, raw_z)
        assert set(selector.stats.swaps_by_camera) == {"cam02"}
        # Without calibration only time and the 3D landmarks tell; an arms-only mirror (frame 43)
        # can mislead the frame after it.
        assert right >= 0.85 * decisive, (right, decisive)


@pytest.mark.shared_data
def test_matches_mediapipe_on_the_same_images(models_dir: Path, first_frames: list) -> None:
    """Our pipeline against MediaPipe 0.10.21's own (static-image mode, same two models), frame 0.

    The reference was made once with mediapipe in a separate numpy<2 environment (see the file's
    ``source``). cam02's frame 0 is left out: its detector ROI sits on a badly framed body and a
    sub-pixel difference of the input changes the answer there.
    """
    reference = json.loads((Path(__file__).parent / "data" / "detect_mediapipe_frame0.json").read_text())
    detector = make_detector("blazepose", models_dir=models_dir, num_threads=1, tracking=False,
                             refine_on_detect=False, flip_test=False)
    det = detector.detect(first_frames[0])
    for camera in ("cam01", "cam03", "cam04"):
        ref = np.array(reference["cameras"][camera]["landmarks_px_visibility"])
        world = np.array(reference["cameras"][camera]["world_landmarks_m"])
        person = det.subject(camera)
        gap = np.linalg.norm(person.keypoints[:, :2] - ref[:, :2], axis=1)
        assert np.median(gap) < 0.8 and np.percentile(gap, 90) < 2.5, (camera, np.median(gap))
        assert np.abs(person.keypoints[:, 2] - ref[:, 2]).max() < 0.06
        assert np.linalg.norm(person.world_landmarks_m - world, axis=1).max() < 0.05
