"""The body model's skeleton as an animation rig: joints, parents, rest offsets, skin weights, FK.

Both body models are a kinematic tree whose rest joint frames are aligned with the model's
canonical body frame (y up, x = the body's left, z forward): joint ``j``'s world rotation is
``G_j = G_parent(j) @ L_j`` with ``L_0 = global_orient`` and ``L_j = body_pose[j - 1]``, and its
world position ``p_j = p_parent + G_parent (rest_j - rest_parent)``. Anny's posed bones merge its
unposed ones (fingers, twist bones) as ``AnnyBody`` does; SMPL's 24 joints are smplx's. A vertex
skins as ``sum_j w_j (G_j (v_rest - rest_j) + p_j)``: exactly Anny's forward, and SMPL's without its
pose-corrective blend shapes (which no BVH/glTF rig carries).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mvhmr_logs.errors import InputError, ModelFileError


@dataclass(frozen=True)
class Skeleton:
    """A rig of one shape, canonical body frame, metres.

    ``names`` [J+1] root first; ``parents`` [J+1] (-1 for the root, parents precede children);
    ``rest_joints`` [J+1, 3] and ``rest_vertices`` [V, 3] of the rest pose (as the body model's
    forward gives them with identity rotations and no translation); ``faces`` [F, 3];
    ``skin_weights`` [V, J+1] (rows sum to 1).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest_joints: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    skin_weights: np.ndarray

    def offsets(self) -> np.ndarray:
        """[J+1, 3] each joint's rest position from its parent's (the root's from the origin)."""
        par = self.parents.copy()
        out = self.rest_joints.copy()
        out[1:] -= self.rest_joints[par[1:]]
        return out

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.nonzero(self.parents == j)[0]]


def load_body(run_config: dict[str, Any], body_model: str, shape_dim: int, smpl_model: str | None = None):
    """The run's body model on the CPU (``smpl_model`` overrides the run's ``smpl_model`` path)."""
    from mvhmr_logs.body import load_body_model

    if body_model == "anny":
        return load_body_model("anny", proportions=shape_dim > 6)
    if body_model == "smpl":
        path = smpl_model or run_config.get("smpl_model")
        try:
            return load_body_model("smpl", smpl_model_path=path)
        except ModelFileError as error:
            raise ModelFileError(f"{error} (export needs the run's SMPL file: --smpl-model)") from error
    raise InputError(f"body model {body_model!r} of the tracks is not one export knows (anny, smpl)")


def rig_of(body) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """``(names, parents, skin_weights [V, J+1])`` of a body model."""
    if body.name == "anny":
        return (
            ("root",) + tuple(body.body_pose_joint_names),
            np.asarray(body.group_parent),
            body.skin_weights.cpu().numpy().astype(np.float64),
        )
    if body.name == "smpl":
        from mvhmr_logs.body.smpl import SMPL_JOINT_NAMES

        parents = body.parents.cpu().numpy().astype(np.int64).copy()
        parents[0] = -1
        return SMPL_JOINT_NAMES, parents, body.lbs_weights.cpu().numpy().astype(np.float64)
    raise InputError(f"no rig for body model {body.name!r}")


@torch.no_grad()
def skeleton_of(body, shape: np.ndarray) -> Skeleton:
    """The rig of ``body`` at one ``shape`` [S] (its rest joints and mesh from the model's forward)."""
    names, parents, weights = rig_of(body)
    params = body.zero_params(1)
    out = body(
        params["global_orient"],
        params["body_pose"],
        torch.as_tensor(shape, dtype=torch.float32)[None],
        params["transl"],
    )
    return Skeleton(
        names=names,
        parents=parents,
        rest_joints=out.joints[0].double().numpy(),
        rest_vertices=out.vertices[0].double().numpy(),
        faces=body.faces.cpu().numpy().astype(np.int64),
        skin_weights=weights,
    )


@torch.no_grad()
def posed(
    body,
    global_orient: np.ndarray,
    body_pose: np.ndarray,
    shape: np.ndarray,
    transl: np.ndarray,
    vertices: bool = True,
    batch: int = 64,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The body model's own forward over ``N`` rows (axis-angle ``[N, 3]``, ``[N, J, 3]``, shape
    ``[N, S]``, transl ``[N, 3]``): joints ``[N, J+1, 3]`` and (with ``vertices``) ``[N, V, 3]``,
    float64, in the rows' frame."""
    joints, verts = [], []
    for s in range(0, len(global_orient), batch):
        sl = slice(s, s + batch)

        def f32(a: np.ndarray, sl: slice = sl) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a[sl]), dtype=torch.float32)

        out = body(
            f32(global_orient),
            f32(body_pose),
            f32(shape),
            f32(transl),
            rotation="axis_angle",
            vertex_ids=None if vertices else (),
        )
        joints.append(out.joints.double().numpy())
        if vertices:
            verts.append(out.vertices.double().numpy())
    return np.concatenate(joints), (np.concatenate(verts) if vertices else None)


def rotation_matrices(global_orient: np.ndarray, body_pose: np.ndarray) -> np.ndarray:
    """``[N, J+1, 3, 3]`` local rotations (root = ``global_orient``) from axis-angle."""
    from scipy.spatial.transform import Rotation

    aa = np.concatenate([global_orient[:, None], body_pose], axis=1)
    return Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(*aa.shape[:2], 3, 3)


def forward_kinematics(
    skeleton: Skeleton, local: np.ndarray, root: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World rotations ``[N, J+1, 3, 3]`` and positions ``[N, J+1, 3]`` from local rotations
    ``[N, J+1, 3, 3]`` and the root joint's positions ``[N, 3]``."""
    G = np.empty_like(local)
    p = np.empty(local.shape[:2] + (3,))
    off = skeleton.offsets()
    for j, par in enumerate(skeleton.parents):
        if par < 0:
            G[:, j], p[:, j] = local[:, j], root
        else:
            G[:, j] = G[:, par] @ local[:, j]
            p[:, j] = p[:, par] + G[:, par] @ off[j]
    return G, p


def skin(skeleton: Skeleton, G: np.ndarray, p: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Linear-blend-skinned vertices ``[N, V, 3]`` for world joint transforms ``G``, ``p``."""
    W = skeleton.skin_weights if weights is None else weights
    rel = skeleton.rest_vertices[None, :, None, :] - skeleton.rest_joints[None, None]  # [1, V, J, 3]
    out = np.zeros((G.shape[0], W.shape[0], 3))
    for j in range(G.shape[1]):
        w = W[:, j]
        nz = np.nonzero(w)[0]
        if nz.size == 0:
            continue
        moved = np.einsum("nab,vb->nva", G[:, j], rel[0, nz, j]) + p[:, j, None]
        out[:, nz] += w[nz, None] * moved
    return out
