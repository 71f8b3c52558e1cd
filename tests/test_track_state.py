"""Tracking-state snapshots survive JSON bit for bit (a resume must detect as the run that stopped)."""

from __future__ import annotations

import json

import numpy as np

from mvhmr_logs.track.state import array_from_json, array_to_json


def test_arrays_round_trip_through_json_with_dtype_shape_and_nan() -> None:
    rng = np.random.default_rng(0)
    for values in (
        rng.normal(size=(33, 3)).astype(np.float32),
        rng.normal(size=(4, 2, 3)),
        np.array([[1.0, np.nan, -0.0], [np.nan, 2.5e-300, 7.0]]),
        np.arange(6, dtype=np.int32).reshape(2, 3),
    ):
        back = array_from_json(json.loads(json.dumps(array_to_json(values))))
        assert back.dtype == values.dtype and back.shape == values.shape
        assert back.tobytes() == values.tobytes()  # NaN payloads and -0.0 included
