"""How run.rrd looks: the skeleton's edges, each person's colours, the loss terms' colours and the
size of ``--rrd-images thumb``'s thumbnails."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

THUMB_MAX_SIDE = 320

COCO_EDGES = (
    ("left_ankle", "left_knee"),
    ("left_knee", "left_hip"),
    ("right_ankle", "right_knee"),
    ("right_knee", "right_hip"),
    ("left_hip", "right_hip"),
    ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"),
    ("left_shoulder", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("nose", "left_eye"),
    ("nose", "right_eye"),
    ("left_eye", "left_ear"),
    ("right_eye", "right_ear"),
)
DETECTED_COLOR = (255, 200, 0)
FITTED_COLOR = (0, 200, 255)
BODY_COLOR = (120, 180, 255)
# the 3D body of person id k > 0 (mesh, joints, skeleton), k - 1 modulo the list: tells people apart in 3D
OTHER_PEOPLE_COLORS = ((255, 140, 90), (140, 220, 120), (220, 130, 230), (250, 210, 90), (120, 220, 220))


def layout_edges(
    names: Sequence[str], edges: Sequence[tuple[str, str]] = COCO_EDGES
) -> list[tuple[int, int]]:
    """The index pairs of ``edges`` among the points ``names`` (a layout's own order), each name at its
    first position: a list that names a point twice (TTA's ``joints3d``: COCO's ``left_hip`` keypoint,
    then SMPL's ``left_hip`` joint) draws the first one, and no edge points past the layout's end."""
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        index.setdefault(name, i)
    return [(index[a], index[b]) for a, b in edges if a in index and b in index]


def tint(color: tuple[int, int, int], amount: float = 0.5) -> tuple[int, int, int]:
    """``color`` moved ``amount`` towards white (a person's detected keypoints: lighter than the fit)."""
    return tuple(int(round(c + (255 - c) * amount)) for c in color)  # type: ignore[return-value]


def person_colors(person_id: int) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """(mesh colour, joints and skeleton colour) of ``person_id``'s 3D body, RGB 0-255."""
    if person_id == 0:
        return BODY_COLOR, FITTED_COLOR
    color = OTHER_PEOPLE_COLORS[(person_id - 1) % len(OTHER_PEOPLE_COLORS)]
    return color, color


TERM_COLORS = (
    (230, 90, 90), (90, 170, 250), (120, 220, 120), (250, 200, 80), (200, 120, 240), (80, 220, 210),
    (250, 140, 60), (160, 160, 250), (240, 120, 180), (170, 210, 90), (110, 140, 200), (220, 180, 140),
)


def term_color(term: str) -> tuple[int, int, int]:
    """A loss term's colour in the per-frame plot: ``total`` white, the others by the term's name (the
    same in every frame set and run)."""
    if term == "total":
        return (255, 255, 255)
    return TERM_COLORS[sum(map(ord, term)) % len(TERM_COLORS)]


def thumb_scale(width: int, height: int) -> float:
    """Pixel scale of ``--rrd-images thumb`` for an image of that size: longest side ``THUMB_MAX_SIDE``."""
    return min(1.0, THUMB_MAX_SIDE / max(width, height))


def thumbnail(image: np.ndarray) -> np.ndarray:
    """``image`` (H, W, 3) as ``--rrd-images thumb`` logs it (``thumb_scale``, ``cv2.INTER_AREA``), or
    as is when it is no larger (so a thumbnail maps to itself)."""
    scale = thumb_scale(image.shape[1], image.shape[0])
    if scale >= 1.0:
        return image
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)
