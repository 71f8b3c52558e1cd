"""The moving-block bootstrap of a gap between two medians (mvhmr_logs/eval/intervals.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mvhmr_logs.eval.intervals import median_gap_interval


def test_a_constant_shift_is_the_gap_and_the_whole_interval():
    base = np.random.default_rng(0).gamma(4.0, 2.0, size=100)
    r = median_gap_interval(base + 0.5, base)
    assert r.gap == pytest.approx(0.5)
    assert r.low == pytest.approx(0.5) and r.high == pytest.approx(0.5)


def test_two_series_of_one_distribution_give_an_interval_about_zero_that_narrows_with_more_frames():
    rng = np.random.default_rng(1)
    short = median_gap_interval(rng.normal(10.0, 1.0, 100), rng.normal(10.0, 1.0, 100), block=1)
    long = median_gap_interval(rng.normal(10.0, 1.0, 1600), rng.normal(10.0, 1.0, 1600), block=1)
    assert short.low < 0.0 < short.high and long.low < 0.0 < long.high
    # The median's standard error falls as 1/sqrt(N): 16 times the frames, a quarter of the width.
    assert 2.5 < (short.high - short.low) / (long.high - long.low) < 6.0


def test_blocks_widen_the_interval_of_correlated_frames():
    """A slowly varying difference (a random walk, as a body's error at 60 fps): resampling single frame
    sets says the gap is known far better than resampling runs of them does."""
    rng = np.random.default_rng(2)
    drift = np.cumsum(rng.normal(0.0, 0.3, 200))
    base = rng.normal(10.0, 0.2, 200)
    iid = median_gap_interval(base + drift, base, block=1)
    runs = median_gap_interval(base + drift, base, block=20)
    assert (runs.high - runs.low) > 1.5 * (iid.high - iid.low)
    assert runs.low <= runs.gap <= runs.high
    assert median_gap_interval(base + drift, base, block=20) == runs  # seeded


def test_bad_series_are_refused():
    with pytest.raises(ValueError, match="one length"):
        median_gap_interval(np.ones(30), np.ones(31))
    with pytest.raises(ValueError, match="at least 20"):
        median_gap_interval(np.ones(12), np.ones(12), block=10)
    with pytest.raises(ValueError, match="finite"):
        median_gap_interval(np.r_[np.ones(29), np.nan], np.ones(30))
