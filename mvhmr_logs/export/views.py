"""Fused 3D points seen from each camera: reprojection into the (distorted) images, pixel errors."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from mvhmr_logs.geometry.projection import camera_tensors, project_points, world_to_camera
from mvhmr_logs.types import CameraModel


def project_into(
    camera: CameraModel, points: np.ndarray, frame_of_reference: str = "world"
) -> np.ndarray | None:
    """Points (N, 3) metres in ``frame_of_reference`` → (N, 2) pixels of ``camera``'s original image.

    ``frame_of_reference`` is ``world`` (needs extrinsics) or the camera's own name;
    None when the camera cannot be related to that frame. Points behind the camera are NaN.
    """
    X = torch.as_tensor(np.asarray(points, dtype=np.float64))
    cam = camera_tensors(camera, dtype=torch.float64)
    if frame_of_reference == "world":
        if not camera.has_extrinsics:
            return None
        X = world_to_camera(X, cam["R"], cam["t"])
    elif frame_of_reference != camera.name:
        return None
    uv = project_points(X, cam["K"], cam["D"], str(cam["model"])).numpy()
    uv[X[:, 2].numpy() <= 0] = np.nan
    return uv


def _distances(
    predicted: np.ndarray, observed: np.ndarray, min_confidence: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point distance (N,) px, and which points count (confidence ≥ ``min_confidence``, finite)."""
    predicted = np.asarray(predicted, dtype=np.float64)
    observed = np.asarray(observed, dtype=np.float64)
    keep = (observed[:, 2] >= min_confidence) & np.all(np.isfinite(predicted), axis=1)
    return np.linalg.norm(predicted - observed[:, :2], axis=1), keep


def point_errors(predicted: np.ndarray, observed: np.ndarray, min_confidence: float = 0.5) -> np.ndarray:
    """Distance (N,) px of each point of ``predicted`` (N, 2) to ``observed`` (N, 3: x, y, confidence);
    NaN where the confidence is below ``min_confidence`` or the prediction is not finite."""
    dist, keep = _distances(predicted, observed, min_confidence)
    return np.where(keep, dist, np.nan)


def pixel_errors(predicted: np.ndarray, observed: np.ndarray, min_confidence: float = 0.5) -> np.ndarray:
    """Distances (M,) px between ``predicted`` (N, 2) and ``observed`` (N, 3: x, y, confidence),
    over the points whose confidence is at least ``min_confidence`` and whose prediction is finite."""
    dist, keep = _distances(predicted, observed, min_confidence)
    return dist[keep]


def reproject_all(
    cameras: Mapping[str, CameraModel], points: np.ndarray, frame_of_reference: str
) -> dict[str, np.ndarray]:
    """``project_into`` for every camera that can see ``frame_of_reference``."""
    out = {}
    for name, camera in cameras.items():
        uv = project_into(camera, points, frame_of_reference)
        if uv is not None:
            out[name] = uv
    return out
