"""The distributed runner: one run's chunks shared among worker processes or a Ray cluster."""

from mvhmr_logs.distributed.runner import run_distributed, split_plan

__all__ = ["run_distributed", "split_plan"]
