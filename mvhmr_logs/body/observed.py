"""Which of a track row's joints the detections saw, and which only the priors placed.

A row's ``joints3d`` are the 17 COCO keypoints, then the skeleton (root first, then the posed
joints). A COCO keypoint is *observed* when the detector's point of the same name has at least
the confidence threshold in one view the fit used. A skeleton joint has no detector point of its
own, so it takes the observation of the detector point nearest to it on the body model at rest
(the knee joint the knee keypoint's, a finger joint the wrist's, a spine joint a hip's or a
shoulder's): a joint whose nearest seen point is hidden (legs under a table, an arm cut by the
image border) was placed by the priors, not seen.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import COCO17, get_layout


class ObservedJoints:
    """Maps one person's per-view detections (``layout`` keypoints) to a row's observed-joint mask.

    ``layout`` must be one of ``body_model``'s layouts (its points are placed on the rest body).
    """

    def __init__(self, body_model: BodyModel, layout: str) -> None:
        names = get_layout(layout).names
        self.num_points = len(names)
        self.coco_source = np.array([names.index(n) if n in names else -1 for n in COCO17])
        z = body_model.zero_params(1, device=body_model.faces.device)
        with torch.no_grad():
            out = body_model(
                z["global_orient"], z["body_pose"], z["shape"], z["transl"], layouts=(layout,), vertex_ids=()
            )
        points = out.keypoints[layout][0].double().cpu().numpy()  # [K, 3] metres, rest pose
        joints = out.joints[0].double().cpu().numpy()  # [J + 1, 3]
        distance = np.linalg.norm(joints[:, None] - points[None], axis=-1)  # [J + 1, K]
        self.joint_source = distance.argmin(axis=1)

    def mask(self, keypoints_per_view: Sequence[np.ndarray], min_confidence: float) -> np.ndarray:
        """``[17 + J + 1]`` bool, ``joints3d`` order: seen in at least one of ``keypoints_per_view``
        (each ``[K, 3]`` pixel x, y, confidence in ``layout`` order; NaN confidences count as unseen)."""
        seen = np.zeros(self.num_points, dtype=bool)
        for keypoints in keypoints_per_view:
            conf = np.nan_to_num(np.asarray(keypoints, dtype=np.float64)[:, 2], nan=0.0)
            seen |= conf >= min_confidence
        coco = np.where(self.coco_source >= 0, seen[np.maximum(self.coco_source, 0)], False)
        return np.concatenate([coco, seen[self.joint_source]])
