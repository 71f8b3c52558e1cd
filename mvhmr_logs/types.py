"""The contract values handed from stage to stage (see DESIGN.md).

Conventions: metres, integer nanoseconds, right-handed frames, camera frames in
the OpenCV optical convention (x right, y down, z forward). Extrinsics map world
to camera: ``x_cam = R_world_to_cam @ x_world + t_world_to_cam``. Pixel
coordinates put the centre of the top-left pixel at (0, 0).

Every value is a small frozen dataclass; arrays inside are numpy (host side).
Tensors only appear inside TTA and the backbones' optimisable state.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

DISTORTION_MODELS = ("none", "plumb_bob", "rational_polynomial", "equidistant")


@dataclass(frozen=True)
class CameraModel:
    """One camera's calibration.

    ``K`` is the 3x3 intrinsic matrix in pixels; ``D`` the distortion coefficients
    in OpenCV order for ``distortion_model`` (plumb_bob: k1 k2 p1 p2 k3;
    rational_polynomial: k1 k2 p1 p2 k3 k4 k5 k6; equidistant: k1 k2 k3 k4).
    ``R_world_to_cam`` (3x3) and ``t_world_to_cam`` (3,) metres are None when
    the recording has no extrinsics for this camera.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = "none"
    R_world_to_cam: np.ndarray | None = None
    t_world_to_cam: np.ndarray | None = None
    frame_id: str = ""

    @property
    def has_intrinsics(self) -> bool:
        return self.K is not None and float(self.K[0, 0]) > 0

    @property
    def has_extrinsics(self) -> bool:
        return self.R_world_to_cam is not None and self.t_world_to_cam is not None

    @property
    def center_world_m(self) -> np.ndarray | None:
        """Camera centre in world coordinates, metres (``-R^T t``)."""
        if not self.has_extrinsics:
            return None
        return -self.R_world_to_cam.T @ self.t_world_to_cam

    def P(self) -> np.ndarray:
        """3x4 world-to-pixel projection ``K [R | t]`` (undistorted pixels)."""
        if not self.has_extrinsics:
            raise ValueError(f"camera {self.name!r} has no extrinsics")
        return self.K @ np.hstack([self.R_world_to_cam, self.t_world_to_cam.reshape(3, 1)])


@dataclass(frozen=True)
class LazyImage:
    """An image that decodes only when asked (``decode()`` → HxWx3 uint8 RGB).

    ``width``/``height`` are known without decoding when the message says so
    (raw images), else 0 until decoded.
    """

    decoder: Callable[[], np.ndarray]
    encoding: str = ""
    width: int = 0
    height: int = 0

    def decode(self) -> np.ndarray:
        return self.decoder()


@dataclass(frozen=True)
class FrameSet:
    """A synchronised set of camera frames.

    ``timestamp_ns`` is the median of the member stamps; ``stamps_ns`` the stamp
    each camera's frame carried; ``skew_ns`` = max - min of those stamps.
    Cameras absent from ``images`` missed this frame set (partial set).
    """

    frame_index: int
    timestamp_ns: int
    images: Mapping[str, LazyImage]
    cameras: Mapping[str, CameraModel]
    stamps_ns: Mapping[str, int]
    skew_ns: int

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.images.keys())


@dataclass(frozen=True)
class PersonDetection:
    """One person in one camera image.

    ``bbox_xyxy`` (4,) pixels; ``keypoints`` (K, 3) = x, y in pixels of the
    original (distorted) image and confidence in [0, 1], ordered as the named
    ``layout``; ``world_landmarks_m`` (K, 3) root-relative metric 3D landmarks
    in the detector's own camera-aligned frame when the detector has them.
    """

    bbox_xyxy: np.ndarray
    keypoints: np.ndarray
    layout: str
    score: float = 1.0
    world_landmarks_m: np.ndarray | None = None
    track_id: int = 0


@dataclass(frozen=True)
class Detections:
    """All detections of one frame set: camera name → persons (subject first)."""

    frame_index: int
    per_camera: Mapping[str, tuple[PersonDetection, ...]]

    def subject(self, camera: str) -> PersonDetection | None:
        persons = self.per_camera.get(camera, ())
        return persons[0] if persons else None


@dataclass(frozen=True)
class ViewEstimate:
    """A single-view body estimate for one camera and person.

    Body parameters are in that camera's frame: ``global_orient`` (3, 3)
    rotation body→camera, ``body_pose`` (J, 3, 3) local joint rotations,
    ``shape`` (S,), ``transl`` (3,) metres. ``K`` (3, 3) is the projection the
    estimate implies (the backbone's own focal for weak-perspective models, the
    camera's intrinsics otherwise). ``state`` holds the optimisable component
    (e.g. the learned token, or the explicit parameters) as torch tensors that
    ``Backbone.decode`` maps back to these parameters. ``landmarks3d_m`` is a
    monocular 3D prior (root-relative, camera frame) when the backbone has one.
    """

    camera: str
    person_id: int
    global_orient: np.ndarray
    body_pose: np.ndarray
    shape: np.ndarray
    transl: np.ndarray
    K: np.ndarray
    state: Mapping[str, Any]
    landmarks3d_m: np.ndarray | None = None
    landmarks_layout: str = ""


@dataclass(frozen=True)
class BodyTrackRow:
    """One fused body for one frame set and person (a row of tracks.parquet).

    ``global_orient`` (3,) axis-angle, ``body_pose`` (J*3,) axis-angle,
    ``transl`` (3,) metres and ``joints3d`` (N, 3) metres, all in
    ``frame_of_reference`` (``world`` or a camera name). ``joints_observed`` (N,) bool: which of
    ``joints3d`` the detections saw in a contributing view (body/observed.py); the others were
    placed by the priors.
    """

    frame_index: int
    timestamp_ns: int
    person_id: int
    body_model: str
    frame_of_reference: str
    global_orient: np.ndarray
    body_pose: np.ndarray
    shape: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    views: tuple[str, ...]
    reprojection_error_px: float
    tta_steps: int
    loss_final: float
    joints_observed: np.ndarray
