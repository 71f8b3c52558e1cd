"""Many recordings in one command: a folder of two small scenes and a broken file, batch.json's
statuses, the good files' tracks as separate runs give them, the body model loaded once, reruns
that skip and resume, per-folder mvhmr.toml overriding the root's, and the batch's bad inputs."""

from __future__ import annotations

import fcntl
import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from pipeline_scene import STEPS, assert_same_tracks_up_to_threads, scene_options, write_scene
from typer.testing import CliRunner

import mvhmr_logs.body as body_room
from mvhmr_logs.cli import app
from mvhmr_logs.distributed import process
from mvhmr_logs.distributed.batch import BATCH_FILE, BATCH_LOCK, run_batch
from mvhmr_logs.distributed.batch_plan import job_options, plan_batch
from mvhmr_logs.errors import ConfigError, InputError, OutputError
from mvhmr_logs.pipeline import SimulatedCrash

FLAGS = ["--detector", "log", "--steps", str(STEPS), "--batch-frames", "2", "--device", "cpu", "--quiet"]
FLAG_VALUES = {"detector": "log", "steps": STEPS, "batch_frames": 2, "device": "cpu", "quiet": True}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory, anny_body):
    """Two scene recordings (seeds 0 and 1) and their tracks from one ``process`` each."""
    folder = tmp_path_factory.mktemp("scenes")
    paths = [folder / "a_walk.mcap", folder / "b_walk.mcap"]
    for seed, path in enumerate(paths):
        write_scene(path, anny_body, seed=seed)
    alone = tmp_path_factory.mktemp("alone")
    for path in paths:
        process(scene_options(path, alone / path.stem))
    return paths, alone


def _folder(tmp_path: Path, scenes) -> Path:
    """A session folder: the two scenes (one in a trial sub-folder) and a broken recording."""
    (tmp_path / "session" / "trial2").mkdir(parents=True)
    shutil.copy(scenes[0][0], tmp_path / "session" / "a_walk.mcap")
    shutil.copy(scenes[0][1], tmp_path / "session" / "trial2" / "b_walk.mcap")
    (tmp_path / "session" / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    return tmp_path / "session"


def _same_tracks(a: Path, b: Path) -> None:
    ta, tb = pq.read_table(a / "tracks.parquet"), pq.read_table(b / "tracks.parquet")
    assert ta.num_rows == tb.num_rows > 0
    assert ta.equals(tb)  # bit for bit: a batch fits each recording as a run of its own does


def _statuses(root: Path) -> dict[str, str]:
    files = json.loads((root / BATCH_FILE).read_text())["files"]
    return {Path(f["path"]).name: f["status"] for f in files}


def test_a_folder_batch_reports_the_broken_file_and_keeps_the_good_ones(scenes, tmp_path, monkeypatch):
    folder = _folder(tmp_path, scenes)
    loads = []
    real = body_room.load_body_model
    monkeypatch.setattr(body_room, "load_body_model", lambda *a, **k: loads.append(a) or real(*a, **k))
    result = CliRunner().invoke(app, ["process", str(folder), "-o", str(tmp_path / "out"), *FLAGS])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "broken.mcap" in errors[0]
    root = tmp_path / "out"
    files = json.loads((root / BATCH_FILE).read_text())["files"]
    # name order through the tree; the trial's output mirrors its folder
    assert [Path(f["path"]).name for f in files] == ["a_walk.mcap", "broken.mcap", "b_walk.mcap"]
    assert [f["status"] for f in files] == ["done", "failed", "done"]
    assert files[2]["output"] == str(root / "trial2" / "b_walk.mvhmr")
    assert files[0]["error"] is None and "broken.mcap" in files[1]["error"]
    assert not (root / "broken.mvhmr").exists()  # nothing of it left behind
    _same_tracks(root / "a_walk.mvhmr", scenes[1] / "a_walk")
    _same_tracks(root / "trial2" / "b_walk.mvhmr", scenes[1] / "b_walk")
    assert len(loads) == 1  # the body model, once for both recordings
    assert "3 recordings, 2 done, 1 failed" in result.stderr


def test_a_rerun_skips_the_finished_and_resumes_the_interrupted(scenes, tmp_path, monkeypatch) -> None:
    folder = _folder(tmp_path, scenes)
    (folder / "broken.mcap").unlink()
    first = run_batch([folder], FLAG_VALUES, process)
    assert [f["status"] for f in first.files] == ["done", "done"]
    trial = folder / "trial2" / "b_walk.mvhmr"  # beside the recording without -o
    shutil.rmtree(trial)
    options = scene_options(folder / "trial2" / "b_walk.mcap", trial, fail_after_chunks=1)
    with pytest.raises(SimulatedCrash):
        process(options)
    assert json.loads((trial / "run.json").read_text())["status"] == "running"
    loads = []
    real = body_room.load_body_model
    monkeypatch.setattr(body_room, "load_body_model", lambda *a, **k: loads.append(a) or real(*a, **k))
    again = run_batch([folder], FLAG_VALUES, process)
    assert _statuses(folder) == {"a_walk.mcap": "skipped", "b_walk.mcap": "done"}
    assert again.root == folder and len(loads) == 1
    _same_tracks(trial, scenes[1] / "b_walk")  # resumed after its finished chunk, as one run


def test_a_folder_config_overrides_its_parents_and_flags_win(tmp_path) -> None:
    (tmp_path / "trial").mkdir()
    for path in (tmp_path / "a.mcap", tmp_path / "trial" / "b.mcap"):
        path.write_bytes(b"")
    (tmp_path / "session.toml").write_text("steps = 7\nmax-people = 2\n")
    (tmp_path / "mvhmr.toml").write_text('every = 3\nstart = 1.5\nout = "elsewhere"\n[tta]\nlr = 0.01\n')
    (tmp_path / "trial" / "mvhmr.toml").write_text("[process]\nevery = 2\nsteps = 9\n[tta]\nsteps = 4\n")
    plan = plan_batch([tmp_path], tmp_path / "out")
    a, b = (job_options(job, {"max_people": 3}, tmp_path / "session.toml") for job in plan.jobs)
    assert (a.every, a.start_s, a.steps, a.max_people, dict(a.tta)) == (3, 1.5, 7, 3, {"lr": 0.01})
    assert (b.every, b.start_s, b.steps, b.max_people) == (2, 1.5, 9, 3)
    assert dict(b.tta) == {"lr": 0.01, "steps": 4}  # tables merged key by key
    assert a.output_dir == tmp_path / "out" / "a.mvhmr"  # a config's out is not a batch's
    assert b.output_dir == tmp_path / "out" / "trial" / "b.mvhmr"
    assert b.config_file == tmp_path / "trial" / "mvhmr.toml"
    (tmp_path / "trial" / "mvhmr.toml").write_text("evry = 2\n")
    with pytest.raises(ConfigError, match=r"trial/mvhmr.toml: unknown setting 'evry'"):
        job_options(plan_batch([tmp_path]).jobs[1], {})


def test_the_batch_bad_inputs_are_one_line_errors(scenes, tmp_path) -> None:
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(InputError, match="empty: no \\*.mcap recordings"):
        run_batch([tmp_path / "empty"], FLAG_VALUES, process)
    with pytest.raises(InputError, match="nothere.mcap: no such recording"):
        run_batch([scenes[0][0], tmp_path / "nothere.mcap"], FLAG_VALUES, process)
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    for folder in ("x", "y"):
        shutil.copy(scenes[0][0], tmp_path / folder / "walk.mcap")
    with pytest.raises(ConfigError, match="would both write"):
        plan_batch([tmp_path / "x" / "walk.mcap", tmp_path / "y" / "walk.mcap"], tmp_path / "out")
    (tmp_path / "a_file").write_text("")
    with pytest.raises(OutputError, match="a_file"):  # an output root that cannot be made
        run_batch([tmp_path / "x"], {**FLAG_VALUES, "out_dir": tmp_path / "a_file" / "root"}, process)
    # a second batch into a root another holds: refused before any work, nothing of the first touched
    root = tmp_path / "held"
    root.mkdir()
    with open(root / BATCH_LOCK, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ConfigError, match="another batch is writing there"):
            run_batch([tmp_path / "x"], {**FLAG_VALUES, "out_dir": root}, process)
    assert not (root / BATCH_FILE).exists() and not (root / "walk.mvhmr").exists()


@pytest.mark.slow
def test_two_workers_spread_the_recordings(scenes, tmp_path) -> None:
    folder = _folder(tmp_path, scenes)
    report = run_batch([folder], {**FLAG_VALUES, "workers": 2, "worker_threads": 1}, process)
    assert _statuses(folder) == {"a_walk.mcap": "done", "broken.mcap": "failed", "b_walk.mcap": "done"}
    assert "broken.mcap" in report.files[1]["error"]
    # each worker runs torch on one thread, the runs alone on the default: the same up to summation order
    assert_same_tracks_up_to_threads(folder / "a_walk.mvhmr", scenes[1] / "a_walk")
    assert_same_tracks_up_to_threads(folder / "trial2" / "b_walk.mvhmr", scenes[1] / "b_walk")
