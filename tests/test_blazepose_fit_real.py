"""blazepose-fit on the shared real recording: it explains BlazePose's 2D and 3D and stands on the floor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mvhmr_logs.backbones.blazepose_fit import L_HIP, LAYOUT, R_HIP, BlazePoseFitBackbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.detect import make_detector
from mvhmr_logs.detect.models import resolve_models_dir
from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.geometry.projection import project_points
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.track.selection import SubjectSelector

FRAMES = (0, 60)  # a standing and a balancing frame
# Figures the full run (tools/eval_blazepose_fit.py) beats by a margin: median
# reprojection ~3 px, median 3D landmark agreement ~30 mm, feet ~0.1 m above the floor.
MAX_MEDIAN_REPROJ_PX = 6.0
MAX_MEDIAN_LANDMARK_MM = 60.0


@pytest.fixture(scope="module")
def models_dir() -> Path:
    try:
        return resolve_models_dir(fetch_if_missing=False)
    except ModelFileError as error:
        pytest.skip(f"BlazePose model files not available ({error}); run `mvhmr-logs models fetch`")


def test_fit_explains_the_detections_and_is_plausible(
    real_mcap: Path, models_dir: Path, anny_body: BodyModel
) -> None:
    rec = open_recording(real_mcap, IngestOptions())
    detector = make_detector("blazepose", models_dir=models_dir, num_threads=1)
    selector = SubjectSelector(get_layout(LAYOUT).names)
    framesets, detections = [], []
    for fs in rec.iter_framesets():
        if fs.frame_index > max(FRAMES):
            break
        if fs.frame_index in FRAMES:
            framesets.append(fs)
            detections.append(selector.update(detector.detect(fs), fs.cameras))
            detector.reset()
            selector.reset()
    assert len(framesets) == len(FRAMES)

    backbone = BlazePoseFitBackbone(anny_body)
    estimates = backbone.estimate_batch(framesets, detections)
    for fs, det, ests in zip(framesets, detections, estimates, strict=True):
        assert sorted(e.camera for e in ests) == sorted(fs.cameras)
        for est in ests:
            cam = fs.cameras[est.camera]
            d = backbone.decode({k: v[None] for k, v in est.state.items()})
            with torch.no_grad():
                X = anny_body(
                    d.global_orient, d.body_pose, d.shape, d.transl, layouts=[LAYOUT], vertex_ids=()
                )
            X = X.keypoints[LAYOUT][0].double()
            uv = project_points(
                X, torch.as_tensor(cam.K), torch.as_tensor(cam.D), cam.distortion_model
            ).numpy()
            kp = det.subject(est.camera).keypoints
            ok = kp[:, 2] > 0.8
            reproj = np.median(np.linalg.norm(uv[ok] - kp[ok, :2], axis=-1))
            X = X.numpy()
            rel = X - 0.5 * (X[L_HIP] + X[R_HIP])
            lm_mm = 1e3 * np.median(np.linalg.norm(rel - est.landmarks3d_m, axis=-1))
            assert reproj < MAX_MEDIAN_REPROJ_PX, (fs.frame_index, est.camera, reproj)
            assert lm_mm < MAX_MEDIAN_LANDMARK_MM, (fs.frame_index, est.camera, lm_mm)
            # in the world frame (z up, floor at 0): upright, feet near the floor, a person's height
            Xw = (X - cam.t_world_to_cam) @ cam.R_world_to_cam
            lowest_foot = Xw[27:33, 2].min()
            assert -0.15 < lowest_foot < 0.35, (fs.frame_index, est.camera, lowest_foot)
            assert 1.2 < Xw[0, 2] < 1.9, (fs.frame_index, est.camera, Xw[0, 2])
