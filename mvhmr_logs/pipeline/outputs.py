"""A run's output folder: the lock that keeps a second run out, ``--overwrite``'s clean slate, and the
run's log file ``run.log``."""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mvhmr_logs.export.outdir import held_exclusively

LOCK_FILE = ".lock"  # held by the process that owns the run
LOG_FILE = "run.log"  # the run's log records, appended to by each process that owns the run
LOGGER = "mvhmr_logs"  # the package's loggers all live under this one
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


@contextmanager
def output_lock(out: Path) -> Iterator[None]:
    """Hold ``out/.lock`` for the run: two runs writing one folder would corrupt each other's parts."""
    with held_exclusively(out / LOCK_FILE, f"{out}: another mvhmr-logs process is writing there"):
        yield


def clear_outputs(out: Path) -> None:
    """``--overwrite``: every output and resume record of an earlier run in ``out``."""
    for name in ("tracks", "traces"):
        (out / f"{name}.parquet").unlink(missing_ok=True)
    for name in ("tracks.parts", "traces.parts", "run.parts"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("run.rrd", "landmarks.json", "rig.json", "run.json", LOG_FILE):
        (out / name).unlink(missing_ok=True)


@contextmanager
def run_log(out: Path) -> Iterator[None]:
    """Copy the package's log records to ``out/run.log`` while the run lasts (info and above, debug
    too where the package logs debug)."""
    logger = logging.getLogger(LOGGER)
    handler = logging.FileHandler(out / LOG_FILE, encoding="utf-8")
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    handler.setLevel(logging.DEBUG if logger.getEffectiveLevel() <= logging.DEBUG else logging.INFO)
    restore = logger.level
    if logger.getEffectiveLevel() > logging.INFO:  # the file keeps the run's messages whatever the console
        logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(restore)
        handler.close()
