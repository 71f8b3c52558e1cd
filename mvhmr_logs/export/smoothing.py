"""Zero-lag low-pass filtering of body tracks over time (``mvhmr-logs smooth``).

What the field does to markerless 3D tracks before analysis (Pose2Sim filters its
triangulated keypoints with a 4th-order zero-lag Butterworth at 6 Hz by default):
``scipy.signal.butter`` + ``sosfiltfilt`` (forward and backward, so no lag), per
person, over each *run* of frame sets without a gap (a gap: more than
``GAP_FACTOR`` median frame intervals between consecutive ``timestamp_ns``)
and in one frame of reference (a calibration-free run's reference camera may
change), sampled at that run's median frame rate. Filtered, per element:

- ``transl`` (m), ``shape`` and ``joints3d`` (m, in the row's frame of reference);
- ``global_orient`` and ``body_pose``: their rotation matrices, then projected back
  onto SO(3) (SVD) and written as axis-angle. Filtering matrices element-wise is
  sound for rotations that turn little between frames, which a cut-off well
  below the frame rate presumes.

``joints3d`` are filtered as points, not re-posed from the filtered parameters
(that would need the run's body model and landmark definitions); for motion the
filter passes, the two agree closely. Unchanged: ids, times, ``views``,
``reprojection_error_px`` and ``loss_final`` (figures of the per-frame fit), and
every row. A run no longer than the filter's padding (``3 * (2 * sections + 1)``
frame sets, ``sections = ceil(order / 2)``, scipy's own default) is left as it
is and counted. The whole
table is read into memory (about 2.5 kB per row: 0.5 GB per hour of 60 fps).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from scipy.signal import butter, sosfiltfilt

from mvhmr_logs.errors import ConfigError, InputError, writing_to
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat, project_to_rotmat, rotmat_to_axis_angle

GAP_FACTOR = 1.5
POINT_COLUMNS = ("transl", "shape", "joints3d")
ROTATION_COLUMNS = ("global_orient", "body_pose")


@dataclass(frozen=True)
class SmoothingReport:
    """What ``smooth_tracks`` did: runs filtered and left alone (too short), rows, the filter."""

    cutoff_hz: float
    order: int
    rows: int
    runs_filtered: int
    runs_too_short: int

    def to_json(self) -> dict:
        return {
            "filter": "butterworth zero-lag (scipy sosfiltfilt)",
            "cutoff_hz": self.cutoff_hz,
            "order": self.order,
            "runs_filtered": self.runs_filtered,
            "runs_too_short": self.runs_too_short,
        }


def runs_without_gaps(timestamps_ns: np.ndarray, references: np.ndarray | None = None) -> list[np.ndarray]:
    """Split sorted frame-set times into runs of consecutive frame sets (index arrays into them),
    also where ``references`` (each row's frame of reference) changes."""
    if len(timestamps_ns) == 0:
        return []
    dt = np.diff(timestamps_ns.astype(np.int64))
    if len(dt) == 0:
        return [np.arange(1)]
    cut = dt > GAP_FACTOR * np.median(dt)
    if references is not None:
        cut |= references[1:] != references[:-1]
    return np.split(np.arange(len(timestamps_ns)), np.nonzero(cut)[0] + 1)


def _filter_rotations(axis_angle: np.ndarray, sos: np.ndarray, pad: int) -> np.ndarray:
    """``[T, 3k]`` axis-angle → the same, their matrices filtered over T and projected onto SO(3)."""
    T = axis_angle.shape[0]
    R = axis_angle_to_rotmat(torch.as_tensor(axis_angle.reshape(T, -1, 3)))
    filtered = sosfiltfilt(sos, R.numpy().reshape(T, -1), axis=0, padlen=pad).reshape(R.shape)
    R = project_to_rotmat(torch.as_tensor(np.ascontiguousarray(filtered)))
    return rotmat_to_axis_angle(R).numpy().reshape(T, -1)


def smooth_tracks(
    table: pa.Table, cutoff_hz: float = 6.0, order: int = 4
) -> tuple[pa.Table, SmoothingReport]:
    """``table`` (tracks.parquet's schema) with its poses, translations, shapes and joints low-passed.

    ``cutoff_hz``: the filter's -3 dB frequency, Hz (below half of each run's frame rate);
    ``order``: the Butterworth order of one pass (the zero-lag filter applies it twice).
    """
    if not math.isfinite(cutoff_hz) or cutoff_hz <= 0:
        raise ConfigError(f"--cutoff-hz must be a finite number > 0, got {cutoff_hz}")
    if order < 1:
        raise ConfigError(f"--order must be >= 1, got {order}")
    pad = 3 * (2 * ((order + 1) // 2) + 1)
    # read once; runs are disjoint, so a run's rows still hold their unfiltered values when it comes
    columns = {name: table.column(name).to_pylist() for name in POINT_COLUMNS + ROTATION_COLUMNS}
    persons = np.asarray(table.column("person_id").to_pylist())
    stamps = np.asarray(table.column("timestamp_ns").to_pylist(), dtype=np.int64)
    references = np.asarray(table.column("frame_of_reference").to_pylist())
    filtered, short = 0, 0
    for person in np.unique(persons):
        rows = np.nonzero(persons == person)[0]
        rows = rows[np.argsort(stamps[rows], kind="stable")]
        same = np.flatnonzero(np.diff(stamps[rows]) == 0)
        if same.size:
            raise InputError(f"person {int(person)} has {same.size + 1} or more rows sharing timestamp "
                             f"{int(stamps[rows][same[0]])} ns (a tracks table has one row per frame set "
                             "and person)")
        for run in runs_without_gaps(stamps[rows], references[rows]):
            idx = rows[run]
            if len(idx) <= pad:
                short += 1
                continue
            rate_hz = 1e9 / float(np.median(np.diff(stamps[idx])))
            if cutoff_hz >= rate_hz / 2:
                raise ConfigError(
                    f"--cutoff-hz {cutoff_hz:g} is not below half the frame rate ({rate_hz:.1f} fps) "
                    f"of person {int(person)}'s frame sets"
                )
            sos = butter(order, cutoff_hz, fs=rate_hz, output="sos")
            for name in POINT_COLUMNS:
                values = np.asarray([columns[name][r] for r in idx], dtype=np.float64)
                out = sosfiltfilt(sos, values.reshape(len(idx), -1), axis=0, padlen=pad)
                out = out.reshape(values.shape)
                for i, row in enumerate(idx):
                    columns[name][row] = out[i].tolist()
            for name in ROTATION_COLUMNS:
                values = np.asarray([columns[name][r] for r in idx], dtype=np.float64)
                out = _filter_rotations(values, sos, pad)
                for i, row in enumerate(idx):
                    columns[name][row] = out[i].tolist()
            filtered += 1
    report = SmoothingReport(float(cutoff_hz), int(order), table.num_rows, filtered, short)
    for name, values in columns.items():
        i = table.schema.get_field_index(name)
        table = table.set_column(i, table.schema.field(i), pa.array(values, type=table.schema.field(i).type))
    metadata = dict(table.schema.metadata or {})
    config = json.loads(metadata.get(b"config", b"{}"))
    config["smoothing"] = report.to_json()
    metadata[b"config"] = json.dumps(config).encode()
    return table.replace_schema_metadata(metadata), report


def smooth_tracks_file(
    path: Path, out: Path | None = None, cutoff_hz: float = 6.0, order: int = 4
) -> tuple[Path, SmoothingReport]:
    """Read ``path`` (a tracks.parquet), write the smoothed table to ``out`` (default
    ``<stem>.smoothed.parquet`` beside it, atomically) and say what was done."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such tracks file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as error:
        raise InputError(f"{path}: not a readable Parquet file ({error})") from error
    missing = [
        c
        for c in ("person_id", "timestamp_ns", *POINT_COLUMNS, *ROTATION_COLUMNS)
        if c not in table.schema.names
    ]
    if missing:
        raise InputError(f"{path}: not a tracks.parquet (no column {', '.join(missing)})")
    out = Path(out) if out is not None else path.with_name(path.stem + ".smoothed.parquet")
    if out.is_dir():
        raise ConfigError(f"-o {out} is a folder; name the smoothed file (e.g. {out / path.name})")
    try:
        smoothed, report = smooth_tracks(table, cutoff_hz, order)
    except InputError as error:
        raise InputError(f"{path}: {error}") from None
    tmp = out.with_name(out.name + ".tmp")
    try:
        with writing_to(tmp):
            pq.write_table(smoothed, tmp)
            tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out, report
