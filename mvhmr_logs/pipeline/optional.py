"""Optional stages (landmark calibration, rig recovery, stitching): a failure never ends a run."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TypeVar

from mvhmr_logs.errors import ConfigError

log = logging.getLogger(__name__)
T = TypeVar("T")


def optional_stage(stage: str, warnings: list[str], work: Callable[..., T], *args: object) -> T | None:
    """``work(*args)``, or None when it fails: an optional stage (landmark calibration, rig recovery,
    stitching) never ends a run. The failure becomes one line in ``warnings`` (run.json) and a
    warning in the log, and the run goes on with the plain path. Setting errors (``ConfigError``)
    still end it."""
    try:
        return work(*args)
    except ConfigError:
        raise
    except Exception as error:  # noqa: BLE001 - any failure of an optional stage is survivable
        kind = type(error).__name__.lstrip("_")
        reason = " ".join(str(error).split()) or kind
        text = f"{stage} skipped ({kind}: {reason[:200]}); going on without it"
        warnings.append(text)
        log.warning(text)
        return None
