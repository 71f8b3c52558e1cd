"""JSON-ready snapshots of the detect room's tracking state, for a resume to go on exactly.

A resumed run restores the detector's tracked crops and the subject selector's
memory from the last finished chunk's record, so the frame sets after it are
detected and selected as in an uninterrupted run. Arrays keep their dtype
(float32 values are exact as JSON numbers) and NaN travels as null.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def array_to_json(values: np.ndarray) -> dict[str, Any]:
    """``values`` as ``{"dtype", "shape", "data"}`` (flat list, null where NaN)."""
    a = np.asarray(values)
    data = [None if x != x else x for x in a.reshape(-1).tolist()]  # x != x: NaN
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": data}


def array_from_json(snapshot: Mapping[str, Any]) -> np.ndarray:
    """The array ``array_to_json`` wrote, bit for bit."""
    data = [np.nan if x is None else x for x in snapshot["data"]]
    return np.array(data, dtype=np.dtype(snapshot["dtype"])).reshape(snapshot["shape"])
