"""Marker trajectories for OpenSim, Pose2Sim and motion-capture tools: ``.trc`` text and ``.c3d``.

The markers are the table's ``joints3d`` as stored: the run's keypoints (``coco17``, with any
landmark self-calibration the run did) and the body model's skeleton joints, under the table's
``joint_names``. Axes: Y up in metres (``tracks.to_y_up``: for a z-up world Pose2Sim's own
``X = y_world, Y = z_world, Z = x_world``), as OpenSim and Pose2Sim expect; times in seconds from
the person's first row. One file per person; frames a gap left are interpolated (``fill_gaps``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvhmr_logs.interop.tracks import PersonTrack


def marker_positions(track: PersonTrack, A: np.ndarray) -> np.ndarray:
    """``[N, M, 3]`` the track's joints3d in the export axes (``A`` [3, 3] applied), metres."""
    return track.joints3d @ A.T


def write_trc(path: Path, names: tuple[str, ...], track: PersonTrack, A: np.ndarray) -> Path:
    """Write one person's markers as an OpenSim ``.trc`` (tab-separated, units ``m``)."""
    pts = marker_positions(track, A)
    n, m = pts.shape[:2]
    rate = track.rate_hz()
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.6f}\t{rate:.6f}\t{n}\t{m}\tm\t{rate:.6f}\t1\t{n}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)),
        "",
    ]
    times = track.times_s()
    body = [
        f"{i + 1}\t{times[i]:.6f}\t" + "\t".join(f"{v:.6f}" for v in pts[i].reshape(-1)) for i in range(n)
    ]
    path.write_text("\n".join(head + body) + "\n")
    return path


def write_c3d(path: Path, names: tuple[str, ...], track: PersonTrack, A: np.ndarray) -> Path:
    """Write one person's markers as ``.c3d`` through ezc3d (POINT:UNITS ``m``, POINT:RATE the
    median frame rate, the same Y-up axes as the ``.trc``)."""
    import ezc3d

    pts = marker_positions(track, A)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(track.rate_hz())]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    data = np.ones((4, pts.shape[1], pts.shape[0]))
    data[:3] = pts.transpose(2, 1, 0)
    c3d["data"]["points"] = data
    c3d.write(str(path))
    return path
