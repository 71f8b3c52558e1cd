"""Chunk plans and the distributed runner: shares of a run's chunks in worker processes (or Ray)
give the same outputs as one process, and any set of finished chunks is resumed around."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from pipeline_scene import FRAMES, assert_same_tracks_up_to_threads, scene_options, write_scene

from mvhmr_logs.distributed import process, run_distributed, split_plan
from mvhmr_logs.distributed.runner import absolute_paths
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.export.chunked import ChunkRecord, plan_chunks
from mvhmr_logs.export.rrd import rows_per_entity
from mvhmr_logs.settings import ProcessOptions


def _record(first: int, last: int) -> ChunkRecord:
    return ChunkRecord(0, first, last, {})


def test_plan_cuts_the_run_into_chunks_of_the_batch() -> None:
    assert plan_chunks(range(7), 3) == [(0, 2), (3, 5), (6, 6)]
    # --every 2: frame indices skip, chunks still hold 3 frame sets each
    assert plan_chunks(range(0, 14, 2), 3) == [(0, 4), (6, 10), (12, 12)]
    assert plan_chunks([], 3) == []


def test_plan_leaves_out_finished_chunks_and_never_reaches_across_one() -> None:
    frames = list(range(10))
    # chunks 2..3 and 7 done (e.g. by two workers of an interrupted distributed run)
    plan = plan_chunks(frames, 4, [_record(2, 3), _record(7, 7)])
    assert plan == [(0, 1), (4, 6), (8, 9)]
    # what is planned and what is done cover every frame set exactly once, whatever the size
    for size in (1, 2, 3, 5, 32):
        plan = plan_chunks(frames, size, [_record(2, 3), _record(7, 7)])
        covered = [f for lo, hi in plan for f in frames if lo <= f <= hi] + [2, 3, 7]
        assert sorted(covered) == frames
        assert all(hi - lo + 1 <= size for lo, hi in plan)
    assert plan_chunks(frames, 4, [_record(0, 9)]) == []


def test_split_plan_gives_contiguous_balanced_shares() -> None:
    plan = [(i, i) for i in range(10)]
    shares = split_plan(plan, 3)
    assert [len(s) for s in shares] == [4, 3, 3]
    assert [c for s in shares for c in s] == plan
    assert split_plan(plan[:2], 8) == [[(0, 0)], [(1, 1)]]  # never an empty share
    assert split_plan([], 4) == []


def test_workers_get_absolute_paths(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    options = absolute_paths(ProcessOptions(input=Path("a.mcap"), models_dir=Path("models")))
    assert options.input == tmp_path / "a.mcap" and options.models_dir == tmp_path / "models"
    assert options.out_dir == tmp_path / "a.mvhmr"


def test_bad_worker_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="--workers"):
        ProcessOptions(input="a.mcap", workers=0)
    with pytest.raises(ConfigError, match="--executor"):
        ProcessOptions(input="a.mcap", executor="slurm")


# ---- whole runs ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("scene") / "scene.mcap"
    write_scene(path, load_body_model("anny"))
    return path


# Every frame set fitted alone: a share whose chunk before is fitted elsewhere at the same time starts
# cold, so only per-frame TTA gives the shares one process's tracks to the bit (warm shares: tta/sequence.py).
FRAME_BY_FRAME = {"warm_steps": 0, "weights": {"temporal": 0.0}}


def _options(path, out, **overrides) -> ProcessOptions:
    overrides.setdefault("tta", FRAME_BY_FRAME)
    return scene_options(path, out, batch_frames=1, **overrides)  # one chunk per frame set


@pytest.fixture(scope="module")
def one_process(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    process(_options(scene, out, keep_parts=True))
    return out




@pytest.mark.slow
def test_two_worker_processes_give_the_tracks_of_one(scene, one_process, tmp_path) -> None:
    result = process(_options(scene, tmp_path, workers=2, worker_threads=1))
    assert_same_tracks_up_to_threads(one_process, tmp_path)
    assert result.run["framesets"]["read"] == FRAMES and result.run["workers"] == 2
    assert result.run["rows"] == pq.read_table(one_process / "tracks.parquet").num_rows
    assert not (tmp_path / "tracks.parts").exists()
    # every frame's entities once; each worker logs the camera transforms at its first frame
    rows, single = rows_per_entity(tmp_path / "run.rrd"), rows_per_entity(one_process / "run.rrd")
    assert rows.pop("/tf") == 2 * single.pop("/tf")
    assert rows == single


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_run_with_holes_resumes_around_its_finished_chunks(scene, one_process, tmp_path, workers) -> None:
    # as an interrupted distributed run leaves it: chunks 1 and 3 finished, the rest not
    for name in ("tracks.parts", "traces.parts"):
        (tmp_path / name).mkdir()
        for first in (1, 3):
            part = f"chunk-{first:09d}.parquet"
            shutil.copy(one_process / name / part, tmp_path / name / part)
    result = process(_options(scene, tmp_path, workers=workers, worker_threads=1))
    assert result.resumed_after_frame == 3
    assert_same_tracks_up_to_threads(one_process, tmp_path)
    assert result.run["framesets"]["read"] == FRAMES


@pytest.mark.slow
def test_ray_workers_give_the_tracks_of_one(scene, one_process, tmp_path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        process(_options(scene, tmp_path, workers=2, worker_threads=1, executor="ray"))
    finally:
        ray.shutdown()
    assert_same_tracks_up_to_threads(one_process, tmp_path)


def _work_failing_on_frame_3(options: ProcessOptions, share: list[tuple[int, int]], handed: object) -> list:
    """A worker's stand-in: marks each chunk it was given, fails on the share holding frame 3."""
    for first, _ in share:
        (options.output_dir / f"done-{first}").touch()
    if any(lo <= 3 <= hi for lo, hi in share):
        raise InputError(f"{options.input}: frame set 3 does not decode")
    return [(first, 0, "transl") for first, _ in share]


@pytest.mark.slow  # spawns worker processes (each imports torch)
def test_a_failing_worker_is_raised_after_the_others_finish(tmp_path) -> None:
    options = ProcessOptions(input=tmp_path / "a.mcap", out_dir=tmp_path, workers=2, worker_threads=1)
    plan = [(i, i) for i in range(6)]
    with pytest.raises(InputError, match="frame set 3"):
        run_distributed(options, plan, _work_failing_on_frame_3)
    assert sorted(p.name for p in tmp_path.glob("done-*")) == [f"done-{i}" for i in range(6)]
    options = dataclasses.replace(options, workers=3)
    with pytest.raises(InputError):
        run_distributed(options, plan, _work_failing_on_frame_3)
    ok = dataclasses.replace(options, workers=2)
    assert run_distributed(ok, plan[:3], _work_failing_on_frame_3) == [
        (0, 0, "transl"),
        (1, 0, "transl"),
        (2, 0, "transl"),
    ]


def test_a_second_run_into_a_folder_in_use_is_refused(tmp_path) -> None:
    from mvhmr_logs.pipeline.outputs import output_lock

    recording = tmp_path / "a.mcap"
    recording.write_bytes(b"not read: the lock is checked first")
    out = tmp_path / "out"
    out.mkdir()
    with output_lock(out), pytest.raises(ConfigError, match="another mvhmr-logs process"):
        process(ProcessOptions(input=recording, out_dir=out))


def test_local_workers_take_the_gpus_in_turn() -> None:
    from mvhmr_logs.distributed.runner import worker_device

    assert [worker_device("auto", i, 2) for i in range(3)] == ["cuda:0", "cuda:1", "cuda:0"]
    assert worker_device("cuda", 1, 4) == "cuda:1"
    assert worker_device("auto", 1, 1) == "auto" and worker_device("auto", 1, 0) == "auto"
    assert worker_device("cuda:3", 0, 4) == "cuda:3" and worker_device("cpu", 1, 4) == "cpu"


def test_a_workers_writer_leaves_the_merging_to_the_owner(tmp_path) -> None:
    import pyarrow as pa

    from mvhmr_logs.export.chunked import ChunkedParquetFile

    table = pa.table({"frame_index": pa.array([0, 1], pa.int64())})
    worker = ChunkedParquetFile(tmp_path / "t.parquet", {"config": "{}"}, consolidate=False)
    worker.write_chunk(ChunkRecord(0, 0, 1, {"framesets_read": 2}), table)
    assert not (tmp_path / "t.parquet").exists()  # parts only
    owner = ChunkedParquetFile(tmp_path / "t.parquet", {"config": "{}"})
    owner.maybe_consolidate()  # nothing consolidated yet: due at once
    assert pq.read_table(tmp_path / "t.parquet").column("frame_index").to_pylist() == [0, 1]
    assert [r.info["framesets_read"] for r in owner.finished_chunks()] == [2]
