"""Read ``.trc`` marker trajectories (the OpenSim format that Pose2Sim and most mocap tools write).

A ``.trc`` file is tab-separated text: a ``PathFileType`` line, a line of header keys
(``DataRate``, ``NumFrames``, ``NumMarkers``, ``Units``, ...) and one of their values, a line
``Frame#  Time  name1    name2 ...`` (each marker name followed by two empty cells), a line
``X1 Y1 Z1 X2 ...``, then one row per frame. Missing coordinates are empty cells, read as NaN.
Hand-written because it is this short: the packages that read it (opensim, pose2sim,
kineticstoolkit) each bring a large stack for a 40-line parse.

Pose2Sim writes its ``.trc`` files Y-up: ``X_trc = y_world``, ``Y_trc = z_world``,
``Z_trc = x_world`` for a Z-up world frame (``pose2sim_to_world`` undoes it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvhmr_logs.errors import InputError

UNITS_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}


@dataclass(frozen=True)
class MarkerTrajectories:
    """Markers over time, as a ``.trc`` file holds them.

    ``names`` [M]; ``frame_numbers`` [T] (the file's ``Frame#``, usually 1-based); ``times_s`` [T];
    ``positions_m`` [T, M, 3] in metres on the file's own axes (NaN where missing); ``rate_hz``
    the file's ``DataRate``.
    """

    names: tuple[str, ...]
    frame_numbers: np.ndarray
    times_s: np.ndarray
    positions_m: np.ndarray
    rate_hz: float

    def marker(self, name: str) -> np.ndarray:
        """``[T, 3]`` positions of one marker (metres, file axes)."""
        return self.positions_m[:, self.names.index(name)]


def read_trc(path: str | Path) -> MarkerTrajectories:
    """Parse a ``.trc`` file; an :class:`InputError` naming the file and line if it is malformed."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise InputError(f"{path}: cannot read the .trc file ({e.strerror or e})") from e
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{path}: not a .trc file (no PathFileType header line)")
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=False))
    try:
        rate_hz = float(header["DataRate"])
        num_markers = int(header["NumMarkers"])
    except (KeyError, ValueError) as e:
        raise InputError(f"{path}: line 3: DataRate or NumMarkers missing or not a number") from e
    units = header.get("Units", "m").strip()
    if units not in UNITS_TO_M:
        raise InputError(f"{path}: line 3: unknown units {units!r}; expected one of {', '.join(UNITS_TO_M)}")
    cells = lines[3].split("\t")
    if cells[:2] != ["Frame#", "Time"]:
        raise InputError(f"{path}: line 4: expected 'Frame#' and 'Time' before the marker names")
    names = tuple(c.strip() for c in cells[2:] if c.strip())
    if len(names) != num_markers:
        raise InputError(f"{path}: line 4 names {len(names)} markers, the header says {num_markers}")
    rows = []
    for n, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        values = line.split("\t")
        if len(values) < 2 + 3 * num_markers:
            values += [""] * (2 + 3 * num_markers - len(values))
        try:
            rows.append([float(v) if v.strip() else np.nan for v in values[: 2 + 3 * num_markers]])
        except ValueError as e:
            raise InputError(f"{path}: line {n}: not a number ({e})") from e
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), 2 + 3 * num_markers)
    return MarkerTrajectories(
        names=names,
        frame_numbers=data[:, 0].astype(np.int64),
        times_s=data[:, 1],
        positions_m=data[:, 2:].reshape(len(rows), num_markers, 3) * UNITS_TO_M[units],
        rate_hz=rate_hz,
    )


def pose2sim_to_world(points: np.ndarray) -> np.ndarray:
    """Pose2Sim's Y-up ``.trc`` axes ``[..., 3]`` → the recording's Z-up world axes."""
    return points[..., [2, 0, 1]]
