"""The distributed runner: one run's chunks shared among worker processes or a Ray cluster."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mvhmr_logs.distributed.runner import run_distributed, split_plan
from mvhmr_logs.pipeline import ProcessResult, Progress
from mvhmr_logs.pipeline import process as process_here
from mvhmr_logs.settings import ProcessOptions


def process(
    options: ProcessOptions, progress: Progress | None = None, models: Mapping[str, Any] | None = None
) -> ProcessResult:
    """``pipeline.process``, with a ``--workers N`` run's chunks shared among N worker processes or
    Ray tasks (``options.executor``); with one worker, exactly ``pipeline.process``."""
    return process_here(options, progress, models, share=run_distributed)


__all__ = ["process", "run_distributed", "split_plan"]
