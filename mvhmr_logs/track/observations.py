"""Keypoint detections as observations of a calibrated camera's intrinsics: undistorted pixels and
normalised image coordinates, and the thresholds the cross-view association (track/association.py)
and the rig recovery (calib/rig.py) share."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from mvhmr_logs.geometry.projection import camera_tensors, undistort_pixels
from mvhmr_logs.types import CameraModel

MIN_SHARED_POINTS = 24  # keypoint observations a camera must share with those placed before it
RANSAC_PX = 6.0  # inlier threshold of the essential-matrix and PnP fits


def undistorted_observations(
    cameras: Mapping[str, CameraModel], detections: Mapping[str, np.ndarray], min_confidence: float
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per camera: undistorted pixels ``[F*K, 2]``, which observations count ``[F*K]`` (confidence at
    least ``min_confidence``, finite), and ``K``."""
    uv, ok, intrinsics = {}, {}, {}
    for c in sorted(detections):
        cam = camera_tensors(cameras[c], dtype=torch.float64)
        kp = torch.as_tensor(np.asarray(detections[c], dtype=np.float64)).reshape(-1, 3)
        uv[c] = undistort_pixels(kp[:, :2], cam["K"], cam["D"], str(cam["model"])).numpy()
        ok[c] = (np.nan_to_num(kp[:, 2].numpy()) >= min_confidence) & np.isfinite(uv[c]).all(-1)
        intrinsics[c] = cam["K"].numpy()
    return uv, ok, intrinsics


def normalised(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Undistorted pixels ``[N, 2]`` → normalised image coordinates (NaN kept)."""
    return (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T
