"""``mvhmr-logs demo``: a valid rendered 4-camera recording with its ground truth, detected in every view."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mvhmr_logs.eval.demo import (
    GROUND_TRUTH_ATTACHMENT,
    read_ground_truth,
    score_people,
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


@pytest.fixture(scope="module")
def two_people(tmp_path_factory, anny_body):
    path = tmp_path_factory.mktemp("demo_people") / "two.mcap"
    return write_demo_recording(path, anny_body, num_frames=3, seed=0, people=2)


def test_two_people_are_rendered_with_their_truth(two_people):
    truth = read_ground_truth(two_people.path)
    assert len(truth["frames"]) == 3 and len(truth["other_people"]) == 1
    first = np.array([f["joints3d"] for f in truth["frames"]])
    second = np.array([f["joints3d"] for f in truth["other_people"][0]])
    gap = np.linalg.norm(second[:, 0, :2] - first[:, 0, :2], axis=1)
    assert np.all(gap > 0.9)  # side by side, apart


def test_blazepose_finds_both_people_once_each(two_people):
    """Both people in at least three of the four views in every frame, never one person twice (two
    tracks that drift onto one body, or a hit taken for a tracked person because ROIs overlap)."""
    from mvhmr_logs.detect import make_detector
    from mvhmr_logs.geometry.boxes import box_iou

    detector = make_detector("blazepose", max_people=2)
    for fs in open_recording(two_people.path, IngestOptions()).iter_framesets():
        det = detector.detect(fs)
        both = [c for c in fs.camera_names if len(det.per_camera[c]) == 2]
        assert len(both) >= 3, f"frame {fs.frame_index}: both people in {both} only"
        for c in both:
            a, b = det.per_camera[c]
            assert box_iou(a.bbox_xyxy, b.bbox_xyxy) < 0.5, f"frame {fs.frame_index} {c}: one person twice"


def test_scoring_people_matches_each_row_to_its_person(two_people, anny_body, tmp_path):
    """The true skeletons as rows score zero whatever ids they carry; ids swapped halfway are switches."""
    truth = read_ground_truth(two_people.path)
    people = [truth["frames"], truth["other_people"][0]]
    rows = []
    for k, frames in enumerate(people):
        for f in frames:
            params = {n: np.asarray(f[n]) for n in ("global_orient", "body_pose", "shape", "transl")}
            joints, _, kps = pose_body(anny_body, params, layouts=("coco17",))
            swapped = f["frame_index"] >= 2
            rows.append(
                {
                    "frame_index": f["frame_index"],
                    "person_id": 7 + (k if not swapped else 1 - k),
                    "frame_of_reference": "world",
                    "joints3d": np.concatenate([kps["coco17"], joints]).tolist(),
                }
            )
    path = tmp_path / "tracks.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path)
    scores = score_people(path, truth, anny_body)
    assert [p["frames"] for p in scores["people"]] == [3, 3]
    assert all(p["mpjpe_mm"] < 1.0 and p["pa_mpjpe_mm"] < 1.0 for p in scores["people"])
    assert scores["people"][0]["person_ids"] == {7: 2, 8: 1} and scores["id_switches"] == 2


@pytest.mark.slow
def test_demo_command_with_two_people(tmp_path):
    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    result = CliRunner().invoke(
        app, ["demo", str(tmp_path / "out"), "--frames", "2", "--steps", "2", "--people", "2", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    assert "person 0: MPJPE" in result.output and "person 1: MPJPE" in result.output
    assert "id switches: 0" in result.output
    tracks = pq.read_table(tmp_path / "out" / "demo.mvhmr" / "tracks.parquet")
    assert sorted(set(tracks.column("person_id").to_pylist())) == [0, 1]


def test_crossing_walks_the_second_person_across_the_first_ones_path(anny_body, tmp_path):
    from mvhmr_logs.eval.demo import CROSSING_BEYOND_M

    rec = write_demo_recording(tmp_path / "cross.mcap", anny_body, num_frames=3, people=2, crossing=True)
    first = np.array([f["transl"] for f in rec.ground_truth["frames"]])
    second = np.array([f["transl"] for f in rec.ground_truth["other_people"][0]])
    np.testing.assert_allclose(
        second[:, :2], [[CROSSING_BEYOND_M, 1.0], [CROSSING_BEYOND_M, 0.0], [CROSSING_BEYOND_M, -1.0]]
    )
    assert np.all(np.abs(first[:, 1]) < 0.3)  # the first walks along x, across whose line the second passes


def test_demo_command_refuses_crossing_alone(tmp_path):
    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    result = CliRunner().invoke(app, ["demo", str(tmp_path / "out"), "--crossing"])
    assert result.exit_code != 0 and "--people 2" in result.output
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_calibration_free_run_of_the_demo_gets_the_body_right(demo, anny_body, tmp_path):
    """Without extrinsics nothing checks BlazePose's left and right across views but their 3D shapes;
    a rendered gait whose mirror image is nearly itself must keep its (right) labels, else the fused
    body comes out mirrored (PA-MPJPE 171 mm on the 16-frame demo before the check had its margin)."""
    from mvhmr_logs.pipeline import process
    from mvhmr_logs.settings import ProcessOptions

    out = tmp_path / "free"
    process(ProcessOptions(input=demo.path, out_dir=out, mode="calibration-free", rrd_images="none",
                           quiet=True))
    scores = score_tracks(out / "tracks.parquet", read_ground_truth(demo.path), anny_body)
    assert scores["frames"] == 3
    assert scores["pa_mpjpe_mm"] < 35.0, scores


@pytest.mark.slow
def test_demo_command_takes_the_mode_and_says_how_tall_the_person_is(tmp_path):
    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    args = ["demo", str(tmp_path / "out"), "--frames", "2", "--steps", "2", "--quiet"]
    result = CliRunner().invoke(app, [*args, "--mode", "calibration-free"])
    assert result.exit_code == 0, result.output
    assert "calibration-free" in result.output and " m tall" in result.output
    elsewhere = ["demo", str(tmp_path / "refused"), "--frames", "2", "--subject-height", "1.8"]
    refused = CliRunner().invoke(app, elsewhere)  # auto mode: calibrated, the demo has extrinsics
    assert refused.exit_code == 2 and "--subject-height needs --mode self-calibrated" in refused.output
    assert not (tmp_path / "refused").exists()  # refused before rendering anything
