"""Person ids across tracking segments: one id per person in a several-people run whose frame sets
were tracked by more than one tracker (``--workers N`` with ``--max-people`` > 1).

A *segment* is a run of consecutive chunks that one people tracker (track/people.py) followed
frame set by frame set; its ids are its own. The run's first segment keeps its ids, so a run tracked
in one piece (one process, resumes included: they carry the tracker over) is left as it is. Every
later segment's people are matched to the people seen before it, as the tracker itself would
have done: a person whose first row in the segment comes at most ``max_gap_frames`` frame sets after
someone's last row before the segment, with their mean COCO-joint distance within
``gate_m + speed_m_s * dt`` (metres; ``dt`` the seconds between the two rows), takes that person's
id (the pairs of least total distance, ``scipy.optimize.linear_sum_assignment``); everyone else
gets the next unused id. Only each person's first and last row per chunk is needed, and each
chunk's record carries them (``person_ends``), so matching reads no rows.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvhmr_logs.track.selection import SelectionConfig
from mvhmr_logs.types import BodyTrackRow

SEGMENT_KEY = "people_segment"  # a chunk record's tracking segment: {"start": frame, "first": bool}
ENDS_KEY = "people_ends"  # a chunk record's first and last row per person (person_ends)
COCO = 17
MAX_GAP_FRAMES = SelectionConfig().max_lost_frames  # as the tracker: a person unseen longer is someone new
GATE_M = 0.3  # mean COCO-joint distance (m) within which two rows may be one person ...
SPEED_M_S = 2.0  # ... widened by this walking speed times the seconds between them

End = tuple[int, int, np.ndarray]  # (frame_index, timestamp_ns, COCO joints (17, 3) metres)


def person_ends(rows: Iterable[BodyTrackRow]) -> dict[str, dict[str, list]]:
    """Each person's first and last row of a chunk, JSON-ready for its record: person id (as a
    string) → ``{"first": [frame, timestamp_ns, *joints], "last": [...]}``, joints in mm."""
    out: dict[str, dict[str, list]] = {}
    for row in sorted(rows, key=lambda r: r.frame_index):
        joints = np.round(np.asarray(row.joints3d, dtype=np.float64)[:COCO] * 1000.0).astype(int)
        end = [int(row.frame_index), int(row.timestamp_ns), *joints.reshape(-1).tolist()]
        person = out.setdefault(str(int(row.person_id)), {"first": end})
        person["last"] = end
    return out


def segment_start(info: Mapping[str, Any]) -> int | None:
    """The first frame of the tracking segment a chunk record's ``info`` belongs to (None: none)."""
    segment = info.get(SEGMENT_KEY)
    return None if segment is None else int(segment["start"])


def _end(raw: Sequence[Any]) -> End:
    return int(raw[0]), int(raw[1]), np.asarray(raw[2:], dtype=np.float64).reshape(COCO, 3) / 1000.0


def stitch_person_ids(
    infos: Iterable[Mapping[str, Any]],
    max_gap_frames: int = MAX_GAP_FRAMES,
    gate_m: float = GATE_M,
    speed_m_s: float = SPEED_M_S,
) -> dict[int, dict[int, int]]:
    """Segment start → (its person id → the run's person id), from the chunk records' ``info``s.

    Records without a segment (single-person runs, or runs from before segments) are left out.
    A segment marked ``first`` keeps its ids; where none is (its chunks are not finished yet),
    every segment is matched as a later one, from id 0.
    """
    first: dict[int, dict[int, End]] = {}  # segment → person → first row
    last: dict[int, dict[int, End]] = {}
    is_first: dict[int, bool] = {}
    for info in infos:
        segment = info.get(SEGMENT_KEY)
        if segment is None:
            continue
        start = int(segment["start"])
        is_first[start] = is_first.get(start, False) or bool(segment["first"])
        seg_first, seg_last = first.setdefault(start, {}), last.setdefault(start, {})
        for key, ends in info.get(ENDS_KEY, {}).items():
            pid, earliest, latest = int(key), _end(ends["first"]), _end(ends["last"])
            if pid not in seg_first or earliest[0] < seg_first[pid][0]:
                seg_first[pid] = earliest
            if pid not in seg_last or latest[0] > seg_last[pid][0]:
                seg_last[pid] = latest
    mapping: dict[int, dict[int, int]] = {}
    seen: dict[int, End] = {}  # run id → their last row so far
    for start in sorted(is_first):
        local_first, local_last = first.get(start, {}), last.get(start, {})
        if is_first[start]:
            ids = {pid: pid for pid in local_first}
        else:
            before = {g: e for g, e in seen.items() if e[0] < start}
            ids = _match(local_first, before, max_gap_frames, gate_m, speed_m_s)
            for pid in sorted(local_first):
                if pid not in ids:
                    ids[pid] = max([-1, *seen, *ids.values()]) + 1
        mapping[start] = ids
        for pid, run_id in ids.items():
            if run_id not in seen or local_last[pid][0] > seen[run_id][0]:
                seen[run_id] = local_last[pid]
    return mapping


def _match(
    newcomers: Mapping[int, End],
    before: Mapping[int, End],
    max_gap_frames: int,
    gate_m: float,
    speed_m_s: float,
) -> dict[int, int]:
    """Segment id → run id for the segment's people that continue someone seen ``before`` it."""
    if not newcomers or not before:
        return {}
    local, earlier = sorted(newcomers), sorted(before)
    cost = np.full((len(local), len(earlier)), np.inf)
    for i, pid in enumerate(local):
        frame, stamp, joints = newcomers[pid]
        for j, gid in enumerate(earlier):
            g_frame, g_stamp, g_joints = before[gid]
            if not 0 < frame - g_frame <= max_gap_frames:
                continue
            gaps = np.linalg.norm(joints - g_joints, axis=1)
            seen = np.isfinite(gaps)
            distance = float(gaps[seen].mean()) if seen.any() else np.inf
            if distance <= gate_m + speed_m_s * abs(stamp - g_stamp) * 1e-9:
                cost[i, j] = distance
    finite = np.isfinite(cost)
    if not finite.any():
        return {}
    rows, cols = linear_sum_assignment(np.where(finite, cost, 1e9))
    return {local[i]: earlier[j] for i, j in zip(rows, cols, strict=True) if finite[i, j]}
