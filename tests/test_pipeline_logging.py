"""The run's log: records of the mvhmr_logs loggers reach OUT/run.log while the run lasts, and the
console shows what --quiet / -v ask for."""

from __future__ import annotations

import logging

import pytest

from mvhmr_logs.cli import console_logging
from mvhmr_logs.pipeline.optional import optional_stage
from mvhmr_logs.pipeline.outputs import LOG_FILE, clear_outputs, run_log


@pytest.fixture(autouse=True)
def _package_logger():
    """Leave the package logger as each test found it (handlers and level)."""
    logger = logging.getLogger("mvhmr_logs")
    handlers, level = list(logger.handlers), logger.level
    yield logger
    logger.handlers[:] = handlers
    logger.setLevel(level)


def test_run_log_keeps_the_run_s_records_and_lets_go_after_it(tmp_path, _package_logger) -> None:
    logger = logging.getLogger("mvhmr_logs.pipeline.calibration")
    _package_logger.setLevel(logging.NOTSET)  # as a library user has it
    with run_log(tmp_path):
        logger.info("landmark calibration: 12 points")
        logger.debug("not kept: the package logs no debug by default")
        warnings: list[str] = []
        optional_stage("rig recovery", warnings, lambda: 1 / 0)
    logger.warning("after the run: not in its log")
    lines = (tmp_path / LOG_FILE).read_text().splitlines()
    assert len(lines) == 2
    assert lines[0].endswith("INFO mvhmr_logs.pipeline.calibration: landmark calibration: 12 points")
    assert " WARNING mvhmr_logs.pipeline.optional: rig recovery skipped (ZeroDivisionError: " in lines[1]
    assert warnings == [lines[1].split(": ", 1)[1]]  # run.json's warning is the logged line
    package = logging.getLogger("mvhmr_logs")
    assert not any(isinstance(h, logging.FileHandler) for h in package.handlers)
    assert package.level == logging.NOTSET


def test_a_resumed_run_appends_and_overwrite_starts_the_log_afresh(tmp_path) -> None:
    logger = logging.getLogger("mvhmr_logs.pipeline.run")
    for text in ("first run", "resumed"):
        with run_log(tmp_path):
            logger.info(text)
    assert [line.rsplit(": ", 1)[1] for line in (tmp_path / LOG_FILE).read_text().splitlines()] == [
        "first run",
        "resumed",
    ]
    clear_outputs(tmp_path)
    assert not (tmp_path / LOG_FILE).exists()


@pytest.mark.parametrize(
    ("quiet", "verbose", "level"),
    [(False, False, logging.INFO), (True, False, logging.WARNING), (False, True, logging.DEBUG)],
)
def test_the_console_shows_what_quiet_and_verbose_ask_for(quiet, verbose, level, tmp_path) -> None:
    progress = console_logging(quiet, verbose)
    console_logging(quiet, verbose)  # a second command in one process replaces the first's handler
    logger = logging.getLogger("mvhmr_logs")
    assert logger.level == level and progress.quiet == quiet
    assert sum(getattr(h, "_mvhmr_console", False) for h in logger.handlers) == 1
    with run_log(tmp_path):  # the file keeps info even when the console shows warnings only
        logging.getLogger("mvhmr_logs.pipeline.run").info("resuming: 1 chunk(s) already done")
        logging.getLogger("mvhmr_logs.pipeline.run").debug("debug detail")
    kept = (tmp_path / LOG_FILE).read_text()
    assert "resuming: 1 chunk(s) already done" in kept
    assert ("debug detail" in kept) == verbose
    assert logger.level == level
