"""The settings of one ``process`` run, from defaults, an optional TOML file and flags (flags win).

Lives in ``export`` (below ``pipeline``) because the outputs record it: the
``config`` metadata of tracks.parquet and run.json are ``ProcessOptions.config()``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mvhmr_logs.config import COMPONENTS, PRESETS, resolve_tta
from mvhmr_logs.errors import ConfigError

MODES = ("auto", "calibrated", "calibration-free", "self-calibrated")
RRD_IMAGES = ("none", "thumb", "full")
EXECUTORS = ("processes", "ray")

# Settings that do not change the result (so a resume may differ in them).
_NOT_RESULT = {
    "input",
    "out_dir",
    "quiet",
    "overwrite",
    "device",
    "batch_frames",
    "rrd_images",
    "rrd_every",
    "config_file",
    "keep_parts",
    "fail_after_chunks",
    "workers",
    "executor",
    "ray_address",
    "worker_threads",
}


@dataclass(frozen=True)
class ProcessOptions:
    """Everything ``mvhmr-logs process`` can be told. Paths are as given; times in seconds."""

    input: Path
    out_dir: Path | None = None
    mode: str = "auto"
    cameras: tuple[str, ...] | None = None
    start_s: float | None = None
    end_s: float | None = None
    every: int = 1
    min_views: int = 2
    steps: int | None = None
    backbone: str = "blazepose-fit"
    checkpoint: Path | None = None
    detector: str = "blazepose"
    detector_weights: Path | None = None
    models_dir: Path | None = None
    max_people: int = 1
    flip_test: bool | None = None  # BlazePose also reads each crop mirrored; None: with one person
    subject_height_m: float | None = None  # self-calibrated: the rig's scale from the (median) height
    body_model: str = "anny"
    smpl_model: Path | None = None
    device: str = "auto"
    batch_frames: int = 32
    rrd_images: str = "thumb"
    rrd_every: int = 1  # run.rrd shows every N-th frame set of the run (tracks keep them all)
    overwrite: bool = False
    quiet: bool = False
    keep_parts: bool = False
    workers: int = 1  # > 1: chunks shared among worker processes (distributed/)
    executor: str = "processes"  # what runs the workers: local processes, or a Ray cluster
    ray_address: str | None = None  # None: start Ray here (or join RAY_ADDRESS)
    worker_threads: int | None = None  # torch threads per worker (default: this machine's cores / workers)
    config_file: Path | None = None
    preset: str | None = None  # "paper": the paper's own configuration (config.paper_tta, no flip test)
    component: str | None = None  # what the backbone optimises (overrides [tta] component; COMPONENTS)
    tta: Mapping[str, Any] = field(default_factory=dict)  # TOML [tta]: TTAConfig overrides (config.py)
    fail_after_chunks: int | None = field(default=None, repr=False)  # tests: simulate a crash

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"--mode must be one of {', '.join(MODES)}, not {self.mode!r}")
        if self.rrd_images not in RRD_IMAGES:
            raise ConfigError(f"--rrd-images must be one of {', '.join(RRD_IMAGES)}, not {self.rrd_images!r}")
        if self.executor not in EXECUTORS:
            raise ConfigError(f"--executor must be one of {', '.join(EXECUTORS)}, not {self.executor!r}")
        if self.worker_threads is not None and self.worker_threads < 1:
            raise ConfigError(f"--worker-threads must be at least 1, got {self.worker_threads}")
        for name in ("every", "min_views", "batch_frames", "max_people", "workers", "rrd_every"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        if self.flip_test and self.detector != "blazepose":
            raise ConfigError(f"--flip-test is for BlazePose's landmarks, not --detector {self.detector}")
        if self.subject_height_m is not None and not 0.5 <= self.subject_height_m <= 2.5:
            raise ConfigError(f"--subject-height is in metres (0.5 to 2.5), got {self.subject_height_m}")
        if self.steps is not None and self.steps < 1:
            raise ConfigError(f"--steps must be at least 1 (TTA steps per frame set), got {self.steps}")
        for name in ("start_s", "end_s", "subject_height_m"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                flag = {"start_s": "--start", "end_s": "--end", "subject_height_m": "--subject-height"}[name]
                raise ConfigError(f"{flag} must be a finite number, got {value}")
        if self.preset is not None and self.preset not in PRESETS:
            raise ConfigError(f"--preset must be one of {', '.join(PRESETS)}, not {self.preset!r}")
        if self.component is not None and self.component not in COMPONENTS:
            raise ConfigError(f"--component must be one of {', '.join(COMPONENTS)}, not {self.component!r}")

    def uses_flip_test(self) -> bool:
        """Whether BlazePose runs its flip test (``detect/blazepose.py``): as set, else (None) when it
        tracks one person outside ``--preset paper``. Measured 2026-12-21 (README): with one person it
        brings the held-out cameras' tracks closer than DLT and `mvhmr-logs demo`'s PA-MPJPE down; with
        two, the two-person demos' joints 1-3 mm further from the truth in most frames."""
        if self.flip_test is not None:
            return self.flip_test
        return self.detector == "blazepose" and self.max_people == 1 and self.preset != "paper"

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
            if f.name in _NOT_RESULT:
                continue
            value = getattr(self, f.name)
            out[f.name] = (
                str(value)
                if isinstance(value, Path)
                else (list(value) if isinstance(value, tuple) else value)
            )
        return out


def _coerce(name: str, value: Any) -> Any:
    types = {f.name: f.type for f in dataclasses.fields(ProcessOptions)}
    kind = str(types[name])
    if value is None:
        return None
    if "Path" in kind:
        return Path(value)
    if "tuple" in kind:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        return tuple(str(v) for v in value)
    return value


def load_options(
    input_path: Path, flags: Mapping[str, Any], config_file: Path | None = None
) -> ProcessOptions:
    """Defaults ← ``config_file`` (TOML, keys as flag names with ``-`` or ``_``, optionally under
    ``[process]``; TTA settings under ``[tta]`` and ``[tta.weights]``) ← ``flags`` (only those not None)."""
    known = {f.name for f in dataclasses.fields(ProcessOptions)} - {"input", "fail_after_chunks"}
    values: dict[str, Any] = {}
    if config_file is not None:
        try:
            data = tomllib.loads(Path(config_file).read_text())
        except FileNotFoundError as error:
            raise ConfigError(f"config file not found: {config_file}") from error
        except tomllib.TOMLDecodeError as error:
            raise ConfigError(f"{config_file}: not valid TOML ({error})") from error
        except UnicodeDecodeError as error:
            raise ConfigError(f"{config_file}: not TOML text (byte {error.start} is not UTF-8)") from None
        except OSError as error:
            raise ConfigError(f"{config_file}: cannot be read ({error.strerror or error})") from None
        tta_table = data.pop("tta", None)
        data = data.get("process", data)
        if tta_table is not None:
            if not isinstance(tta_table, Mapping):
                raise ConfigError(f"{config_file}: [tta] must be a table")
            values["tta"] = dict(tta_table)
        for key, value in data.items():
            name = key.replace("-", "_")
            name = {"start": "start_s", "end": "end_s", "out": "out_dir", "output": "out_dir",
                     "subject_height": "subject_height_m"}.get(name, name)
            if name not in known:
                raise ConfigError(f"{config_file}: unknown setting {key!r}")
            values[name] = _coerce(name, value)
        values["config_file"] = Path(config_file)
    for name, value in flags.items():
        if value is not None:
            values[name] = _coerce(name, value)
    try:
        options = ProcessOptions(input=Path(input_path), **values)
    except TypeError as error:
        raise ConfigError(f"invalid setting: {error}") from error
    try:  # unknown TTA settings fail here, before any work
        resolve_tta(options.backbone, options.tta, preset=options.preset, component=options.component)
    except ConfigError as error:
        raise ConfigError(f"{config_file}: {error}" if config_file else str(error)) from error
    except TypeError as error:
        raise ConfigError(f"{config_file}: invalid [tta] setting: {error}") from error
    return options
