"""TTA on synthetic scenes, scored against the ground truth (the library of tools/eval_synthetic.py).

Running TTA is the tool's job (eval sits at tta's level and does not import it);
``score_result`` takes any TTA result with ``joints3d`` (skeleton joints last),
``vertices`` and ``frame_of_reference`` per frame, frames in scene order.

Errors are millimetres over the evaluation joints (the root, the 15 semantic
joints of ``poses.SEMANTIC_JOINTS`` and the head when the model has one: the
17-joint analogue of Human3.6M's skeleton), pelvis (root) aligned; PA-MPJPE
after a similarity Procrustes fit; MPVPE over all vertices, root aligned.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.eval import metrics
from mvhmr_logs.eval.poses import SEMANTIC_JOINTS
from mvhmr_logs.eval.synthetic import SyntheticScene, body_frames

MODE_KEYS = {"calibrated": "calibrated", "calibration-free": "calibration_free"}


def eval_joint_indices(body: BodyModel) -> np.ndarray:
    """Indices into the skeleton joints (root first) used for MPJPE: root, semantic joints, head."""
    frames = body_frames(body)
    idx = [0] + [1 + frames.joint_index[s] for s in SEMANTIC_JOINTS]
    names = list(body.body_pose_joint_names)
    if "head" in names:
        idx.append(1 + names.index("head"))
    return np.asarray(idx)


@dataclass(frozen=True)
class Scores:
    """Mean errors in mm over scenes (and the per-scene values)."""

    mpjpe: float
    pa_mpjpe: float
    mpvpe: float
    per_scene_mpjpe: tuple[float, ...]
    per_scene_pa_mpjpe: tuple[float, ...] = ()

    def as_dict(self) -> dict[str, float]:
        return {"mpjpe": self.mpjpe, "pa_mpjpe": self.pa_mpjpe, "mpvpe": self.mpvpe}


def body_errors_mm(pred_joints: np.ndarray, gt_joints: np.ndarray, pred_vertices: np.ndarray | None,
                   gt_vertices: np.ndarray | None, body: BodyModel) -> tuple[float, float, float]:
    """(MPJPE, PA-MPJPE, MPVPE) mm of one body: skeleton joints (J+1, 3) root first, vertices (V, 3)."""
    idx = eval_joint_indices(body)
    pj = torch.as_tensor(np.asarray(pred_joints, dtype=np.float64)[idx])
    gj = torch.as_tensor(np.asarray(gt_joints, dtype=np.float64)[idx])
    mpvpe = float("nan")
    if pred_vertices is not None and gt_vertices is not None:
        mpvpe = float(metrics.mpvpe(torch.as_tensor(np.asarray(pred_vertices, dtype=np.float64)),
                                    torch.as_tensor(np.asarray(gt_vertices, dtype=np.float64)),
                                    pj[0], gj[0]))
    return float(metrics.mpjpe(pj, gj, root=0)), float(metrics.pa_mpjpe(pj, gj)), mpvpe


def score_result(result: Any, scenes: Sequence[SyntheticScene], body: BodyModel) -> Scores:
    """Errors of the fused bodies of ``result`` (frames in ``scenes`` order) against the ground truth."""
    J1 = body.num_body_joints + 1
    rows = []
    for f, scene in enumerate(scenes):
        frame = result.frame_of_reference[f]
        rows.append(body_errors_mm(result.joints3d[f, -J1:], scene.to_frame(scene.gt_joints_world, frame),
                                   result.vertices[f], scene.to_frame(scene.gt_vertices_world, frame), body))
    return _scores(rows)


def _scores(rows: list[tuple[float, float, float]]) -> Scores:
    arr = np.asarray(rows, dtype=np.float64)
    means = arr.mean(axis=0)
    return Scores(float(means[0]), float(means[1]), float(means[2]), tuple(arr[:, 0]), tuple(arr[:, 1]))


def single_view_scores(scenes: Sequence[SyntheticScene], body: BodyModel) -> Scores:
    """Errors of the simulated per-view estimates themselves (each in its camera's frame), averaged."""
    from mvhmr_logs.eval.synthetic import pose_body

    J1 = body.num_body_joints + 1
    rows = []
    for scene in scenes:
        for est in scene.estimates:
            params = {"global_orient": est.global_orient, "body_pose": est.body_pose, "shape": est.shape,
                      "transl": est.transl}
            joints, verts, _ = pose_body(body, params)
            rows.append(body_errors_mm(joints[:J1], scene.to_frame(scene.gt_joints_world, est.camera), verts,
                                       scene.to_frame(scene.gt_vertices_world, est.camera), body))
    return _scores(rows)
