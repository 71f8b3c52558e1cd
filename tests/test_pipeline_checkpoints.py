"""``process`` end to end with the paper's checkpoint backbones (HMR2.0, CameraHMR, TokenHMR: small random
weights in the official release layout, tests/ckpt_files.py) and the SMPL body (the fake SMPL file),
with each detector: the log's keypoints on a synthetic scene, BlazePose and SynthPose (a tiny random
VitPose on BlazePose's boxes) on the shared recording's first frame sets. Every output is written and
read back: tracks.parquet, traces.parquet, run.json, run.rrd.

The cases cover each backbone and each detector once (not their product) to stay within CI's time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import rerun as rr
from ckpt_files import write_checkpoints
from pipeline_scene import FRAMES, NO_PERSON, ONE_VIEW, write_scene

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.eval.fake_smpl import write_fake_smpl
from mvhmr_logs.export.rrd import CURVE_ROOT, layout_edges
from mvhmr_logs.pipeline import process
from mvhmr_logs.settings import ProcessOptions

pytestmark = pytest.mark.slow  # whole runs of the pipeline (about 10 s each here)

STEPS = 4
# The released file names, so the runs find CameraHMR's FoV model and TokenHMR's tokenizer beside
# the main checkpoint as the releases ship them (process has no flags for those two).
RELEASED = {
    "hmr2": "epoch=35-step=1000000.ckpt",
    "camerahmr": "camerahmr_checkpoint_cleaned.ckpt",
    "tokenhmr": "tokenhmr_model_latest.ckpt",
}


@pytest.fixture(scope="module")
def paper_files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("paper")
    files = write_checkpoints(d, RELEASED)
    files["smpl"] = write_fake_smpl(d / "SMPL_NEUTRAL.npz")
    return files


@pytest.fixture(scope="module")
def smpl_scene(tmp_path_factory, paper_files) -> Path:
    """pipeline_scene's synthetic recording, its keypoints (blazepose33 annotations) of the fake SMPL body."""
    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("scene") / "scene.mcap"
    write_scene(path, load_body_model("smpl", smpl_model_path=paper_files["smpl"]))
    return path


@pytest.fixture(scope="module")
def synthpose_dir(tmp_path_factory) -> Path:
    """test_detect_synthpose's tiny random VitPose (52 points), its heatmaps lifted by 1.5 so that every
    point scores above the paper's confidence 0.9 (random places in the crop, but kept by TTA)."""
    pytest.importorskip("transformers")
    import torch
    from test_detect_synthpose import _tiny_synthpose
    from transformers import VitPoseForPoseEstimation

    folder = _tiny_synthpose(tmp_path_factory.mktemp("synthpose") / "model")
    model = VitPoseForPoseEstimation.from_pretrained(folder, local_files_only=True)
    with torch.no_grad():
        model.head.conv.bias.add_(1.5)
    model.save_pretrained(folder)
    return folder


# backbone, detector, recording ("scene" or "real"), mode, preset. The random SynthPose's points fall
# anywhere in the box: no two cameras' agree, so the subject selector drops views in a calibrated run;
# calibration-free it keeps them (and that mode is covered too).
REAL = pytest.mark.shared_data
CASES = [
    ("hmr2", "log", "scene", "auto", None),
    pytest.param("camerahmr", "blazepose", "real", "auto", None, marks=REAL),
    pytest.param("tokenhmr", "synthpose", "real", "calibration-free", "paper", marks=REAL),
]


@pytest.mark.parametrize(("backbone", "detector", "recording", "mode", "preset"), CASES)
def test_process_with_a_checkpoint_backbone_writes_every_output(
    backbone, detector, recording, mode, preset, paper_files, request, tmp_path
) -> None:
    if recording == "scene":
        path, window = request.getfixturevalue("smpl_scene"), {}
    else:
        path, window = request.getfixturevalue("real_mcap"), {"end_s": 0.05}
    extra = {"detector_weights": request.getfixturevalue("synthpose_dir")} if detector == "synthpose" else {}
    options = ProcessOptions(
        input=path,
        out_dir=tmp_path / "out",
        backbone=backbone,
        checkpoint=paper_files[backbone],
        body_model="smpl",
        smpl_model=paper_files["smpl"],
        detector=detector,
        mode=mode,
        preset=preset,
        steps=STEPS,
        batch_frames=2,
        device="cpu",
        quiet=True,
        **window,
        **extra,
    )
    result = process(options)
    out = result.out_dir

    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "complete"
    assert run["config"]["backbone"] == backbone and run["config"]["preset"] == preset
    used = run["framesets"]["used"]
    if recording == "scene":
        assert run["framesets"]["read"] == FRAMES
        assert used == FRAMES - len({NO_PERSON, ONE_VIEW})
    else:
        assert run["framesets"]["read"] >= 2 and used == run["framesets"]["read"]  # BlazePose finds him
    tta = run["tta"]
    assert tta["component"] == "learned_token" and tta["steps"] == STEPS
    if preset == "paper":  # the paper's TokenHMR column, none of our additions
        assert tta["lr"] == 6e-2 and tta["weights"]["con_pose"] == 1.0 and tta["weights"]["virtual_2d"] == 0
        assert tta["vertex_subset"] == 0 and tta["confidence_threshold"] == 0.9
    else:
        assert tta["vertex_subset"] == 256

    tracks = pq.read_table(out / "tracks.parquet")
    assert tracks.num_rows == used > 0
    assert set(tracks.column("body_model").to_pylist()) == {"smpl"}
    joints = np.asarray(tracks.column("joints3d").to_pylist(), dtype=float)
    assert np.isfinite(joints).all() and joints.shape[1] == 17 + 24  # COCO, then SMPL's 24 joints
    assert tracks.column("tta_steps").to_pylist() == [STEPS] * used

    traces = pq.read_table(out / "traces.parquet")
    assert traces.num_rows == used * STEPS
    if detector == "synthpose":  # its 52 points are two terms: 17 keypoints and 35 landmarks
        assert min(traces.column("kp").to_pylist()) > 0 and min(traces.column("ana").to_pylist()) > 0
    elif detector == "log":
        assert min(traces.column("kp").to_pylist()) > 0  # blazepose33 keypoints, all confident
        assert max(traces.column("ana").to_pylist()) == 0  # no anatomical landmarks in the log

    _check_rrd(out / "run.rrd", used)


def _check_rrd(path: Path, used: int) -> None:
    store = rr.chunk.RrdReader(path).store()
    text = str(store.schema())
    for needed in ("mesh", "skeleton"):
        assert f"world/bodies/person_0/{needed}" in text, needed
    skeletons, curves = [], 0
    for chunk in store.stream().to_chunks():
        rows = chunk.to_record_batch().to_pylist()
        if chunk.entity_path.endswith("/keypoints/fitted_skeleton"):
            skeletons += [r["LineStrips2D:strips"] for r in rows if r.get("LineStrips2D:strips")]
        if chunk.entity_path == f"/{CURVE_ROOT}/person_0/curves":
            curves += sum(1 for r in rows if r.get("LineStrips2D:strips"))
    edges = len(layout_edges(get_layout("coco17").names))
    assert skeletons and all(len(s) == edges for s in skeletons)  # one person, COCO's 16 edges
    assert curves == used  # one loss plot per frame set shown
