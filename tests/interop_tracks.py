"""Small tracks.parquet fixtures for the exporters: bodies posed by the real body model, as TTA writes them.

Each person sways and turns in a z-up world (60 fps stamps); ``joints3d`` is the model's coco17
keypoints then its skeleton joints (root first), as ``tta/fused.py`` names them. ``gap`` drops
frames from person 0's track (a gap export must fill); ``people=2`` adds a second person, who
starts later, beside the first.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.export.parquet import rows_to_table, tracks_metadata
from mvhmr_logs.types import BodyTrackRow

T0_NS = 1_700_000_000_000_000_000
FPS = 60.0
# rotate the canonical body (y up) into the z-up world, facing -y: x_world = UPRIGHT @ x_canonical
UPRIGHT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def person_params(
    body, frames: np.ndarray, seed: int, offset_m: float = 0.0, shape_noise: float = 0.0
) -> dict[str, np.ndarray]:
    """Axis-angle params of one person over ``frames`` (a plausible moving pose; the shape constant,
    or with ``shape_noise`` changing from row to row as a per-frame fit's does)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    t = frames / FPS
    J = body.num_body_joints
    base_pose = rng.normal(0.0, 0.15, (J, 3))
    sway = rng.normal(0.0, 0.25, (J, 3))
    pose = base_pose[None] + np.sin(2 * np.pi * 0.8 * t)[:, None, None] * sway[None]
    turn = Rotation.from_rotvec(np.c_[np.zeros_like(t), np.zeros_like(t), 0.6 * np.sin(2 * np.pi * 0.5 * t)])
    orient = (turn * Rotation.from_matrix(UPRIGHT)).as_rotvec()
    transl = np.c_[0.3 * t + offset_m, 0.1 * np.sin(2 * np.pi * t), np.full_like(t, 0.95)]
    shape = np.tile(rng.normal(0.0, 0.08, body.shape_dim), (len(t), 1))
    shape = shape + rng.normal(0.0, shape_noise, shape.shape)
    return {"global_orient": orient, "body_pose": pose, "shape": shape, "transl": transl}


@torch.no_grad()
def rows_for(body, params: dict[str, np.ndarray], frames: np.ndarray, person_id: int) -> list[BodyTrackRow]:
    f32 = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in params.items()}
    out = body(
        f32["global_orient"],
        f32["body_pose"],
        f32["shape"],
        f32["transl"],
        rotation="axis_angle",
        layouts=("coco17",),
        vertex_ids=(),
    )
    joints3d = torch.cat([out.keypoints["coco17"], out.joints], dim=1).numpy()
    rows = []
    for i, f in enumerate(frames):
        rows.append(
            BodyTrackRow(
                frame_index=int(f),
                timestamp_ns=T0_NS + int(round(f * 1e9 / FPS)),
                person_id=person_id,
                body_model=body.name,
                frame_of_reference="world",
                global_orient=params["global_orient"][i],
                body_pose=params["body_pose"][i].reshape(-1),
                shape=params["shape"][i],
                transl=params["transl"][i],
                joints3d=joints3d[i],
                views=("cam01", "cam02"),
                reprojection_error_px=2.0,
                tta_steps=10,
                loss_final=1.0,
                joints_observed=np.ones(len(joints3d[i]), dtype=bool),
            )
        )
    return rows


def write_tracks(
    folder: Path,
    body,
    frames: int = 12,
    people: int = 1,
    gap: tuple[int, int] | None = None,
    config: dict | None = None,
    shape_noise: float = 0.0,
) -> Path:
    """Write ``folder/tracks.parquet`` (and return it) for ``body``."""
    folder.mkdir(parents=True, exist_ok=True)
    rows: list[BodyTrackRow] = []
    for person in range(people):
        idx = np.arange(frames) if person == 0 else np.arange(frames // 3, frames)
        if gap is not None and person == 0:
            idx = idx[(idx < gap[0]) | (idx >= gap[1])]
        params = person_params(
            body, idx.astype(np.float64), seed=person, offset_m=-1.0 * person, shape_noise=shape_noise
        )
        rows += rows_for(body, params, idx, person)
    table = rows_to_table(rows)
    names = tuple(get_layout("coco17").names) + ("root",) + tuple(body.body_pose_joint_names)
    meta = tracks_metadata(
        config=config or {"body_model": body.name},
        source={"path": ""},
        joint_names=names,
        body_pose_joint_names=body.body_pose_joint_names,
        shape_names=body.shape_names,
    )
    table = table.replace_schema_metadata({k.encode(): v.encode() for k, v in meta.items()})
    path = folder / "tracks.parquet"
    pq.write_table(table, path)
    return path


def read_json_meta(path: Path, key: str):
    return json.loads(pq.read_schema(path).metadata[key.encode()])
