"""AMASS-style ``.npz`` motion files (``schemas/amass_npz.md`` lists every key).

AMASS's keys, in its Z-up world (``tracks.to_z_up``; identity for a z-up lab): ``poses`` [N, 3 + 3J]
axis-angle rad (the root's orientation body → Z-up world, then ``body_pose``), ``trans`` [N, 3] m,
``betas`` [S] (the person's median shape over the rows), ``gender``, ``mocap_framerate`` (Hz).
For SMPL runs ``J = 23`` (``poses`` [N, 72]) and ``smplx.SMPL`` with ``betas``, ``poses`` and ``trans``
puts the joints where our rows do (``trans`` is chosen so that the pelvis lands on ours, as smplx
rotates about the pelvis). For Anny runs the same keys hold Anny's parameters (``J = 25``, its
six phenotype offsets as ``betas``) and ``body_model = "anny"``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvhmr_logs.interop.skeleton import posed
from mvhmr_logs.interop.tracks import PersonTrack


def amass_arrays(track: PersonTrack, body, A: np.ndarray) -> dict[str, np.ndarray]:
    """The npz's arrays for one person; ``A`` [3, 3] the frame of reference → Z-up world rotation."""
    betas = np.median(track.shape[~track.filled], axis=0)  # of the fitted rows, not the interpolated
    n = track.num_frames
    joints, _ = posed(body, track.global_orient, track.body_pose, track.shape, track.transl, vertices=False)
    rest, _ = posed(
        body,
        np.zeros((1, 3)),
        np.zeros((1,) + track.body_pose.shape[1:]),
        betas[None],
        np.zeros((1, 3)),
        vertices=False,
    )
    # smplx/Anny pose the root joint at rest_root + trans after rotating about it
    trans = joints[:, 0] @ A.T - rest[0, 0]
    root = Rotation.from_matrix(A @ Rotation.from_rotvec(track.global_orient).as_matrix()).as_rotvec()
    poses = np.concatenate([root, track.body_pose.reshape(n, -1)], axis=1)
    return {
        "poses": poses.astype(np.float64),
        "trans": trans.astype(np.float64),
        "betas": betas.astype(np.float64),
        "gender": np.array("neutral"),
        "mocap_framerate": np.array(track.rate_hz()),
        "body_model": np.array(body.name),
        "pose_joint_names": np.array(("root",) + tuple(body.body_pose_joint_names)),
        "shape_names": np.array(tuple(body.shape_names)),
        "timestamp_ns": track.timestamp_ns.astype(np.int64),
        "frame_index": track.frame_index.astype(np.int64),
        "filled": track.filled.astype(bool),
        "person_id": np.array(track.person_id),
    }


def write_amass(path: Path, track: PersonTrack, body, A: np.ndarray) -> Path:
    """Write one person's AMASS-style npz to ``path``."""
    np.savez(path, **amass_arrays(track, body, A))
    return path
