"""The one detector interface: a FrameSet's images → per-camera person keypoints.

Template method: ``detect`` checks the frame set once and calls the one
abstract ``_detect_view`` per camera; implementations stay short. Each detector
module exposes ``build(spec: DetectorSpec)``; ``mvhmr_logs.detect`` looks the
module up by name. Confidence
thresholds are applied downstream (TTA), never here; but a keypoint outside its
image (a body cut by the image border: detectors still place the limbs they
cannot see, often confidently) is not an observation, and its confidence is set
to 0 here, for every detector.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.types import CameraModel, Detections, FrameSet, PersonDetection


@dataclass(frozen=True)
class DetectorSpec:
    """What a detector is built from; each detector reads the fields it needs.

    ``models_dir`` holds pre-provisioned BlazePose files (else the user cache, fetched on first
    use); ``weights`` is a checkpoint folder (SynthPose's); ``recording`` the MCAP path (or an
    opened recording) keypoints are read from (``log``); ``flip_test`` is BlazePose's mirrored
    second look; ``options`` go to the detector class as keyword arguments.
    """

    max_people: int = 1
    models_dir: str | Path | None = None
    weights: str | Path | None = None
    recording: Any = None
    flip_test: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.max_people < 1:
            raise ConfigError(f"--max-people must be at least 1, got {self.max_people}")

    def refuse_flip_test(self, detector: str) -> None:
        """One-line ``ConfigError`` when the flip test is asked of ``detector`` (BlazePose's alone)."""
        if self.flip_test:
            raise ConfigError(f"--flip-test is for BlazePose's landmarks, not --detector {detector}")


class Detector(ABC):
    """Finds up to ``max_people`` persons per view, keypoints in layout ``layout``."""

    name: str
    layout: str
    # Names of the keypoints in ``layout`` order (left/right pairing for swap fixing); () when unknown.
    keypoint_names: tuple[str, ...] = ()

    def __init__(self, max_people: int = 1) -> None:
        self.max_people = max_people

    def detect(self, frameset: FrameSet) -> Detections:
        """Detect in every image of ``frameset`` (images decode here, lazily)."""
        per_camera: dict[str, tuple[PersonDetection, ...]] = {}
        for camera_name, lazy in frameset.images.items():
            image = lazy.decode()
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise InputError(
                    f"frame {frameset.frame_index} camera {camera_name}: expected HxWx3 uint8 RGB, "
                    f"got {image.dtype} {image.shape}"
                )
            camera = frameset.cameras.get(camera_name)
            persons = self.persons_in_view(camera_name, image, camera, frameset)
            height, width = image.shape[:2]
            kept = persons[: self.max_people]
            per_camera[camera_name] = tuple(inside_image(p, width, height) for p in kept)
        return Detections(frame_index=frameset.frame_index, per_camera=per_camera)

    def persons_in_view(
        self, camera_name: str, image_rgb: np.ndarray, camera: CameraModel | None, frameset: FrameSet
    ) -> list[PersonDetection]:
        """Persons in one HxWx3 uint8 RGB image of ``frameset`` (pixels of that image), as the detector
        finds them: tracking state advances, no ``max_people`` cut, keypoints outside the image kept.
        What a top-down detector reads its person boxes from."""
        return self._detect_view(camera_name, image_rgb, camera, frameset)

    @abstractmethod
    def _detect_view(
        self, camera_name: str, image_rgb: np.ndarray, camera: CameraModel | None, frameset: FrameSet
    ) -> list[PersonDetection]:
        """Persons in one HxWx3 uint8 RGB image, pixel coordinates of that image."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget tracking state (called at discontinuities: seeks, skipped frames)."""

    def state(self) -> dict[str, Any] | None:
        """What the detector carries from one frame set to the next (tracked crops), JSON-ready, for
        ``restore``; None when it carries nothing."""
        return None

    def restore(self, state: Mapping[str, Any] | None) -> None:  # noqa: B027 - optional hook
        """Go on from ``state`` (what ``state`` gave after the last frame set a run finished), so a
        resumed run detects as an uninterrupted one; None: forget the tracking state."""
        self.reset()


def inside_image(person: PersonDetection, width: int, height: int) -> PersonDetection:
    """``person`` with confidence 0 for the keypoints outside the ``width`` x ``height`` image
    (pixel centres at 0 .. size - 1); the same object when every keypoint is inside."""
    kp = np.asarray(person.keypoints, dtype=np.float64)
    x, y = kp[:, 0], kp[:, 1]
    outside = ~((x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1))
    if not bool((outside & (np.nan_to_num(kp[:, 2]) > 0)).any()):
        return person
    kp = kp.copy()
    kp[outside, 2] = 0.0
    return dataclasses.replace(person, keypoints=kp)
