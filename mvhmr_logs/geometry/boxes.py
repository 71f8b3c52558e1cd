"""Axis-aligned image boxes (x0, y0, x1, y1, pixels): their overlap."""

from __future__ import annotations

import numpy as np


def intersection_area(a: np.ndarray, b: np.ndarray) -> float:
    """The area (px²) two boxes share; 0 where they do not meet."""
    lo = np.maximum(a[:2], b[:2])
    hi = np.minimum(a[2:4], b[2:4])
    return float(np.prod(np.clip(hi - lo, 0, None)))


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boxes (0 for empty ones)."""
    inter = intersection_area(a, b)
    union = float(np.prod(a[2:4] - a[:2]) + np.prod(b[2:4] - b[:2])) - inter
    return inter / union if union > 0 else 0.0


def covered_share(box: np.ndarray, other: np.ndarray) -> float:
    """The share of ``box``'s area that ``other`` covers (1 for an empty ``box``)."""
    area = float(np.prod(box[2:4] - box[:2]))
    return intersection_area(box, other) / area if area > 0 else 1.0
