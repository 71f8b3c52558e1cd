"""End to end: ``process`` on a small synthetic recording (``--detector log``) and the shared real one."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import rerun as rr
from pipeline_scene import FRAMES, NO_PERSON, ONE_VIEW, STEPS, scene_options, write_scene

from mvhmr_logs.config import tta_defaults
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.export.chunked import read_record
from mvhmr_logs.export.rrd import rows_per_entity
from mvhmr_logs.export.schema import coco17_names, metadata_keys, tracks_schema
from mvhmr_logs.export.views import pixel_errors, project_into
from mvhmr_logs.pipeline import SimulatedCrash, process
from mvhmr_logs.pipeline.stages import WARM_KEY
from mvhmr_logs.settings import ProcessOptions, load_options

pytestmark = pytest.mark.slow  # whole runs of the pipeline: minutes on 2 busy cores

# The fitted body's COCO joints against the true ones, projected: a 2D fit to 33 noisy (0.5 px)
# keypoints at ~250 px body height; errors beyond this mean a wrong frame or a failed fit.
MAX_MEDIAN_REPROJECTION_PX = 8.0


@pytest.fixture(scope="module")
def body():
    from mvhmr_logs.body import load_body_model

    return load_body_model("anny")


@pytest.fixture(scope="module")
def scene(tmp_path_factory, body):
    path = tmp_path_factory.mktemp("scene") / "scene.mcap"
    truth = write_scene(path, body)
    return path, truth


@pytest.fixture(scope="module")
def full_run(scene, tmp_path_factory):
    path, truth = scene
    out = tmp_path_factory.mktemp("full")
    result = process(scene_options(path, out))
    return result, truth


def test_tracks_schema_rows_and_values(full_run) -> None:
    result, _ = full_run
    table = pq.read_table(result.out_dir / "tracks.parquet")
    assert table.schema.remove_metadata().equals(tracks_schema())
    meta = {k.decode(): json.loads(v) for k, v in table.schema.metadata.items()}
    assert set(meta) == set(metadata_keys())
    assert set(coco17_names()) <= set(meta["joint_names"])
    assert meta["config"]["detector"] == "log"
    frames = table.column("frame_index").to_pylist()
    assert frames == [f for f in range(FRAMES) if f not in (NO_PERSON, ONE_VIEW)]
    for name in (
        "global_orient",
        "body_pose",
        "shape",
        "transl",
        "joints3d",
        "reprojection_error_px",
        "loss_final",
    ):
        assert np.all(np.isfinite(np.asarray(_flat(table.column(name).to_pylist()), dtype=float))), name
    assert set(table.column("frame_of_reference").to_pylist()) == {"world"}
    # chunks of 2 frame sets: each frame set an anchor of its person's track (tta/sequence.py), fitted
    # cold, and none with a neighbour either side in its chunk for the temporal term to tie it to
    steps = STEPS
    assert table.column("tta_steps").to_pylist() == [steps] * len(frames)
    run = result.run
    assert run["status"] == "complete"
    assert run["framesets"]["read"] == FRAMES and run["framesets"]["used"] == len(frames)
    assert run["framesets"]["skipped_by_reason"] == {
        "no person detected": 1,
        "subject seen in fewer than 2 views": 1,
    }
    assert {"detect", "backbone", "tta", "export", "total"} <= set(run["timings_s"])
    traces = pq.read_table(result.out_dir / "traces.parquet")
    assert traces.num_rows == len(frames) * steps
    assert {"frame_index", "person_id", "step", "total"} <= set(traces.schema.names)
    pandas = pytest.importorskip("pandas")
    assert len(pandas.read_parquet(result.out_dir / "tracks.parquet")) == len(frames)


def _flat(x):
    if isinstance(x, (list, tuple)):
        return [v for item in x for v in _flat(item)]
    return [x]


def test_world_joints_reproject_into_every_used_camera(full_run) -> None:
    result, truth = full_run
    table = pq.read_table(result.out_dir / "tracks.parquet").to_pylist()
    names = json.loads(pq.read_schema(result.out_dir / "tracks.parquet").metadata[b"joint_names"])
    coco = [names.index(n) for n in coco17_names()]
    errors = []
    for row in table:
        joints = np.asarray(row["joints3d"])[coco]
        for cam in row["views"]:
            camera = truth["cameras"][cam]
            observed = np.c_[project_into(camera, truth["coco17"][row["frame_index"]]), np.ones(17)]
            errors.append(np.median(pixel_errors(project_into(camera, joints), observed)))
    assert np.median(errors) < MAX_MEDIAN_REPROJECTION_PX, errors


def test_rrd_loads_back_with_expected_entities(full_run) -> None:
    result, _ = full_run
    reader = rr.chunk.RrdReader(result.out_dir / "run.rrd")
    text = str(reader.store().schema())
    for needed in (
        "/tf",
        "/cam01/calibration",
        "/cam01/thumb",
        "/cam01/thumb/keypoints/detected",
        "/cam01/thumb/keypoints/fitted",
        "world/bodies/person_0/mesh",
        "world/bodies/person_0/joints",
        "tta/loss/person_0/frame_000000",
        "Index(timeline:frame)",
        "Index(timeline:timestamp)",
        "Index(timeline:tta_step)",
        "EncodedImage:blob",
    ):
        assert needed in text, needed
    assert len(reader.blueprints()) == 1
    assert not (result.out_dir / "run.parts").exists()


def test_interrupted_run_resumes_to_the_same_table(scene, full_run, tmp_path) -> None:
    path, _ = scene
    with pytest.raises(SimulatedCrash):
        process(scene_options(path, tmp_path, fail_after_chunks=1))
    partial = pq.read_table(tmp_path / "tracks.parquet")
    assert partial.column("frame_index").to_pylist() == [0, 1]  # valid after one chunk
    resumed = process(scene_options(path, tmp_path))
    assert resumed.resumed_after_frame == 1
    full = pq.read_table(full_run[0].out_dir / "tracks.parquet")
    again = pq.read_table(tmp_path / "tracks.parquet")
    assert again.schema.equals(full.schema, check_metadata=False)
    for name in full.schema.names:
        a, b = full.column(name).to_pylist(), again.column(name).to_pylist()
        if name in (
            "frame_index",
            "timestamp_ns",
            "person_id",
            "views",
            "body_model",
            "tta_steps",
            "frame_of_reference",
        ):
            assert a == b, name
        else:
            np.testing.assert_allclose(
                np.asarray(_flat(a), float), np.asarray(_flat(b), float), atol=1e-5, err_msg=name
            )
    assert resumed.run["framesets"]["read"] == FRAMES
    # run.rrd too: every frame's entities once, as in the uninterrupted run (the camera transforms
    # are logged at each run's first frame, so the resumed output holds them twice)
    rows, full_rows = rows_per_entity(tmp_path / "run.rrd"), rows_per_entity(full_run[0].out_dir / "run.rrd")
    assert rows.pop("/tf") == 2 * full_rows.pop("/tf")
    assert rows == full_rows
    # a third run: already complete, nothing redone
    third = process(scene_options(path, tmp_path))
    assert third.resumed_after_frame is None and third.run["status"] == "complete"


def test_a_chunk_starts_warm_from_the_one_before_and_so_does_a_resume(body, tmp_path) -> None:
    """8 frame sets in chunks of 4 (frame sets 2 and 4 have no usable subject): frame set 5 starts warm
    from frame set 3's fit, the last of the chunk before, which that chunk's record keeps, so a run
    stopped after the first chunk resumes to the same table."""
    path = tmp_path / "eight.mcap"
    write_scene(path, body, frames=8)
    warm = {"warm_steps": 4, "warm_motion": 1.0}  # the blend test passes: anchors by spacing alone
    full = process(scene_options(path, tmp_path / "full", batch_frames=4, tta=warm))
    rows = pq.read_table(full.out_dir / "tracks.parquet").to_pylist()
    # anchors (0, 3: the chunk's last, 7) run the cold steps and then the tied ones; the others the warm ones
    cold = STEPS + 4
    assert {r["frame_index"]: r["tta_steps"] for r in rows} == {0: cold, 1: 4, 3: cold, 5: 4, 6: 4, 7: cold}
    with pytest.raises(SimulatedCrash):
        process(scene_options(path, tmp_path / "cut", batch_frames=4, tta=warm, fail_after_chunks=1))
    (part,) = sorted((tmp_path / "cut" / "tracks.parts").glob("chunk-*.parquet"))
    assert read_record(part).info[WARM_KEY]["0"]["frame_index"] == 3
    resumed = process(scene_options(path, tmp_path / "cut", batch_frames=4, tta=warm))
    assert resumed.resumed_after_frame == 3
    again = pq.read_table(resumed.out_dir / "tracks.parquet").to_pylist()
    assert [r["tta_steps"] for r in again] == [r["tta_steps"] for r in rows]
    joints = [_flat([r["joints3d"] for r in t]) for t in (rows, again)]
    np.testing.assert_allclose(*joints, atol=1e-5)


def test_detection_overlapped_or_not_gives_the_same_tracks(scene, full_run, tmp_path) -> None:
    """The next chunk's detection in a second thread changes no row: the same people and steps, the
    same bodies (torch's threads differ, so the rounding may)."""
    path, _ = scene
    plain = process(scene_options(path, tmp_path, overlap=False, batch_frames=2))
    chunked = process(scene_options(path, tmp_path / "overlapped", batch_frames=2))
    a, b = (pq.read_table(r.out_dir / "tracks.parquet").to_pylist() for r in (plain, chunked))
    assert [(r["frame_index"], r["person_id"], r["tta_steps"]) for r in a] == [
        (r["frame_index"], r["person_id"], r["tta_steps"]) for r in b
    ]
    joints = [_flat([r["joints3d"] for r in rows]) for rows in (a, b)]
    np.testing.assert_allclose(*joints, atol=1e-4)
    assert plain.run["timings_s"]["detect"] > 0 and chunked.run["timings_s"]["detect"] > 0


def test_rrd_every_thins_the_timeline_not_the_tracks(scene, full_run, tmp_path) -> None:
    path, _ = scene
    thinned = process(scene_options(path, tmp_path, rrd_every=2))
    full = pq.read_table(full_run[0].out_dir / "tracks.parquet")
    again = pq.read_table(thinned.out_dir / "tracks.parquet")
    assert again.column("frame_index").to_pylist() == full.column("frame_index").to_pylist() == [0, 1, 3]
    np.testing.assert_allclose(
        np.asarray(_flat(again.column("joints3d").to_pylist())),
        np.asarray(_flat(full.column("joints3d").to_pylist())),
        atol=1e-6,
    )
    rows = rows_per_entity(thinned.out_dir / "run.rrd")
    full_rows = rows_per_entity(full_run[0].out_dir / "run.rrd")
    # frame sets 0, 2 and 4 are shown; of those only 0 has a body (2: nobody, 4: one view)
    assert full_rows["/cam01/thumb"] == FRAMES and rows["/cam01/thumb"] == 3
    assert full_rows["/world/bodies/person_0/mesh"] == 3 and rows["/world/bodies/person_0/mesh"] == 1
    shown_losses = {e for e in rows if e.startswith("/tta/loss/")}
    assert shown_losses == {"/tta/loss/person_0/frame_000000"}
    assert thinned.run["rerun"]["every"] == 2 and full_run[0].run["rerun"]["every"] == 1
    with pytest.raises(ConfigError, match="--rrd-every"):
        scene_options(path, tmp_path, rrd_every=0)


def test_config_file_and_flags(tmp_path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('[process]\nsteps = 5\nbatch-frames = 3\ncameras = "cam01,cam02"\nrrd_images = "none"\n')
    opts = load_options(tmp_path / "x.mcap", {"steps": 7, "every": None}, cfg)
    assert opts.steps == 7 and opts.batch_frames == 3 and opts.cameras == ("cam01", "cam02")
    assert opts.rrd_images == "none" and opts.every == 1
    # BlazePose's flip test: by default however many people, not with other detectors
    assert opts.uses_flip_test() and load_options(tmp_path / "x.mcap", {"max_people": 2}).uses_flip_test()
    assert not load_options(tmp_path / "x.mcap", {"detector": "log"}).uses_flip_test()
    cfg.write_text("flip-test = true\nmax-people = 2\n")
    assert load_options(tmp_path / "x.mcap", {}, cfg).uses_flip_test()
    assert not load_options(tmp_path / "x.mcap", {"flip_test": False}, cfg).uses_flip_test()
    with pytest.raises(ConfigError, match="--flip-test is for BlazePose's landmarks, not --detector log"):
        load_options(tmp_path / "x.mcap", {"detector": "log"}, cfg)


def test_config_file_tta_table(tmp_path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text("steps = 5\n[tta]\nlr = 0.01\n[tta.weights]\nvirtual_2d = 0.0\nkp = 3\n")
    opts = load_options(tmp_path / "x.mcap", {}, cfg)
    assert opts.steps == 5 and opts.config()["tta"] == {"lr": 0.01, "weights": {"virtual_2d": 0.0, "kp": 3}}
    tta = tta_defaults("blazepose-fit").with_table(opts.tta)
    assert tta.lr == 0.01 and tta.weights.virtual_2d == 0.0 and tta.weights.kp == 3.0
    assert tta.weights.con_pose == tta_defaults("blazepose-fit").weights.con_pose
    for bad in ("[tta]\nlearning_rate = 1\n", "[tta.weights]\nkpp = 1\n", "[tta]\nweights = 3\n"):
        cfg.write_text(bad)
        with pytest.raises(ConfigError, match="run.toml"):
            load_options(tmp_path / "x.mcap", {}, cfg)


@pytest.mark.shared_data
@pytest.mark.slow
def test_real_recording_first_frames(real_mcap, tmp_path) -> None:
    options = ProcessOptions(
        input=real_mcap,
        out_dir=tmp_path / "whole",
        end_s=0.05,
        steps=10,
        batch_frames=2,
        rrd_images="none",
        device="cpu",
        quiet=True,
    )
    result = process(options)
    table = pq.read_table(tmp_path / "whole" / "tracks.parquet")
    assert table.schema.remove_metadata().equals(tracks_schema())
    assert table.num_rows >= 2
    assert np.all(np.isfinite(np.asarray(table.column("reprojection_error_px").to_pylist())))
    # the data README: a good calibration + keypoints give ~6-9 px in these images
    assert np.median(table.column("reprojection_error_px").to_pylist()) < 25.0
    assert result.run["mode"] == "calibrated"
    # interrupted after its first chunk, the run resumes with BlazePose's tracked crops and the
    # subject's memory where they were, and gives the same table to the bit
    resumed = dataclasses.replace(options, out_dir=tmp_path / "resumed")
    with pytest.raises(SimulatedCrash):
        process(dataclasses.replace(resumed, fail_after_chunks=1))
    assert process(resumed).resumed_after_frame == 1
    assert pq.read_table(tmp_path / "resumed" / "tracks.parquet").equals(table)


def test_cli_process_resumes_nothing_when_complete_and_rejects_bad_flags(scene, full_run) -> None:
    from typer.testing import CliRunner

    from mvhmr_logs.cli import app

    path, _ = scene
    out = full_run[0].out_dir
    runner = CliRunner()
    flags = [
        "--detector",
        "log",
        "--steps",
        str(STEPS),
        "--batch-frames",
        "2",
        "--rrd-images",
        "thumb",
        "--device",
        "cpu",
    ]
    done = runner.invoke(app, ["process", str(path), "-o", str(out), *flags])
    assert done.exit_code == 0, done.output
    assert "already complete" in done.output
    other = runner.invoke(app, ["process", str(path), "-o", str(out), *flags[:-2], "--steps", "3"])
    assert other.exit_code != 0 and "--overwrite" in str(other.exception)
    bad = runner.invoke(app, ["process", str(path), "--rrd-images", "huge"])
    assert bad.exit_code != 0 and "--rrd-images" in str(bad.exception)
    helptext = runner.invoke(app, ["process", "--help"]).output
    for flag in (
        "--mode",
        "--cameras",
        "--start",
        "--end",
        "--every",
        "--steps",
        "--backbone",
        "--checkpoint",
        "--detector",
        "--body-model",
        "--smpl-model",
        "--device",
        "--batch-frames",
        "--rrd-images",
        "--config",
        "--quiet",
        "--overwrite",
        "--min-views",
    ):
        assert flag in helptext, flag


def test_subject_height_is_metres_and_for_self_calibrated_runs_only(scene, tmp_path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('mode = "self-calibrated"\nsubject-height = 1.72\n')
    assert load_options(tmp_path / "x.mcap", {}, cfg).subject_height_m == 1.72
    with pytest.raises(ConfigError, match="--subject-height is in metres"):
        load_options(tmp_path / "x.mcap", {"subject_height_m": 172.0})
    with pytest.raises(ConfigError, match="--subject-height gives a self-calibrated rig its scale"):
        process(scene_options(scene[0], tmp_path / "out", subject_height_m=1.72))  # a calibrated scene
