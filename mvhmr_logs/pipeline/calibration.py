"""What a run learns before its stages are built: a self-calibrated run's camera poses (calib/rig.py)
and the landmark self-calibration of the body model's keypoints (tta/landmarks.py).

``settle_cameras`` gives the cameras, the mode and the world's frame the stages are built with
(nothing changes them afterwards); ``landmark_calibration`` redefines the body model's keypoints
before the stages fit with it. Both are computed from frame sets spread over the run, saved in the
output folder and, on a resume or in a distributed worker, read back from there.
"""

from __future__ import annotations

import itertools
import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.calib.rig import Rig, recover_rig, segment_lengths
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.export.runinfo import RunStats
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.pipeline.optional import optional_stage
from mvhmr_logs.pipeline.stages import Models, Pipeline, Timer, run_tracker, sees_subject
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.track.base import Sample
from mvhmr_logs.tta.landmarks import (
    FACE_POINTS,
    POINT_SCOPES,
    LandmarkCalibration,
    apply_landmarks,
    calibrate_landmarks,
    scope_points,
    triangulated_targets,
)
from mvhmr_logs.types import CameraModel, Detections, FrameSet

log = logging.getLogger(__name__)

LANDMARKS_FILE = "landmarks.json"  # the run's landmark self-calibration, reused on resume
RIG_FILE = "rig.json"  # a self-calibrated run's recovered camera poses, reused on resume
RIG_SKIPPED_KEY = "skipped"  # rig.json of a run whose poses could not be recovered: why
RIG_SEGMENTS = tuple(  # keypoint pairs a person keeps at one distance, for the recovered rig's scale
    (f"{side}_{a}", f"{side}_{b}")
    for side in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
) + (("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"))
RIG_ROUNDS = 2
RIG_FRAMES = 32  # frame sets a self-calibrated run recovers its camera poses from


@dataclass(frozen=True)
class Setup:
    """The cameras a run's stages fit with, settled once before they are built.

    ``mode``: the run's mode as run.json reports it (a self-calibrated run whose poses could not
    be recovered goes on calibration-free); ``stage_mode``: how TTA fits (``calibrated`` once a rig
    is recovered); ``frame_label``: the recovered rig's reference camera, whose frame the world is;
    ``rig``: what run.json reports of the rig (None unless self-calibrated)."""

    cameras: dict[str, CameraModel]
    mode: str
    stage_mode: str
    frame_label: str | None = None
    rig: dict[str, Any] | None = None


def plain_setup(cameras: Mapping[str, CameraModel], mode: str) -> Setup:
    """The setup of a run that recovers no poses: its cameras as ingest gave them (extrinsics already
    dropped where ``mode`` must not use them)."""
    return Setup(dict(cameras), mode, "calibration-free" if mode == "self-calibrated" else mode)


def settle_cameras(
    options: ProcessOptions,
    ingest: IngestOptions,
    models: Models,
    device: str,
    cameras: Mapping[str, CameraModel],
    mode: str,
    total: int | None,
    resuming: bool,
    warnings: list[str],
) -> Setup:
    """A run's cameras: as ``cameras`` are, or, self-calibrated, with the poses recovered from
    ``RIG_FRAMES`` frame sets spread over the run and saved to the output folder's ``RIG_FILE`` (when
    ``resuming``, or in a worker, the ones saved there). Where they cannot be recovered, the run goes
    on calibration-free, one line in ``warnings`` says why and the file records it, so that a resume
    goes on the same way."""
    if mode != "self-calibrated":
        return plain_setup(cameras, mode)
    path = options.output_dir / RIG_FILE
    t0 = time.perf_counter()
    if resuming:
        rig = _saved_rig(path, options.output_dir)
        if isinstance(rig, dict):  # the finished chunks were fitted calibration-free
            return Setup(dict(cameras), "calibration-free", "calibration-free", rig=rig)
        log.info(f"self-calibration: the camera poses in {path} (reference {rig.reference})")
    else:
        found = optional_stage(
            "self-calibration (camera poses from the person)",
            warnings,
            lambda: recover_poses(
                options, models, device, cameras, _sample(options, ingest, total, RIG_FRAMES)
            ),
        )
        if found is None:
            path.write_text(json.dumps({RIG_SKIPPED_KEY: warnings[-1]}))
            rig_info = {RIG_SKIPPED_KEY: warnings[-1], "source": str(path)}
            return Setup(dict(cameras), "calibration-free", "calibration-free", rig=rig_info)
        rig = found
        rig.save(path)
        errors = ", ".join(f"{c} {e:.1f}" for c, e in sorted(rig.median_error_px.items()))
        log.info(
            f"self-calibration: camera poses from {rig.frames} frame sets, world = {rig.reference}'s frame, "
            f"median reprojection px {errors} ({time.perf_counter() - t0:.0f} s)"
        )
    summary = {**rig.summary(), "seconds": round(time.perf_counter() - t0, 2), "source": str(path)}
    return Setup(rig.apply(cameras), mode, "calibrated", rig.reference, summary)


def _saved_rig(path: Path, out: Path) -> Rig | dict[str, Any]:
    """The rig a run saved at ``path``, or what run.json reports where it recorded none could be found."""
    if not path.exists():
        raise ConfigError(
            f"{path} is missing: the finished chunks in {out} were fitted on the poses it held; "
            "pass --overwrite to start again"
        )
    skipped = json.loads(path.read_text()).get(RIG_SKIPPED_KEY)
    if skipped is not None:
        return {RIG_SKIPPED_KEY: skipped, "source": str(path)}
    return Rig.load(path)


def recover_poses(
    options: ProcessOptions,
    models: Models,
    device: str,
    cameras: Mapping[str, CameraModel],
    framesets: Sequence[FrameSet],
) -> Rig:
    """The cameras' extrinsics recovered from the person in ``framesets`` (a sample spread over
    the run; calib/rig.py) from their detections, with the backbone's single-view bodies for
    the person's build. A second round selects the people again with the first round's rig,
    which undoes the left/right swaps no uncalibrated view could see, and adjusts once more
    (``Tracker.sample_people``: the subject, or everyone in view as a correspondence).
    Raises InputError when the sample cannot place a camera."""
    raw = [(fs, models.detector.detect(fs)) for fs in framesets]
    layout = next((p[0].layout for _, d in raw for p in d.per_camera.values() if p), None)
    if layout is None or layout not in models.body_model.layouts():
        raise InputError(f"{options.input}: no person in the frame sets sampled to recover the cameras from")
    names = get_layout(layout).names
    keep = [i for i, n in enumerate(names) if n not in FACE_POINTS]  # view-dependent guesses
    kept = [names[i] for i in keep]
    segments = [(kept.index(a), kept.index(b)) for a, b in RIG_SEGMENTS if a in kept and b in kept]
    tracker = run_tracker(options, "self-calibrated")
    sample = Sample(raw, names, keep)
    confidence = models.tta_config.confidence_threshold
    rig, lengths = None, None
    for _ in range(RIG_ROUNDS):
        posed = cameras if rig is None else rig.apply(cameras)
        chosen = tracker.sample_people(sample, posed, rig is not None, confidence)
        chosen = [
            (fs, d) for fs, d in chosen if sum(sees_subject(d.subject(c)) for c in fs.camera_names) >= 2
        ]
        detections = {c: np.zeros((len(chosen), len(keep), 3)) for c in cameras}
        for f, (_, d) in enumerate(chosen):
            for c in cameras:
                if sees_subject(p := d.subject(c)):
                    detections[c][f] = np.asarray(p.keypoints, dtype=np.float64)[keep]
        if lengths is None:  # the person's build, from the first round's single-view bodies
            bodies, shapes = _body_keypoints(models, device, cameras, chosen, layout, keep)
            lengths = segment_lengths(bodies, segments)
            if options.subject_height_m is not None and len(shapes):
                heights = models.body_model.standing_height(shapes).detach().cpu().double().numpy()
                lengths = lengths * (options.subject_height_m / float(np.median(heights)))
        rig = recover_rig(cameras, detections, segments, lengths, confidence, rig)
    assert rig is not None
    return rig


def _body_keypoints(
    models: Models,
    device: str,
    cameras: Mapping[str, CameraModel],
    chosen: Sequence[tuple[FrameSet, Detections]],
    layout: str,
    keep: Sequence[int],
) -> tuple[dict[str, np.ndarray], torch.Tensor]:
    """camera → ``[F, len(keep), 3]`` the backbone's single-view bodies' ``layout`` points
    ``keep`` in that camera's frame (metres, NaN where the camera has no estimate), and every
    body's shape ``[N, S]`` (on ``device``)."""
    body = models.body_model
    bodies = {c: np.full((len(chosen), len(keep), 3), np.nan) for c in cameras}
    estimates = models.backbone.estimate_batch([fs for fs, _ in chosen], [d for _, d in chosen])
    slots = [(f, est) for f, views in enumerate(estimates) for est in views]
    if not slots:
        return bodies, torch.zeros(0, body.shape_dim, device=device)
    params = [  # every (frame, view) estimate posed in one batch
        torch.as_tensor(np.stack([np.asarray(getattr(est, name)) for _, est in slots]), dtype=torch.float32)
        for name in ("global_orient", "body_pose", "shape", "transl")
    ]
    out = body(*(p.to(device) for p in params), layouts=(layout,), vertex_ids=())
    points = out.keypoints[layout].detach().cpu().double().numpy()[:, keep]
    for (f, est), p in zip(slots, points, strict=True):
        bodies[est.camera][f] = p
    return bodies, params[2].to(device)


def landmark_calibration(
    stages: Pipeline,
    options: ProcessOptions,
    ingest: IngestOptions,
    total: int | None,
    resuming: bool,
    warnings: list[str],
) -> dict[str, Any] | None:
    """The run's landmark self-calibration (tta/landmarks.py) for ``stages``' body model, for
    run.json: computed from ``landmark_frames`` frame sets spread evenly over the run (fitted by
    ``stages``, which are then done with) and saved to the output folder, or, when resuming, the one
    saved there. None where the run does not calibrate. A calibration that fails is skipped with a
    line in ``warnings``: the run keeps the model's own keypoints."""
    config = stages.tta_config
    path = options.output_dir / LANDMARKS_FILE
    if config.landmark_points not in POINT_SCOPES:
        raise ConfigError(
            f"TTA setting landmark_points must be one of {', '.join(POINT_SCOPES)}, "
            f"not {config.landmark_points!r}"
        )
    views = [c for c in stages.cameras if config.views is None or c in config.views]
    if stages.mode != "calibrated" or not config.landmark_calibration:
        return None
    if sum(stages.cameras[c].has_extrinsics for c in views) < 2:
        return None
    if resuming:  # the finished chunks were fitted with the saved calibration, or with none
        if not path.exists():
            return None
        calibration = LandmarkCalibration.load(path)
        apply_landmarks(stages.body_model, calibration)
        log.info(f"landmark calibration: the one in {path} ({len(calibration.terms)} points)")
        return {**calibration.summary(), "source": str(path)}
    t0 = time.perf_counter()
    failed: list[str] = []
    calibration = optional_stage(
        "landmark calibration",
        failed,
        lambda: fit_run_landmarks(stages, _sample(options, ingest, total, config.landmark_frames)),
    )
    seconds = time.perf_counter() - t0
    warnings += failed
    if failed:
        path.unlink(missing_ok=True)
        return {"points": 0, "seconds": round(seconds, 2), "skipped": failed[0]}
    if calibration is None:
        path.unlink(missing_ok=True)  # an older run's file must not reach this run's workers or resumes
        log.info("landmark calibration: too few frame sets see the subject; keeping the model's keypoints")
        return {"points": 0, "seconds": round(seconds, 2)}
    calibration.save(path)
    shifts = sorted(calibration.shift_mm.values())
    log.info(
        f"landmark calibration: {len(calibration.terms)} points from {calibration.frames} frame sets, "
        f"median shift {shifts[len(shifts) // 2]:.0f} mm ({seconds:.0f} s)"
    )
    return {**calibration.summary(), "seconds": round(seconds, 2), "source": str(path)}


def fit_run_landmarks(stages: Pipeline, framesets: Sequence[FrameSet]) -> LandmarkCalibration | None:
    """Fit ``framesets`` (a sample spread over the run), redefine the detector's keypoints where the
    cameras triangulate them (tta/landmarks.py) and use the new definitions from now on. Returns
    the ``LandmarkCalibration``, or None when the sample gives too little to calibrate on."""
    scratch = RunStats()
    timer = Timer(RunStats())
    items, _, _ = stages.detect(framesets, scratch, timer, want_images=False)
    # an unconverged first fit would teach its own errors as landmark offsets
    fit = stages.tta_config.with_overrides(steps=stages.tta_config.landmark_fit_steps())
    results = stages.estimate_and_fuse(items, scratch, timer, fit) if items else []
    if not results:
        return None
    # one group, unless frames failed; with several people, every person's frames teach
    group, result = max(results, key=lambda gr: gr[1].num_frames)
    dets = [it.detections for it in group]
    layout = next((p.layout for d in dets for c in d.per_camera if (p := d.subject(c))), None)
    if layout is None or layout not in stages.body_model.layouts():
        return None
    config = stages.tta_config
    views = [v for v in result.view_names if stages.cameras[v].has_extrinsics]
    targets = triangulated_targets(dets, stages.cameras, views, layout, config.confidence_threshold)
    skeleton = result.joints3d[:, -(stages.body_model.num_body_joints + 1) :]
    points = scope_points(config.landmark_points, layout)
    calibration = calibrate_landmarks(
        stages.body_model, result.vertices, skeleton, targets, layout, config.landmark_ridge, points
    )
    if calibration is not None:
        apply_landmarks(stages.body_model, calibration)
    return calibration


def _sample(options: ProcessOptions, ingest: IngestOptions, total: int | None, n: int) -> list[FrameSet]:
    """``n`` frame sets spread evenly over the run (the first ``n`` when its length is unknown);
    images are decoded only for the frame sets kept."""
    n = max(1, n)
    wanted = (
        set(np.linspace(0, total - 1, n).round().astype(int)) if isinstance(total, int) else set(range(n))
    )
    sample = open_recording(options.input, ingest).iter_framesets()
    return [fs for i, fs in enumerate(itertools.islice(sample, max(wanted) + 1)) if i in wanted]
