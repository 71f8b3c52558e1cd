"""Many recordings in one command (``mvhmr-logs process A.mcap B.mcap``, ``process DIR/``).

Each recording runs as its own ``process`` (handed in by the caller: this room sits below
``pipeline``) into its own output folder (``batch_plan.py``), with the body model and the detector
loaded once for the batch (``shared_models.py``). A recording that fails is reported (one line on
stderr, and in ``batch.json``) and the others go on; ``batch.json`` in the batch's output root says
what happened to every recording and is rewritten after each one. A rerun skips the finished
recordings (their ``run.json`` complete, with the same settings) and resumes the interrupted ones
(``process`` goes on after their last finished chunk). With ``--workers N`` and at least N
recordings the recordings are spread over N workers (local processes or Ray tasks, each with its
own shared models); with fewer, they run one after another, each one's chunks spread over the N.
``ROOT/.batch.lock`` keeps a second batch out of a root one is writing.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mvhmr_logs.distributed.batch_plan import BatchJob, job_options, plan_batch
from mvhmr_logs.distributed.batch_progress import BatchProgress
from mvhmr_logs.distributed.shared_models import SharedModels
from mvhmr_logs.errors import MvhmrError, writing_to
from mvhmr_logs.export.outdir import held_exclusively, prepare_output_dir
from mvhmr_logs.pipeline.outputs import LOCK_FILE, LOG_FILE
from mvhmr_logs.settings import ProcessOptions

BATCH_FILE = "batch.json"
BATCH_LOCK = ".batch.lock"
STATUSES = ("done", "failed", "skipped", "pending")  # pending: not run (yet), e.g. after Ctrl-C
Process = Callable[..., Any]  # pipeline.process: (options, progress=, models=) → ProcessResult


@dataclass
class BatchReport:
    """What a batch did: its root (where ``batch.json`` is) and one entry per recording."""

    root: Path
    files: list[dict[str, Any]]

    def count(self, status: str) -> int:
        return sum(f["status"] == status for f in self.files)

    def summary(self) -> str:
        counts = ", ".join(f"{self.count(s)} {s}" for s in STATUSES if self.count(s) or s != "pending")
        return f"{self.root / BATCH_FILE}: {len(self.files)} recordings, {counts}"


def run_batch(
    inputs: Sequence[str | Path],
    flags: Mapping[str, Any],
    process: Process,
    config_file: str | Path | None = None,
    after: Callable[[Path], None] | None = None,
) -> BatchReport:
    """Process every recording of ``inputs`` (files and folders) with ``flags`` (as ``process``'s;
    ``out_dir``: the batch's output root, mirrored below it) and ``config_file``; ``after(output)``
    runs for each recording done (``--export``). Raises (one line) for a folder with no MCAP, an
    unwritable root or a root another batch holds; a failing recording is reported in its entry."""
    plan = plan_batch(inputs, flags.get("out_dir"))
    prepare_output_dir(plan.root)  # read-only, or a file: one line before any work
    quiet = bool(flags.get("quiet"))
    with _batch_lock(plan.root):
        report = BatchReport(plan.root, [_entry(job) for job in plan.jobs])
        options: list[ProcessOptions | None] = []
        for entry, job in zip(report.files, plan.jobs, strict=True):
            try:
                options.append(job_options(job, {**flags, "quiet": True}, config_file))
            except MvhmrError as error:
                options.append(None)
                _failed(entry, job, error)
        _write(report)
        lead = next((o for o in options if o is not None), None)
        progress = BatchProgress(len(plan.jobs), quiet=quiet)
        for entry in report.files:
            if entry["status"] == "failed":  # its settings were refused
                progress.file_done(f"{Path(entry['path']).name}: failed")
        try:
            if lead is not None and lead.workers > 1 and sum(o is not None for o in options) >= lead.workers:
                _spread(report, plan.jobs, options, lead, process, after, progress)
            else:
                _one_by_one(report, plan.jobs, options, process, after, progress)
        finally:
            progress.stop()
            _write(report)
    return report


def _entry(job: BatchJob) -> dict[str, Any]:
    return {"path": str(job.path), "status": "pending", "output": str(job.output), "error": None}


def _failed(entry: dict[str, Any], job: BatchJob, error: BaseException) -> None:
    text = str(error) if isinstance(error, MvhmrError) else f"{type(error).__name__}: {error}"
    text = " ".join(text.split())  # one line
    entry.update(status="failed", error=text)
    _drop_if_empty(job.output)
    print(f"error: {text if str(job.path) in text else f'{job.path}: {text}'}", file=sys.stderr)


def _drop_if_empty(output: Path) -> None:
    """A failed recording's output folder, when its run left nothing in it but its lock and its log
    (the error is in ``batch.json``)."""
    left = {LOCK_FILE, LOG_FILE}
    try:
        if output.is_dir() and {p.name for p in output.iterdir()} <= left:
            for name in left:
                (output / name).unlink(missing_ok=True)
            output.rmdir()
    except OSError:
        pass  # someone else's files, or already gone: left as they are


def finished(options: ProcessOptions) -> bool:
    """Whether ``options``' output folder holds a finished run with the same settings."""
    out = options.output_dir
    try:
        run = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return False
    complete = isinstance(run, dict) and run.get("status") == "complete"
    return complete and run.get("config") == options.config() and not (out / "tracks.parts").exists()


def run_file(options: ProcessOptions, process: Process, models: SharedModels, progress: Any) -> str:
    """Run one recording unless it is finished: ``"done"`` or ``"skipped"`` (errors are raised)."""
    if finished(options):
        return "skipped"
    process(options, progress=progress, models=models.for_options(options))
    return "done"


def _one_by_one(
    report: BatchReport,
    jobs: Sequence[BatchJob],
    options: Sequence[ProcessOptions | None],
    process: Process,
    after: Callable[[Path], None] | None,
    progress: BatchProgress,
) -> None:
    models = SharedModels()
    for entry, job, opts in zip(report.files, jobs, options, strict=True):
        if opts is None:
            continue
        file_progress = progress.for_file(job.path.name)
        try:
            entry["status"] = run_file(opts, process, models, file_progress)
            if entry["status"] == "done" and after is not None:
                after(job.output)
        except KeyboardInterrupt:
            entry["error"] = "interrupted (a rerun resumes it)"
            raise
        except Exception as error:  # a recording's failure is reported; the batch goes on
            _failed(entry, job, error)
        finally:
            file_progress.stop()
        progress.file_done(f"{job.path.name}: {entry['status']}")
        _write(report)


# one per worker process of a spread batch: the models its recordings share
_WORKER_MODELS: SharedModels | None = None


def _spread_one(process: Process, options: ProcessOptions, threads: int) -> tuple[str, str | None]:
    """A worker's recording (a local process or a Ray task): its status, and its error's line."""
    global _WORKER_MODELS
    import torch  # noqa: PLC0415

    torch.set_num_threads(threads)
    if _WORKER_MODELS is None:
        _WORKER_MODELS = SharedModels()
    try:
        return run_file(options, process, _WORKER_MODELS, None), None
    except MvhmrError as error:
        return "failed", str(error)
    except Exception as error:
        return "failed", f"{type(error).__name__}: {error}"


def _spread(
    report: BatchReport,
    jobs: Sequence[BatchJob],
    options: Sequence[ProcessOptions | None],
    lead: ProcessOptions,
    process: Process,
    after: Callable[[Path], None] | None,
    progress: BatchProgress,
) -> None:
    from mvhmr_logs.distributed.runner import absolute_paths, threads_per_worker

    threads = threads_per_worker(lead, lead.workers)
    todo = [(i, absolute_paths(replace(o, workers=1))) for i, o in enumerate(options) if o is not None]
    run = _on_ray if lead.executor == "ray" else _on_processes
    for i, (status, error) in run(todo, process, threads, lead):
        entry, job = report.files[i], jobs[i]
        if status == "failed":
            _failed(entry, job, MvhmrError(error))
        else:
            entry["status"] = status
            if status == "done" and after is not None:
                try:
                    after(job.output)
                except Exception as failure:
                    _failed(entry, job, failure)
        progress.file_done(f"{job.path.name}: {entry['status']}")
        _write(report)


Todo = Sequence[tuple[int, ProcessOptions]]


def _on_processes(
    todo: Todo, process: Process, threads: int, lead: ProcessOptions
) -> Iterator[tuple[int, tuple[str, str | None]]]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    context = multiprocessing.get_context("spawn")  # as runner.py: no fork of a process holding torch
    with ProcessPoolExecutor(min(lead.workers, len(todo)), mp_context=context) as pool:
        futures = {pool.submit(_spread_one, process, o, threads): i for i, o in todo}
        try:
            for future in as_completed(futures):
                error = future.exception()
                yield futures[future], (("failed", f"a worker process died: {error}") if error else
                                        future.result())
        except BaseException:
            for worker in list(getattr(pool, "_processes", {}).values()):
                worker.terminate()
            raise


def _on_ray(
    todo: Todo, process: Process, threads: int, lead: ProcessOptions
) -> Iterator[tuple[int, tuple[str, str | None]]]:
    from mvhmr_logs.distributed.runner import ray_task

    ray, task = ray_task(_spread_one, lead, threads)
    refs = {task.remote(process, o, threads): i for i, o in todo}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    yield refs[ref], ray.get(ref)
                except ray.exceptions.RayError as error:
                    yield refs[ref], ("failed", f"a Ray worker failed: {' '.join(str(error).split())}")
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def exporting(formats: Any) -> Callable[[Path], None]:
    """``after`` for ``run_batch``: ``--export``'s formats written for each recording done."""

    def export(output: Path) -> None:
        from mvhmr_logs.interop import export_formats  # noqa: PLC0415

        export_formats(output, formats)

    return export


@contextmanager
def _batch_lock(root: Path) -> Iterator[None]:
    """Hold ``root/.batch.lock`` for the batch: two batches into one root would fight over its
    ``batch.json`` (each recording's own run has its own lock as well)."""
    with held_exclusively(root / BATCH_LOCK, f"{root}: another batch is writing there (its {BATCH_FILE})"):
        yield


def _write(report: BatchReport) -> None:
    """``batch.json``, replaced whole (a reader never sees half of it)."""
    path = report.root / BATCH_FILE
    tmp = path.with_name(f".{BATCH_FILE}.{os.getpid()}.tmp")
    with writing_to(path):
        tmp.write_text(json.dumps({"files": report.files}, indent=2) + "\n")
        os.replace(tmp, path)
