"""Files for other tools from a run's ``tracks.parquet`` (``mvhmr-logs export RUN_DIR --to FORMAT``).

One module per format: ``markers`` (``trc``, ``c3d``), ``amass`` (npz), ``bvh``, ``gltf`` (``glb``),
``scene_mcap`` (``mcap``, Foxglove), ``opensim`` (scaling + IK through OpenSim). Export reads the
table and never fits: the body model only poses the stored parameters again. ``export_run`` is
the one entry point (the CLI's ``export`` and ``process --export`` call it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.interop.tracks import PersonTrack, RunTracks, fill_gaps, load_run, to_y_up, to_z_up, up_axis

FORMATS = ("trc", "c3d", "amass", "bvh", "glb", "mcap", "opensim")
SUFFIX = {
    "trc": ".trc",
    "c3d": ".c3d",
    "amass": ".npz",
    "bvh": ".bvh",
    "glb": ".glb",
    "mcap": ".mcap",
    "opensim": "",
}


@dataclass
class ExportResult:
    """What one export wrote: ``files``, and ``notes`` (one line each: gaps filled, axes, skips)."""

    format: str
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ExportOptions:
    """``up``: the frame of reference's up axis (``auto``: from the bodies); ``influences``: skin
    weights per vertex in ``glb`` (4 or 8); ``bone_lengths``: ``bvh``'s skeleton of the median shape
    (``median``) or of each row's (``per-frame``: position channels on every joint);
    ``with_input``: ``mcap`` copies the recording in; ``smpl_model``: the SMPL file when the run's
    is elsewhere now."""

    person: int | None = None
    smoothed: bool = False
    up: str = "auto"
    influences: int = 4
    bone_lengths: str = "median"
    with_input: bool = False
    smpl_model: str | None = None


def parse_formats(text: str) -> list[str]:
    """``"bvh,glb"`` → ``["bvh", "glb"]``; a ``ConfigError`` naming an unknown format."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        raise ConfigError(
            f"--to/--export {text!r}: unknown format(s) {', '.join(bad) or '(none)'}; "
            f"choose from {', '.join(FORMATS)}"
        )
    return names


def check_available(formats: list[str]) -> None:
    """A ``ConfigError`` now (before a run) when a format's optional tools are not installed."""
    if "opensim" in formats:
        import importlib.util

        from mvhmr_logs.interop.opensim import INSTALL, setup_folder

        if importlib.util.find_spec("opensim") is None:
            raise ConfigError(f"--export opensim needs OpenSim: {INSTALL}")
        setup_folder()


def default_path(run: RunTracks, fmt: str) -> Path:
    folder = run.path.parent
    return folder / ("opensim" if fmt == "opensim" else run.path.stem + SUFFIX[fmt])


def per_person(path: Path, person: PersonTrack, several: bool) -> Path:
    """``path`` itself for one person; ``<stem>_person<ID><suffix>`` when the export holds several."""
    return path.with_name(f"{path.stem}_person{person.person_id}{path.suffix}") if several else path


def _up(run: RunTracks, options: ExportOptions, result: ExportResult) -> str:
    up = up_axis(run) if options.up == "auto" else options.up
    result.notes.append(
        f"up axis of {run.people[0].frame_of_reference!r}: {up}"
        + (" (from the bodies)" if options.up == "auto" else "")
    )
    return up


def _filled(run: RunTracks, result: ExportResult) -> list[PersonTrack]:
    out = []
    for p in run.people:
        q, report = fill_gaps(p)
        if report.gaps:
            result.notes.append(report.summary())
        out.append(q)
    return out


def _skeleton_names(body) -> tuple[str, ...]:
    """The rig's joint names: ``root`` then the posed joints, as ``joints3d`` names the skeleton."""
    return ("root",) + tuple(body.body_pose_joint_names)


class _Context:
    """Lazily loads what several formats need (the body model, skeletons per person)."""

    def __init__(self, run: RunTracks, options: ExportOptions) -> None:
        self.run, self.options = run, options
        self._body = None

    @property
    def body(self):
        if self._body is None:
            from mvhmr_logs.interop.skeleton import load_body

            self._body = load_body(
                self.run.config,
                self.run.body_model,
                self.run.people[0].shape.shape[1],
                self.options.smpl_model,
            )
        return self._body

    def skeleton(self, track: PersonTrack):
        from mvhmr_logs.interop.skeleton import skeleton_of

        # the median of the fitted rows' shapes (not of rows interpolated into a gap)
        return skeleton_of(self.body, np.median(track.shape[~track.filled], axis=0))


def _markers(fmt: str) -> Callable:
    def run_fmt(ctx: _Context, out: Path, result: ExportResult) -> None:
        from mvhmr_logs.interop.markers import write_c3d, write_trc

        A = to_y_up(_up(ctx.run, ctx.options, result))
        names = ctx.run.joint_names or tuple(f"p{i}" for i in range(ctx.run.people[0].joints3d.shape[1]))
        people = _filled(ctx.run, result)
        write = write_trc if fmt == "trc" else write_c3d
        for p in people:
            result.files.append(write(per_person(out, p, len(people) > 1), names, p, A))

    return run_fmt


def _amass(ctx: _Context, out: Path, result: ExportResult) -> None:
    from mvhmr_logs.interop.amass import write_amass

    A = to_z_up(_up(ctx.run, ctx.options, result))
    people = _filled(ctx.run, result)
    for p in people:
        result.files.append(write_amass(per_person(out, p, len(people) > 1), p, ctx.body, A))


def _bvh(ctx: _Context, out: Path, result: ExportResult) -> None:
    from mvhmr_logs.interop.bvh import write_bvh

    A = to_y_up(_up(ctx.run, ctx.options, result))
    people = _filled(ctx.run, result)
    names = _skeleton_names(ctx.body)
    for p in people:
        result.files.append(
            write_bvh(
                per_person(out, p, len(people) > 1),
                ctx.skeleton(p),
                names,
                p,
                ctx.body,
                A,
                frame_lengths=ctx.options.bone_lengths == "per-frame",
            )
        )
    result.notes.append(f"bone lengths: {ctx.options.bone_lengths}")


def _glb(ctx: _Context, out: Path, result: ExportResult) -> None:
    from mvhmr_logs.interop.gltf import write_glb

    A = to_y_up(_up(ctx.run, ctx.options, result))
    names = _skeleton_names(ctx.body)
    people = [(p, ctx.skeleton(p), names) for p in ctx.run.people]
    t0 = min(int(p.timestamp_ns[0]) for p in ctx.run.people)
    result.files.append(write_glb(out, people, ctx.body, A, t0, ctx.options.influences))
    result.notes.append(
        f"{len(people)} person(s) in one scene, {ctx.options.influences} skin influences per vertex"
    )


def _input_recording(run: RunTracks) -> Path | None:
    src = run.source.get("path") or run.source.get("input") or run.config.get("input")
    return Path(src) if src else None


def _mcap(ctx: _Context, out: Path, result: ExportResult) -> None:
    from mvhmr_logs.interop.scene_mcap import write_scene_mcap
    from mvhmr_logs.interop.skeleton import rig_of

    _, parents, _ = rig_of(ctx.body)
    bones = [(int(p), j) for j, p in enumerate(parents) if p >= 0]
    recording = _input_recording(ctx.run)
    cameras: dict = {}
    if recording is not None and recording.is_file():
        from mvhmr_logs.ingest import open_recording

        cameras = open_recording(recording).all_models
    else:
        result.notes.append(f"no camera transforms: the run's recording {recording} is not there")
    if ctx.options.with_input and (recording is None or not recording.is_file()):
        raise InputError(f"{ctx.run.path}: --with-input needs the run's recording ({recording}), not found")
    counts = write_scene_mcap(
        out, list(ctx.run.people), ctx.body, bones, cameras, recording if ctx.options.with_input else None
    )
    result.files.append(out)
    result.notes.append("messages: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))


def _opensim(ctx: _Context, out: Path, result: ExportResult) -> None:
    from mvhmr_logs.interop.opensim import run_opensim

    A = to_y_up(_up(ctx.run, ctx.options, result))
    people = _filled(ctx.run, result)
    out.mkdir(parents=True, exist_ok=True)
    for p in people:
        folder = out / f"person{p.person_id}" if len(people) > 1 else out
        folder.mkdir(parents=True, exist_ok=True)
        files, notes = run_opensim(folder, ctx.run.joint_names, p, A)
        result.files += files
        result.notes += notes


_WRITERS: dict[str, Callable] = {
    "trc": _markers("trc"),
    "c3d": _markers("c3d"),
    "amass": _amass,
    "bvh": _bvh,
    "glb": _glb,
    "mcap": _mcap,
    "opensim": _opensim,
}


def export_run(
    run_dir: str | Path,
    fmt: str,
    out: str | Path | None = None,
    options: ExportOptions | None = None,
    run: RunTracks | None = None,
) -> ExportResult:
    """Write the run's tracks (``RUN_DIR/tracks.parquet``, or that file) as ``fmt`` to ``out``
    (default: beside the tracks, ``tracks.<ext>``; ``opensim``: the folder ``opensim/``).
    ``run``: the tracks already read (several formats from one read)."""
    options = options or ExportOptions()
    if fmt not in FORMATS:
        raise ConfigError(f"--to {fmt!r}: choose one of {', '.join(FORMATS)}")
    run = run or load_run(run_dir, options.person, options.smoothed)
    return _export(_Context(run, options), fmt, out)


def export_formats(
    run_dir: str | Path,
    formats: list[str],
    out_dir: str | Path | None = None,
    options: ExportOptions | None = None,
) -> list[ExportResult]:
    """Every format of ``formats`` from one read of the tracks (and one load of the body model), each
    to its default name in ``out_dir`` (default: beside the tracks)."""
    options = options or ExportOptions()
    ctx = _Context(load_run(run_dir, options.person, options.smoothed), options)
    results = []
    for fmt in formats:
        out = None if out_dir is None else Path(out_dir) / default_path(ctx.run, fmt).name
        results.append(_export(ctx, fmt, out))
    return results


def _export(ctx: _Context, fmt: str, out: str | Path | None) -> ExportResult:
    if fmt not in FORMATS:
        raise ConfigError(f"--to {fmt!r}: choose one of {', '.join(FORMATS)}")
    if ctx.options.influences not in (4, 8):
        raise ConfigError(f"--influences {ctx.options.influences}: 4 or 8")
    if ctx.options.bone_lengths not in ("median", "per-frame"):
        raise ConfigError(f"--bone-lengths {ctx.options.bone_lengths!r}: median or per-frame")
    path = Path(out) if out is not None else default_path(ctx.run, fmt)
    if fmt != "opensim":
        path.parent.mkdir(parents=True, exist_ok=True)
    result = ExportResult(fmt)
    _WRITERS[fmt](ctx, path, result)
    return result


__all__ = [
    "FORMATS",
    "check_available",
    "ExportOptions",
    "ExportResult",
    "export_formats",
    "export_run",
    "parse_formats",
]
