"""OpenSim scaling and inverse kinematics of one person's markers (``--to opensim``).

Runs OpenSim itself (the ``opensim`` package on PyPI: ``pip install 'mvhmr-logs[opensim]'``) on
Pose2Sim's full-body model and its COCO-17 set-up files: ``Model_Pose2Sim_simple.osim`` with
``Markers_Coco17.xml``, ``Scaling_Setup_Pose2Sim_Coco17.xml`` and ``IK_Setup_Pose2Sim_Coco17.xml``,
from the ``pose2sim`` package (BSD-3-Clause; only its data files are read, so
``pip install --no-deps pose2sim`` is enough). Our markers map to the model's in
``opensim_markers.json`` (each the mean of the listed joints3d points).

Writes to the output folder: ``markers.trc`` (the model's markers, Y up, metres), ``scaled.osim``
(the model scaled to the markers, averaged over the whole trial, as Pose2Sim does for a trial
without a static one), ``ik.mot`` (joint angles, degrees) and OpenSim's ``ik_marker_errors.sto``;
a note gives the marker RMS error OpenSim reports (mean over the frames, and the largest).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.interop.markers import write_trc
from mvhmr_logs.interop.tracks import PersonTrack

MAPPING_FILE = Path(__file__).with_name("opensim_markers.json")
INSTALL = "pip install 'mvhmr-logs[opensim]' && pip install --no-deps pose2sim"
MASS_KG = 69.0  # the set-up's own subject mass; only a dynamics study would care


def setup_folder() -> Path:
    """Pose2Sim's ``OpenSim_Setup`` folder (found without importing Pose2Sim)."""
    spec = importlib.util.find_spec("Pose2Sim")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(f"--to opensim needs Pose2Sim's model files: {INSTALL}")
    return Path(list(spec.submodule_search_locations)[0]) / "OpenSim_Setup"


def mapped_markers(joint_names: tuple[str, ...], track: PersonTrack) -> tuple[tuple[str, ...], PersonTrack]:
    """The model's markers (``opensim_markers.json``) from the track's joints3d, as a track."""
    from dataclasses import replace

    mapping = json.loads(MAPPING_FILE.read_text())["markers"]
    missing = sorted({n for src in mapping.values() for n in src if n not in joint_names})
    if missing:
        raise InputError(f"the tracks lack the point(s) {', '.join(missing)} the OpenSim markers need")
    pts = np.stack(
        [np.mean([track.joints3d[:, joint_names.index(n)] for n in src], axis=0) for src in mapping.values()],
        axis=1,
    )
    return tuple(mapping), replace(track, joints3d=pts)


def _mirror_right_hip(marker_set) -> None:
    """Pose2Sim 0.10's Markers_Coco17.xml puts RHip on the pelvis at LKnee's location on the femur
    (0.4 m below the hip: a copy slip); where it still does, RHip becomes LHip mirrored (z: left/right)."""
    import opensim as osim

    left, right = marker_set.get("LHip"), marker_set.get("RHip")
    lx = left.get_location()
    mirrored = np.array([lx.get(0), lx.get(1), -lx.get(2)])
    rx = right.get_location()
    if np.linalg.norm(np.array([rx.get(0), rx.get(1), rx.get(2)]) - mirrored) > 0.01:
        right.set_location(osim.Vec3(*mirrored.tolist()))


@contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """File descriptor 1 (what C++ prints) on stderr for the block."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def read_storage(path: Path) -> tuple[list[str], np.ndarray]:
    """Column names and rows of an OpenSim Storage file (``.mot``, ``.sto``)."""
    lines = Path(path).read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader") + 1
    names = lines[start].split()
    rows = np.array([[float(v) for v in line.split()] for line in lines[start + 1 :] if line.strip()])
    return names, rows


def _errors(sto: Path) -> tuple[float, float]:
    """Mean and largest per-frame marker RMS error (m) of OpenSim's ``_ik_marker_errors.sto``."""
    names, rows = read_storage(sto)
    rms = rows[:, names.index("marker_error_RMS")]
    return float(rms.mean()), float(rms.max())


def run_opensim(
    folder: Path, joint_names: tuple[str, ...], track: PersonTrack, A: np.ndarray
) -> tuple[list[Path], list[str]]:
    """Scale the model to one person's markers and run IK; ``A`` the frame of reference → Y-up
    rotation. Returns the files written and one-line notes."""
    try:
        import opensim as osim
    except ImportError as error:
        raise ConfigError(f"--to opensim needs OpenSim ({error}): {INSTALL}") from error
    setup = setup_folder()
    files = json.loads(MAPPING_FILE.read_text())["setup"]
    names, markers = mapped_markers(joint_names, track)
    trc = write_trc(folder / "markers.trc", names, markers, A)
    times = markers.times_s()
    t0, t1 = float(times[0]), float(times[-1])
    geometry = setup / "Geometry"
    if geometry.is_dir():
        osim.ModelVisualizer.addDirToGeometrySearchPaths(str(geometry))
    osim.Logger.removeFileSink()  # else OpenSim writes opensim.log into the working directory
    osim.Logger.setLevelString("error")

    # OpenSim resolves a set-up's file names against the set-up file's folder: work beside the outputs
    scratch = {key: folder / f"_{name}" for key, name in files.items()}
    for key, path in scratch.items():
        shutil.copyfile(setup / files[key], path)
    generic = osim.Model(str(scratch["model"]))
    marker_set = osim.MarkerSet(str(scratch["markers"]))
    _mirror_right_hip(marker_set)
    generic.set_MarkerSet(marker_set)
    generic.initSystem()
    generic.printToXML(str(scratch["model"]))

    scaled_file = folder / "scaled.osim"
    scale = osim.ScaleTool(str(scratch["scaling"]))
    scale.setSubjectMass(MASS_KG)
    scale.getGenericModelMaker().setModelFileName(scratch["model"].name)
    window = osim.ArrayDouble()
    window.append(t0)
    window.append(t1)
    scaler = scale.getModelScaler()
    scaler.setMarkerFileName(trc.name)
    scaler.setTimeRange(window)
    scaler.setOutputModelFileName(scaled_file.name)
    scale.getMarkerPlacer().setApply(False)
    scale.run()  # says False though it scaled and wrote the model (Pose2Sim ignores it too)
    if not scaled_file.is_file():
        raise InputError(f"{trc}: OpenSim's scaling failed")

    mot = folder / "ik.mot"
    ik = osim.InverseKinematicsTool(str(scratch["ik"]))
    with _stdout_to_stderr():  # OpenSim prints the model's summary on stdout, where export lists files
        scaled = osim.Model(str(scaled_file))  # held here: the tool keeps only a reference
        scaled.initSystem()
        ik.setModel(scaled)
        ik.setMarkerDataFileName(str(trc))
        ik.setStartTime(t0)
        ik.setEndTime(t1)
        ik.setOutputMotionFileName(str(mot))
        ik.set_report_errors(True)
        ik.setResultsDir(str(folder))
        ok = ik.run()
    for path in scratch.values():
        path.unlink(missing_ok=True)
    if not ok or not mot.is_file():
        raise InputError(f"{trc}: OpenSim's inverse kinematics failed")
    errors = next(folder.glob("*_ik_marker_errors.sto"), None)
    out = [trc, scaled_file, mot]
    model = files["model"]
    notes = [f"OpenSim {osim.__version__}, Pose2Sim's {model} (BSD-3-Clause) scaled to {len(names)} markers"]
    if errors is not None:
        final = folder / "ik_marker_errors.sto"
        shutil.move(errors, final)
        mean, worst = _errors(final)
        out.append(final)
        notes.append(
            f"IK marker RMS error {mean * 1000:.1f} mm mean over {markers.num_frames} frames, "
            f"{worst * 1000:.1f} mm at most"
        )
    return out, notes
