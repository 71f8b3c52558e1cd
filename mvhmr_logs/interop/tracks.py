"""A finished (or interrupted) run's ``tracks.parquet``, read for export: per person, in time order.

Read-only: nothing here fits anything; the body model is only used to pose the stored
parameters again (the mesh, the skeleton's rest offsets). Every spatial value stays in the
table's frame of reference until a format converts it (``up_axis`` / ``to_y_up``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mvhmr_logs.errors import InputError

REQUIRED_COLUMNS = (
    "frame_index",
    "timestamp_ns",
    "person_id",
    "body_model",
    "frame_of_reference",
    "global_orient",
    "body_pose",
    "shape",
    "transl",
    "joints3d",
)
GAP_FACTOR = 1.5  # an interval longer than this many median intervals is a gap (as ``smooth`` says)


@dataclass(frozen=True)
class PersonTrack:
    """One person's rows in time order, float64.

    ``timestamp_ns`` [N]; ``global_orient`` [N, 3] and ``body_pose`` [N, J, 3] axis-angle rad
    (body → frame of reference, local per joint); ``shape`` [N, S]; ``transl`` [N, 3] m;
    ``joints3d`` [N, K, 3] m (``joint_names``); ``filled`` [N] True for rows made by
    ``fill_gaps`` (interpolated, not fitted).
    """

    person_id: int
    body_model: str
    frame_of_reference: str
    frame_index: np.ndarray
    timestamp_ns: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    shape: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    filled: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.timestamp_ns.shape[0])

    def frame_interval_ns(self) -> int:
        """The median interval between consecutive rows (1/60 s when there is one row)."""
        if self.num_frames < 2:
            return int(round(1e9 / 60))
        return int(np.median(np.diff(self.timestamp_ns)))

    def rate_hz(self) -> float:
        return 1e9 / self.frame_interval_ns()

    def times_s(self) -> np.ndarray:
        """Seconds from this person's first row."""
        return (self.timestamp_ns - self.timestamp_ns[0]) / 1e9


@dataclass(frozen=True)
class RunTracks:
    """A run's tracks: ``people`` in person-id order, the table's names and config, where it came from."""

    path: Path
    people: tuple[PersonTrack, ...]
    joint_names: tuple[str, ...]
    body_pose_joint_names: tuple[str, ...]
    shape_names: tuple[str, ...]
    config: dict[str, Any]
    source: dict[str, Any]

    @property
    def body_model(self) -> str:
        return self.people[0].body_model


def tracks_path(run_dir: str | Path, smoothed: bool = False) -> Path:
    """``RUN_DIR/tracks.parquet`` (or ``tracks.smoothed.parquet``); ``run_dir`` may be the file itself."""
    run_dir = Path(run_dir)
    if run_dir.is_file():
        return run_dir
    name = "tracks.smoothed.parquet" if smoothed else "tracks.parquet"
    return run_dir / name


def read_table(path: Path) -> pa.Table:
    """The table at ``path``; an ``InputError`` (one line) if it is missing, not Parquet or not ours."""
    if not path.is_file():
        raise InputError(f"{path}: no such tracks file (is it a run folder of mvhmr-logs process?)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as error:
        raise InputError(f"{path}: not a readable Parquet file ({str(error).splitlines()[0]})") from error
    missing = [c for c in REQUIRED_COLUMNS if c not in table.schema.names]
    if missing:
        raise InputError(f"{path}: not a tracks.parquet of mvhmr-logs (no column {', '.join(missing)})")
    if table.num_rows == 0:
        raise InputError(f"{path}: no rows to export (the run tracked nobody, or no chunk finished yet)")
    return table


def _meta(table: pa.Table, key: str, default: Any) -> Any:
    raw = (table.schema.metadata or {}).get(key.encode())
    return default if raw is None else json.loads(raw)


def load_run(run_dir: str | Path, person: int | None = None, smoothed: bool = False) -> RunTracks:
    """Read a run's tracks (``smoothed``: ``tracks.smoothed.parquet``, which ``mvhmr-logs smooth``
    writes), keep ``person`` only when given."""
    path = tracks_path(run_dir, smoothed)
    if smoothed and not path.is_file():
        raise InputError(f"{path}: no smoothed tracks; run `mvhmr-logs smooth {tracks_path(run_dir)}` first")
    table = read_table(path)
    joint_names = tuple(_meta(table, "joint_names", ()))
    cols = {name: table.column(name).to_pylist() for name in REQUIRED_COLUMNS}
    persons = np.asarray(cols["person_id"], dtype=np.int64)
    wanted = sorted(set(persons.tolist())) if person is None else [int(person)]
    if person is not None and person not in set(persons.tolist()):
        raise InputError(f"{path}: no person {person}; the run has {sorted(set(persons.tolist()))}")
    people = []
    for pid in wanted:
        idx = np.nonzero(persons == pid)[0]
        idx = idx[np.argsort(np.asarray(cols["timestamp_ns"], dtype=np.int64)[idx], kind="stable")]
        refs = {cols["frame_of_reference"][i] for i in idx}
        models = {cols["body_model"][i] for i in idx}
        if len(models) > 1:
            raise InputError(f"{path}: person {pid} mixes body models {sorted(models)}")
        if len(refs) > 1:
            raise InputError(
                f"{path}: person {pid}'s rows are in several frames of reference ({sorted(refs)}); "
                "export needs one (a calibrated run's world)"
            )

        def arr(name: str, index: np.ndarray = idx) -> np.ndarray:
            return np.asarray([cols[name][i] for i in index], dtype=np.float64)

        joints = arr("joints3d")
        if joint_names and joints.shape[1] != len(joint_names):
            raise InputError(
                f"{path}: joints3d holds {joints.shape[1]} points, joint_names {len(joint_names)}"
            )
        people.append(
            PersonTrack(
                person_id=int(pid),
                body_model=models.pop(),
                frame_of_reference=refs.pop(),
                frame_index=np.asarray([cols["frame_index"][i] for i in idx], dtype=np.int64),
                timestamp_ns=np.asarray([cols["timestamp_ns"][i] for i in idx], dtype=np.int64),
                global_orient=arr("global_orient"),
                body_pose=arr("body_pose").reshape(len(idx), -1, 3),
                shape=arr("shape"),
                transl=arr("transl"),
                joints3d=joints,
                filled=np.zeros(len(idx), dtype=bool),
            )
        )
    if len({p.body_model for p in people}) > 1:
        raise InputError(f"{path}: the people use different body models")
    return RunTracks(
        path=path,
        people=tuple(people),
        joint_names=joint_names,
        body_pose_joint_names=tuple(_meta(table, "body_pose_joint_names", ())),
        shape_names=tuple(_meta(table, "shape_names", ())),
        config=_meta(table, "config", {}),
        source=_meta(table, "source", {}),
    )


# -------------------------------------------------------------------------------- gaps


@dataclass(frozen=True)
class GapReport:
    """What ``fill_gaps`` did for one person: gaps found and rows interpolated into them."""

    person_id: int
    gaps: int
    filled_rows: int

    def summary(self) -> str:
        if not self.gaps:
            return f"person {self.person_id}: no gaps"
        return (
            f"person {self.person_id}: {self.gaps} gap(s) filled with {self.filled_rows} interpolated "
            "frame(s)"
        )


def _slerp_axis_angle(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per-joint slerp between axis-angle ``a`` and ``b`` [..., 3] at weights ``w`` [T] → [T, ..., 3]."""
    from scipy.spatial.transform import Rotation

    ra, rb = Rotation.from_rotvec(a.reshape(-1, 3)), Rotation.from_rotvec(b.reshape(-1, 3))
    delta = (ra.inv() * rb).as_rotvec()  # [M, 3]
    out = [(ra * Rotation.from_rotvec(delta * t)).as_rotvec().reshape(a.shape) for t in w]
    return np.stack(out)


def fill_gaps(track: PersonTrack) -> tuple[PersonTrack, GapReport]:
    """``track`` on a uniform time grid of its median interval: where consecutive rows are more than
    ``GAP_FACTOR`` intervals apart, rows are interpolated (rotations slerped per joint, the rest
    linearly), flagged in ``filled``, with frame indices and times stepped evenly between."""
    dt = track.frame_interval_ns()
    if track.num_frames < 2:
        return track, GapReport(track.person_id, 0, 0)
    steps = np.diff(track.timestamp_ns)
    gaps = np.nonzero(steps > GAP_FACTOR * dt)[0]
    if len(gaps) == 0:
        return track, GapReport(track.person_id, 0, 0)
    pieces: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "frame_index",
            "timestamp_ns",
            "global_orient",
            "body_pose",
            "shape",
            "transl",
            "joints3d",
            "filled",
        )
    }
    start = 0
    filled = 0
    for g in list(gaps) + [track.num_frames - 1]:
        for k in pieces:
            pieces[k].append(getattr(track, k)[start : g + 1])
        start = g + 1
        if g == track.num_frames - 1:
            break
        n_new = int(round(steps[g] / dt)) - 1
        if n_new < 1:
            continue
        w = np.arange(1, n_new + 1) / (n_new + 1)
        a, b = g, g + 1
        lerp = {
            k: getattr(track, k)[a]
            + w.reshape(-1, *([1] * getattr(track, k)[a].ndim))
            * (getattr(track, k)[b] - getattr(track, k)[a])
            for k in ("shape", "transl", "joints3d")
        }
        pieces["shape"].append(lerp["shape"])
        pieces["transl"].append(lerp["transl"])
        pieces["joints3d"].append(lerp["joints3d"])
        pieces["global_orient"].append(_slerp_axis_angle(track.global_orient[a], track.global_orient[b], w))
        pieces["body_pose"].append(_slerp_axis_angle(track.body_pose[a], track.body_pose[b], w))
        pieces["timestamp_ns"].append(np.round(track.timestamp_ns[a] + w * steps[g]).astype(np.int64))
        fi = track.frame_index[a] + w * (track.frame_index[b] - track.frame_index[a])
        pieces["frame_index"].append(np.round(fi).astype(np.int64))
        pieces["filled"].append(np.ones(n_new, dtype=bool))
        filled += n_new
    # the pieces were appended row block, gap block, row block...: already in time order
    merged = {k: np.concatenate(v) for k, v in pieces.items()}
    return replace(track, **merged), GapReport(track.person_id, len(gaps), filled)


# -------------------------------------------------------------------------------- axes

_AXES = {"x": 0, "y": 1, "z": 2}


def up_axis(run: RunTracks) -> str:
    """The frame-of-reference axis nearest the bodies' up (``"+z"``, ``"-y"``, ...): the median
    direction from the mid-hip to the mid-shoulder over every row (the COCO joints)."""
    names = run.joint_names
    need = ("left_hip", "right_hip", "left_shoulder", "right_shoulder")
    if not all(n in names for n in need):
        return "+z"
    lh, rh, ls, rs = (names.index(n) for n in need)
    ups = []
    for p in run.people:
        j = p.joints3d
        ups.append((j[:, ls] + j[:, rs] - j[:, lh] - j[:, rh]) / 2)
    up = np.median(np.concatenate(ups), axis=0)
    k = int(np.argmax(np.abs(up)))
    return ("+" if up[k] >= 0 else "-") + "xyz"[k]


def parse_up(up: str) -> tuple[int, float]:
    up = up.strip().lower()
    sign = -1.0 if up.startswith("-") else 1.0
    axis = up.lstrip("+-")
    if axis not in _AXES:
        raise InputError(f"--up {up!r}: expected one of +x, -x, +y, -y, +z, -z or auto")
    return _AXES[axis], sign


def to_y_up(up: str) -> np.ndarray:
    """The rotation ``A`` [3, 3] taking frame-of-reference vectors to a Y-up frame: ``Y = up``, and
    for a z-up world Pose2Sim's own axes (``X = y``, ``Y = z``, ``Z = x``), so the files compare
    with Pose2Sim's ``.trc`` of the same lab."""
    k, s = parse_up(up)
    e = np.eye(3)
    x_row = s * e[(k + 2) % 3]
    y_row = s * e[k]
    return np.stack([x_row, y_row, np.cross(x_row, y_row)])


def to_z_up(up: str) -> np.ndarray:
    """The rotation [3, 3] taking frame-of-reference vectors to a Z-up frame (identity for ``+z``)."""
    k, s = parse_up(up)
    e = np.eye(3)
    z_row = s * e[k]
    x_row = s * e[(k + 1) % 3]
    return np.stack([x_row, np.cross(z_row, x_row), z_row])
