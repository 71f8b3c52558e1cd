"""Rigid transforms between named frames: quaternions, and TF trees resolved to one root.

Convention (Foxglove / ROS tf): a transform with parent ``P`` and child ``C``
maps child coordinates into the parent, ``p_P = R_PC @ p_C + t_PC``; ``t_PC`` is
the child's origin in the parent (metres) and the rotation is a unit quaternion
(x, y, z, w).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def quat_xyzw_to_matrix(q: np.ndarray | Iterable[float]) -> np.ndarray:
    """(4,) quaternion x, y, z, w (any norm > 0) → (3, 3) rotation matrix, float64."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"degenerate quaternion {q.tolist()}")
    return Rotation.from_quat(q / norm).as_matrix()


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix → (4,) unit quaternion x, y, z, w with w >= 0."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return -q if q[3] < 0 else q


class TFCycleError(ValueError):
    """The transforms make a frame its own ancestor (no pose is defined for the frames on the loop)."""


@dataclass(frozen=True)
class Transform:
    """One edge ``parent ← child``: ``p_parent = R @ p_child + t`` (R (3, 3), t (3,) metres)."""

    parent: str
    child: str
    R: np.ndarray
    t: np.ndarray
    stamp_ns: int = 0


class TransformTree:
    """One transform per child frame (the earliest), resolved through chains to a root frame.

    Cameras are assumed static: when a later transform of the same edge moves
    by more than 1 mm or 0.1 degrees, ``moving`` gets one line for that frame.
    ``lookup(root, frame)`` returns the rotation and translation mapping
    ``frame`` coordinates into ``root``.
    """

    def __init__(self) -> None:
        self._edges: dict[str, Transform] = {}
        self.conflicts: list[str] = []
        self.moving: list[str] = []
        self._moving_frames: set[str] = set()
        self._conflict_frames: set[str] = set()

    def add(self, transform: Transform) -> None:
        old = self._edges.get(transform.child)
        if old is None:
            self._edges[transform.child] = transform
            return
        if old.parent != transform.parent:
            if transform.child not in self._conflict_frames:
                self._conflict_frames.add(transform.child)
                self.conflicts.append(
                    f"TF frame {transform.child!r} has two parents ({old.parent!r}, {transform.parent!r}); "
                    f"using {old.parent!r}")
            return
        if transform.stamp_ns < old.stamp_ns:
            self._edges[transform.child], transform = transform, old
            old = self._edges[transform.child]
        angle = np.degrees(np.arccos(np.clip((np.trace(old.R.T @ transform.R) - 1) / 2, -1.0, 1.0)))
        if (np.linalg.norm(old.t - transform.t) > 1e-3 or angle > 0.1) and \
                transform.child not in self._moving_frames:
            self._moving_frames.add(transform.child)
            self.moving.append(f"TF frame {transform.child!r} moves over time; using its first transform "
                               f"(cameras are treated as static)")

    @property
    def frames(self) -> set[str]:
        out = set(self._edges)
        out.update(e.parent for e in self._edges.values())
        return out

    def __len__(self) -> int:
        return len(self._edges)

    def chain(self, frame: str) -> list[str]:
        """Frames from ``frame`` up to its top-most ancestor (inclusive)."""
        out = [frame]
        while out[-1] in self._edges:
            parent = self._edges[out[-1]].parent
            if parent in out:
                raise TFCycleError(f"its TF tree has a cycle through frame {parent!r} (a frame is its own "
                                   "ancestor); fix the transforms or record the extrinsics without the loop")
            out.append(parent)
        return out

    def lookup(self, root: str, frame: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(R, t) with ``p_root = R @ p_frame + t``, or None when ``frame`` is not below ``root``."""
        if frame == root:
            return np.eye(3), np.zeros(3)
        R = np.eye(3)
        t = np.zeros(3)
        current = frame
        seen = {frame}
        while current != root:
            edge = self._edges.get(current)
            if edge is None:
                return None
            # compose: p_parent = R_e (R p + t) + t_e
            R = edge.R @ R
            t = edge.R @ t + edge.t
            current = edge.parent
            if current in seen:
                raise TFCycleError(f"its TF tree has a cycle through frame {current!r} (a frame is its own "
                                   "ancestor); fix the transforms or record the extrinsics without the loop")
            seen.add(current)
        return R, t
