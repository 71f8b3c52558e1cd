"""``mvhmr-logs process``: a run from a recording to its output folder.

Frame sets are processed in chunks of ``batch_frames`` (memory bounded whatever the recording
length); each finished chunk is written to tracks.parquet, traces.parquet and run.rrd before the
next starts, so an interrupted run keeps its finished chunks and the same command resumes after the
last one. The run holds ``OUT/.lock`` while it writes, and logs to ``OUT/run.log`` besides the
console. Calibration (pipeline/calibration.py) is settled before the stages are built.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch

from mvhmr_logs.body import load_body_model
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.export.chunked import ChunkRecord, chunk_predecessors, plan_chunks
from mvhmr_logs.export.outdir import prepare_output_dir
from mvhmr_logs.export.parquet import finite_rows
from mvhmr_logs.export.rrd import APPLICATION_ID
from mvhmr_logs.export.runinfo import RunStats, tracking_warnings, write_run_json
from mvhmr_logs.ingest.bad_frames import decode_warnings
from mvhmr_logs.pipeline.calibration import (
    Setup,
    landmark_calibration,
    settle_cameras,
)
from mvhmr_logs.pipeline.optional import optional_stage
from mvhmr_logs.pipeline.outputs import clear_outputs, output_lock, run_log
from mvhmr_logs.pipeline.session import Run, open_run, recording_id, rrd_writer
from mvhmr_logs.pipeline.stages import (
    DETECTOR_KEY,
    FOLLOWS,
    NEW_SEGMENT,
    PEOPLE_KEY,
    WARM_KEY,
    DetectedChunk,
    Pipeline,
    Timer,
    overlapped_threads,
    run_tracker,
)
from mvhmr_logs.pipeline.visuals import log_chunk, log_stitched_people
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.track.trackers import stitching_info
from mvhmr_logs.tta.warm import carry_to_json
from mvhmr_logs.types import FrameSet

log = logging.getLogger(__name__)


class SimulatedCrash(RuntimeError):
    """Raised by ``fail_after_chunks`` (tests only) to stand for a killed process."""


class Progress(Protocol):
    """What ``process`` reports its progress to (the CLI's bar)."""

    def start(self, total: int | None, done: int = 0) -> None: ...

    def advance(self, n: int, info: str = "") -> None: ...

    def stop(self) -> None: ...


@dataclass
class ProcessResult:
    """What ``process`` did: the output folder, run.json's content, whether it resumed."""

    out_dir: Path
    run: dict[str, Any]
    resumed_after_frame: int | None


def _calibrate(
    run: Run, total: int | None, resuming: bool, progress: Progress | None = None, done: int = 0
) -> dict[str, Any] | None:
    """Settle the run's cameras (rig), open run.rrd's writer on them, calibrate the landmarks and
    build the stages the chunks are fitted with. Returns run.json's landmark calibration."""
    assert run.models is not None
    setup = settle_cameras(
        run.options, run.ingest, run.models, run.device, run.cameras, run.mode, total, resuming, run.warnings
    )
    run.setup = setup
    run.rrd = rrd_writer(run, setup)
    if run.owner:
        run.rrd.write_header()
    if progress is not None:
        progress.start(total, done=done)
    scratch = _stages(run, setup)  # the landmark fit's own (its tracking is not the run's)
    landmarks = landmark_calibration(scratch, run.options, run.ingest, total, resuming, run.warnings)
    run.stages = _stages(run, setup)
    return landmarks


def _stages(run: Run, setup: Setup) -> Pipeline:
    assert run.models is not None
    tracker = run_tracker(run.options, setup.stage_mode)
    return Pipeline(
        run.options, setup.cameras, setup.stage_mode, run.device, run.models, tracker, setup.frame_label
    )


@dataclass
class _Detected:
    """A chunk read, detected and tracked, waiting to be fitted: its counters so far, what its tracking
    followed (``Pipeline.take_up_tracking``) and the seconds its reading and detection took."""

    detected: DetectedChunk
    stats: RunStats
    before: ChunkRecord | None | str
    seconds: float


def _detect_chunk(
    run: Run, chunk: Sequence[FrameSet], ingest_s: float, before: ChunkRecord | None | str
) -> _Detected:
    """The first half of a chunk: detection and tracking (what may run while the chunk before is
    fitted). ``ingest_s``: the time spent reading it."""
    stats = RunStats()
    t0 = time.perf_counter()
    stats.framesets_read = len(chunk)
    stats.timings_s["ingest"] = ingest_s
    stages = run.stages
    assert stages is not None, "a run's owner hands its stages back only when workers fit"
    stages.take_up_tracking(chunk[0].frame_index, before)
    detected = stages.detect_chunk(chunk, stats, Timer(stats), want_images=run.options.rrd_images != "none")
    return _Detected(detected, stats, before, ingest_s + time.perf_counter() - t0)


def _fit_chunk(run: Run, done: _Detected, index: int, waited_s: float) -> RunStats:
    """The second half of a chunk: fit it and write its parts (run.rrd's first, the tracks part, the
    resume record, last); returns the chunk's counters. ``waited_s``: the seconds this process spent
    on the first half or waiting for it (the chunk's share of the run's wall time with it)."""
    stats, detected = done.stats, done.detected
    ctimer = Timer(stats)
    t_chunk = time.perf_counter()
    stats.timings_s["total"] += waited_s
    stages, rrd = run.stages, run.rrd
    assert stages is not None and rrd is not None, "a run's owner hands its stages back only when workers fit"
    stages.take_up_fitting(done.before)
    rows, traces, visuals, result = stages.fit_chunk(detected, stats, ctimer)
    if result is not None:
        run.tracks.set_joint_names(result.joint_names)
    fused_rows = len(rows)
    chunk = detected.framesets
    with ctimer("export"):
        rows, traces = finite_rows(rows, traces, run.tracks.nan_report)
        finite = {(r.frame_index, r.person_id) for r in rows}
        # a later tracking segment's ids are its own until the owner stitches them (track/stitching.py),
        # so its bodies and loss curves reach run.rrd from the stitched tracks (log_stitched_people)
        log_chunk(rrd, chunk[0].frame_index, visuals, traces, finite, stages.ids_final(detected.segment))
    dropped = fused_rows - len(rows)
    if dropped:
        stats.skip("non-finite result (dropped)", dropped)
    stats.rows = len(rows)
    stats.framesets_used = len({r.frame_index for r in rows})
    stats.timings_s["total"] += time.perf_counter() - t_chunk
    info = stats.to_json()
    # where a resume picks the detector's tracked crops, the people and their fits up again
    info[DETECTOR_KEY] = detected.detector_state
    info[PEOPLE_KEY] = detected.tracker_state
    info[WARM_KEY] = carry_to_json(stages.carry)
    info.update(stitching_info(stages.tracker, detected.segment, rows))
    record = ChunkRecord(index, chunk[0].frame_index, chunk[-1].frame_index, info)
    run.tracks.write_chunk(record, rows, traces)
    return stats


def _run_chunk(
    run: Run, chunk: Sequence[FrameSet], index: int, ingest_s: float, before: ChunkRecord | None | str
) -> RunStats:
    """Detect and fit one chunk, one half after the other (``_detect_chunk``, ``_fit_chunk``)."""
    done = _detect_chunk(run, chunk, ingest_s, before)
    return _fit_chunk(run, done, index, done.seconds)


def process_chunks(
    options: ProcessOptions, plan: Sequence[tuple[int, int]], before: Mapping[int, ChunkRecord | None]
) -> list[tuple[int, int, str]]:
    """A distributed worker's share of a run: the planned ``(first_frame, last_frame)`` chunks of
    ``options``' run, written as parts into its output folder with the rig and landmark calibration
    the run's owner saved there (``process`` made both); ``before``: the run's ``chunk_predecessors``.
    Returns the rows dropped as non-finite."""
    run = open_run(options, owner=False)
    _calibrate(run, None, resuming=True)
    reading = RunStats()
    timer = Timer(reading)
    for n, chunk in enumerate(_planned_chunks(run.rec.iter_framesets(), plan, reading, timer)):
        _run_chunk(run, chunk, n, reading.timings_s.pop("ingest", 0.0), _before(chunk, before, n))
    return list(run.tracks.nan_report.dropped)


def _before(chunk: Sequence[FrameSet], predecessors: Mapping[int, ChunkRecord | None], n: int) -> Any:
    """What the ``n``-th chunk a process fits follows (``Pipeline.take_up_tracking``): the finished
    chunk or the run's start of ``predecessors``, else the process's previous chunk, or for its
    first, another process's."""
    first = chunk[0].frame_index
    if first in predecessors:
        return predecessors[first]
    return FOLLOWS if n > 0 else NEW_SEGMENT


def _planned_chunks(
    framesets: Iterator[FrameSet], plan: Sequence[tuple[int, int]], stats: RunStats, timer: Timer
) -> Iterator[list[FrameSet]]:
    """The frame sets of each planned ``(first_frame, last_frame)`` chunk, in order; frame sets outside
    the plan are passed over unread (their images stay undecoded). A recording that ends early
    gives a last, shorter chunk of what was read."""
    ranges = iter(plan)
    current = next(ranges, None)
    chunk: list[FrameSet] = []
    while current is not None:
        with timer("ingest"):
            fs = next(framesets, None)
        if fs is None:
            break
        if fs.frame_index < current[0]:
            continue
        chunk.append(fs)
        if fs.frame_index >= current[1]:
            yield chunk
            chunk, current = [], next(ranges, None)
    if chunk:
        yield chunk


class ShareChunks(Protocol):
    """Runs ``work`` on shares of ``plan`` in ``options.workers`` workers, ``on_chunk`` for each chunk
    as it appears, ``handed`` to every worker; returns the rows dropped as non-finite
    (``distributed.run_distributed``: the room above this one hands it in)."""

    def __call__(
        self,
        options: ProcessOptions,
        plan: Sequence[tuple[int, int]],
        work: Callable[..., Any],
        on_chunk: Callable[[ChunkRecord], None] | None,
        handed: Any,
    ) -> Any: ...


def process(
    options: ProcessOptions,
    progress: Progress | None = None,
    models: Mapping[str, Any] | None = None,
    share: ShareChunks | None = None,
) -> ProcessResult:
    """Run the whole pipeline on ``options.input`` into ``options.output_dir``.

    ``progress``: an object with ``start(total, done)``, ``advance(n, info)``, ``stop()`` (the CLI's
    rich bar), or None; messages and warnings go to the ``mvhmr_logs`` loggers (and ``OUT/run.log``).
    With ``options.workers`` > 1 the chunks are shared among that many worker processes
    (``distributed/``); this process plans, calibrates, merges. Worker processes are spawned, so a
    script that calls this must guard its entry point with ``if __name__ == "__main__":``. ``models``:
    ``"body"`` and ``"detector"`` already built for these options, fresh (a batch's,
    ``distributed/batch.py``), used instead of loading them (not by workers). ``share``: how a
    ``--workers N`` run shares its chunks (``mvhmr_logs.distributed.process`` passes it); without it,
    ``options.workers`` > 1 is refused.
    """
    if options.workers > 1 and share is None:
        raise ConfigError(
            f"--workers {options.workers}: run it through mvhmr_logs.distributed.process "
            "(pipeline.process runs in this process only)"
        )
    t0 = time.perf_counter()
    if not Path(options.input).is_file():
        raise InputError(f"{options.input}: no such recording")
    prepare_output_dir(options.output_dir)  # a file there, or a read-only folder: one line
    with output_lock(options.output_dir):
        if options.overwrite:
            clear_outputs(options.output_dir)
        with run_log(options.output_dir):
            return _process_locked(options, progress, t0, models, share)


def _process_locked(
    options: ProcessOptions,
    progress: Progress | None,
    t0: float,
    models: Mapping[str, Any] | None,
    share: ShareChunks | None,
) -> ProcessResult:
    out, config = options.output_dir, options.config()
    done = None if options.overwrite else _already_complete(out, config)
    if done is not None:
        return done
    run = open_run(options, owner=True, shared=models)
    tracks, rec = run.tracks, run.rec
    totals = RunStats()
    finished = tracks.finished_chunks()
    resumed_after = None
    if finished:
        resumed_after = max(c.last_frame for c in finished)
        for c in finished:
            totals.merge(RunStats.from_json(c.info))
        log.info(f"resuming: {len(finished)} chunk(s) already done ({totals.framesets_read} frame sets)")
    summary = rec.summary()
    total = summary.get("sync", {}).get("frame_sets")
    total = total if isinstance(total, int) else None
    landmarks = _calibrate(run, total, bool(finished), progress, totals.framesets_read)
    frame_order = rec.frame_indices()
    plan = plan_chunks(frame_order, options.batch_frames, finished)
    before = chunk_predecessors(frame_order, plan, finished)
    assert run.stages is not None and run.setup is not None
    tta_settings = dataclasses.asdict(run.stages.tta_config)
    setup = run.setup

    def status(state: str, stats: RunStats) -> dict[str, Any]:
        extra = _extra(run, setup, summary, resumed_after, landmarks, tta_settings)
        return write_run_json(
            out / "run.json", config=config, input_path=options.input, stats=stats, status=state, extra=extra
        )

    if share is not None and options.workers > 1 and len(plan) > 1:
        _fit_distributed(run, plan, before, totals, progress, status, share)
    else:
        _fit_here(run, plan, before, len(finished), totals, progress, status)
    if not finished and not plan:  # nothing at all: still leave a valid, empty tracks.parquet
        tracks.write_chunk(ChunkRecord(0, -1, -1, RunStats().to_json()), [], [])
    _finish(run, totals, progress)
    totals.timings_s["wall_this_run"] = time.perf_counter() - t0
    return ProcessResult(out, status("complete", totals), resumed_after)


def _already_complete(out: Path, config: dict[str, Any]) -> ProcessResult | None:
    """The finished run in ``out`` with this configuration (None: none to keep); a finished run with
    another one is a setting error."""
    run_json = out / "run.json"
    if not run_json.exists() or (out / "tracks.parts").exists():
        return None
    previous = json.loads(run_json.read_text())
    if previous.get("status") != "complete":
        return None
    if previous.get("config") != config:
        raise ConfigError(
            f"{out} holds a finished run with a different configuration; "
            "pass --overwrite to start again (or -o another folder)"
        )
    log.info(f"{out}: already complete ({previous['rows']} rows); --overwrite to run again")
    return ProcessResult(out, previous, None)


Status = Callable[[str, RunStats], dict[str, Any]]


def _fit_here(
    run: Run,
    plan: Sequence[tuple[int, int]],
    before: Mapping[int, ChunkRecord | None],
    finished: int,
    totals: RunStats,
    progress: Progress | None,
    status: Status,
) -> None:
    """Fit the planned chunks in this process, after the ``finished`` ones. With ``options.overlap``
    the next chunk is read and detected in a second thread while this one is fitted (each half keeps
    to its own cores: ``overlapped_threads``)."""
    this_run = RunStats()
    timer = Timer(this_run)
    chunks = _planned_chunks(run.rec.iter_framesets(), plan, this_run, timer)

    def read_and_detect(n: int) -> _Detected | None:
        chunk = next(chunks, None)
        if chunk is None:
            return None
        return _detect_chunk(run, chunk, this_run.timings_s.pop("ingest", 0.0), _before(chunk, before, n))

    overlap = run.options.overlap
    with ThreadPoolExecutor(1, thread_name_prefix="detect") as pool, overlapped_threads(overlap, run.models):
        pending = pool.submit(read_and_detect, 0)
        n = 0
        while True:
            t0 = time.perf_counter()
            done = pending.result()
            if done is None:
                break
            waited = time.perf_counter() - t0 if overlap else done.seconds
            if overlap:
                pending = pool.submit(read_and_detect, n + 1)
            stats = _fit_chunk(run, done, finished + n, waited)
            if not overlap:
                pending = pool.submit(read_and_detect, n + 1)
            totals.merge(stats)
            if progress is not None:
                progress.advance(len(done.detected.framesets), f"{totals.rows} rows")
            status("running", totals)
            n += 1
            if run.options.fail_after_chunks is not None and n >= run.options.fail_after_chunks:
                raise SimulatedCrash(f"simulated crash after {n} chunk(s)")


def _fit_distributed(
    run: Run,
    plan: Sequence[tuple[int, int]],
    before: Mapping[int, ChunkRecord | None],
    totals: RunStats,
    progress: Progress | None,
    status: Status,
    share: ShareChunks,
) -> None:
    """Share the planned chunks among ``workers`` processes (``share``), following their parts."""
    options, tracks = run.options, run.tracks
    run.stages = run.models = None  # the workers build their own: free this process's (and GPU memory)
    if run.device.startswith("cuda"):
        torch.cuda.empty_cache()

    def chunk_done(record: ChunkRecord) -> None:  # a worker finished a chunk: as after one here
        stats = RunStats.from_json(record.info)
        totals.merge(stats)
        if progress is not None:
            progress.advance(stats.framesets_read, f"{totals.rows} rows, {options.workers} workers")
        tracks.maybe_consolidate()
        status("running", totals)

    try:
        dropped = share(options, plan, process_chunks, chunk_done, before)
    finally:  # what the workers finished is kept, and a rerun goes on from there
        tracks.consolidate()
    tracks.nan_report.dropped += dropped


def _finish(run: Run, totals: RunStats, progress: Progress | None) -> None:
    """Merge the parts into the run's files, re-log stitched people, report what went wrong."""
    tracks, rrd = run.tracks, run.rrd
    assert rrd is not None
    records = tracks.finished_chunks()
    tracks.finish(keep_parts=run.options.keep_parts)
    optional_stage(
        "run.rrd's stitched people", run.warnings, log_stitched_people, rrd, run.options, records,
        lambda: _body_model(run),
    )
    rrd.finish(keep_parts=run.options.keep_parts)
    if progress is not None:
        progress.stop()
    said = [*run.rec.warnings, *decode_warnings(totals.skipped), *tracking_warnings(totals)]
    for warning in said:  # e.g. where a truncated file ends
        log.warning(warning)
    if len(tracks.nan_report):
        log.warning(tracks.nan_report.summary())


def _body_model(run: Run) -> BodyModel:
    """The run's body model, or, once handed over to workers, a fresh one on the CPU."""
    if run.models is not None:
        return run.models.body_model
    return load_body_model(run.options.body_model, smpl_model_path=run.options.smpl_model, device="cpu")


def _extra(
    run: Run,
    setup: Setup,
    summary: dict[str, Any],
    resumed_after: int | None,
    landmarks: dict[str, Any] | None,
    tta: dict[str, Any],
) -> dict[str, Any]:
    """run.json's fields beyond the settings and the counters."""
    options = run.options
    rerun = {"application_id": APPLICATION_ID, "recording_id": recording_id(Path(run.rec.path))}
    return {
        "landmark_calibration": landmarks,
        "rerun": {**rerun, "images": options.rrd_images, "every": options.rrd_every},  # what run.rrd shows
        "mode": setup.mode,
        "device": run.device,
        "warnings": [*run.rec.warnings, *run.warnings],
        "non_finite": run.tracks.nan_report.summary(),
        "resumed_after_frame": resumed_after,
        "ingest": summary,
        "rig": setup.rig,
        "tta": tta,  # the TTA the run fits with (preset, table)
        "workers": options.workers,
    }


__all__ = ["Progress", "ProcessResult", "SimulatedCrash", "process", "process_chunks"]
