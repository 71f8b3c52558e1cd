"""Calibration messages + TF → ``CameraModel``; keypoint undistortion for later stages."""

from __future__ import annotations

import cv2
import numpy as np

from mvhmr_logs.ingest.messages import CalibrationMessage
from mvhmr_logs.types import CameraModel

# Spellings seen in the wild → the names in ``types.DISTORTION_MODELS``.
_MODEL_ALIASES = {
    "": "none", "none": "none",
    "plumb_bob": "plumb_bob", "brown_conrady": "plumb_bob", "radtan": "plumb_bob", "opencv": "plumb_bob",
    "rational_polynomial": "rational_polynomial",
    "equidistant": "equidistant", "fisheye": "equidistant", "kannala_brandt": "equidistant",
}
_N_COEFFS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


class CalibrationError(ValueError):
    """A calibration message that cannot describe a camera (the caller names the topic)."""


def normalize_distortion(model: str, D: np.ndarray) -> tuple[str, np.ndarray]:
    """(model name, coefficients) in the ``CameraModel`` convention (zeros → 'none')."""
    key = model.strip().lower()
    if key not in _MODEL_ALIASES:
        raise CalibrationError(f"unsupported distortion model {model!r} "
                               f"(supported: plumb_bob, rational_polynomial, equidistant)")
    name = _MODEL_ALIASES[key]
    D = np.asarray(D, dtype=np.float64).ravel()
    if name == "none" or D.size == 0 or not np.any(D):
        return ("none", np.zeros(0)) if name == "none" or D.size == 0 else (name, D)
    want = _N_COEFFS[name]
    if name == "plumb_bob" and D.size in (4, 5, 8, 12, 14):
        # OpenCV accepts these lengths for its (extended) radial-tangential model
        name = "rational_polynomial" if D.size >= 8 else name
        return name, D
    if name == "rational_polynomial" and D.size in (8, 12, 14):
        return name, D
    if D.size != want:
        raise CalibrationError(f"distortion model {model} needs {want} coefficients, got {D.size}")
    return name, D


def camera_from_calibration(name: str, calib: CalibrationMessage, frame_id: str,
                            R_world_to_cam: np.ndarray | None = None,
                            t_world_to_cam: np.ndarray | None = None) -> CameraModel:
    """A ``CameraModel`` from one calibration message (intrinsics from K, not P).

    K is used with D because the images are the unrectified ones; a non-identity
    rectification R only matters for rectified image topics, which we do not read.
    """
    K = np.asarray(calib.K, dtype=np.float64).reshape(3, 3)
    if not np.any(K):  # K left empty: the convention is to take the left 3x3 of P
        P = np.asarray(calib.P, dtype=np.float64).reshape(3, 4)
        if not (np.all(np.isfinite(P)) and P[0, 0] > 0 and P[1, 1] > 0):
            raise CalibrationError(f"K has no positive focal length ({K.ravel().tolist()}) and P none either")
        K = P[:, :3].copy()
    if not np.all(np.isfinite(K)):
        raise CalibrationError(f"K holds NaN or infinite values ({K.ravel().tolist()})")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] != 0):
        raise CalibrationError(f"K has no positive focal length ({K.ravel().tolist()})")
    K = K / K[2, 2]
    model, D = normalize_distortion(calib.distortion_model, calib.D)
    camera = CameraModel(name=name, width=int(calib.width), height=int(calib.height), K=K, D=D,
                         distortion_model=model, R_world_to_cam=R_world_to_cam,
                         t_world_to_cam=t_world_to_cam, frame_id=frame_id)
    check_camera(camera)
    return camera


def check_camera(camera: CameraModel) -> None:
    """A camera model the maths can use: finite K, D, R, t, positive focal lengths, a rotation R.

    Raises ``CalibrationError`` saying which value is wrong."""
    K = np.asarray(camera.K, dtype=np.float64)
    if camera.has_intrinsics or np.any(K):
        if not np.all(np.isfinite(K)):
            raise CalibrationError(f"K holds NaN or infinite values ({K.ravel().tolist()})")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationError(f"K has no positive focal length (fx {K[0, 0]}, fy {K[1, 1]})")
    D = np.asarray(camera.D, dtype=np.float64)
    if D.size and not np.all(np.isfinite(D)):
        raise CalibrationError(f"distortion D holds NaN or infinite values ({D.ravel().tolist()})")
    for label, value in (("R", camera.R_world_to_cam), ("t", camera.t_world_to_cam)):
        if value is not None and not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
            raise CalibrationError(f"the extrinsics' {label} (from TF) holds NaN or infinite values")
    if camera.R_world_to_cam is not None:
        R = np.asarray(camera.R_world_to_cam, dtype=np.float64)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
            raise CalibrationError("the extrinsics' R (from TF) is not a rotation")


def uncalibrated_camera(name: str, width: int, height: int, frame_id: str) -> CameraModel:
    """A camera without intrinsics (K all zero: ``has_intrinsics`` is False)."""
    return CameraModel(name=name, width=int(width), height=int(height), K=np.zeros((3, 3)),
                       frame_id=frame_id)


def undistort_points(camera: CameraModel, points_xy: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates in the original image → (N, 2) ideal pinhole pixels (same K).

    The result projects as ``K [R | t] X`` without distortion; ``distortion_model``
    'none' returns the input unchanged. Non-finite inputs stay non-finite.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    shape = pts.shape
    pts = pts.reshape(-1, 2)
    if camera.distortion_model == "none" or camera.D.size == 0 or pts.shape[0] == 0:
        return pts.reshape(shape).copy()
    out = np.full_like(pts, np.nan)
    ok = np.all(np.isfinite(pts), axis=1)
    src = pts[ok].reshape(-1, 1, 2)
    K = np.asarray(camera.K, dtype=np.float64)
    if src.shape[0]:
        if camera.distortion_model == "equidistant":
            und = cv2.fisheye.undistortPoints(src, K, camera.D.reshape(4, 1), P=K)
        else:
            # iterate to convergence: the default 5 iterations leave ~0.1 px at the image corners
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
            und = cv2.undistortPoints(src, K, camera.D, R=None, P=K, criteria=crit)
        out[ok] = und.reshape(-1, 2)
    return out.reshape(shape)


def distort_points(camera: CameraModel, points_xy: np.ndarray) -> np.ndarray:
    """Inverse of :func:`undistort_points`: ideal pinhole pixels → original-image pixels."""
    pts = np.asarray(points_xy, dtype=np.float64)
    shape = pts.shape
    pts = pts.reshape(-1, 2)
    if camera.distortion_model == "none" or camera.D.size == 0 or pts.shape[0] == 0:
        return pts.reshape(shape).copy()
    K = np.asarray(camera.K, dtype=np.float64)
    Kinv = np.linalg.inv(K)
    rays = np.hstack([pts, np.ones((pts.shape[0], 1))]) @ Kinv.T
    obj = rays.reshape(-1, 1, 3)
    zero = np.zeros(3)
    if camera.distortion_model == "equidistant":
        img, _ = cv2.fisheye.projectPoints(obj, zero, zero, K, camera.D.reshape(4, 1))
    else:
        img, _ = cv2.projectPoints(obj, zero, zero, K, camera.D)
    return img.reshape(shape)
