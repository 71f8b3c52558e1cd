"""Named, ordered keypoint layouts, their per-model regressors, and mapping between layouts.

A layout is an ordered tuple of point names. Names mean the same thing in
every layout they appear in (``left_wrist`` is the wrist joint centre as COCO,
BlazePose and OpenPose annotate it), so layouts map onto each other by name;
points the source lacks are flagged missing (NaN, and ``missing=True``), never
zero. Anatomical surface markers keep SynthPose's spelling (``r_knee`` is the
lateral knee marker, not ``right_knee`` the joint).

Layouts:

* ``coco17``: the 17 COCO body keypoints.
* ``coco17+feet``: ``coco17`` then COCO-WholeBody's 6 foot points.
* ``blazepose33``: BlazePose (GHUM) 33 landmarks, MediaPipe order.
* ``openpose25+19``: HMR2.0's 44 joints: OpenPose BODY_25, then the 19
  "ground-truth" joints of ``SMPL_to_J19`` (LSP/MPII/H36M joint centres,
  prefixed ``gt_`` or named after their dataset), reference/backbones.md §6.
* ``anatomical35``: SynthPose's 35 anatomical surface markers (its outputs 17–51).
* ``synthpose52``: SynthPose's full output, ``coco17`` then ``anatomical35``.

Each body model turns a layout into points with a :class:`KeypointRegressor`:
a sparse weighted sum of mesh vertices plus a dense weighted sum of the
model's skeleton joints (``BodyOutput.joints``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

COCO17 = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
COCO_FEET = ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel")
BLAZEPOSE33 = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_pinky", "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)
OPENPOSE25 = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
    "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
    "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)
J19 = (
    "gt_right_ankle", "gt_right_knee", "gt_right_hip", "gt_left_hip", "gt_left_knee", "gt_left_ankle",
    "gt_right_wrist", "gt_right_elbow", "gt_right_shoulder", "gt_left_shoulder", "gt_left_elbow",
    "gt_left_wrist", "lsp_neck", "lsp_head_top", "mpii_pelvis", "mpii_thorax", "h36m_spine", "h36m_jaw",
    "h36m_head",
)
ANATOMICAL35 = (
    "sternum", "rshoulder", "lshoulder", "r_lelbow", "l_lelbow", "r_melbow", "l_melbow",
    "r_lwrist", "l_lwrist", "r_mwrist", "l_mwrist", "r_ASIS", "l_ASIS", "r_PSIS", "l_PSIS",
    "r_knee", "l_knee", "r_mknee", "l_mknee", "r_ankle", "l_ankle", "r_mankle", "l_mankle",
    "r_5meta", "l_5meta", "r_toe", "l_toe", "r_big_toe", "l_big_toe", "l_calc", "r_calc",
    "C7", "L2", "T11", "T6",
)

LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": COCO17,
    "coco17+feet": COCO17 + COCO_FEET,
    "blazepose33": BLAZEPOSE33,
    "openpose25+19": OPENPOSE25 + J19,
    "anatomical35": ANATOMICAL35,
    "synthpose52": COCO17 + ANATOMICAL35,
}

# Layouts that join others end to end, and their parts in order: TTA weighs each part as its own
# term (SynthPose's 17 joint keypoints by λ_kp, its 35 anatomical landmarks by λ_ana, as the paper).
COMPOSITE_LAYOUTS: dict[str, tuple[str, ...]] = {"synthpose52": ("coco17", "anatomical35")}


@dataclass(frozen=True)
class KeypointLayout:
    """A named, ordered set of points; ``index(name)`` gives a point's position."""

    name: str
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    def index(self, point: str) -> int:
        return self.names.index(point)


def get_layout(name: str) -> KeypointLayout:
    """The layout called ``name`` (one of ``LAYOUTS``)."""
    if name not in LAYOUTS:
        raise KeyError(f"unknown keypoint layout {name!r}; known: {sorted(LAYOUTS)}")
    return KeypointLayout(name, LAYOUTS[name])


def layout_names() -> tuple[str, ...]:
    return tuple(LAYOUTS)


def map_indices(src: str, dst: str) -> tuple[torch.Tensor, torch.Tensor]:
    """For each ``dst`` point, its index in ``src`` (0 where missing) and a ``missing`` mask ``[K_dst]``."""
    s, d = get_layout(src), get_layout(dst)
    pos = {n: i for i, n in enumerate(s.names)}
    idx = torch.tensor([pos.get(n, 0) for n in d.names], dtype=torch.long)
    missing = torch.tensor([n not in pos for n in d.names], dtype=torch.bool)
    return idx, missing


def map_layout(keypoints: torch.Tensor, src: str, dst: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Reorder ``keypoints`` ``[..., K_src, C]`` from layout ``src`` to ``dst`` by point name.

    Returns ``(points [..., K_dst, C], missing [K_dst] bool)``; a missing point
    is NaN in every channel (including a confidence channel), never zero.
    """
    idx, missing = map_indices(src, dst)
    if keypoints.shape[-2] != len(get_layout(src)):
        raise ValueError(f"{src} has {len(get_layout(src))} points, got shape {tuple(keypoints.shape)}")
    idx, missing = idx.to(keypoints.device), missing.to(keypoints.device)
    out = keypoints.index_select(-2, idx)
    nan = torch.full_like(out, float("nan"))
    out = torch.where(missing[:, None], nan, out)
    return out, missing


@dataclass
class KeypointRegressor:
    """Points ``p_k = sum_m w_km v[ids_km] + sum_j a_kj joints[j]`` for one layout of one model.

    ``vertex_ids`` ``[K, M]`` int64 and ``vertex_weights`` ``[K, M]`` (padded with
    weight 0); ``joint_weights`` ``[K, J+1]`` over ``BodyOutput.joints``.
    """

    layout: str
    vertex_ids: torch.Tensor
    vertex_weights: torch.Tensor
    joint_weights: torch.Tensor

    @staticmethod
    def from_terms(
        layout: str,
        terms: Sequence[tuple[Sequence[int], Sequence[float], dict[int, float]]],
        num_joints: int,
    ) -> KeypointRegressor:
        """Build from one ``(vertex_ids, vertex_weights, {joint: weight})`` term per point (layout order)."""
        if len(terms) != len(get_layout(layout)):
            raise ValueError(f"{layout} needs {len(get_layout(layout))} terms, got {len(terms)}")
        width = max(1, max(len(t[0]) for t in terms))
        ids = torch.zeros(len(terms), width, dtype=torch.long)
        w = torch.zeros(len(terms), width)
        jw = torch.zeros(len(terms), num_joints)
        for k, (vids, vws, joints) in enumerate(terms):
            ids[k, : len(vids)] = torch.as_tensor(list(vids), dtype=torch.long)
            w[k, : len(vws)] = torch.as_tensor(list(vws), dtype=torch.float32)
            for j, a in joints.items():
                jw[k, j] = a
            total = float(w[k].sum() + jw[k].sum())
            if abs(total - 1.0) > 1e-4:
                raise ValueError(f"{layout}[{get_layout(layout).names[k]}]: weights sum to {total}, not 1")
        return KeypointRegressor(layout, ids, w, jw)

    def used_vertex_ids(self) -> torch.Tensor:
        """Sorted unique vertex ids with a non-zero weight."""
        return torch.unique(self.vertex_ids[self.vertex_weights != 0])

    def to(self, device: torch.device | str) -> KeypointRegressor:
        return KeypointRegressor(self.layout, self.vertex_ids.to(device), self.vertex_weights.to(device),
                                 self.joint_weights.to(device))

    def apply(self, vertices: torch.Tensor, joints: torch.Tensor, local_ids: torch.Tensor | None = None
              ) -> torch.Tensor:
        """``[B, K, 3]`` from ``vertices`` ``[B, V', 3]`` and ``joints`` ``[B, J+1, 3]``.

        ``local_ids`` ``[K, M]`` are the regressor's vertex ids as positions in
        ``vertices`` when that holds a subset (default: ``vertex_ids`` as is).
        """
        ids = self.vertex_ids if local_ids is None else local_ids
        w = self.vertex_weights.to(vertices.dtype)
        picked = vertices[:, ids.reshape(-1)].reshape(vertices.shape[0], *ids.shape, 3)
        pts = (picked * w[None, :, :, None]).sum(-2)
        return pts + torch.einsum("kj,bjd->bkd", self.joint_weights.to(joints.dtype), joints)
