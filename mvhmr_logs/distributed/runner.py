"""Share one run's chunks among worker processes: local processes, or the tasks of a Ray cluster.

The run's owner (``pipeline.process``) plans the chunks, fits the landmark calibration once and
saves it, then gives each worker a contiguous share of the plan (``split_plan``). A worker opens
the recording and builds the stages itself, and writes every chunk it finishes as parts into the
run's output folder (``pipeline.process_chunks``); the owner follows the parts as they appear (the
progress bar) and merges them at the end. The worker's function comes from the owner, so this room
sits below ``pipeline`` and never imports it. Only the options and the plan cross between processes,
so a Ray cluster needs the package installed on every node and the recording and the output folder
on a filesystem every node sees.

Each worker starts the tracking (BlazePose's tracked crops, the subject's memory) afresh at its
share's first chunk, unless the chunk before it finished in an earlier run, whose saved state it
takes up as a resume does. A chunk's fit does not depend on other chunks, so with keypoints from the
log the tracks equal those of one process; with BlazePose a share's crops take another path from its
first frame set on. With several people each share's tracker has ids of its own, which the owner stitches on
(track/stitching.py).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from mvhmr_logs.errors import ConfigError, MvhmrError
from mvhmr_logs.export.chunked import ChunkRecord, read_record
from mvhmr_logs.settings import ProcessOptions

POLL_S = 1.0  # how often the owner looks for finished parts
Chunk = tuple[int, int]  # (first_frame, last_frame), inclusive
Dropped = list[tuple[int, int, str]]  # rows dropped as non-finite: (frame_index, person_id, column)


def split_plan(plan: Sequence[Chunk], shares: int) -> list[list[Chunk]]:
    """``plan`` cut into at most ``shares`` contiguous runs of chunks whose lengths differ by at most one."""
    shares = max(1, min(shares, len(plan)))
    base, extra = divmod(len(plan), shares)
    out, start = [], 0
    for k in range(shares):
        stop = start + base + (k < extra)
        out.append(list(plan[start:stop]))
        start = stop
    return [share for share in out if share]


def threads_per_worker(options: ProcessOptions, workers: int) -> int:
    """``options.worker_threads``, else this machine's cores shared evenly (at least one each)."""
    if options.worker_threads is not None:
        return options.worker_threads
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def absolute_paths(options: ProcessOptions) -> ProcessOptions:
    """``options`` with every path absolute: a worker's working folder is not the owner's (Ray's is not)."""
    changes: dict[str, Any] = {"out_dir": options.output_dir.resolve()}
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        if isinstance(value, Path) and f.name != "out_dir":
            changes[f.name] = value.resolve()
    return dataclasses.replace(options, **changes)


class PartsWatcher:
    """Hands ``on_chunk`` the record of every chunk part that appears in ``parts_dir`` (once each)."""

    def __init__(self, parts_dir: Path, on_chunk: Callable[[ChunkRecord], None] | None) -> None:
        self.parts_dir = parts_dir
        self.on_chunk = on_chunk
        self.seen = set(self._parts())

    def _parts(self) -> list[Path]:
        return sorted(self.parts_dir.glob("chunk-*.parquet")) if self.parts_dir.is_dir() else []

    def poll(self) -> None:
        for part in self._parts():
            if part not in self.seen:
                self.seen.add(part)
                if self.on_chunk is not None:
                    self.on_chunk(read_record(part))


# a module-level function (it is pickled by name): (options, share, what every worker is handed)
Work = Callable[[ProcessOptions, list[Chunk], Any], Dropped]


def worker_device(device: str, index: int, gpus: int) -> str:
    """The device of local worker ``index``: with ``auto`` or ``cuda`` and several GPUs, the workers
    take them in turn (``cuda:0``, ``cuda:1``, ...); an explicit ``cuda:N`` or ``cpu`` is kept."""
    if device in ("auto", "cuda") and gpus > 1:
        return f"cuda:{index % gpus}"
    return device


def _work(
    work: Work,
    options: ProcessOptions,
    share: list[Chunk],
    handed: Any,
    threads: int,
    index: int | None = None,
) -> Dropped:
    """One worker: its share of the plan, on ``threads`` torch threads; ``index``: the local worker's
    number, to spread local workers over this machine's GPUs (None on Ray, which assigns GPUs itself)."""
    import torch  # noqa: PLC0415

    torch.set_num_threads(threads)
    if index is not None:
        gpus = torch.cuda.device_count() if torch.cuda.is_available() else 0
        options = dataclasses.replace(options, device=worker_device(options.device, index, gpus))
        threading.Thread(target=_end_when_orphaned, args=(os.getppid(),), daemon=True).start()
    return work(options, share, handed)


def _end_when_orphaned(owner: int) -> None:
    """End this local worker once the owner that started it is gone (killed outright): an orphan
    would go on writing parts into a folder a rerun may be using."""
    while os.getppid() == owner:
        time.sleep(POLL_S)
    os._exit(1)


def run_distributed(
    options: ProcessOptions,
    plan: Sequence[Chunk],
    work: Work,
    on_chunk: Callable[[ChunkRecord], None] | None = None,
    handed: Any = None,
) -> Dropped:
    """Run ``work`` on shares of ``plan``'s chunks in ``options.workers`` workers (``options.executor``),
    each also handed ``handed`` (picklable); ``on_chunk`` gets each chunk's record as its tracks part
    appears. Returns the rows the workers dropped as non-finite. A worker's error is raised once
    every other worker has finished its share (their chunks are kept)."""
    options = absolute_paths(options)
    shares = split_plan(plan, options.workers)
    threads = threads_per_worker(options, len(shares))
    watcher = PartsWatcher(options.output_dir / "tracks.parts", on_chunk)
    if options.executor == "ray":
        results = _on_ray(work, options, shares, handed, threads, watcher)
    else:
        results = _on_processes(work, options, shares, handed, threads, watcher)
    watcher.poll()
    errors = [r for r in results if isinstance(r, BaseException)]
    if errors:
        raise errors[0]
    return [d for r in results for d in r]


def _on_processes(
    work: Work,
    options: ProcessOptions,
    shares: list[list[Chunk]],
    handed: Any,
    threads: int,
    watcher: PartsWatcher,
) -> list[Any]:
    # spawn: a fork of a process holding torch threads and open files is not safe
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(len(shares), mp_context=context) as pool:
        futures = [
            pool.submit(_work, work, options, share, handed, threads, i) for i, share in enumerate(shares)
        ]
        pending = set(futures)
        try:
            while pending:
                _, pending = wait(pending, timeout=POLL_S, return_when=FIRST_EXCEPTION)
                watcher.poll()
        except (
            BaseException
        ):  # Ctrl-C or a kill of this process: stop the workers now, not at their share's end
            # (the executor has no public way to stop a running call)
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            raise
    return [_outcome(f.exception(), f) for f in futures]


def _outcome(error: BaseException | None, future: Any) -> Any:
    if isinstance(error, BrokenProcessPool):
        return MvhmrError(
            "a worker process died (killed, or out of memory?); rerun the same command to go on"
        )
    return error if error is not None else future.result()


def _on_ray(
    work: Work,
    options: ProcessOptions,
    shares: list[list[Chunk]],
    handed: Any,
    threads: int,
    watcher: PartsWatcher,
) -> list[Any]:
    ray, task = ray_task(_work, options, threads)
    refs = [task.remote(work, options, share, handed, threads) for share in shares]
    pending = list(refs)
    try:
        while pending:
            _, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
            watcher.poll()
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    results: list[Any] = []
    for ref in refs:
        try:
            results.append(ray.get(ref))
        except ray.exceptions.RayTaskError as error:
            cause = error.cause
            results.append(
                cause if isinstance(cause, MvhmrError) else MvhmrError(f"a Ray worker failed: {cause}")
            )
    return results


def ray_task(function: Callable[..., Any], options: ProcessOptions, threads: int) -> tuple[Any, Any]:
    """Ray (joined at ``options.ray_address``, or started here) and ``function`` as its task on
    ``threads`` CPUs, with one GPU where the run wants CUDA (``auto``: where the cluster has one)."""
    try:
        import ray  # noqa: PLC0415
    except ImportError as error:
        raise ConfigError("--executor ray needs Ray: pip install 'mvhmr-logs[distributed]'") from error
    if not ray.is_initialized():
        ray.init(address=options.ray_address, include_dashboard=False, log_to_driver=False)
    wants_gpu = options.device.startswith("cuda") or (
        options.device == "auto" and ray.cluster_resources().get("GPU", 0) > 0
    )
    return ray, ray.remote(num_cpus=threads, num_gpus=1 if wants_gpu else 0, max_retries=0)(function)
