"""Left and right in a keypoint layout, by the keypoints' names: the mirror permutation, its
arms-only and legs-only parts, and the facing direction of a 3D body.

Detectors (BlazePose's mirrored twin) and the trackers (swap fixing) both use these, so they live
with the layouts, below both rooms.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from mvhmr_logs.types import PersonDetection

_MIRROR_PATTERNS = (
    (re.compile(r"left"), "right"), (re.compile(r"right"), "left"),
    (re.compile(r"Left"), "Right"), (re.compile(r"Right"), "Left"),
    (re.compile(r"^L_"), "R_"), (re.compile(r"^R_"), "L_"),
    (re.compile(r"^l_"), "r_"), (re.compile(r"^r_"), "l_"),
    (re.compile(r"^l(?=[a-z])"), "r"), (re.compile(r"^r(?=[a-z])"), "l"),
)


def flip_permutation(names: Sequence[str]) -> np.ndarray:
    """Index array mapping each keypoint to its left/right mirror (itself when unpaired).

    Understands ``left_x``/``right_x``, ``L_x``/``R_x``, ``l_x``/``r_x`` and
    ``lx``/``rx`` spellings; a name counts as paired only when its mirror is
    in ``names``.
    """
    return _flip(tuple(names)).copy()


@functools.lru_cache(maxsize=32)
def _flip(names: tuple[str, ...]) -> np.ndarray:
    index = {n: i for i, n in enumerate(names)}
    out = np.arange(len(names))
    for i, name in enumerate(names):
        for pattern, repl in _MIRROR_PATTERNS:
            if pattern.search(name):
                mirror = pattern.sub(repl, name, count=1)
                if mirror in index and mirror != name:
                    out[i] = index[mirror]
                    break
    if not np.array_equal(out[out], np.arange(len(names))):
        raise ValueError("left/right pairing of the keypoint names is not an involution")
    return out


def swapped(person: PersonDetection, names: Sequence[str]) -> PersonDetection:
    """``person`` with left and right exchanged.

    The 2D labels swap; the world landmarks (a mirrored body facing the wrong
    way) are reflected through the body's frontal plane, then relabelled, so
    that they face the other way with the same silhouette.
    """
    flip = flip_permutation(names)
    world = person.world_landmarks_m
    if world is not None:
        f = facing_direction(world, names)
        if f is not None:
            world = world - 2.0 * np.outer(world @ f, f)
        world = world[flip]
    return replace(person, keypoints=person.keypoints[flip], world_landmarks_m=world)


_PART_PATTERNS = {
    "arms": re.compile(r"shoulder|elbow|wrist|pinky|(?<!foot_)index|thumb|hand|finger", re.IGNORECASE),
    "legs": re.compile(r"hip|knee|ankle|heel|foot|toe|calc|meta|ASIS|PSIS", re.IGNORECASE),
}


def part_flips(names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per body part (``arms``, ``legs``), the permutation mirroring only that part's pairs."""
    flip = flip_permutation(names)
    out = {}
    for part, pattern in _PART_PATTERNS.items():
        perm = np.arange(len(names))
        for i, j in enumerate(flip):
            if j != i and pattern.search(names[i]) and pattern.search(names[int(j)]):
                perm[i] = j
        if (perm != np.arange(len(names))).any():
            out[part] = perm
    return out


def _side(name: str) -> str | None:
    """'L' or 'R' when ``name`` is a left or right keypoint by its spelling."""
    if re.search(r"left|Left|^L_|^l_|^l(?=[a-z])", name):
        return "L"
    if re.search(r"right|Right|^R_|^r_|^r(?=[a-z])", name):
        return "R"
    return None


def left_right_pairs(names: Sequence[str]) -> list[tuple[int, int]]:
    """(left index, right index) of every mirrored pair, in the order of the left names."""
    flip = flip_permutation(names)
    return [(i, int(flip[i])) for i, n in enumerate(names) if flip[i] != i and _side(n) == "L"]


def facing_direction(world_m: np.ndarray, names: Sequence[str]) -> np.ndarray | None:
    """Unit facing direction ``up × right`` of 3D landmarks (K, 3) in a right-handed frame, or None.

    ``up`` = shoulder centre − hip centre and ``right`` = the left→right
    shoulder and hip vectors summed, when the layout names them; otherwise
    the first half of the pairs (head end, by listing order) against the
    second half.
    """
    pairs = left_right_pairs(names)
    if len(pairs) < 2:
        return None
    torso = [pq for pq in pairs if re.search(r"shoulder|hip", names[pq[0]], re.IGNORECASE)
             and not re.search(r"ASIS|PSIS", names[pq[0]])]
    shoulders = [pq for pq in torso if "houlder" in names[pq[0]]]
    hips = [pq for pq in torso if re.search(r"hip", names[pq[0]], re.IGNORECASE)]
    if shoulders and hips:
        top, bottom, used = shoulders[:1], hips[:1], shoulders[:1] + hips[:1]
    else:
        half = len(pairs) // 2
        top, bottom, used = pairs[:half], pairs[half:], pairs

    def centre(group: list[tuple[int, int]]) -> np.ndarray:
        return np.mean([(world_m[i] + world_m[j]) / 2 for i, j in group], axis=0)

    up = centre(top) - centre(bottom)
    right = np.sum([world_m[j] - world_m[i] for i, j in used], axis=0)
    f = np.cross(up, right)
    norm = float(np.linalg.norm(f))
    return f / norm if np.isfinite(norm) and norm > 1e-9 else None
