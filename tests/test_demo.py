"""``mvhmr-logs demo``: a valid rendered 4-camera recording with its ground truth, detected in every view."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mvhmr_logs.eval.demo import (
    GROUND_TRUTH_ATTACHMENT,
    read_ground_truth,
    score_tracks,
    write_demo_recording,
)
from mvhmr_logs.eval.synthetic import pose_body
from mvhmr_logs.ingest import IngestOptions, open_recording


@pytest.fixture(scope="module")
def demo(tmp_path_factory, anny_body):
    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    return write_demo_recording(path, anny_body, num_frames=3, seed=1)


def test_demo_recording_is_a_valid_foxglove_mcap(demo):
    rec = open_recording(demo.path, IngestOptions())
    summary = rec.summary()
    assert [c["name"] for c in summary["cameras"]] == ["cam01", "cam02", "cam03", "cam04"]
    assert all(c["schema"] == "foxglove.CompressedImage" and c["extrinsics"] for c in summary["cameras"])
    assert summary["sync"]["complete"] == 3
    assert summary["metadata"]["demo"]["ground_truth"] == f"attachment {GROUND_TRUTH_ATTACHMENT}"
    framesets = list(rec.iter_framesets())
    assert len(framesets) == 3
    for name, cam in framesets[0].cameras.items():
        truth = demo.cameras[name]
        np.testing.assert_allclose(cam.R_world_to_cam, truth.R_world_to_cam, atol=1e-6)
        np.testing.assert_allclose(cam.K, truth.K, atol=1e-6)
        assert framesets[0].images[name].decode().shape == (cam.height, cam.width, 3)


def test_ground_truth_is_stored_and_the_body_moves(demo, anny_body):
    truth = read_ground_truth(demo.path)
    assert truth["body_model"] == "anny" and truth["frame_of_reference"] == "world"
    assert len(truth["frames"]) == 3 and len(truth["joint_names"]) == anny_body.num_body_joints + 1
    joints = np.array([f["joints3d"] for f in truth["frames"]])
    assert joints.shape == (3, anny_body.num_body_joints + 1, 3)
    assert np.linalg.norm(joints[2, 0] - joints[0, 0]) > 0.1  # it walks
    assert np.abs(joints[1] - joints[0]).max() > 0.02  # and its limbs swing


def test_embedded_detector_finds_the_person_in_every_view(demo):
    from mvhmr_logs.detect import make_detector

    detector = make_detector("blazepose")
    for fs in open_recording(demo.path, IngestOptions()).iter_framesets():
        det = detector.detect(fs)
        for name in fs.camera_names:
            person = det.subject(name)
            assert person is not None, f"frame {fs.frame_index} {name}: no person"
            assert (person.keypoints[:, 2] > 0.5).sum() >= 20


def test_scoring_the_ground_truth_itself_gives_zero(demo, anny_body, tmp_path):
    """Tracks whose joints3d end in the ground-truth body's skeleton (as process writes them, after
    the layouts' points) score zero, also moved 5 cm (root-aligned); the skeleton elsewhere does not."""
    truth = read_ground_truth(demo.path)
    rows, moved, misplaced = [], [], []
    for f in truth["frames"]:
        params = {k: np.asarray(f[k]) for k in ("global_orient", "body_pose", "shape", "transl")}
        joints, _, kps = pose_body(anny_body, params, layouts=("coco17",))
        row = {
            "frame_index": f["frame_index"],
            "person_id": 0,
            "frame_of_reference": "world",
            "joints3d": np.concatenate([kps["coco17"], joints]).tolist(),
        }
        rows.append(row)
        moved.append({**row, "joints3d": (np.asarray(row["joints3d"]) + [0.0, 0.0, 0.05]).tolist()})
        misplaced.append({**row, "joints3d": np.concatenate([joints, kps["coco17"]]).tolist()})
    for table, zero in ((rows, True), (moved, True), (misplaced, False)):
        path = tmp_path / "tracks.parquet"
        pq.write_table(pa.Table.from_pylist(table), path)
        scores = score_tracks(path, truth, anny_body)
        assert scores["frames"] == 3
        assert (scores["mpjpe_mm"] < 1.0 and scores["pa_mpjpe_mm"] < 1.0) == zero, scores


@pytest.mark.slow
def test_demo_command_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    result = CliRunner().invoke(
        app, ["demo", str(tmp_path / "out"), "--frames", "2", "--steps", "2", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    assert "MPJPE" in result.output and "PA-MPJPE" in result.output
    assert (tmp_path / "out" / "demo.mvhmr" / "run.rrd").is_file()
    assert (tmp_path / "out" / "demo.mvhmr" / "tracks.parquet").is_file()
