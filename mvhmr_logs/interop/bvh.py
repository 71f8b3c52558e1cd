"""Biovision ``.bvh`` motion (Blender, MotionBuilder, most animation tools).

The body model's own skeleton (``skeleton.py``: Anny's 26 posed bone groups, or SMPL's 24 joints)
with rest offsets from the person's median fitted shape, in the model's canonical rest pose (Y up,
standing, facing +Z). Metres, Y up (``tracks.to_y_up`` applied to the root's rotation and
position; the rest of the joints' rotations are their own, parent-relative). Channels: the root
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every other joint
``Zrotation Xrotation Yrotation`` (degrees, ``R = Rz Rx Ry``). ``Frame Time`` is the median
interval of the rows' timestamps; frames a gap left are interpolated (``fill_gaps``). A leaf joint
ends in an ``End Site`` 5 cm on along its bone (the models' leaves have no end point of their own).
Joint positions from the file equal the model's forward for the median shape; a person whose
fitted shape changes over the rows moves its bones' lengths by the difference (on the shared
recording's run, 10-27 mm at the hands and feet). ``frame_lengths`` (``--bone-lengths per-frame``)
gives every joint position channels too (its translation from its parent for that row's shape, in
place of its OFFSET, as Blender's importer reads them): the joints are then the
table's exactly, and the rig's bones change length, which retargeting tools may not expect.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvhmr_logs.interop.skeleton import Skeleton, posed, rotation_matrices
from mvhmr_logs.interop.tracks import PersonTrack

END_SITE_M = 0.05
EULER = "ZXY"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)


def _hierarchy(skel: Skeleton, names: tuple[str, ...], frame_lengths: bool = False) -> list[str]:
    off = skel.offsets()
    lines: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        root = skel.parents[j] < 0
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {_safe(names[j])}")
        lines.append(pad + "{")
        o = np.zeros(3) if root else off[j]
        lines.append(f"{pad}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if root or frame_lengths:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation")
        kids = skel.children(j)
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            d = off[j] if np.linalg.norm(off[j]) > 1e-9 else np.array([0.0, 1.0, 0.0])
            e = END_SITE_M * d / np.linalg.norm(d)
            lines.extend(
                [
                    f"{pad}\tEnd Site",
                    pad + "\t{",
                    f"{pad}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}",
                    pad + "\t}",
                ]
            )
        lines.append(pad + "}")

    emit(0, 0)
    return lines


def motion_channels(
    skel: Skeleton, track: PersonTrack, body, A: np.ndarray, frame_lengths: bool = False
) -> np.ndarray:
    """``[N, C]`` the BVH channel values (hierarchy order; positions m, angles degrees) of one
    person, ``A`` the frame of reference → Y-up rotation. With ``frame_lengths`` every joint also
    has position channels: its offset from its parent for that row's own fitted shape."""
    local = rotation_matrices(track.global_orient, track.body_pose)
    local[:, 0] = A @ local[:, 0]
    joints, _ = posed(body, track.global_orient, track.body_pose, track.shape, track.transl, vertices=False)
    root = joints[:, 0] @ A.T  # the root's OFFSET is 0: its channels are its position
    order = _depth_first(skel)
    euler = Rotation.from_matrix(local[:, order].reshape(-1, 3, 3)).as_euler(EULER, degrees=True)
    euler = euler.reshape(track.num_frames, -1, 3)
    if not frame_lengths:
        return np.concatenate([root, euler.reshape(track.num_frames, -1)], axis=1)
    n = track.num_frames
    rest, _ = posed(
        body, np.zeros((n, 3)), np.zeros_like(track.body_pose), track.shape, np.zeros((n, 3)), vertices=False
    )
    offsets = rest.copy()
    offsets[:, 1:] -= rest[:, skel.parents[1:]]
    offsets[:, 0] = root
    return np.concatenate([offsets[:, order], euler], axis=2).reshape(n, -1)


def _depth_first(skel: Skeleton) -> list[int]:
    out: list[int] = []

    def walk(j: int) -> None:
        out.append(j)
        for c in skel.children(j):
            walk(c)

    walk(0)
    return out


def write_bvh(
    path: Path,
    skel: Skeleton,
    names: tuple[str, ...],
    track: PersonTrack,
    body,
    A: np.ndarray,
    frame_lengths: bool = False,
) -> Path:
    """Write one person's motion to ``path``; ``names`` the joint names (root first, skeleton order);
    ``frame_lengths``: bone lengths of each row's shape (position channels on every joint)."""
    lines = _hierarchy(skel, names, frame_lengths)
    values = motion_channels(skel, track, body, A, frame_lengths)
    lines += ["MOTION", f"Frames: {track.num_frames}", f"Frame Time: {track.frame_interval_ns() / 1e9:.9f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    path.write_text("\n".join(lines) + "\n")
    return path
