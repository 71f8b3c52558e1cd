"""End to end with two people (``--max-people 2``, and the default ``auto``): a row per person and frame
set, ids that follow the people, each body where its person is, and the ids kept over a resume; with
``--max-people 1`` one person's rows, the same person all along."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from pipeline_scene import FRAMES, NO_PERSON, ONE_VIEW, project, scene_options, write_scene

from mvhmr_logs.calib.rig import Rig, poses_in_frame_of
from mvhmr_logs.distributed import process as process_shared
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.export.chunked import read_record
from mvhmr_logs.export.rrd import rows_per_entity
from mvhmr_logs.pipeline import PEOPLE_KEY, RIG_FILE, SimulatedCrash, process
from mvhmr_logs.track.stitching import SEGMENT_KEY

pytestmark = pytest.mark.slow  # whole runs of the pipeline

# each fitted body's COCO joints against its own person's, projected (as test_pipeline_e2e)
MAX_MEDIAN_REPROJECTION_PX = 8.0
NO_LANDMARKS = {"landmark_calibration": False}  # three usable frame sets teach nothing; saves a fit
# every frame set fitted alone: a distributed share whose chunk before is not done yet starts cold,
# so only per-frame TTA gives a share the bodies of one process to the 1e-4 m the ids are checked at
FRAME_BY_FRAME = {**NO_LANDMARKS, "warm_steps": 0, "weights": {"temporal": 0.0}}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("people") / "two.mcap"
    truth = write_scene(path, load_body_model("anny"), people=2)
    return path, truth


@pytest.fixture(scope="module")
def run(scene, tmp_path_factory):
    path, _ = scene
    out = tmp_path_factory.mktemp("people_run")
    return process(scene_options(path, out, max_people=2, tta=NO_LANDMARKS))


def _true_person(row: dict, truth: dict) -> tuple[int, float]:
    """The scene person whose COCO joints the row's are nearest to, and the row's median pixel
    distance to that person's joints in the row's views."""
    joints = np.asarray(row["joints3d"])[:17]
    people = truth["people_coco17"]
    nearest = int(np.argmin([np.linalg.norm(joints - p[row["frame_index"]], axis=1).mean() for p in people]))
    target = people[nearest][row["frame_index"]]
    px = [
        np.median(
            np.linalg.norm(
                project(truth["cameras"][c], joints) - project(truth["cameras"][c], target), axis=1
            )
        )
        for c in row["views"]
    ]
    return nearest, float(np.median(px))


def test_a_row_per_person_and_frame_set_each_on_its_person(run, scene) -> None:
    _, truth = scene
    rows = pq.read_table(run.out_dir / "tracks.parquet").to_pylist()
    used = [f for f in range(FRAMES) if f not in (NO_PERSON, ONE_VIEW)]
    assert [(r["frame_index"], r["person_id"]) for r in rows] == [(f, p) for f in used for p in (0, 1)]
    person_of_id: dict[int, set[int]] = {0: set(), 1: set()}
    for row in rows:
        nearest, px = _true_person(row, truth)
        person_of_id[row["person_id"]].add(nearest)
        assert px < MAX_MEDIAN_REPROJECTION_PX, (row["frame_index"], row["person_id"], px)
        assert sorted(row["views"]) == sorted(truth["cameras"])
    # an id is one person all along, and the two ids are the two people
    assert sorted(len(s) for s in person_of_id.values()) == [1, 1]
    assert person_of_id[0] != person_of_id[1]
    assert run.run["framesets"]["used"] == len(used) and run.run["rows"] == 2 * len(used)


def test_people_first_by_default_and_one_person_kept_with_max_people_1(run, scene, tmp_path) -> None:
    path, truth = scene
    auto = process(scene_options(path, tmp_path / "auto", tta=NO_LANDMARKS))  # no --max-people
    both = pq.read_table(run.out_dir / "tracks.parquet").to_pylist()
    rows = pq.read_table(auto.out_dir / "tracks.parquet").to_pylist()
    ids = [(r["frame_index"], r["person_id"]) for r in rows]
    assert ids == [(r["frame_index"], r["person_id"]) for r in both]
    one = process(scene_options(path, tmp_path / "one", max_people=1, tta=NO_LANDMARKS))
    rows = pq.read_table(one.out_dir / "tracks.parquet").to_pylist()
    used = [f for f in range(FRAMES) if f not in (NO_PERSON, ONE_VIEW)]
    assert [r["frame_index"] for r in rows] == used and len({r["person_id"] for r in rows}) == 1
    assert len({_true_person(r, truth)[0] for r in rows}) == 1  # the same person all along, never a mix
    assert all(_true_person(r, truth)[1] < MAX_MEDIAN_REPROJECTION_PX for r in rows)
    assert one.run["subject_switches"] == []


def test_rrd_holds_both_bodies_and_both_loss_traces(run) -> None:
    counts = rows_per_entity(run.out_dir / "run.rrd")
    for person in (0, 1):
        assert f"/world/bodies/person_{person}/mesh" in counts
        assert f"/world/bodies/person_{person}/joints" in counts
        assert any(e.startswith(f"/tta/loss_final/person_{person}/") for e in counts)
    traces = pq.read_table(run.out_dir / "traces.parquet")
    assert set(traces.column("person_id").to_pylist()) == {0, 1}


def test_interrupted_run_resumes_with_the_same_people(scene, run, tmp_path) -> None:
    path, _ = scene
    options = scene_options(path, tmp_path, max_people=2, tta=NO_LANDMARKS)
    with pytest.raises(SimulatedCrash):
        process(dataclasses.replace(options, fail_after_chunks=1))
    (part,) = sorted((tmp_path / "tracks.parts").glob("chunk-*.parquet"))
    carried = read_record(part).info[PEOPLE_KEY]  # what the resume picks the people up from
    assert sorted(p["id"] for p in carried["people"]) == [0, 1] and carried["next_id"] == 2
    resumed = process(options)
    assert resumed.resumed_after_frame == 1
    full = pq.read_table(run.out_dir / "tracks.parquet").to_pylist()
    again = pq.read_table(tmp_path / "tracks.parquet").to_pylist()
    assert [(r["frame_index"], r["person_id"]) for r in again] == [
        (r["frame_index"], r["person_id"]) for r in full
    ]
    for a, b in zip(full, again, strict=True):
        np.testing.assert_allclose(np.asarray(a["joints3d"]), np.asarray(b["joints3d"]), atol=1e-5)


def test_several_people_need_camera_poses(scene, tmp_path) -> None:
    path, _ = scene
    with pytest.raises(ConfigError, match="runs calibration-free"):
        process(scene_options(path, tmp_path, max_people=2, mode="calibration-free"))


def _one_chunk_per_frame_set(path, out, **overrides):
    return scene_options(path, out, max_people=2, tta=FRAME_BY_FRAME, batch_frames=1, **overrides)


@pytest.fixture(scope="module")
def shared_run(scene, tmp_path_factory):
    """Two workers, one chunk per frame set: shares 0-2 and 3-4, the second tracked afresh at frame 3."""
    path, _ = scene
    out = tmp_path_factory.mktemp("people_workers")
    return process_shared(_one_chunk_per_frame_set(path, out, workers=2, worker_threads=1, keep_parts=True))


def _assert_same_people(a_dir, b_dir) -> None:
    a, b = (pq.read_table(d / "tracks.parquet").to_pylist() for d in (a_dir, b_dir))
    assert [(r["frame_index"], r["person_id"]) for r in b] == [(r["frame_index"], r["person_id"]) for r in a]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(x["joints3d"]), np.asarray(y["joints3d"]), atol=1e-4)


@pytest.fixture(scope="module")
def one_process_run(scene, tmp_path_factory):
    """The same chunks as ``shared_run``'s, fitted in one process."""
    path, _ = scene
    return process(_one_chunk_per_frame_set(path, tmp_path_factory.mktemp("people_one_process")))


def test_two_workers_give_the_people_and_ids_of_one_process(one_process_run, shared_run) -> None:
    """The second worker tracks its share afresh under ids of its own; the owner stitches them on
    (track/stitching.py), in tracks, traces and run.rrd alike."""
    assert shared_run.run["workers"] == 2
    one, two = one_process_run.out_dir, shared_run.out_dir
    later = read_record(two / "tracks.parts" / "chunk-000000003.parquet").info
    assert later[SEGMENT_KEY] == {"start": 3, "first": False}  # the part keeps the segment's own ids
    _assert_same_people(one, two)
    traces = [pq.read_table(d / "traces.parquet").to_pandas() for d in (one, two)]
    final = [t.groupby(["frame_index", "person_id"])["total"].last() for t in traces]
    assert final[0].index.equals(final[1].index)
    np.testing.assert_allclose(final[0].to_numpy(), final[1].to_numpy(), rtol=1e-3)
    # every person's bodies and loss curves in run.rrd as one process logs them
    people = [_person_entities(d) for d in (one, two)]
    assert people[0] == people[1] and len(people[0]) > 6


def _person_entities(out) -> dict[str, int]:
    return {e: n for e, n in rows_per_entity(out / "run.rrd").items() if "person_" in e}


def test_a_resume_goes_on_with_a_later_segments_people(scene, one_process_run, shared_run, tmp_path) -> None:
    """As an interrupted distributed run leaves it: only frame set 3 (the second share's first chunk)
    finished. One process resumes: frame 4 goes on with that chunk's people and segment, 0-2 are
    the run's first segment, and the stitched tables are one process's."""
    path, _ = scene
    for name in ("tracks.parts", "traces.parts"):
        (tmp_path / name).mkdir()
        shutil.copy(shared_run.out_dir / name / "chunk-000000003.parquet", tmp_path / name)
    result = process(_one_chunk_per_frame_set(path, tmp_path, keep_parts=True))
    assert result.resumed_after_frame == 3
    assert read_record(tmp_path / "tracks.parts" / "chunk-000000004.parquet").info[SEGMENT_KEY]["start"] == 3
    _assert_same_people(one_process_run.out_dir, tmp_path)
    assert _person_entities(tmp_path) == _person_entities(one_process_run.out_dir)


def test_self_calibrated_rig_from_two_people(scene, tmp_path) -> None:
    """No extrinsics: the rig comes from both people (every other camera lists them the other way
    round), then each id follows its person, in the reference camera's frame."""
    path, truth = scene
    result = process(scene_options(path, tmp_path, max_people=2, mode="self-calibrated", tta=NO_LANDMARKS))
    rig = Rig.load(tmp_path / RIG_FILE)
    for name, (R_true, t_true) in poses_in_frame_of(truth["cameras"], rig.reference).items():
        angle = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ rig.rotations[name]) - 1) / 2, -1, 1)))
        assert angle < 1.0, name
        centre, centre_true = (
            -R.T @ t for R, t in ((rig.rotations[name], rig.translations[name]), (R_true, t_true))
        )
        assert np.linalg.norm(centre - centre_true) <= 0.1 * np.linalg.norm(centre_true) + 1e-6, name
    reference = truth["cameras"][rig.reference]
    rows = pq.read_table(result.out_dir / "tracks.parquet").to_pylist()
    used = [f for f in range(FRAMES) if f not in (NO_PERSON, ONE_VIEW)]
    assert [(r["frame_index"], r["person_id"]) for r in rows] == [(f, p) for f in used for p in (0, 1)]
    person_of_id: dict[int, set[int]] = {0: set(), 1: set()}
    for row in rows:
        assert row["frame_of_reference"] == rig.reference
        world = (np.asarray(row["joints3d"]) - reference.t_world_to_cam) @ reference.R_world_to_cam
        nearest, px = _true_person({**row, "joints3d": world.tolist()}, truth)
        person_of_id[row["person_id"]].add(nearest)
        assert px < MAX_MEDIAN_REPROJECTION_PX, (row["frame_index"], row["person_id"], px)
    assert sorted(len(s) for s in person_of_id.values()) == [1, 1]
    assert person_of_id[0] != person_of_id[1]


def test_a_mesh_reposed_from_a_track_row_is_the_fitted_mesh(anny_body) -> None:
    """The stitched people's meshes in run.rrd come from the rows' parameters (posed_vertices)."""
    import roma
    import torch

    from mvhmr_logs.pipeline.visuals import posed_vertices

    gen = torch.Generator().manual_seed(0)
    joints = anny_body.num_body_joints
    orient = roma.rotvec_to_rotmat(0.5 * torch.randn(2, 3, generator=gen))
    pose = roma.rotvec_to_rotmat(0.3 * torch.randn(2, joints, 3, generator=gen))
    shape = 0.5 * torch.randn(2, anny_body.shape_dim, generator=gen)
    transl = torch.tensor([[0.5, -1.0, 3.0], [2.0, 0.1, 4.0]])
    fitted = anny_body(orient, pose, shape, transl, rotation="rotmat").vertices
    rows = [
        {
            "global_orient": roma.rotmat_to_rotvec(orient[i]).numpy(),
            "body_pose": roma.rotmat_to_rotvec(pose[i]).numpy().reshape(-1),
            "shape": shape[i].numpy(),
            "transl": transl[i].numpy(),
        }
        for i in range(2)
    ]
    error_m = np.abs(posed_vertices(anny_body, rows) - fitted.numpy()).max()
    assert error_m < 1e-4
