"""The command line: ``mvhmr-logs process|inspect|demo|models ...``.

Each command is a thin shell over a library call; user errors (``MvhmrError``)
print one line and exit non-zero, never a traceback.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import typer

from mvhmr_logs import __version__
from mvhmr_logs.errors import MvhmrError
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.settings.flags import with_setting_flags

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Multi-camera MCAP logs → 3D human body tracks.")
models_app = typer.Typer(no_args_is_help=True, help="Model files for the embedded detector.")
app.add_typer(models_app, name="models")


@app.callback()
def _root(version: bool = typer.Option(False, "--version", help="Print the version and exit.")) -> None:
    if version:
        typer.echo(__version__)
        raise typer.Exit()


# Commands are added below by section: inspect (ingest), models (detect), process (pipeline), demo (eval).


# -- inspect (ingest) -------------------------------------------------------------------------------
@app.command("inspect")
def inspect_cmd(
    recording: str = typer.Argument(..., help="The MCAP file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
    cameras: str = typer.Option(None, "--cameras", help="Comma-separated camera names (default: all)."),
    start: float = typer.Option(None, "--start", help="Seconds from the recording start."),
    end: float = typer.Option(None, "--end", help="Seconds from the recording start."),
    every: int = typer.Option(1, "--every", help="Keep every N-th frame set."),
    min_views: int = typer.Option(2, "--min-views", help="Drop frame sets with fewer cameras."),
    world_frame: str = typer.Option("world", "--world-frame", help="TF frame the extrinsics refer to."),
    time_source: str = typer.Option("header", "--time-source", help="header (message stamp) or log."),
) -> None:
    """Cameras, calibration, extrinsics and the synchronisation of a multi-camera MCAP."""
    import json

    from rich.console import Console

    from mvhmr_logs.ingest import open_recording
    from mvhmr_logs.ingest.report import options_from_flags, render_summary

    options = options_from_flags(cameras, start, end, every, min_views, world_frame, time_source)
    summary = open_recording(recording, options).summary()
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        render_summary(summary, Console(width=160))


@models_app.command("fetch")
def models_fetch(
    models_dir: str = typer.Option(None, "--models-dir", help="Folder to fill (default: the user cache)."),
) -> None:
    """Download the BlazePose model files (from the mediapipe wheel, via pip) and verify their sha256."""
    from mvhmr_logs.detect.models import fetch_models

    folder = fetch_models(models_dir, log=lambda msg: typer.echo(msg, err=True))
    typer.echo(str(folder))


# -- process (pipeline) -----------------------------------------------------------------------------
@app.command("process")
@with_setting_flags(ProcessOptions, after="recordings")
def process_cmd(
    recordings: list[str] = typer.Argument(
        ..., help="The multi-camera MCAP file; several, or a folder (every *.mcap below it): a batch."
    ),
    config: str = typer.Option(None, "--config", help="TOML file with any of these settings (flags win)."),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="Debug messages too."),
    export: str = typer.Option(None, "--export", help="Also write these formats at the end (export --to)."),
    flags: dict | None = None,
) -> None:
    """Recording → tracks.parquet (body tracks), traces.parquet, run.rrd (Rerun) and run.json."""
    from mvhmr_logs.settings import load_options

    flags = flags or {}
    batch = len(recordings) > 1 or Path(recordings[0]).is_dir()  # distributed/batch.py
    # bad settings fail before the models load
    options = None if batch else load_options(recordings[0], flags, config)
    if export is not None:
        from mvhmr_logs.interop import check_available, parse_formats

        formats = parse_formats(export)  # a typo or a missing tool fails before the run, not after it
        check_available(formats)
    from mvhmr_logs.distributed import process

    if options is None:
        console_logging(bool(flags.get("quiet")), verbose)
        from mvhmr_logs.distributed.batch import exporting, run_batch

        report = run_batch(recordings, flags, process, config, exporting(formats) if export else None)
        typer.echo(report.summary(), err=True)
        raise typer.Exit(2 if report.count("failed") else 0)
    result = process(options, progress=console_logging(options.quiet, verbose))
    if not options.quiet:
        run = result.run
        wall = run.get("timings_s", {}).get("wall_this_run")
        workers = f" on {run['workers']} workers" if run.get("workers", 1) > 1 else ""
        typer.echo(f"{result.out_dir}: {run['rows']} rows from {run['framesets']['read']} frame sets "
                   f"({run['framesets']['skipped']} skipped), {run.get('seconds_per_frameset')} s/frame set"
                   f"{workers}" + (f", {wall:.0f} s wall" if wall is not None else ""), err=True)
    if export is not None:
        from mvhmr_logs.interop import export_formats

        for done in export_formats(result.out_dir, formats):
            _say_exported(done)


# -- config (settings) -----------------------------------------------------------------------------
@app.command("config")
def config_cmd(
    dump: bool = typer.Option(False, "--dump", help="Write a commented TOML template of every setting."),
    out: str = typer.Option(None, "-o", "--out", help="Write it to this file (default: stdout)."),
) -> None:
    """The settings of process as a TOML file for --config: every key, its default and what it does."""
    from mvhmr_logs.settings.template import write_template

    if not dump:
        raise typer.BadParameter("say what to do: --dump (the template of every setting)")
    text = write_template(out)
    if out is None:
        typer.echo(text, nl=False)
    else:
        typer.echo(f"wrote {out}", err=True)


# -- smooth (export) --------------------------------------------------------------------------------
@app.command("smooth")
def smooth_cmd(
    tracks: str = typer.Argument(..., help="A tracks.parquet written by process."),
    out: str = typer.Option(None, "-o", "--out", help="Output file (default: <stem>.smoothed.parquet)."),
    cutoff_hz: float = typer.Option(6.0, "--cutoff-hz", help="Low-pass cut-off, Hz (Pose2Sim's default: 6)."),
    order: int = typer.Option(4, "--order", help="Butterworth order of one pass (zero-lag: run twice)."),
) -> None:
    """Low-pass the tracks over time (zero-lag Butterworth): poses, translations, shapes, joints."""
    from mvhmr_logs.export.smoothing import smooth_tracks_file

    path, report = smooth_tracks_file(tracks, out, cutoff_hz, order)
    short = report.runs_too_short
    typer.echo(f"{path}: {report.rows} rows, {report.runs_filtered} runs filtered at {cutoff_hz:g} Hz"
               + (f", {short} too short to filter (left as they were)" if short else ""))


# -- export (interop) ------------------------------------------------------------------------------
def _say_exported(result) -> None:
    for line in result.notes:
        typer.echo(f"{result.format}: {line}", err=True)
    for path in result.files:
        typer.echo(str(path))


@app.command("export")
def export_cmd(
    run_dir: str = typer.Argument(..., help="A run folder of process (or its tracks.parquet)."),
    to: str = typer.Option(..., "--to", help="trc | c3d | amass | bvh | glb | mcap | opensim."),
    out: str = typer.Option(None, "-o", "--out", help="Output file (opensim: a folder)."),
    person: int = typer.Option(None, "--person", help="Only this person id (default: everyone)."),
    smoothed: bool = typer.Option(False, "--smoothed", help="tracks.smoothed.parquet (from smooth)."),
    up: str = typer.Option("auto", "--up", help="The tracks' up axis: auto (from the bodies) | +z | -y ..."),
    influences: int = typer.Option(4, "--influences", help="glb: skin weights per vertex, 4 or 8."),
    bone_lengths: str = typer.Option(
        "median", "--bone-lengths", help="bvh: median (one skeleton) | per-frame (each row's shape)."
    ),
    with_input: bool = typer.Option(False, "--with-input", help="mcap: copy the recording's messages in."),
    smpl_model: str = typer.Option(None, "--smpl-model", help="The SMPL file (default: the run's)."),
) -> None:
    """Write a run's tracks for other tools (Blender, OpenSim, SMPL/AMASS, Foxglove); never re-fits."""
    from mvhmr_logs.interop import ExportOptions, export_run

    options = ExportOptions(person=person, smoothed=smoothed, up=up, influences=influences,
                            bone_lengths=bone_lengths, with_input=with_input, smpl_model=smpl_model)
    _say_exported(export_run(run_dir, to.strip().lower(), out, options))


# -- demo (eval) ------------------------------------------------------------------------------------
@app.command("demo")
def demo_cmd(
    out: str = typer.Argument("mvhmr-demo", help="Folder for demo.mcap and its results (created)."),
    frames: int = typer.Option(12, "--frames", help="Frames to render (4 cameras each)."),
    seed: int = typer.Option(0, "--seed", help="Scene seed (body, clothes, camera placement)."),
    steps: int = typer.Option(None, "--steps", help="TTA steps (default: the backbone's table)."),
    people: int = typer.Option(1, "--people", help="People walking side by side (> 1: --max-people)."),
    crossing: bool = typer.Option(False, "--crossing", help="The second person crosses the first's path."),
    mode: str = typer.Option(
        None, "--mode", help="As process's (default auto: calibrated, the demo has extrinsics)."
    ),
    subject_height: float = typer.Option(
        None, "--subject-height", help="As process's (self-calibrated; the demo prints the person's height)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
) -> None:
    """Render a synthetic 4-camera recording with ground truth, process it, print the errors."""
    import time
    from pathlib import Path

    import numpy as np
    import torch

    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.distributed import process
    from mvhmr_logs.eval.demo import read_ground_truth, score_people, score_tracks, write_demo_recording
    from mvhmr_logs.settings import load_options

    if frames < 2:
        raise typer.BadParameter("--frames must be at least 2")
    if people < 1:
        raise typer.BadParameter("--people must be at least 1")
    if crossing and people < 2:
        raise typer.BadParameter("--crossing needs --people 2 or more")
    if subject_height is not None and mode != "self-calibrated":  # say so before rendering
        raise typer.BadParameter("--subject-height needs --mode self-calibrated (the demo has extrinsics)")
    t0 = time.perf_counter()
    folder = Path(out)
    body = load_body_model("anny")
    rec = write_demo_recording(
        folder / "demo.mcap", body, num_frames=frames, seed=seed, people=people, crossing=crossing
    )
    truth = read_ground_truth(rec.path)
    shapes = [frames_of[0]["shape"] for frames_of in [truth["frames"], *truth.get("other_people", [])]]
    heights = body.standing_height(torch.as_tensor(np.asarray(shapes), dtype=torch.float32)).tolist()
    tall = " and ".join(f"{h:.2f}" for h in heights)
    summary = f"{frames} frames x {len(rec.cameras)} cameras, {rec.seconds:.1f} s; {tall} m tall"
    typer.echo(f"wrote {rec.path} ({summary})", err=True)
    options = load_options(str(rec.path), {"out_dir": str(folder / "demo.mvhmr"), "steps": steps,
                                           "overwrite": True, "quiet": quiet, "max_people": people,
                                           "mode": mode, "subject_height_m": subject_height}, None)
    result = process(options, progress=console_logging(quiet))
    if people == 1:
        scores = score_tracks(result.out_dir / "tracks.parquet", truth, body)
        typer.echo(f"MPJPE {scores['mpjpe_mm']:.1f} mm  PA-MPJPE {scores['pa_mpjpe_mm']:.1f} mm  "
                   f"({scores['frames']} of {frames} frames, {result.run.get('mode')}, vs the ground truth "
                   f"stored in the recording)")
    else:
        scores = score_people(result.out_dir / "tracks.parquet", truth, body)
        for person in scores["people"]:
            ids = ", ".join(f"id {i}: {n}" for i, n in person["person_ids"].items()) or "no rows"
            typer.echo(f"person {person['person']}: MPJPE {person['mpjpe_mm']:.1f} mm  PA-MPJPE "
                       f"{person['pa_mpjpe_mm']:.1f} mm  ({person['frames']} of {frames} frames; {ids})")
        typer.echo(f"id switches: {scores['id_switches']}  ({result.run.get('mode')}, vs the ground truth "
                   f"stored in the recording)")
    typer.echo(f"rerun: {result.out_dir / 'run.rrd'}   tracks: {result.out_dir / 'tracks.parquet'}   "
               f"({time.perf_counter() - t0:.0f} s)")


# -- console: logging and the progress bar -----------------------------------------------------------
def console_logging(quiet: bool = False, verbose: bool = False) -> RichProgress:
    """Send the package's log records to stderr through Rich (warnings only with ``quiet``, debug too
    with ``verbose``, else info) and return the progress bar that shares that console."""
    import logging

    from rich.console import Console
    from rich.logging import RichHandler

    console = Console(stderr=True)
    logger = logging.getLogger("mvhmr_logs")
    for handler in [h for h in logger.handlers if getattr(h, "_mvhmr_console", False)]:
        logger.removeHandler(handler)  # a second command in one process (tests) replaces the first's
    handler = RichHandler(console=console, show_time=False, show_path=False, markup=False)
    handler._mvhmr_console = True  # type: ignore[attr-defined]
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    return RichProgress(quiet=quiet, console=console)


class RichProgress:
    """A rich progress bar with frame sets/s and ETA on ``console``; ``quiet`` shows nothing."""

    def __init__(self, quiet: bool = False, console: Any = None) -> None:
        self.quiet = quiet
        self.console = console
        self._progress: Any = None
        self._task: Any = None

    def start(self, total: int | None, done: int = 0) -> None:
        if self.quiet:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn("[bold]process"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            console=self.console or Console(stderr=True),
            transient=False,
        )
        self._progress.start()
        self._task = self._progress.add_task("frames", total=total, completed=done, rate="", info="")
        self._t0 = time.perf_counter()
        self._done0 = done
        self._done = done

    def advance(self, n: int, info: str = "") -> None:
        if self.quiet or self._progress is None:
            return
        self._done += n
        rate = (self._done - self._done0) / max(time.perf_counter() - self._t0, 1e-9)
        self._progress.update(self._task, advance=n, rate=f"{rate:.2f} frames/s", info=info)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def main() -> None:
    """Console entry point."""
    try:
        app()
    except MvhmrError as error:
        typer.echo(f"error: {error}", err=True)
        sys.exit(error.exit_code)


if __name__ == "__main__":
    main()
