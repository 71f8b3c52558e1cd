"""How sure a per-frame-set comparison is: a moving-block bootstrap of the gap between two medians.

The held-out-camera check (tools/heldout_camera.py) compares two methods by the median over frame sets of a
per-frame-set error. Consecutive frame sets of a recording are not independent samples (at 60 fps a body and
its detector's errors barely change in a sixth of a second), so resampling single frame sets, as
``scipy.stats.bootstrap`` does, draws intervals too narrow. The moving-block bootstrap (Künsch 1989)
resamples runs of ``block`` consecutive frame sets instead, which keeps the correlation within a run. Both
methods are resampled at the same frame sets (paired). Hand-written because no small, well-kept package
offers it (``arch`` does, with a statistics stack this project does not need); it is a few lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GapInterval:
    """``gap`` = median(ours) − median(baseline), and its bootstrap interval [``low``, ``high``], in the
    values' units; ``level`` the interval's coverage, ``block`` the run length resampled."""

    gap: float
    low: float
    high: float
    level: float
    block: int

    def to_json(self) -> dict[str, float | int]:
        return {
            "gap": round(self.gap, 3),
            "low": round(self.low, 3),
            "high": round(self.high, 3),
            "level": self.level,
            "block": self.block,
        }


def median_gap_interval(
    ours: np.ndarray,
    baseline: np.ndarray,
    *,
    block: int = 10,
    resamples: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> GapInterval:
    """The gap between the medians of two paired series ``[N]`` (same frame sets, in time order), with a
    moving-block bootstrap interval (percentile method, ``resamples`` draws of runs of ``block``
    consecutive frame sets, seeded)."""
    a, b = np.asarray(ours, dtype=np.float64), np.asarray(baseline, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired series must be 1-D and of one length, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("paired series must be finite")
    n = len(a)
    if block < 1 or n < 2 * block:
        raise ValueError(f"a block bootstrap of blocks of {block} needs at least {2 * block} values, got {n}")
    rng = np.random.default_rng(seed)
    blocks = -(-n // block)
    starts = rng.integers(0, n - block + 1, size=(resamples, blocks))
    idx = (starts[..., None] + np.arange(block)).reshape(resamples, -1)[:, :n]
    gaps = np.median(a[idx], axis=1) - np.median(b[idx], axis=1)
    tail = 50.0 * (1.0 - level)
    low, high = np.percentile(gaps, [tail, 100.0 - tail])
    return GapInterval(float(np.median(a) - np.median(b)), float(low), float(high), level, block)
