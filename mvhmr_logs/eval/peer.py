"""Compare our 3D keypoint tracks with another tool's on the same footage (no ground truth: a peer).

Everything here takes world-frame points in metres, ``[T, J, 3]`` over the same ``J`` named
joints, NaN where a tool has no point, and returns millimetres or degrees. What each figure tells:

- ``joint_agreement``: per joint, the median distance between the two tools, split into the
  *bias* (the norm of the mean offset: the tools define the point differently, e.g. where a hip
  centre sits) and the *scatter* (median distance once that offset is removed: how much the two
  disagree frame by frame).
- ``segment_lengths``: a body's bones should not stretch. Triangulated keypoints change length from
  frame to frame; a body model's change only with its fitted shape.
- ``flexion_deg``: the joint angle a biomechanics user reads first (knee, elbow), 0 at a straight
  limb, computed from three points the same way for both tools.
- ``acceleration``: per joint, the median magnitude of the second difference times the rate², in m/s².
  Frame-to-frame jitter shows up here long before it shows in a mean distance.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

# OpenPose BODY_25B marker names (as Pose2Sim's .trc files write them) → our COCO joint names.
BODY25B_TO_COCO: Mapping[str, str] = {
    "Nose": "nose",
    "LShoulder": "left_shoulder",
    "RShoulder": "right_shoulder",
    "LElbow": "left_elbow",
    "RElbow": "right_elbow",
    "LWrist": "left_wrist",
    "RWrist": "right_wrist",
    "LHip": "left_hip",
    "RHip": "right_hip",
    "LKnee": "left_knee",
    "RKnee": "right_knee",
    "LAnkle": "left_ankle",
    "RAnkle": "right_ankle",
}

# Segments (a, b) and flexion angles (a, vertex, c) over COCO names.
SEGMENTS: Mapping[str, tuple[str, str]] = {
    "left_upper_arm": ("left_shoulder", "left_elbow"),
    "right_upper_arm": ("right_shoulder", "right_elbow"),
    "left_forearm": ("left_elbow", "left_wrist"),
    "right_forearm": ("right_elbow", "right_wrist"),
    "left_thigh": ("left_hip", "left_knee"),
    "right_thigh": ("right_hip", "right_knee"),
    "left_shank": ("left_knee", "left_ankle"),
    "right_shank": ("right_knee", "right_ankle"),
}
FLEXIONS: Mapping[str, tuple[str, str, str]] = {
    "left_knee": ("left_hip", "left_knee", "left_ankle"),
    "right_knee": ("right_hip", "right_knee", "right_ankle"),
    "left_elbow": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_elbow": ("right_shoulder", "right_elbow", "right_wrist"),
}


@dataclass(frozen=True)
class JointAgreement:
    """One joint's agreement between two tools (mm): median distance, bias, scatter; frames compared."""

    median_mm: float
    bias_mm: float
    scatter_mm: float
    frames: int


def best_frame_offset(
    ours: np.ndarray, theirs: np.ndarray, offsets: Sequence[int] = range(-3, 4)
) -> tuple[int, np.ndarray, np.ndarray]:
    """The shift ``k`` that pairs our frame ``t`` with their frame ``t + k`` at the least median distance.

    ``ours`` ``[T, J, 3]`` and ``theirs`` ``[T2, J, 3]``, both indexed by frame set (their row ``t``
    is meant to be our frame set ``t``, to within a frame or two). Returns ``k`` and the two
    arrays cut to the frames both then have.
    """
    best: tuple[float, int] | None = None
    for k in offsets:
        a, b = _shifted(ours, theirs, k)
        if len(a) == 0:
            continue
        d = np.linalg.norm(a - b, axis=-1)
        if np.isfinite(d).any():
            score = float(np.nanmedian(d))
            if best is None or score < best[0]:
                best = (score, k)
    if best is None:
        raise ValueError("the two tracks share no frame with a point in both")
    a, b = _shifted(ours, theirs, best[1])
    return best[1], a, b


def _shifted(ours: np.ndarray, theirs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    start = max(0, -k)
    stop = min(len(ours), len(theirs) - k)
    if stop <= start:
        return ours[:0], theirs[:0]
    return ours[start:stop], theirs[start + k : stop + k]


def joint_agreement(ours: np.ndarray, theirs: np.ndarray, names: Sequence[str]) -> dict[str, JointAgreement]:
    """Per joint name: how far apart the tools put it (``[T, J, 3]`` each, metres) → mm."""
    out = {}
    for j, name in enumerate(names):
        diff = ours[:, j] - theirs[:, j]
        diff = diff[np.isfinite(diff).all(-1)]
        if len(diff) == 0:
            continue
        bias = diff.mean(0)
        out[name] = JointAgreement(
            median_mm=float(np.median(np.linalg.norm(diff, axis=-1))) * 1000.0,
            bias_mm=float(np.linalg.norm(bias)) * 1000.0,
            scatter_mm=float(np.median(np.linalg.norm(diff - bias, axis=-1))) * 1000.0,
            frames=len(diff),
        )
    return out


def segment_lengths(points: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """``SEGMENTS`` lengths per frame ``[T]`` (mm, NaN where an end is missing), for those ``names`` holds."""
    idx = {n: i for i, n in enumerate(names)}
    return {
        seg: np.linalg.norm(points[:, idx[a]] - points[:, idx[b]], axis=-1) * 1000.0
        for seg, (a, b) in SEGMENTS.items()
        if a in idx and b in idx
    }


def flexion_deg(points: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """``FLEXIONS`` per frame ``[T]``: 180° minus the angle at the middle point (0 = straight), degrees."""
    idx = {n: i for i, n in enumerate(names)}
    out = {}
    for joint, (a, b, c) in FLEXIONS.items():
        if not {a, b, c} <= idx.keys():
            continue
        u = points[:, idx[a]] - points[:, idx[b]]
        v = points[:, idx[c]] - points[:, idx[b]]
        cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        out[joint] = 180.0 - np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def acceleration(points: np.ndarray, rate_hz: float) -> np.ndarray:
    """Per joint ``[J]``: the median over frames of ``|x[t+1] - 2 x[t] + x[t-1]| * rate²`` (m/s²)."""
    second = points[2:] - 2.0 * points[1:-1] + points[:-2]
    magnitude = np.linalg.norm(second, axis=-1) * rate_hz**2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a joint never seen three frames running: NaN
        return np.nanmedian(magnitude, axis=0)
