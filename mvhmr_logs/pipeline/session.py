"""What one process opens for a run: the recording, its mode and cameras, the models, the writers."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.export.parquet import TracksWriter, tracks_metadata
from mvhmr_logs.export.rrd import RrdWriter, frame_name
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.ingest.recording import Recording
from mvhmr_logs.pipeline.calibration import Setup
from mvhmr_logs.pipeline.stages import Models, Pipeline, build_models, run_tracker
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.types import CameraModel


def resolve_device(name: str) -> str:
    """``auto`` → ``cuda`` when available, else ``cpu``; explicit names are checked."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: CUDA is not available on this machine")
    return name


def resolve_mode(mode: str, cameras: Mapping[str, CameraModel]) -> str:
    """``auto`` → calibrated when every camera has extrinsics, else calibration-free."""
    has_all = bool(cameras) and all(c.has_extrinsics for c in cameras.values())
    if mode == "auto":
        return "calibrated" if has_all else "calibration-free"
    if mode == "calibrated" and not has_all:
        missing = ", ".join(n for n, c in cameras.items() if not c.has_extrinsics)
        raise ConfigError(f"--mode calibrated: no extrinsics for camera(s) {missing} (use calibration-free)")
    return mode


@dataclass
class Run:
    """What one process opens for a run: the recording, the models, the writers; ``setup`` and
    ``stages`` once calibration has settled the cameras. The run's owner merges the outputs; a
    distributed worker (``owner`` False) only writes its chunks' parts."""

    options: ProcessOptions
    ingest: IngestOptions
    rec: Recording
    mode: str  # as resolved from the recording and --mode, before calibration
    device: str
    cameras: dict[str, CameraModel]  # extrinsics dropped where the mode must not use them
    models: Models | None  # None once handed over to distributed workers
    tracks: TracksWriter
    owner: bool
    setup: Setup | None = None
    rrd: RrdWriter | None = None
    stages: Pipeline | None = None
    warnings: list[str] = dataclasses.field(default_factory=list)  # optional stages skipped, for run.json

    @property
    def out(self) -> Path:
        return self.options.output_dir


def open_run(options: ProcessOptions, owner: bool, shared: Mapping[str, Any] | None = None) -> Run:
    """The recording, its mode and cameras, the models and the tracks writer (checked resumable)."""
    ingest = IngestOptions(
        cameras=list(options.cameras) if options.cameras else None,
        start_s=options.start_s,
        end_s=options.end_s,
        every=options.every,
        min_views=options.min_views,
    )
    rec = open_recording(options.input, ingest)
    if not rec.cameras:
        raise InputError(f"{options.input}: no cameras found")
    device = resolve_device(options.device)
    mode = resolve_mode(options.mode, dict(rec.cameras))
    check_mode(options, mode)
    cameras = dict(rec.cameras)
    if mode in ("calibration-free", "self-calibrated"):  # nothing of ours may use extrinsics then
        cameras = {
            n: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None) for n, c in cameras.items()
        }
    models = build_models(options, device, shared)
    body = models.body_model
    source = {
        "path": str(Path(options.input).resolve()),
        "size_bytes": Path(options.input).stat().st_size,
        "cameras": sorted(rec.cameras),
    }
    metadata = tracks_metadata(
        config=options.config(),
        source=source,
        joint_names=joint_names(body),
        body_pose_joint_names=body.body_pose_joint_names,
        shape_names=body.shape_names,
    )
    several = run_tracker(options, mode).several_people
    tracks = TracksWriter(options.output_dir, metadata, consolidate=owner, several_people=several)
    tracks.check_resumable()
    return Run(options, ingest, rec, mode, device, cameras, models, tracks, owner)


def check_mode(options: ProcessOptions, mode: str) -> None:
    """Settings the resolved ``mode`` cannot honour: one line naming the recording."""
    if options.subject_height_m is not None and mode != "self-calibrated":
        raise ConfigError(
            f"--subject-height gives a self-calibrated rig its scale, and {options.input} runs {mode}; "
            "drop it or use --mode self-calibrated"
        )
    if (options.people_limit or 1) > 1 and mode == "calibration-free":
        raise ConfigError(
            f"--max-people {options.max_people}: telling people apart across views needs camera poses "
            f"(recorded, or --mode self-calibrated), and {options.input} runs {mode}; use --max-people 1"
        )


def rrd_writer(run: Run, setup: Setup) -> RrdWriter:
    """run.rrd's writer, on the cameras the run fits with (in the world of a recovered rig)."""
    assert run.models is not None
    body = run.models.body_model
    cameras = setup.cameras
    if setup.frame_label is not None:
        reference = frame_name(cameras[setup.frame_label])
    else:
        reference = "world" if run.mode == "calibrated" else frame_name(cameras[sorted(cameras)[0]])
    return RrdWriter(
        run.out,
        cameras=cameras,
        joint_names=joint_names(body),
        faces=body.faces.cpu().numpy(),
        images=run.options.rrd_images,
        recording_id=recording_id(run.options.input),
        reference_frame=reference,
        merge=run.owner,
    )


def joint_names(body: BodyModel) -> list[str]:
    """The names of TTA's ``joints3d`` before the first result says so (coco17, root, posed joints)."""
    root = getattr(body, "root_joint_name", "root")
    return [*get_layout("coco17").names, root, *body.body_pose_joint_names]


def recording_id(path: Path) -> str:
    """A stable Rerun recording id for one input file (to merge with ``rerun mcap convert`` of it)."""
    path = Path(path).resolve()
    digest = hashlib.sha1(f"{path.name}:{path.stat().st_size}".encode()).hexdigest()[:12]
    return f"mvhmr-{path.stem}-{digest}"
