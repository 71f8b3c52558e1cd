"""One camera's view of the tracked subject: its geometry (undistortion, projection matrix), its memory
of the last subject, and the per-view costs the trackers compare persons by; ``SelectionConfig``, the
gates and weights every tracker uses."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from mvhmr_logs.body.sides import facing_direction
from mvhmr_logs.geometry.projection import camera_tensors, projection_matrix
from mvhmr_logs.types import CameraModel, PersonDetection


@dataclass(frozen=True)
class SelectionConfig:
    """Gates and weights of ``SubjectSelector`` (relative ones are in subject box heights)."""

    min_confidence: float = 0.5          # keypoints used for geometry
    agree_rel: float = 0.06              # two views agree below this residual / box height
    track_gate_rel: float = 0.25         # a person this far from the tracked subject is not it
    gate_growth_rel: float = 0.03        # the gate widens per frame the subject was not seen
    max_lost_frames: int = 30            # after this, re-acquire by size and centrality
    facing_weight: float = 0.5           # uncalibrated swap cost: 2D distance + this × facing angle / π
    decisive_depth: float = 0.3          # a facing counts as reference when |its depth component| ≥ this
    shape_history_m: float = 0.15        # uncalibrated views: metres of shape residual per unit history cost
    part_gain: float = 0.7               # calibrated: mirror one part when the residual drops below this ×
    swap_margin: float = 0.02            # uncalibrated: the mirrored labelling must win by this much
    shape_margin_m: float = 0.04         # uncalibrated views: shape residual (m) a view pair must gain per
                                         # view of it mirrored against the detector's labels


@dataclass
class ViewMemory:
    """What a view remembers of its last subject (pixels, box height, facing, frame index)."""

    keypoints: np.ndarray
    box_height: float
    facing: np.ndarray | None  # the last decisive facing (camera frame), not side-on
    frame_index: int


class ViewGeometry:
    """One calibrated camera: undistortion (OpenCV, memoised) and ``P = K [R | t]``."""

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        t = camera_tensors(camera, dtype=torch.float64)
        self.P = projection_matrix(t["K"], t["R"], t["t"])
        self._P = self.P.numpy()
        self._K = np.asarray(camera.K, dtype=np.float64)
        self._D = np.asarray(camera.D, dtype=np.float64) if t["D"] is not None else None
        self._model = camera.distortion_model
        self._memo: dict[bytes, np.ndarray] = {}

    def _undistort_rows(self, row: np.ndarray) -> np.ndarray:
        if self._D is None or self._model == "none":
            return row
        pts = row.reshape(-1, 1, 2)
        if self._model == "equidistant":
            out = cv2.fisheye.undistortPoints(pts, self._K, self._D[:4], P=self._K)
        else:
            out = cv2.undistortPoints(pts, self._K, self._D, P=self._K)
        return out.reshape(-1, 2)

    def undistort(self, xy: np.ndarray) -> torch.Tensor:
        """(..., K, 2) distorted pixels → undistorted pixels (tensor).

        Memoised per point set: the swap search asks for the same few sets
        (each person, as is and mirrored) many times per frame.
        """
        xy = np.asarray(xy, dtype=np.float64)
        rows = xy.reshape(-1, *xy.shape[-2:])
        out = []
        for row in rows:
            key = row.tobytes()
            if key not in self._memo:
                self._memo[key] = self._undistort_rows(row)
            out.append(self._memo[key])
        return torch.as_tensor(np.stack(out).reshape(*xy.shape))

    def reprojection_rel(self, points3d: np.ndarray, keypoints: np.ndarray, min_conf: float) -> float:
        """Median distance of ``keypoints`` (K, 3) to the projection of ``points3d`` (K, 3) / their height."""
        ok = (keypoints[:, 2] >= min_conf) & np.isfinite(points3d).all(axis=1)
        if ok.sum() < 3:
            return np.inf
        Xh = np.concatenate([points3d[ok], np.ones((int(ok.sum()), 1))], axis=1) @ self._P.T
        if bool((Xh[:, 2] <= 0).any()):
            return np.inf
        uv = Xh[:, :2] / Xh[:, 2:]
        seen = self.undistort(keypoints[:, :2]).numpy()[ok]
        height = float(np.ptp(keypoints[ok, 1]))
        return float(np.median(np.linalg.norm(uv - seen, axis=1))) / max(height, 1.0)


def box_height(person: PersonDetection) -> float:
    return float(person.bbox_xyxy[3] - person.bbox_xyxy[1])


def size_centrality(person: PersonDetection, camera: CameraModel | None) -> float:
    """Box area relative to the image times closeness of its centre to the image centre.

    Without the image size (no camera model) only the pixel area counts.
    """
    box = person.bbox_xyxy
    area = float((box[2] - box[0]) * (box[3] - box[1]))
    if camera is None or camera.width <= 0 or camera.height <= 0:
        return area
    centre = np.array([(box[0] + box[2]) / 2 / camera.width, (box[1] + box[3]) / 2 / camera.height])
    closeness = 1.0 - min(float(np.linalg.norm(centre - 0.5)) / 0.7071, 1.0)
    return area / (camera.width * camera.height) * closeness


def keypoint_distance_rel(keypoints: np.ndarray, memory: ViewMemory, min_conf: float) -> float:
    ok = (keypoints[:, 2] >= min_conf) & (memory.keypoints[:, 2] >= min_conf)
    if ok.sum() < 3:
        ok = np.ones(len(keypoints), dtype=bool)
    d = np.linalg.norm(keypoints[ok, :2] - memory.keypoints[ok, :2], axis=1)
    return float(np.median(d)) / max(memory.box_height, 1.0)


def same_detection(a: PersonDetection, b: PersonDetection) -> bool:
    """Whether ``b`` is ``a``, or ``a`` relabelled (mirrored sides keep the box and track id)."""
    return a.track_id == b.track_id and np.allclose(a.bbox_xyxy, b.bbox_xyxy)


def view_cost(
    person: PersonDetection, memory: ViewMemory, names: Sequence[str], config: SelectionConfig
) -> float:
    """How far ``person`` is from a view's last subject: 2D keypoint distance (box heights) plus,
    with 3D world landmarks on both, ``facing_weight`` × the angle between their facings / π."""
    cost = keypoint_distance_rel(person.keypoints, memory, config.min_confidence)
    if person.world_landmarks_m is not None and memory.facing is not None:
        facing = facing_direction(person.world_landmarks_m, names)
        if facing is not None:
            angle = float(np.arccos(np.clip(facing @ memory.facing, -1.0, 1.0)))
            cost += config.facing_weight * angle / np.pi
    return cost
