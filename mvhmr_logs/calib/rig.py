"""A camera rig's extrinsics recovered from the person it films (no calibration target, no extrinsics).

Input, per camera, over the same F frames: the person's 2D keypoints (pixels in the distorted
image, confidence; the intrinsics are known) and a single-view body estimate of the same K points
in that camera's frame (metres, NaN where absent), which gives the person's build.

1. **Initial poses.** Every keypoint in every frame is a correspondence between the cameras that
   see it. The reference (the camera with most observations) and the camera sharing most
   keypoints with it get their relative pose from the essential matrix (OpenCV, RANSAC: a
   mislabelled detection is an outlier); each further camera gets its pose by PnP (RANSAC) on the
   points the cameras placed so far triangulate. The scale is then set so that segments the
   person keeps at one length (upper arm, thigh, shoulder width, ...) have the bodies' lengths.
2. **Bundle adjustment.** The cameras' poses (the reference's fixed) and one 3D point per frame and
   keypoint are refined together: the points reproject onto the detections (undistorted pixels,
   soft-L1 loss past ``ROBUST_PX`` so a wrong detection pulls with bounded force) and the
   segments keep the bodies' lengths (``LENGTH_PX_PER_M``), by ``scipy.optimize.least_squares``
   with an analytic sparse Jacobian.

Why in calib/ rather than geometry/: it needs OpenCV's essential-matrix and PnP solvers, and the
geometry room stays free of image libraries. Step 2 is in calib/adjustment.py.

The world frame is the reference camera's (OpenCV axes, metres). Angles come from the detections;
the scale from the bodies' build, so the rig is as metric as a single-view fit's idea of the
person's size (a body fitted 5 % too small gives a rig 5 % too small; reprojections do not change).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from mvhmr_logs.calib.adjustment import bundle_adjust, triangulate_observations
from mvhmr_logs.errors import InputError, writing_to
from mvhmr_logs.track.observations import MIN_SHARED_POINTS, RANSAC_PX, normalised, undistorted_observations
from mvhmr_logs.types import CameraModel


@dataclass(frozen=True)
class Rig:
    """World→camera extrinsics (``x_cam = R x_world + t``, metres) recovered from a person.

    The world is ``reference``'s camera frame. ``median_error_px`` camera → median reprojection
    error of the adjusted points in it; ``observations`` camera → keypoint observations it had;
    ``frames`` the frames the rig was solved on.
    """

    reference: str
    rotations: Mapping[str, np.ndarray]
    translations: Mapping[str, np.ndarray]
    median_error_px: Mapping[str, float]
    observations: Mapping[str, int]
    frames: int

    def apply(self, cameras: Mapping[str, CameraModel]) -> dict[str, CameraModel]:
        """``cameras`` with these extrinsics (cameras the rig lacks keep none)."""
        return {
            name: dataclasses.replace(
                camera,
                R_world_to_cam=np.asarray(self.rotations[name]) if name in self.rotations else None,
                t_world_to_cam=np.asarray(self.translations[name]) if name in self.translations else None,
            )
            for name, camera in cameras.items()
        }

    def summary(self) -> dict[str, Any]:
        """What run.json reports: the reference, the frames, each camera's centre and median error."""
        centres = {
            c: [
                round(float(v), 4)
                for v in -np.asarray(self.rotations[c]).T @ np.asarray(self.translations[c])
            ]
            for c in self.rotations
        }
        return {
            "reference": self.reference,
            "frames": self.frames,
            "camera_centres_m": centres,
            "median_error_px": {c: round(float(e), 2) for c, e in self.median_error_px.items()},
            "observations": dict(self.observations),
        }

    def save(self, path: Path) -> None:
        data = {
            **self.summary(),
            "R_world_to_cam": {c: np.asarray(R).tolist() for c, R in self.rotations.items()},
            "t_world_to_cam": {c: np.asarray(t).tolist() for c, t in self.translations.items()},
        }
        with writing_to(path):
            path.write_text(json.dumps(data, indent=1))

    @classmethod
    def load(cls, path: Path) -> Rig:
        data = json.loads(path.read_text())
        return cls(
            reference=data["reference"],
            rotations={c: np.asarray(R, dtype=np.float64) for c, R in data["R_world_to_cam"].items()},
            translations={c: np.asarray(t, dtype=np.float64) for c, t in data["t_world_to_cam"].items()},
            median_error_px=dict(data["median_error_px"]),
            observations=dict(data["observations"]),
            frames=int(data["frames"]),
        )


def poses_in_frame_of(
    cameras: Mapping[str, CameraModel], reference: str
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Calibrated ``cameras``' (R, t) with the world moved into ``reference``'s camera frame: the
    poses a recovered rig with that reference should have (up to its scale)."""
    R0, t0 = cameras[reference].R_world_to_cam, cameras[reference].t_world_to_cam
    return {
        n: (c.R_world_to_cam @ R0.T, c.t_world_to_cam - c.R_world_to_cam @ R0.T @ t0)
        for n, c in cameras.items()
    }


def initial_rig(
    cameras: Mapping[str, CameraModel], detections: Mapping[str, np.ndarray], min_confidence: float
) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(reference, R, t) world→camera up to scale, from the detections alone (step 1): the
    reference and the camera sharing most keypoints with it by the essential matrix (RANSAC), then
    each further camera by PnP (RANSAC) on the points those place. ``detections`` as ``recover_rig``."""
    uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
    xn = {c: normalised(uv[c], intrinsics[c]) for c in uv}
    f_mean = float(np.mean([intrinsics[c][0, 0] for c in uv]))
    threshold = RANSAC_PX / f_mean
    reference = max(sorted(uv), key=lambda c: int(ok[c].sum()))
    R = {reference: np.eye(3)}
    t = {reference: np.zeros(3)}
    others = [c for c in sorted(uv) if c != reference]
    second = max(others, key=lambda c: int((ok[reference] & ok[c]).sum()))
    both = ok[reference] & ok[second]
    _enough(both.sum(), [second], "keypoints seen together with camera " + reference)
    E, mask = cv2.findEssentialMat(
        xn[reference][both], xn[second][both], np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold
    )
    if E is None:
        raise InputError(
            f"camera {second}: no relative pose to camera {reference} fits the person's keypoints"
        )
    _, R2, t2, _ = cv2.recoverPose(E[:3], xn[reference][both], xn[second][both], np.eye(3), mask=mask)
    R[second], t[second] = R2, t2.reshape(3)
    while len(R) < len(uv):
        points = triangulate_observations(sorted(R), intrinsics, uv, ok, R, t)
        known = np.isfinite(points).all(-1)
        new = max((c for c in others if c not in R), key=lambda c: int((known & ok[c]).sum()))
        use = known & ok[new]
        _enough(use.sum(), [c for c in others if c not in R], "keypoints the placed cameras triangulate")
        found, rvec, tvec, _ = cv2.solvePnPRansac(
            points[use], xn[new][use], np.eye(3), None, reprojectionError=threshold, iterationsCount=200
        )
        if not found:
            raise InputError(f"camera {new}: no pose fits the person's keypoints the other cameras place")
        R[new], t[new] = Rotation.from_rotvec(rvec.reshape(3)).as_matrix(), tvec.reshape(3)
    return reference, R, t


def segment_lengths(body_points: Mapping[str, np.ndarray], segments: Sequence[tuple[int, int]]) -> np.ndarray:
    """Each segment's length (metres): the median over cameras and frames of the bodies' distance
    between its two keypoints (NaN where no body has both)."""
    lengths = []
    for i, j in segments:
        d = np.concatenate([np.linalg.norm(b[:, i] - b[:, j], axis=-1) for b in body_points.values()])
        lengths.append(float(np.nanmedian(d)) if np.isfinite(d).any() else np.nan)
    return np.asarray(lengths)


def metric_scale(points: np.ndarray, segments: Sequence[tuple[int, int]], lengths: np.ndarray) -> float:
    """The factor that gives ``points`` ``[F, K, 3]`` segments of ``lengths`` (median over frames
    and segments, so a point triangulated from a mislabelled detection does not set it)."""
    ratios = [
        lengths[s] / d
        for s, (i, j) in enumerate(segments)
        for d in np.linalg.norm(points[:, i] - points[:, j], axis=-1)
        if np.isfinite(d) and d > 1e-9 and np.isfinite(lengths[s])
    ]
    if not ratios:
        raise InputError("no frame set sees enough of the person to give the recovered rig its scale")
    return float(np.median(ratios))


def recover_rig(
    cameras: Mapping[str, CameraModel],
    detections: Mapping[str, np.ndarray],
    segments: Sequence[tuple[int, int]],
    lengths: np.ndarray,
    min_confidence: float = 0.5,
    initial: Rig | None = None,
) -> Rig:
    """The rig's extrinsics from a person (the module's two steps).

    ``detections`` camera → ``[F, K, 3]`` pixels (distorted) and confidence, confidence 0 where
    unseen; ``segments`` pairs of keypoint indices the person keeps at one distance, ``lengths``
    (metres, NaN: unknown) that distance (``segment_lengths`` of single-view bodies gives it).
    ``initial``: a rig to start the adjustment from (its reference kept) instead of step 1.
    """
    if len(detections) < 2:
        raise InputError("recovering a rig needs at least two cameras that see the person")
    names = sorted(detections)
    F, K = np.asarray(detections[names[0]]).shape[:2]
    if initial is None:
        reference, R, t = initial_rig(cameras, detections, min_confidence)
        uv, ok, intrinsics = undistorted_observations(cameras, detections, min_confidence)
        points = triangulate_observations(names, intrinsics, uv, ok, R, t).reshape(F, K, 3)
        s = metric_scale(points, segments, lengths)
        t = {c: s * v for c, v in t.items()}
    else:
        reference, R, t = initial.reference, dict(initial.rotations), dict(initial.translations)
    known = [(seg, L) for seg, L in zip(segments, lengths, strict=True) if np.isfinite(L)]
    R, t, points, errors = bundle_adjust(
        cameras,
        detections,
        reference,
        R,
        t,
        min_confidence,
        [k for k, _ in known],
        np.array([L for _, L in known]),
    )
    return Rig(
        reference=reference,
        rotations=R,
        translations=t,
        median_error_px={c: float(np.median(e)) if e.size else float("nan") for c, e in errors.items()},
        observations={c: int(e.size) for c, e in errors.items()},
        frames=int(F),
    )


def _enough(count: int, cameras: list[str], what: str) -> None:
    if count < MIN_SHARED_POINTS:
        raise InputError(
            f"camera(s) {', '.join(cameras)}: fewer than {MIN_SHARED_POINTS} {what}, too few to place them"
        )
