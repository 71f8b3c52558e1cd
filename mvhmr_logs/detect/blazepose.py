"""BlazePose GHUM (full) on LiteRT: person detector at 224, landmark model at 256.

Per view: the detector (letterboxed 224×224 input in [-1, 1]) gives scored
hits with 4 alignment keypoints; weighted NMS keeps distinct persons; each
person's rotated ROI comes from the hip centre and the full-body scale point;
the landmark model (256×256 crop in [0, 1]) gives 39 landmarks (33 body + 2
alignment + 4 unused), refined on its heatmaps, a pose flag, and 39 metric
world landmarks. With the flip test (``flip_test``, off by default; ours, not
MediaPipe's) the landmark model also reads the crop mirrored left to right, and
each body landmark is the mean of the two answers where they agree. The next
frame of the same camera crops on the ROI derived from the alignment landmarks
33/34; the detector runs again only when a tracked pose flag drops below
``min_tracking_score`` (the original pipeline's behaviour), or when fewer than
``max_people`` persons are tracked.

Several people (``max_people`` > 1; MediaPipe Pose is a one-person pipeline,
and its detector finds an image's dominant person): the people found so far
are masked out (their landmark boxes filled with the image's mean colour) before
the detector looks again, one pass per person still missing; a tracked person
whose landmarks land on another tracked person's is dropped (the two tracks
merged), and the detector looks for the missing one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from ai_edge_litert.interpreter import Interpreter

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.body.sides import flip_permutation
from mvhmr_logs.detect.anchors import ssd_anchor_centers
from mvhmr_logs.detect.base import Detector, DetectorSpec
from mvhmr_logs.detect.decoding import (
    RawLandmarks,
    decode_detections,
    decode_landmarks,
    flip_averaged,
    unmirrored,
    weighted_nms,
)
from mvhmr_logs.detect.models import model_paths
from mvhmr_logs.detect.roi import (
    RotatedRect,
    apply_affine,
    crop,
    crop_to_image_affine,
    letterbox,
    rect_from_alignment_points,
)
from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.geometry.boxes import box_iou
from mvhmr_logs.types import CameraModel, FrameSet, PersonDetection

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
NUM_BODY_LANDMARKS = 33
# The landmark model's first 33 outputs are in MediaPipe's PoseLandmark order: the ``blazepose33`` layout.
BLAZEPOSE33_NAMES = tuple(get_layout("blazepose33").names)
# Each of the landmark model's 39 outputs' left/right twin (the alignment and unused points are their own).
MIRROR_TWIN = np.concatenate([flip_permutation(BLAZEPOSE33_NAMES), np.arange(NUM_BODY_LANDMARKS, 39)])
# The flip test averages a landmark's two answers when they are this close (crop pixels of 256; the gaps
# measured on the shared recording: docs/results.md). Further apart, the two read the body differently
# (a side or a limb mixed up) and their mean would fall between the readings.
FLIP_AGREE_CROP_PX = 10.0
# A camera's track survives a gap of this many frame indices (a dropped frame), not a seek.
MAX_TRACK_GAP = 3
# Two detections with landmark boxes overlapping more than this are one person (tracks merge, hits repeat).
SAME_PERSON_IOU = 0.5
# A detector hit centred within this fraction of a tracked ROI's size from it is that tracked person's:
# the landmark model need not run on it again (side-by-side people's centres are further apart).
SAME_ROI_CENTRE = 0.1


class _Model:
    """One LiteRT interpreter with outputs looked up by tensor name."""

    def __init__(self, path: Path, num_threads: int | None) -> None:
        try:
            self.interpreter = Interpreter(model_path=str(path), num_threads=num_threads)
        except (ValueError, RuntimeError) as error:
            raise ModelFileError(f"{path}: LiteRT cannot load it ({error}); run `mvhmr-logs models fetch`") \
                from None
        self.interpreter.allocate_tensors()
        self.input_index = self.interpreter.get_input_details()[0]["index"]
        self.outputs = {d["name"]: d["index"] for d in self.interpreter.get_output_details()}

    def __call__(self, tensor: np.ndarray) -> dict[str, np.ndarray]:
        self.interpreter.set_tensor(self.input_index, tensor[None].astype(np.float32))
        self.interpreter.invoke()
        return {name: self.interpreter.get_tensor(index)[0] for name, index in self.outputs.items()}


@dataclass
class _Track:
    rect: RotatedRect
    track_id: int


@dataclass
class _CameraState:
    tracks: list[_Track] = field(default_factory=list)
    last_frame: int = -10
    frames_since_detect: int = 0


@dataclass(frozen=True)
class ViewStats:
    """Counters of one detector instance (for benchmarks and logs)."""

    detector_calls: int
    landmark_calls: int


class BlazePoseDetector(Detector):
    """BlazePose GHUM full, layout ``blazepose33`` (the 33 standard BlazePose landmarks).

    ``tracking=False`` runs the person detector on every frame (the baseline
    of ``tools/bench_detect.py``). ``redetect_every`` bounds how long a view
    with fewer than ``max_people`` tracked persons waits before looking for
    more (default 10 frame sets for one person, 1 for several).
    ``refine_on_detect`` runs the landmark model a second time on the ROI of
    its own first answer after a detection (the detector's ROI is coarser than
    the tracked one; the original pipeline gets there one frame later).
    ``flip_test`` runs it on each crop mirrored too and averages the answers
    (twice the landmark model's time): on its own, the model's answer moves by
    a median 4 px with the mirror, the crop's place or size.
    """

    name = "blazepose"
    layout = "blazepose33"
    keypoint_names = BLAZEPOSE33_NAMES

    def __init__(
        self,
        models_dir: str | Path | None = None,
        max_people: int = 1,
        *,
        tracking: bool = True,
        min_detection_score: float = 0.5,
        min_tracking_score: float = 0.5,
        redetect_every: int | None = None,
        refine_on_detect: bool = True,
        flip_test: bool = False,
        num_threads: int | None = None,
    ) -> None:
        super().__init__(max_people=max_people)
        paths = model_paths(models_dir)
        self._detector = _Model(paths["detector"], num_threads)
        self._landmarker = _Model(paths["landmark"], num_threads)
        self._anchors = ssd_anchor_centers()
        if self._anchors.shape[0] != 2254:
            raise ModelFileError(f"{paths['detector']}: expected 2254 anchors, built {len(self._anchors)}")
        self.tracking = tracking
        self.min_detection_score = min_detection_score
        self.min_tracking_score = min_tracking_score
        # one person: MediaPipe's pace; several: a person missing (occluded, just arrived) is looked for
        # in every frame set, the detector being cheap beside the landmark model
        self.redetect_every = redetect_every if redetect_every is not None else (10 if max_people == 1 else 1)
        self.refine_on_detect = refine_on_detect
        self.flip_test = flip_test
        self._state: dict[str, _CameraState] = {}
        self._next_id = 0
        self.detector_calls = 0
        self.landmark_calls = 0

    def reset(self) -> None:
        self._state.clear()

    def state(self) -> dict[str, Any]:
        """Per camera the tracked crops (image pixels, radians), the last frame index and the frames
        since the detector last ran; the next track id. Plain floats: JSON gives them back exactly."""
        return {
            "next_id": self._next_id,
            "cameras": {
                name: {
                    "last_frame": s.last_frame,
                    "frames_since_detect": s.frames_since_detect,
                    "tracks": [
                        {"center": list(t.rect.center), "size": t.rect.size, "rotation": t.rect.rotation,
                         "track_id": t.track_id}
                        for t in s.tracks
                    ],
                }
                for name, s in self._state.items()
            },
        }

    def restore(self, state: Mapping[str, Any] | None) -> None:
        self.reset()
        if state is None:
            return
        self._next_id = int(state["next_id"])
        for name, s in state["cameras"].items():
            tracks = [
                _Track(RotatedRect((float(t["center"][0]), float(t["center"][1])), float(t["size"]),
                                   float(t["rotation"])), int(t["track_id"]))
                for t in s["tracks"]
            ]
            self._state[name] = _CameraState(tracks, int(s["last_frame"]), int(s["frames_since_detect"]))

    def stats(self) -> ViewStats:
        return ViewStats(self.detector_calls, self.landmark_calls)

    # -- the two models -------------------------------------------------------

    def detect_persons(self, image_rgb: np.ndarray) -> list[RotatedRect]:
        """Person ROIs (image pixels) from the detector, best score first."""
        boxed, affine = letterbox(image_rgb, DETECTOR_SIZE)
        out = self._detector(boxed.astype(np.float32) / 127.5 - 1.0)
        self.detector_calls += 1
        regressors, scores = _split_detector_outputs(out)
        hits = weighted_nms(decode_detections(regressors, scores, self._anchors,
                                              min_score=self.min_detection_score))
        rects = []
        for hit in hits:
            kps_px = apply_affine(affine, hit.keypoints * DETECTOR_SIZE)
            rects.append(rect_from_alignment_points(kps_px[0], kps_px[1]))
        return rects

    def landmarks_in(self, image_rgb: np.ndarray, rect: RotatedRect) -> tuple[RawLandmarks, np.ndarray]:
        """Landmarks on one ROI: (raw crop-space landmarks, (39, 2) image pixels)."""
        patch = crop(image_rgb, rect, LANDMARK_SIZE)
        raw = self._landmarks_on(patch)
        if self.flip_test:
            mirror = unmirrored(self._landmarks_on(patch[:, ::-1]), LANDMARK_SIZE, MIRROR_TWIN)
            raw = flip_averaged(raw, mirror, NUM_BODY_LANDMARKS, FLIP_AGREE_CROP_PX)
        return raw, apply_affine(crop_to_image_affine(rect, LANDMARK_SIZE), raw.xy)

    def _landmarks_on(self, patch: np.ndarray) -> RawLandmarks:
        out = self._landmarker(patch.astype(np.float32) / 255.0)
        self.landmark_calls += 1
        return decode_landmarks(out["Identity"], float(out["Identity_1"].reshape(-1)[0]),
                                out["Identity_3"], out["Identity_4"])

    # -- the per-view loop ----------------------------------------------------

    def _detect_view(
        self, camera_name: str, image_rgb: np.ndarray, camera: CameraModel | None, frameset: FrameSet
    ) -> list[PersonDetection]:
        state = self._state.setdefault(camera_name, _CameraState())
        gap = frameset.frame_index - state.last_frame
        if not self.tracking or not 0 < gap <= MAX_TRACK_GAP:
            state.tracks = []
        state.last_frame = frameset.frame_index
        height, width = image_rgb.shape[:2]

        results: list[tuple[PersonDetection, _Track]] = []
        for track in state.tracks:
            found = self._person_on(image_rgb, track.rect, track.track_id)
            # two tracks can drift onto one person: the older keeps them, the other counts as lost
            if found is not None and not any(_same_person(found[0], p) for p, _ in results):
                results.append(found)
        state.frames_since_detect += 1
        lost = len(results) < len(state.tracks)
        want_more = len(results) < self.max_people and (
            not results or lost or state.frames_since_detect >= self.redetect_every)
        if want_more:
            state.frames_since_detect = 0
            # BlazePose's detector finds the dominant person: the people found so far are masked out
            # before it looks again, one pass per person still missing (one pass for one person)
            for _ in range(self.max_people - len(results)):
                before = len(results)
                for rect in self.detect_persons(_masked(image_rgb, [p for p, _ in results])):
                    if len(results) >= self.max_people:
                        break
                    # a tracked person's own hit (ROIs, 1.25x the body, overlap for people side by side)
                    if any(_same_roi(rect, t.rect) for _, t in results):
                        continue
                    found = self._person_on(image_rgb, rect, self._new_id())
                    if found is not None and self.refine_on_detect:
                        found = self._person_on(image_rgb, found[1].rect, found[1].track_id) or found
                    if found is not None and not any(_same_person(found[0], p) for p, _ in results):
                        results.append(found)
                if len(results) == before:
                    break
        state.tracks = [track for _, track in results] if self.tracking else []
        return [_clip_box(person, width, height) for person, _ in results]

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id

    def _person_on(self, image_rgb: np.ndarray, rect: RotatedRect,
                   track_id: int) -> tuple[PersonDetection, _Track] | None:
        raw, xy = self.landmarks_in(image_rgb, rect)
        if raw.pose_flag < self.min_tracking_score:
            return None
        body_xy = xy[:NUM_BODY_LANDMARKS]
        keypoints = np.concatenate([body_xy, raw.visibility[:NUM_BODY_LANDMARKS, None]], axis=1)
        world = _rotate_world(raw.world_m[:NUM_BODY_LANDMARKS], rect.rotation)
        person = PersonDetection(
            bbox_xyxy=_landmark_box(body_xy, raw.presence[:NUM_BODY_LANDMARKS]),
            keypoints=keypoints,
            layout=self.layout,
            score=raw.pose_flag,
            world_landmarks_m=world,
            track_id=track_id,
        )
        next_rect = rect_from_alignment_points(xy[NUM_BODY_LANDMARKS], xy[NUM_BODY_LANDMARKS + 1])
        return person, _Track(next_rect, track_id)


def build(spec: DetectorSpec) -> BlazePoseDetector:
    """The embedded BlazePose, its files from ``spec.models_dir`` (else the user cache)."""
    return BlazePoseDetector(spec.models_dir, max_people=spec.max_people, flip_test=spec.flip_test,
                             **spec.options)


def _split_detector_outputs(out: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(regressors (N, 12), score logits (N,)) whatever the output order."""
    arrays = list(out.values())
    regressors = next(a for a in arrays if a.shape[-1] == 12)
    scores = next(a for a in arrays if a.shape[-1] == 1)
    return regressors, scores.reshape(-1)


def _rotate_world(world_m: np.ndarray, rotation: float) -> np.ndarray:
    """Undo the ROI's in-plane rotation (MediaPipe ``WorldLandmarkProjectionCalculator``)."""
    c, s = math.cos(rotation), math.sin(rotation)
    out = world_m.copy()
    out[:, 0] = c * world_m[:, 0] - s * world_m[:, 1]
    out[:, 1] = s * world_m[:, 0] + c * world_m[:, 1]
    return out


def _landmark_box(xy: np.ndarray, presence: np.ndarray, pad: float = 0.05) -> np.ndarray:
    """Axis-aligned box (x0, y0, x1, y1) around the present landmarks, padded by ``pad`` of its size."""
    pts = xy[presence > 0.5] if np.count_nonzero(presence > 0.5) >= 4 else xy
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = pad * (hi - lo)
    return np.concatenate([lo - margin, hi + margin])


def _clip_box(person: PersonDetection, width: int, height: int) -> PersonDetection:
    box = person.bbox_xyxy.copy()
    box[[0, 2]] = np.clip(box[[0, 2]], 0, width - 1)
    box[[1, 3]] = np.clip(box[[1, 3]], 0, height - 1)
    return PersonDetection(box, person.keypoints, person.layout, person.score, person.world_landmarks_m,
                           person.track_id)


def _masked(image_rgb: np.ndarray, persons: list[PersonDetection]) -> np.ndarray:
    """``image_rgb`` with each person's landmark box filled with the image's mean colour (a copy;
    the image itself when there is no one to mask)."""
    if not persons:
        return image_rgb
    out = image_rgb.copy()
    fill = image_rgb.reshape(-1, image_rgb.shape[-1]).mean(axis=0).astype(image_rgb.dtype)
    height, width = image_rgb.shape[:2]
    for person in persons:
        x0, y0, x1, y1 = np.round(person.bbox_xyxy).astype(int)
        out[max(y0, 0) : min(y1, height), max(x0, 0) : min(x1, width)] = fill
    return out


def _same_person(a: PersonDetection, b: PersonDetection) -> bool:
    """Whether two detections' landmark boxes overlap by more than ``SAME_PERSON_IOU``."""
    return box_iou(a.bbox_xyxy, b.bbox_xyxy) > SAME_PERSON_IOU


def _same_roi(a: RotatedRect, b: RotatedRect) -> bool:
    """Whether two ROIs are centred within ``SAME_ROI_CENTRE`` of their size (one person's hip centre)."""
    gap = math.dist(a.center, b.center)
    return gap < SAME_ROI_CENTRE * max(a.size, b.size)

