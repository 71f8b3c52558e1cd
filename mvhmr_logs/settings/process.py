"""``ProcessOptions``: everything ``mvhmr-logs process`` can be told, each setting declared once.

Each field's metadata (settings/fields.py) holds its flag, help text, TOML key and checks: the
command line's flags, the config file's keys and the template ``mvhmr-logs config --dump`` writes
are made from these fields, and ``__post_init__`` is the one place the values are checked. The run's
TTA settings are resolved here once (``tta_config``): the preset's or the backbone's column ← the
``[tta]`` table ← ``--component`` ← ``--steps``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mvhmr_logs.config import COMPONENTS, PRESETS, TTAConfig, resolve_tta
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.settings.fields import check_value, coerce, setting, settings_of, value_type

MODES = ("auto", "calibrated", "calibration-free", "self-calibrated")
RRD_IMAGES = ("none", "thumb", "full")
EXECUTORS = ("processes", "ray")
SUBJECT_RULES = ("visible", "largest", "central")
AUTO_PEOPLE = 6  # the least people per view the detector looks for, whatever --max-people says
DEVICES_HELP = "auto (CUDA when available) | cpu | cuda (or cuda:N)."


@dataclass(frozen=True)
class ProcessOptions:
    """Everything ``mvhmr-logs process`` can be told. Paths are as given; times in seconds from the
    recording's start; heights in metres."""

    input: Path
    out_dir: Path | None = setting(
        None, "Output folder (default: <capture stem>.mvhmr/).", flag=("-o", "--out"), result=False,
        aliases=("out_dir", "output"), example="capture.mvhmr")
    mode: str = setting(
        "auto", "auto (calibrated when every camera has extrinsics, else calibration-free) | calibrated | "
        "calibration-free | self-calibrated (poses from the person).", flag="--mode", choices=MODES)
    cameras: tuple[str, ...] | None = setting(
        None, "Comma-separated camera names (default: all).", flag="--cameras", example=["cam01", "cam02"])
    start_s: float | None = setting(
        None, "Seconds from the recording start.", flag="--start", aliases=("start_s",), example=0.0)
    end_s: float | None = setting(
        None, "Seconds from the recording start.", flag="--end", aliases=("end_s",), example=10.0)
    every: int = setting(1, "Keep every N-th frame set.", flag="--every", minimum=1)
    min_views: int = setting(2, "Fewest views seeing the subject.", flag="--min-views", minimum=1)
    steps: int | None = setting(
        None, "TTA steps per frame set (default: the config file's tta.steps, else the backbone's table).",
        flag="--steps", minimum=1, example=200)
    backbone: str = setting(
        "blazepose-fit", "blazepose-fit | hmr2 | camerahmr | tokenhmr.", flag="--backbone")
    checkpoint: Path | None = setting(
        None, "Backbone checkpoint file (paper backbones).", flag="--checkpoint", example="model.ckpt")
    detector: str = setting("blazepose", "blazepose | synthpose | log.", flag="--detector")
    detector_weights: Path | None = setting(
        None, "SynthPose checkpoint folder.", flag="--detector-weights", example="synthpose/")
    models_dir: Path | None = setting(
        None, "Folder with the BlazePose model files.", flag="--models-dir", example="models/")
    max_people: int | str = setting(
        "auto", "auto (everyone seen by two posed views, each under their own person id) | N (at most "
        "N; 1: one person, the same through the run, see --subject). Everyone in view is detected "
        "and told apart in 3D first, whatever this says.", flag="--max-people", minimum=1, words=("auto",))
    subject: int | str = setting(
        "visible", "With --max-people 1, which person: visible (in the most views when first seen) | "
        "largest (tallest in the images) | central (nearest the middle of the rig) | a person id of "
        "an auto run.", flag="--subject", minimum=0, words=SUBJECT_RULES)
    flip_test: bool | None = setting(
        None, "BlazePose reads each crop mirrored too and averages (2x its time; default: on, not "
        "with --preset paper).", flag="--flip-test/--no-flip-test", example=True)
    subject_height_m: float | None = setting(
        None, "The person's height (m): the scale of a self-calibrated rig.", flag="--subject-height",
        bounds=(0.5, 2.5), unit="metres", aliases=("subject_height_m",), example=1.75)
    body_model: str = setting("anny", "anny | smpl.", flag="--body-model")
    smpl_model: Path | None = setting(
        None, "Your SMPL model file.", flag="--smpl-model", example="SMPL_NEUTRAL.npz")
    device: str = setting("auto", DEVICES_HELP, flag="--device", result=False)
    batch_frames: int = setting(64, "Frame sets per chunk.", flag="--batch-frames", minimum=1, result=False)
    overlap: bool = setting(
        True, "Read and detect the next chunk while this one is fitted (a second thread).",
        flag="--overlap/--no-overlap", result=False)
    rrd_images: str = setting(
        "thumb", "none | thumb | full.", flag="--rrd-images", choices=RRD_IMAGES, result=False)
    rrd_every: int = setting(
        1, "run.rrd shows every N-th frame set; the tracks keep all.", flag="--rrd-every", minimum=1,
        result=False)
    overwrite: bool = setting(False, "Start again instead of resuming.", flag="--overwrite", result=False)
    quiet: bool = setting(False, "Warnings only: no progress bar, no messages.", flag="--quiet", result=False)
    keep_parts: bool = setting(
        False, "Keep the per-chunk parts of tracks.parquet, traces.parquet and run.rrd after merging.",
        flag="--keep-parts", result=False)
    workers: int = setting(
        1, "Worker processes sharing the chunks.", flag="--workers", minimum=1, result=False)
    executor: str = setting(
        "processes", "processes (this machine) | ray.", flag="--executor", choices=EXECUTORS, result=False)
    ray_address: str | None = setting(
        None, "Ray cluster to join (default: start one, or join RAY_ADDRESS).", flag="--ray-address",
        result=False, example="ray://head:10001")
    worker_threads: int | None = setting(
        None, "Torch threads per worker (default: this machine's cores / workers).", flag="--worker-threads",
        minimum=1, result=False, example=1)
    config_file: Path | None = field(default=None, metadata={"not_result": True})
    preset: str | None = setting(
        None, "paper: the paper's own configuration (none of our additions; docs/method.md).",
        flag="--preset", choices=PRESETS, example="paper")
    component: str | None = setting(
        None, "What TTA optimises: learned_token | query_token | decoder | params (overrides the config "
        "file's tta.component).", flag="--component", choices=COMPONENTS, example="params")
    # TOML [tta] and [tta.weights]: TTAConfig overrides (config.py), checked by TTAConfig.with_table
    tta: Mapping[str, Any] = field(default_factory=dict)
    fail_after_chunks: int | None = field(default=None, repr=False, metadata={"not_result": True})
    # the TTA settings the run fits with, resolved once from the fields above
    tta_config: TTAConfig = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """The one check of every setting (settings/fields.py), the checks across settings, and the
        run's TTA settings resolved (an unknown or invalid ``[tta]`` entry fails here, before any work)."""
        for name, meta in settings_of(ProcessOptions).items():
            kind, optional = value_type(ProcessOptions, name)
            value = coerce(kind, getattr(self, name), meta)
            check_value(name, meta, kind, optional, value)
            object.__setattr__(self, name, value)
        if self.subject != "visible" and self.people_limit != 1:
            raise ConfigError(f"--subject chooses the one person of --max-people 1, not of --max-people "
                              f"{self.max_people}")
        if self.flip_test and self.detector != "blazepose":
            raise ConfigError(f"--flip-test is for BlazePose's landmarks, not --detector {self.detector}")
        if not isinstance(self.tta, Mapping):
            raise ConfigError("[tta] must be a table of TTA settings")
        where = f"{self.config_file}: " if self.config_file is not None else ""
        try:
            tta = resolve_tta(
                self.backbone, self.tta, preset=self.preset, component=self.component, steps=self.steps
            )
        except ConfigError as error:
            raise ConfigError(f"{where}{error}") from error
        except TypeError as error:
            raise ConfigError(f"{where}invalid [tta] setting: {error}") from error
        object.__setattr__(self, "tta_config", tta)

    def uses_flip_test(self) -> bool:
        """Whether BlazePose runs its flip test (``detect/blazepose.py``): as set, else (None) when it
        runs outside ``--preset paper``."""
        if self.flip_test is not None:
            return self.flip_test
        return self.detector == "blazepose" and self.preset != "paper"

    @property
    def people_limit(self) -> int | None:
        """``--max-people`` as a number; None for ``auto`` (everyone found)."""
        return None if self.max_people == "auto" else int(self.max_people)

    @property
    def people_per_view(self) -> int:
        """How many people the detector looks for in each view: everyone (up to ``AUTO_PEOPLE``, or
        ``--max-people`` where larger) whatever is tracked, so that people are told apart first."""
        return max(self.people_limit or 0, AUTO_PEOPLE)

    def in_rrd(self, frame_index: int) -> bool:
        """Whether run.rrd shows this frame set: every ``rrd_every``-th of those the run keeps
        (``frame_index`` counts the window's frame sets, and ``--every N`` keeps its multiples of N).
        A rule on the index alone, so chunks, resumes and workers all pick the same frame sets."""
        return (frame_index // self.every) % self.rrd_every == 0

    @property
    def output_dir(self) -> Path:
        """``out_dir``, default ``<capture stem>.mvhmr/`` next to the working directory."""
        return Path(self.out_dir) if self.out_dir is not None else Path(Path(self.input).stem + ".mvhmr")

    def config(self) -> dict[str, Any]:
        """The result-relevant settings, JSON-able (recorded in tracks.parquet and run.json)."""
        out = {}
        for f in dataclasses.fields(self):
            meta = f.metadata.get("setting")
            if f.name in ("input", "tta_config") or f.metadata.get("not_result"):
                continue
            if meta is not None and not meta.result:
                continue
            value = getattr(self, f.name)
            out[f.name] = (
                str(value)
                if isinstance(value, Path)
                else (list(value) if isinstance(value, tuple) else value)
            )
        return out
