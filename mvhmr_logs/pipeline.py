"""``mvhmr-logs process``: stream FrameSets through detect → subject selection → backbone → TTA → export.

With ``--max-people N`` > 1 (calibrated runs) up to N people are tracked under
their own person ids (track/people.py); each person in each frame set is one
row of the backbone's and the TTA's batch.

Frame sets are processed in chunks of ``batch_frames`` (memory bounded whatever
the recording length); each finished chunk is written to tracks.parquet,
traces.parquet and run.rrd before the next starts, so an interrupted run keeps
its finished chunks and the same command resumes after the last one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.config import TTAConfig, resolve_tta
from mvhmr_logs.detect.base import Detector
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.export.chunked import ChunkRecord, FrameRangeReader, chunk_predecessors, plan_chunks
from mvhmr_logs.export.options import ProcessOptions
from mvhmr_logs.export.outdir import prepare_output_dir
from mvhmr_logs.export.parquet import TraceRows, TracksWriter, finite_rows, tracks_metadata
from mvhmr_logs.export.rrd import APPLICATION_ID, BodyVisual, FrameVisual, RrdWriter, frame_name, thumbnail
from mvhmr_logs.export.runinfo import RunStats, write_run_json
from mvhmr_logs.track.stitching import ENDS_KEY, SEGMENT_KEY, person_ends
from mvhmr_logs.export.views import reproject_all
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.ingest.bad_frames import decode_warnings, drop_undecodable_views
from mvhmr_logs.tta.landmarks import FACE_POINTS
from mvhmr_logs.types import BodyTrackRow, CameraModel, Detections, FrameSet, LazyImage

MIN_KEYPOINT_CONFIDENCE = 0.5
MIN_CONFIDENT_KEYPOINTS = 6  # a view "sees" the subject with at least this many confident keypoints


LANDMARKS_FILE = "landmarks.json"  # the run's landmark self-calibration, reused on resume
RIG_FILE = "rig.json"  # a self-calibrated run's recovered camera poses, reused on resume
RIG_SKIPPED_KEY = "skipped"  # rig.json of a run whose poses could not be recovered: why
LOCK_FILE = ".lock"  # held by the process that owns the run
PEOPLE_KEY = "people"  # a chunk record's subject selector or people tracker state
DETECTOR_KEY = "detector"  # a chunk record's detector tracking state (BlazePose's tracked crops)
FOLLOWS = "follows"  # take_up_tracking: this process fitted the chunk just before
NEW_SEGMENT = "new segment"  # take_up_tracking: the chunk before is another process's
RIG_SEGMENTS = tuple(  # keypoint pairs a person keeps at one distance, for the recovered rig's scale
    (f"{side}_{a}", f"{side}_{b}")
    for side in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
) + (("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"))
RIG_ROUNDS = 2
RIG_FRAMES = 32  # frame sets a self-calibrated run recovers its camera poses from
LANDMARK_MIN_STEPS = 100  # TTA steps of the fit the calibration learns from, whatever --steps says


class SimulatedCrash(RuntimeError):
    """Raised by ``fail_after_chunks`` (tests only) to stand for a killed process."""


@dataclass
class ProcessResult:
    """What ``process`` did: the output folder, run.json's content, whether it resumed."""

    out_dir: Path
    run: dict[str, Any]
    resumed_after_frame: int | None


def resolve_device(name: str) -> str:
    """``auto`` → ``cuda`` when available, else ``cpu``; explicit names are checked."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: CUDA is not available on this machine")
    return name


def resolve_mode(mode: str, cameras: dict[str, CameraModel]) -> str:
    """``auto`` → calibrated when every camera has extrinsics, else calibration-free."""
    has_all = bool(cameras) and all(c.has_extrinsics for c in cameras.values())
    if mode == "auto":
        return "calibrated" if has_all else "calibration-free"
    if mode == "calibrated" and not has_all:
        missing = ", ".join(n for n, c in cameras.items() if not c.has_extrinsics)
        raise ConfigError(f"--mode calibrated: no extrinsics for camera(s) {missing} (use calibration-free)")
    return mode


class _Timer:
    def __init__(self, stats: RunStats) -> None:
        self.stats = stats

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stats.timings_s[stage] += time.perf_counter() - start


def optional_stage(stage: str, warnings: list[str], say: Any, work: Any, *args: Any) -> Any:
    """``work(*args)``, or None when it fails: an optional stage (landmark calibration, rig recovery,
    stitching) never ends a run. The failure becomes one line in ``warnings`` (run.json) and on the
    console, and the run goes on with the plain path. Setting errors (``ConfigError``) still end it."""
    try:
        return work(*args)
    except ConfigError:
        raise
    except Exception as error:  # noqa: BLE001 - any failure of an optional stage is survivable
        kind = type(error).__name__.lstrip("_")
        reason = " ".join(str(error).split()) or kind
        text = f"{stage} skipped ({kind}: {reason[:200]}); going on without it"
        warnings.append(text)
        say(f"warning: {text}")
        return None


def _sees_subject(det: Any) -> bool:
    if det is None:
        return False
    conf = np.nan_to_num(np.asarray(det.keypoints, dtype=np.float64)[:, 2])
    return int((conf >= MIN_KEYPOINT_CONFIDENCE).sum()) >= MIN_CONFIDENT_KEYPOINTS


@dataclass(frozen=True)
class _Item:
    """One person in one frame set, one row of the backbone's and the TTA's batch: ``detections``
    hold that person alone (first) in each view that sees them."""

    frameset: FrameSet
    detections: Detections
    person_id: int


class Pipeline:
    """The stages of one run, built once; ``process_chunk`` turns frame sets into rows and visuals."""

    def __init__(
        self,
        options: ProcessOptions,
        cameras: dict[str, CameraModel],
        mode: str,
        device: str,
        body_model: BodyModel,
        detector: Detector,
        backbone: Backbone,
        tta_config: TTAConfig,
    ) -> None:
        self.options = options
        self.cameras = cameras
        # self-calibrated runs: the recovered rig's reference camera, whose frame the world is
        self.frame_label: str | None = None
        self.mode = mode
        self.device = device
        self.body_model = body_model
        self.detector = detector
        self.backbone = backbone
        self.tta_config = tta_config
        self._selector: Any = None
        # restored on resume, taken up by the selector (one person) or the people tracker
        self._people_state: dict[str, Any] | None = None
        # the tracking segment (track/stitching.py) this process's tracker is in; first: ids are final
        self.segment: dict[str, Any] = {"start": 0, "first": True}
        self._observers: dict[str, Any] = {}  # layout → ObservedJoints, made on first use

    def select(self, frameset: FrameSet, detections: Detections) -> dict[int, Detections]:
        """Person id → that person's detections (first in each view that sees them): subject selection
        across views and time and left/right swap fixing (the detect room's); with ``max_people`` > 1
        every person tracked (track/people.py), else the one subject, id 0."""
        if self._selector is None:
            from mvhmr_logs.body.keypoints import get_layout
            from mvhmr_logs.track.people import PeopleTracker
            from mvhmr_logs.track.selection import SubjectSelector

            layout = next((p[0].layout for p in detections.per_camera.values() if p), None)
            if layout is None:
                return {} if self.options.max_people > 1 else {0: detections}
            names = get_layout(layout).names
            if self.options.max_people > 1:
                self._selector = PeopleTracker(names, self.options.max_people)
            else:
                self._selector = SubjectSelector(names)
            if self._people_state is not None:
                self._selector.restore(self._people_state)
        if self.options.max_people > 1:
            return self._selector.update(detections, self.cameras)
        return {0: self._selector.update(detections, self.cameras)}

    def people_state(self) -> dict[str, Any] | None:
        """The subject selector's or people tracker's state after the frame sets so far, for a resume."""
        return self._selector.state() if self._selector is not None else self._people_state

    def restore_people(self, state: dict[str, Any] | None) -> None:
        """Go on tracking the people of ``state`` (``people_state`` of the last finished chunk)."""
        self._selector, self._people_state = None, state

    def take_up_tracking(self, first_frame: int, before: ChunkRecord | None | str) -> None:
        """Where the tracking of the chunk starting at ``first_frame`` comes from: ``before`` the
        finished chunk just before it (go on with its people, the detector's tracked crops and the
        tracking segment, so a resumed run detects and selects as an uninterrupted one), None (the chunk
        begins the run: the run's first segment), or ``FOLLOWS`` (this process fitted the chunk just
        before: nothing changes). Anything else starts a new segment, whose ids are stitched on
        (track/stitching.py)."""
        if before == FOLLOWS:
            return
        if isinstance(before, ChunkRecord):
            self.restore_people(before.info.get(PEOPLE_KEY))
            if DETECTOR_KEY in before.info:  # records of older runs have none: tracking starts afresh
                self.detector.restore(before.info[DETECTOR_KEY])
            self.segment = before.info.get(SEGMENT_KEY, {"start": before.first_frame, "first": True})
        else:
            self.restore_people(None)
            self.segment = {"start": int(first_frame), "first": before is None}

    def process_chunk(
        self, framesets: Sequence[FrameSet], stats: RunStats, timer: _Timer, want_images: bool
    ) -> tuple[list[BodyTrackRow], list[TraceRows], list[FrameVisual], Any]:
        """Rows, loss traces and visuals of one chunk (frames with no usable subject give nothing)."""
        items, all_det, images = self._detect(framesets, stats, timer, want_images)
        rows: list[BodyTrackRow] = []
        traces: list[TraceRows] = []
        results = self._estimate_and_fuse(items, stats, timer) if items else []
        fused: dict[tuple[int, int], tuple[Any, int]] = {}
        for group, result in results:
            group_rows, group_traces = self._rows(group, result, stats)
            rows += group_rows
            traces += group_traces
            fused.update({(it.frameset.frame_index, it.person_id): (result, f) for f, it in enumerate(group)})
        visuals = self._visuals(framesets, all_det, images, fused)
        return rows, traces, visuals, (results[0][1] if results else None)

    def calibrate_landmarks(self, framesets: Sequence[FrameSet], timer: _Timer) -> Any:
        """Fit ``framesets`` (a sample spread over the run), redefine the detector's keypoints where the
        cameras triangulate them (tta/landmarks.py) and use the new definitions from now on. Returns
        the ``LandmarkCalibration``, or None when the sample gives too little to calibrate on."""
        from mvhmr_logs.tta.landmarks import (
            apply_landmarks,
            calibrate_landmarks,
            scope_points,
            triangulated_targets,
        )

        scratch = RunStats()
        items, _, _ = self._detect(framesets, scratch, timer, want_images=False)
        self.restore_people(None)  # the run's own subject tracking starts afresh
        # an unconverged first fit would teach its own errors as landmark offsets
        fit = self.tta_config.with_overrides(steps=max(self.tta_config.steps, LANDMARK_MIN_STEPS))
        results = self._estimate_and_fuse(items, scratch, timer, fit) if items else []
        if not results:
            return None
        # one group, unless frames failed; with several people, every person's frames teach
        group, result = max(results, key=lambda gr: gr[1].num_frames)
        dets = [it.detections for it in group]
        layout = next((p.layout for d in dets for c in d.per_camera if (p := d.subject(c))), None)
        if layout is None or layout not in self.body_model.layouts():
            return None
        views = [v for v in result.view_names if self.cameras[v].has_extrinsics]
        targets = triangulated_targets(
            dets, self.cameras, views, layout, self.tta_config.confidence_threshold
        )
        skeleton = result.joints3d[:, -(self.body_model.num_body_joints + 1) :]
        points = scope_points(self.tta_config.landmark_points, layout)
        calibration = calibrate_landmarks(
            self.body_model,
            result.vertices,
            skeleton,
            targets,
            layout,
            self.tta_config.landmark_ridge,
            points,
        )
        if calibration is not None:
            apply_landmarks(self.body_model, calibration)
        return calibration

    def recover_rig(self, framesets: Sequence[FrameSet]) -> Any:
        """The cameras' extrinsics recovered from the person in ``framesets`` (a sample spread over
        the run; calib/rig.py) from their detections, with the backbone's single-view bodies for
        the person's build. A second round selects the subject again with the first round's rig,
        which undoes the left/right swaps no uncalibrated view could see, and adjusts once more.
        With ``max_people`` > 1 every person in view is a correspondence: the first round pairs
        people across cameras by epipolar geometry (track/association.py), the second by
        triangulation on the first round's rig (``PeopleTracker``, each frame set on its own).
        Raises InputError when the sample cannot place a camera."""
        from mvhmr_logs.calib.rig import recover_rig, segment_lengths

        raw = [(fs, self.detector.detect(fs)) for fs in framesets]
        layout = next((p[0].layout for _, d in raw for p in d.per_camera.values() if p), None)
        if layout is None or layout not in self.body_model.layouts():
            raise InputError(
                f"{self.options.input}: no person in the frame sets sampled to recover the cameras from"
            )
        names = get_layout(layout).names
        keep = [i for i, n in enumerate(names) if n not in FACE_POINTS]  # view-dependent guesses
        kept = [names[i] for i in keep]
        segments = [(kept.index(a), kept.index(b)) for a, b in RIG_SEGMENTS if a in kept and b in kept]
        rig, lengths = None, None
        for _ in range(RIG_ROUNDS):
            chosen = self._rig_correspondences(raw, names, keep, rig)
            chosen = [
                (fs, d) for fs, d in chosen if sum(_sees_subject(d.subject(c)) for c in fs.camera_names) >= 2
            ]
            detections = {c: np.zeros((len(chosen), len(keep), 3)) for c in self.cameras}
            for f, (_, d) in enumerate(chosen):
                for c in self.cameras:
                    if _sees_subject(p := d.subject(c)):
                        detections[c][f] = np.asarray(p.keypoints, dtype=np.float64)[keep]
            if lengths is None:  # the person's build, from the first round's single-view bodies
                bodies, shapes = self._body_keypoints(chosen, layout, keep)
                lengths = segment_lengths(bodies, segments)
                if self.options.subject_height_m is not None and len(shapes):
                    heights = self.body_model.standing_height(shapes).detach().cpu().double().numpy()
                    lengths = lengths * (self.options.subject_height_m / float(np.median(heights)))
            rig = recover_rig(
                self.cameras, detections, segments, lengths, self.tta_config.confidence_threshold, rig
            )
        return rig

    def _rig_correspondences(
        self, raw: Sequence[tuple[FrameSet, Detections]], names: Sequence[str], keep: Sequence[int], rig: Any
    ) -> list[tuple[FrameSet, Detections]]:
        """One (frame set, detections) per person and frame set of the sample, that person first in
        every view that has them: the subject (one person), or everyone paired across the cameras
        (``max_people`` > 1), with ``rig``'s cameras when there is one, else without extrinsics."""
        from mvhmr_logs.track.association import associate_people
        from mvhmr_logs.track.people import PeopleTracker
        from mvhmr_logs.track.selection import SubjectSelector

        cameras = self.cameras if rig is None else rig.apply(self.cameras)
        if self.options.max_people == 1:
            selector = SubjectSelector(names)
            return [(fs, selector.update(det, cameras)) for fs, det in raw]
        if rig is not None:
            return [
                (fs, people)
                for fs, det in raw
                for people in PeopleTracker(names, self.options.max_people).update(det, cameras).values()
            ]

        def everyone(det: Detections, camera: str) -> np.ndarray:  # [P, len(keep), 3]
            found = [np.asarray(p.keypoints)[keep] for p in det.per_camera.get(camera, ())]
            return np.asarray(found).reshape(-1, len(keep), 3)

        people = {c: [everyone(det, c) for _, det in raw] for c in self.cameras}
        _, slots = associate_people(cameras, people, self.tta_config.confidence_threshold)
        return [
            (
                raw[slot.frame][0],
                Detections(
                    raw[slot.frame][1].frame_index,
                    {c: (raw[slot.frame][1].per_camera[c][i],) for c, i in slot.persons.items()},
                ),
            )
            for slot in slots
        ]

    def _body_keypoints(
        self, chosen: Sequence[tuple[FrameSet, Detections]], layout: str, keep: Sequence[int]
    ) -> tuple[dict[str, np.ndarray], torch.Tensor]:
        """camera → ``[F, len(keep), 3]`` the backbone's single-view bodies' ``layout`` points
        ``keep`` in that camera's frame (metres, NaN where the camera has no estimate), and every
        body's shape ``[N, S]`` (on the run's device)."""
        bodies = {c: np.full((len(chosen), len(keep), 3), np.nan) for c in self.cameras}
        estimates = self.backbone.estimate_batch([fs for fs, _ in chosen], [d for _, d in chosen])
        slots = [(f, est) for f, views in enumerate(estimates) for est in views]
        if not slots:
            return bodies, torch.zeros(0, self.body_model.shape_dim, device=self.device)
        params = [  # every (frame, view) estimate posed in one batch
            torch.as_tensor(
                np.stack([np.asarray(getattr(est, name)) for _, est in slots]), dtype=torch.float32
            )
            for name in ("global_orient", "body_pose", "shape", "transl")
        ]
        out = self.body_model(*(p.to(self.device) for p in params), layouts=(layout,), vertex_ids=())
        points = out.keypoints[layout].detach().cpu().double().numpy()[:, keep]
        for (f, est), p in zip(slots, points, strict=True):
            bodies[est.camera][f] = p
        return bodies, params[2].to(self.device)

    def _detect(
        self, framesets: Sequence[FrameSet], stats: RunStats, timer: _Timer, want_images: bool
    ) -> tuple[list[_Item], dict[int, dict[int, Detections]], dict[int, dict[str, np.ndarray]]]:
        """Detection and subject selection: each person seen in enough views in each frame set (frame
        order, then person id), every frame set's people (id → detections) and, with ``want_images``,
        its images as run.rrd will log them (thumbnails with ``--rrd-images thumb``). Only those are
        held for the chunk: the frame sets handed on keep their lazy images, so a chunk never holds
        its full decoded frames."""
        items: list[_Item] = []
        images: dict[int, dict[str, np.ndarray]] = {}
        all_det: dict[int, dict[int, Detections]] = {}
        keep = thumbnail if self.options.rrd_images == "thumb" else (lambda image: image)
        for source in framesets:
            source = drop_undecodable_views(source, stats.skip)  # a bad image costs its view only
            if not source.images:
                continue
            fs, decoded = source, {}
            if want_images:  # decode once, for the detector and for run.rrd
                fs = _caching_images(source, decoded)
            with timer("detect"):
                people = self.select(fs, self.detector.detect(fs))
            all_det[fs.frame_index] = people
            if want_images and self.options.in_rrd(fs.frame_index):
                images[fs.frame_index] = {c: keep(fs.images[c].decode()) for c in fs.images}
            usable, anyone = [], False
            for person_id, det in people.items():
                seen = [c for c in fs.camera_names if _sees_subject(det.subject(c))]
                anyone |= bool(seen)
                if len(seen) >= self.options.min_views:
                    # only the views that see the person go on
                    per_camera = {c: (det.per_camera[c] if c in seen else ()) for c in det.per_camera}
                    usable.append(_Item(source, Detections(det.frame_index, per_camera), person_id))
                    for c in fs.camera_names:
                        if c not in seen:
                            stats.drop_view(c, _unseen_reason(det.subject(c)))
            if not anyone:
                stats.skip("no person detected")
            elif not usable:
                stats.skip(f"subject seen in fewer than {self.options.min_views} views")
            items += usable
        return items, all_det, images

    def _estimate_and_fuse(
        self,
        items: list[_Item],
        stats: RunStats,
        timer: _Timer,
        config: TTAConfig | None = None,
    ) -> list[tuple[list[_Item], Any]]:
        """Backbone + TTA on the whole chunk, a TTA result row per item (in order); if an item makes
        that fail (a user-level input problem), item by item, skipping (and counting) those that fail."""
        try:
            with timer("backbone"):
                estimates = self.backbone.estimate_batch(
                    [it.frameset for it in items], [it.detections for it in items]
                )
            estimates, dropped = _finite_estimates(items, estimates)
            with timer("tta"):
                fused = [(items, self._fuse(items, estimates, config or self.tta_config))]
            for camera, reason in dropped:
                stats.drop_view(camera, reason)
            return fused
        except InputError:
            if len(items) == 1:
                raise
        out = []
        for item in items:
            try:
                out += self._estimate_and_fuse([item], stats, timer, config)
            except InputError as error:
                stats.skip(f"estimate failed: {str(error)[:120]}")
        return out

    def _fuse(self, items: Sequence[_Item], estimates: Sequence[Sequence[Any]], config: TTAConfig) -> Any:
        from mvhmr_logs.tta import run_tta
        from mvhmr_logs.tta.batch import build_batch

        frames = [
            (self._cameras_of(it.frameset), it.detections, est)
            for it, est in zip(items, estimates, strict=True)
        ]
        # each item holds its person first in every view: the backbone numbered them 0
        batch = build_batch(
            frames, self.body_model, view_names=sorted(self.cameras), person_id=0, device=self.device
        )
        # calibration-free: TTA expresses each frame in its first present view (sorted names), i.e.
        # the same camera whenever that one sees the subject; every row names its frame anyway
        reference = None
        return run_tta(
            self.backbone,
            self.body_model,
            batch,
            config,
            mode=self.mode,
            device=self.device,
            reference_camera=reference,
        )

    def _cameras_of(self, fs: FrameSet) -> dict[str, CameraModel]:
        """The frame set's cameras, with the recovered rig's poses in a self-calibrated run."""
        if self.frame_label is None:
            return dict(fs.cameras)
        return {c: self.cameras.get(c, camera) for c, camera in fs.cameras.items()}

    def _rows(
        self, items: Sequence[_Item], result: Any, stats: RunStats
    ) -> tuple[list[BodyTrackRow], list[TraceRows]]:
        """A track row and a loss trace per item; ``result`` row f is ``items[f]``."""
        import roma

        rows, traces = [], []
        for f, item in enumerate(items):
            frame_index, fs = int(result.frame_indices[f]), item.frameset
            assert frame_index == fs.frame_index, "TTA results keep their batch's order"
            go = roma.rotmat_to_rotvec(torch.as_tensor(result.global_orient[f], dtype=torch.float64)).numpy()
            bp = roma.rotmat_to_rotvec(torch.as_tensor(result.body_pose[f], dtype=torch.float64)).numpy()
            views = result.views_used(f)
            observed = self._observed_joints(item.detections, views, result.joints3d.shape[1])
            rows.append(
                BodyTrackRow(
                    frame_index=frame_index,
                    timestamp_ns=int(fs.timestamp_ns),
                    person_id=item.person_id,
                    body_model=result.body_model,
                    frame_of_reference=self.frame_label or result.frame_of_reference[f],
                    global_orient=go,
                    body_pose=bp.reshape(-1),
                    shape=np.asarray(result.shape[f]),
                    transl=np.asarray(result.transl[f]),
                    joints3d=np.asarray(result.joints3d[f]),
                    views=views,
                    reprojection_error_px=result.mean_reprojection_error_px(f),
                    tta_steps=int(result.steps),
                    loss_final=float(result.loss_final[f]),
                    joints_observed=observed,
                )
            )
            losses = {name: result.traces[f, :, k] for k, name in enumerate(result.term_names)}
            losses["total"] = result.traces[f].sum(axis=1)
            traces.append(TraceRows(frame_index, item.person_id, losses))
            for v, cam in enumerate(result.view_names):
                if result.view_mask[f, v]:
                    stats.add_view_error(cam, float(result.reprojection_error_px[f, v]))
        return rows, traces

    def _observed_joints(self, detections: Detections, views: Sequence[str], num_joints: int) -> np.ndarray:
        """``[num_joints]`` which of a row's ``joints3d`` the person's detections in ``views`` saw
        (body/observed.py); none where the detector's layout is not the body model's."""
        from mvhmr_logs.body.observed import ObservedJoints

        seen = [p for c in views if (p := detections.subject(c)) is not None]
        if not seen or seen[0].layout not in self.body_model.layouts():
            return np.zeros(num_joints, dtype=bool)
        layout = seen[0].layout
        if layout not in self._observers:
            self._observers[layout] = ObservedJoints(self.body_model, layout)
        mask = self._observers[layout].mask(
            [np.asarray(p.keypoints) for p in seen], self.tta_config.confidence_threshold
        )
        assert mask.shape == (num_joints,), "joints3d is the 17 COCO points, then the skeleton"
        return mask

    def _visuals(
        self,
        framesets: Sequence[FrameSet],
        detections: dict[int, dict[int, Detections]],
        images: dict[int, dict[str, np.ndarray]],
        fused: dict[tuple[int, int], tuple[Any, int]],
    ) -> list[FrameVisual]:
        """What run.rrd shows, per frame set it shows (``ProcessOptions.in_rrd``); ``fused`` maps a
        (frame index, person id) to (TTA result, its position). 2D keypoints: (persons, K, ·) per view."""
        coco = 17
        out = []
        for fs in framesets:
            if not self.options.in_rrd(fs.frame_index):
                continue
            people = detections[fs.frame_index]
            detected_by_view: dict[str, list[np.ndarray]] = {}
            fitted_by_view: dict[str, list[np.ndarray]] = {}
            detected_ids: dict[str, list[int]] = {}
            fitted_ids: dict[str, list[int]] = {}
            bodies = []
            for person_id, det in people.items():
                for c in fs.camera_names:
                    if (p := det.subject(c)) is not None:
                        detected_by_view.setdefault(c, []).append(np.asarray(p.keypoints))
                        detected_ids.setdefault(c, []).append(person_id)
                if (fs.frame_index, person_id) in fused:
                    result, f = fused[fs.frame_index, person_id]
                    ref = result.frame_of_reference[f]
                    for c, uv in reproject_all(self.cameras, result.joints3d[f][:coco], ref).items():
                        fitted_by_view.setdefault(c, []).append(uv)
                        fitted_ids.setdefault(c, []).append(person_id)
                    label = self.frame_label or ref
                    bodies.append(BodyVisual(person_id, label, result.joints3d[f], result.vertices[f]))
            detected = {c: np.stack(v) for c, v in detected_by_view.items()}
            fitted = {c: np.stack(v) for c, v in fitted_by_view.items()}
            out.append(
                FrameVisual(
                    frame_index=fs.frame_index,
                    timestamp_ns=fs.timestamp_ns,
                    images=images.get(fs.frame_index, {}),
                    detected=detected,
                    fitted=fitted,
                    bodies=bodies,
                    fitted_layout="coco17",  # joints3d's first 17 (TTAResult)
                    detected_ids=detected_ids,
                    fitted_ids=fitted_ids,
                )
            )
        return out


def _unseen_reason(person: Any) -> str:
    """Why a fitted person's view takes no part: not detected there, or too little of them seen."""
    if person is None:
        return "person not detected in this view"
    return f"fewer than {MIN_CONFIDENT_KEYPOINTS} keypoints with confidence {MIN_KEYPOINT_CONFIDENCE} or more"


def _finite_estimates(
    items: Sequence[_Item], estimates: Sequence[Sequence[Any]]
) -> tuple[list[list[Any]], list[tuple[str, str]]]:
    """Each item's single-view estimates without the non-finite ones (one bad view must not turn
    the fused body to NaN), and (camera, reason) for every view of an item left without an estimate."""
    kept: list[list[Any]] = []
    dropped: list[tuple[str, str]] = []
    for item, views in zip(items, estimates, strict=True):
        good = [e for e in views if _finite_estimate(e)]
        dropped += [(e.camera, "non-finite single-view estimate") for e in views if not _finite_estimate(e)]
        with_estimate = {e.camera for e in views}
        dropped += [
            (c, "no single-view estimate (too few keypoints for the backbone)")
            for c, persons in item.detections.per_camera.items()
            if persons and c not in with_estimate
        ]
        kept.append(good)
    return kept, dropped


def _finite_estimate(estimate: Any) -> bool:
    params = [getattr(estimate, name) for name in ("global_orient", "body_pose", "shape", "transl")]
    state = [v for v in estimate.state.values() if isinstance(v, torch.Tensor | np.ndarray)]
    return all(bool(np.isfinite(np.asarray(torch.as_tensor(v).detach().cpu())).all()) for v in params + state)


def _caching_images(fs: FrameSet, cache: dict[str, np.ndarray]) -> FrameSet:
    """``fs`` whose images decode at most once (into ``cache``)."""

    def cached(name: str, lazy: LazyImage) -> LazyImage:
        def decode() -> np.ndarray:
            if name not in cache:
                cache[name] = lazy.decode()
            return cache[name]

        return LazyImage(decode, lazy.encoding, lazy.width, lazy.height)

    return dataclasses.replace(fs, images={n: cached(n, im) for n, im in fs.images.items()})


def _recording_id(path: Path) -> str:
    """A stable Rerun recording id for one input file (to merge with ``rerun mcap convert`` of it)."""
    path = Path(path).resolve()
    digest = hashlib.sha1(f"{path.name}:{path.stat().st_size}".encode()).hexdigest()[:12]
    return f"mvhmr-{path.stem}-{digest}"


def _planned_chunks(
    framesets: Iterator[FrameSet], plan: Sequence[tuple[int, int]], stats: RunStats, timer: _Timer
) -> Iterator[list[FrameSet]]:
    """The frame sets of each planned ``(first_frame, last_frame)`` chunk, in order; frame sets outside
    the plan are passed over unread (their images stay undecoded). A recording that ends early
    gives a last, shorter chunk of what was read."""
    ranges = iter(plan)
    current = next(ranges, None)
    chunk: list[FrameSet] = []
    while current is not None:
        with timer("ingest"):
            fs = next(framesets, None)
        if fs is None:
            break
        if fs.frame_index < current[0]:
            continue
        chunk.append(fs)
        if fs.frame_index >= current[1]:
            yield chunk
            chunk, current = [], next(ranges, None)
    if chunk:
        yield chunk


def _build_stages(
    options: ProcessOptions, cameras: dict[str, CameraModel], device: str, mode: str
) -> Pipeline:
    from mvhmr_logs.backbones.factory import make_backbone
    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.detect import make_detector

    body = load_body_model(options.body_model, smpl_model_path=options.smpl_model, device=device)
    detector = make_detector(
        options.detector,
        models_dir=options.models_dir,
        weights=options.detector_weights,
        max_people=options.max_people,
        recording=options.input,
        flip_test=options.uses_flip_test(),
    )
    paths = {"checkpoint": options.checkpoint} if options.checkpoint is not None else {}
    tta = resolve_tta(
        options.backbone, options.tta, preset=options.preset, component=options.component, steps=options.steps
    )
    backbone = make_backbone(options.backbone, body, device=device, component=tta.component, **paths)
    return Pipeline(options, cameras, mode, device, body, detector, backbone, tta)


@dataclass
class _Run:
    """What one process opens for a run: the recording, the stages, the writers. The run's owner
    merges the outputs; a distributed worker (``owner`` False) only writes its chunks' parts."""

    options: ProcessOptions
    ingest: IngestOptions
    rec: Any
    mode: str
    device: str
    cameras: dict[str, CameraModel]
    stages: Pipeline | None
    tracks: TracksWriter
    rrd: RrdWriter
    warnings: list[str] = dataclasses.field(default_factory=list)  # optional stages skipped, for run.json

    @property
    def out(self) -> Path:
        return self.options.output_dir


def _open_run(options: ProcessOptions, owner: bool) -> _Run:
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
    if options.subject_height_m is not None and mode != "self-calibrated":
        raise ConfigError(
            f"--subject-height gives a self-calibrated rig its scale, and {options.input} runs {mode}; "
            "drop it or use --mode self-calibrated"
        )
    if options.max_people > 1 and mode == "calibration-free":
        raise ConfigError(
            f"--max-people {options.max_people}: telling people apart across views needs camera poses "
            f"(recorded, or --mode self-calibrated), and {options.input} runs {mode}; use --max-people 1"
        )
    cameras = dict(rec.cameras)
    if mode in ("calibration-free", "self-calibrated"):  # nothing of ours may use extrinsics then
        cameras = {
            n: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None) for n, c in cameras.items()
        }
    stages = _build_stages(
        options, cameras, device, "calibration-free" if mode == "self-calibrated" else mode
    )
    body = stages.body_model
    source = {
        "path": str(Path(options.input).resolve()),
        "size_bytes": Path(options.input).stat().st_size,
        "cameras": sorted(rec.cameras),
    }
    metadata = tracks_metadata(
        config=options.config(),
        source=source,
        joint_names=_joint_names(body),
        body_pose_joint_names=body.body_pose_joint_names,
        shape_names=body.shape_names,
    )
    several = options.max_people > 1
    tracks = TracksWriter(options.output_dir, metadata, consolidate=owner, several_people=several)
    tracks.check_resumable()
    reference = "world" if mode == "calibrated" else frame_name(cameras[sorted(cameras)[0]])
    rrd = RrdWriter(
        options.output_dir,
        cameras=cameras,
        joint_names=_joint_names(body),
        faces=body.faces.cpu().numpy(),
        images=options.rrd_images,
        recording_id=_recording_id(options.input),
        reference_frame=reference,
        merge=owner,
    )
    return _Run(options, ingest, rec, mode, device, cameras, stages, tracks, rrd)


def _run_chunk(
    run: _Run, chunk: Sequence[FrameSet], index: int, ingest_s: float, before: ChunkRecord | None | str
) -> RunStats:
    """Fit one chunk and write its parts (run.rrd's first, the tracks part, the resume record,
    last); returns the chunk's counters. ``ingest_s``: the time spent reading it; ``before``: what
    the chunk's tracking follows (``Pipeline.take_up_tracking``)."""
    stats = RunStats()
    ctimer = _Timer(stats)
    t_chunk = time.perf_counter()
    stats.framesets_read = len(chunk)
    stats.timings_s["ingest"] = ingest_s
    stats.timings_s["total"] += ingest_s
    assert run.stages is not None, "a run's owner hands its stages back only when workers fit"
    run.stages.take_up_tracking(chunk[0].frame_index, before)
    rows, traces, visuals, result = run.stages.process_chunk(
        chunk, stats, ctimer, want_images=run.options.rrd_images != "none"
    )
    if result is not None:
        run.tracks.set_joint_names(result.joint_names)
    fused_rows = len(rows)
    # a later tracking segment's ids are its own until the owner stitches them (track/stitching.py),
    # so its bodies and loss curves reach run.rrd from the stitched tracks (_log_stitched_people)
    ids_final = run.options.max_people == 1 or run.stages.segment["first"]
    with ctimer("export"):
        rows, traces = finite_rows(rows, traces, run.tracks.nan_report)
        finite = {(r.frame_index, r.person_id) for r in rows}
        run.rrd.begin_chunk(chunk[0].frame_index)
        for visual in visuals:
            # a dropped (non-finite) fit hides that frame set's fits, every person's
            if any((visual.frame_index, b.person_id) not in finite for b in visual.bodies):
                visual.bodies, visual.fitted = (), {}
            if not ids_final:
                visual.bodies = ()
            run.rrd.log_frame(visual)
        stamps = {v.frame_index: v.timestamp_ns for v in visuals}
        for tr in traces:
            if tr.frame_index in stamps and ids_final:  # the frame sets run.rrd shows
                run.rrd.log_losses(tr.frame_index, stamps[tr.frame_index], tr.person_id, tr.losses)
        run.rrd.end_chunk()
    dropped = fused_rows - len(rows)
    if dropped:
        stats.skip("non-finite result (dropped)", dropped)
    stats.rows = len(rows)
    stats.framesets_used = len({r.frame_index for r in rows})
    stats.timings_s["total"] += time.perf_counter() - t_chunk
    info = stats.to_json()
    # where a resume picks the detector's tracked crops and the people up again
    info[DETECTOR_KEY] = run.stages.detector.state()
    info[PEOPLE_KEY] = run.stages.people_state()
    if run.options.max_people > 1:  # what stitching needs
        info[SEGMENT_KEY] = dict(run.stages.segment)
        info[ENDS_KEY] = person_ends(rows)
    record = ChunkRecord(index, chunk[0].frame_index, chunk[-1].frame_index, info)
    run.tracks.write_chunk(record, rows, traces)
    return stats


def process_chunks(
    options: ProcessOptions, plan: Sequence[tuple[int, int]], before: Mapping[int, ChunkRecord | None]
) -> list[tuple[int, int, str]]:
    """A distributed worker's share of a run: the planned ``(first_frame, last_frame)`` chunks of
    ``options``' run, written as parts into its output folder with the landmark calibration the run's
    owner saved there (``process`` made both); ``before``: the run's ``chunk_predecessors``. Returns
    the rows dropped as non-finite."""
    run = _open_run(options, owner=False)
    if run.mode == "self-calibrated":
        _rig(run, None, run.out / RIG_FILE, True, lambda text: None)
    _landmarks(
        run.stages, options, run.ingest, None, run.out / LANDMARKS_FILE, True, lambda text: None, run.warnings
    )
    reading = RunStats()
    timer = _Timer(reading)
    for n, chunk in enumerate(_planned_chunks(run.rec.iter_framesets(), plan, reading, timer)):
        _run_chunk(run, chunk, n, reading.timings_s.pop("ingest", 0.0), _before(chunk, before, n))
    return list(run.tracks.nan_report.dropped)


def _before(chunk: Sequence[FrameSet], predecessors: Mapping[int, ChunkRecord | None], n: int) -> Any:
    """What the ``n``-th chunk a process fits follows (``Pipeline.take_up_tracking``): the finished
    chunk or the run's start of ``predecessors``, else the process's previous chunk, or for its
    first, another process's."""
    first = chunk[0].frame_index
    if first in predecessors:
        return predecessors[first]
    return FOLLOWS if n > 0 else NEW_SEGMENT


def _clear_outputs(out: Path) -> None:
    """``--overwrite``: every output and resume record of an earlier run in ``out``."""
    for name in ("tracks", "traces"):
        (out / f"{name}.parquet").unlink(missing_ok=True)
    for name in ("tracks.parts", "traces.parts", "run.parts"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("run.rrd", LANDMARKS_FILE, RIG_FILE, "run.json"):
        (out / name).unlink(missing_ok=True)


def process(options: ProcessOptions, progress: Any = None) -> ProcessResult:
    """Run the whole pipeline on ``options.input`` into ``options.output_dir``.

    ``progress``: an object with ``start(total)``, ``advance(n, info)``, ``message(text)``,
    ``stop()`` (the CLI's rich bar), or None. With ``options.workers`` > 1 the chunks are shared
    among that many worker processes (``distributed/``); this process plans, calibrates, merges.
    Worker processes are spawned, so a script that calls this must guard its entry point with
    ``if __name__ == "__main__":``.
    """
    t0 = time.perf_counter()
    if not Path(options.input).is_file():
        raise InputError(f"{options.input}: no such recording")
    prepare_output_dir(options.output_dir)  # a file there, or a read-only folder: one line
    with _output_lock(options.output_dir):
        return _process_locked(options, progress, t0)


@contextmanager
def _output_lock(out: Path) -> Iterator[None]:
    """Hold ``out/.lock`` for the run: two runs writing one folder would corrupt each other's parts."""
    import fcntl  # noqa: PLC0415 - POSIX only, like the rest of the run's file handling

    with open(out / LOCK_FILE, "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{out}: another mvhmr-logs process is writing there") from None
        yield


def _process_locked(options: ProcessOptions, progress: Any, t0: float) -> ProcessResult:
    out, config = options.output_dir, options.config()
    run_json = out / "run.json"
    say = progress.message if progress is not None else (lambda text: None)
    if options.overwrite:
        _clear_outputs(out)
    elif run_json.exists() and not (out / "tracks.parts").exists():
        previous = json.loads(run_json.read_text())
        if previous.get("status") == "complete":
            if previous.get("config") != config:
                raise ConfigError(
                    f"{out} holds a finished run with a different configuration; "
                    "pass --overwrite to start again (or -o another folder)"
                )
            say(f"{out}: already complete ({previous['rows']} rows); --overwrite to run again")
            return ProcessResult(out, previous, None)

    run = _open_run(options, owner=True)
    tracks, rec = run.tracks, run.rec
    totals = RunStats()
    finished = tracks.finished_chunks()
    resumed_after = None
    if finished:
        resumed_after = max(c.last_frame for c in finished)
        for c in finished:
            totals.merge(RunStats.from_json(c.info))
        say(f"resuming: {len(finished)} chunk(s) already done ({totals.framesets_read} frame sets)")
    summary = rec.summary()
    total = summary.get("sync", {}).get("frame_sets")
    rig = _rig(run, total, out / RIG_FILE, bool(finished), say) if run.mode == "self-calibrated" else None
    run.rrd.write_header()
    if progress is not None:
        progress.start(total if isinstance(total, int) else None, done=totals.framesets_read)

    landmarks = _landmarks(
        run.stages, options, run.ingest, total, out / LANDMARKS_FILE, bool(finished), say, run.warnings
    )
    frame_order = rec.frame_indices()
    plan = plan_chunks(frame_order, options.batch_frames, finished)
    before = chunk_predecessors(frame_order, plan, finished)

    tta_settings = dataclasses.asdict(run.stages.tta_config)  # the TTA the run fits with (preset, table)

    def status(state: str, stats: RunStats) -> dict[str, Any]:
        extra = _extra(run.mode, run.device, rec, summary, tracks, resumed_after, landmarks, run.warnings)
        extra["rig"] = rig
        extra["tta"] = tta_settings
        extra["workers"] = options.workers
        extra["rerun"].update(images=options.rrd_images, every=options.rrd_every)  # what run.rrd shows
        return write_run_json(
            run_json, config=config, input_path=options.input, stats=stats, status=state, extra=extra
        )

    if options.workers > 1 and len(plan) > 1:
        from mvhmr_logs.distributed import run_distributed

        run.stages = None  # the workers build their own; free this process's models (and GPU memory)
        if run.device.startswith("cuda"):
            torch.cuda.empty_cache()

        def chunk_done(record: ChunkRecord) -> None:  # a worker finished a chunk: as after one here
            stats = RunStats.from_json(record.info)
            totals.merge(stats)
            if progress is not None:
                progress.advance(stats.framesets_read, f"{totals.rows} rows, {options.workers} workers")
            tracks.maybe_consolidate()
            status("running", totals)

        try:
            dropped = run_distributed(options, plan, process_chunks, chunk_done, before)
        finally:  # what the workers finished is kept, and a rerun goes on from there
            tracks.consolidate()
        tracks.nan_report.dropped += dropped
    else:
        this_run = RunStats()
        timer = _Timer(this_run)
        for n, chunk in enumerate(_planned_chunks(rec.iter_framesets(), plan, this_run, timer)):
            ingest_s = this_run.timings_s.pop("ingest", 0.0)
            stats = _run_chunk(run, chunk, len(finished) + n, ingest_s, _before(chunk, before, n))
            totals.merge(stats)
            if progress is not None:
                progress.advance(len(chunk), f"{totals.rows} rows")
            status("running", totals)
            if options.fail_after_chunks is not None and n + 1 >= options.fail_after_chunks:
                raise SimulatedCrash(f"simulated crash after {n + 1} chunk(s)")
    if not finished and not plan:  # nothing at all: still leave a valid, empty tracks.parquet
        tracks.write_chunk(ChunkRecord(0, -1, -1, RunStats().to_json()), [], [])
    records = tracks.finished_chunks()
    tracks.finish(keep_parts=options.keep_parts)
    optional_stage("run.rrd's stitched people", run.warnings, say, _log_stitched_people, run, records)
    run.rrd.finish(keep_parts=options.keep_parts)
    if progress is not None:
        progress.stop()
    for warning in [*rec.warnings, *decode_warnings(totals.skipped)]:  # e.g. where a truncated file ends
        say(f"warning: {warning}")
    if len(tracks.nan_report):
        say(f"warning: {tracks.nan_report.summary()}")
    totals.timings_s["wall_this_run"] = time.perf_counter() - t0
    return ProcessResult(out, status("complete", totals), resumed_after)


def _log_stitched_people(run: _Run, records: Sequence[ChunkRecord]) -> None:
    """run.rrd's bodies and loss curves of the chunks tracked after the run's first tracking segment
    (distributed runs with several people), from the stitched tracks.parquet and traces.parquet:
    their chunks' parts left them out, their ids being the segment's own. The meshes are the body
    model posed by the stored parameters."""
    segments = [(r, r.info.get(SEGMENT_KEY)) for r in records]
    later = [(r.first_frame, r.last_frame) for r, segment in segments if segment and not segment["first"]]
    if not later:
        return
    if run.stages is not None:
        body = run.stages.body_model
    else:
        from mvhmr_logs.body import load_body_model

        body = load_body_model(run.options.body_model, smpl_model_path=run.options.smpl_model, device="cpu")
    per_step = ("frame_index", "person_id", "step")

    def people() -> Iterator[Any]:
        tracks, all_traces = (FrameRangeReader(run.out / f"{n}.parquet") for n in ("tracks", "traces"))
        for first, last in later:
            rows = [r for r in tracks.read(first, last).to_pylist() if run.options.in_rrd(r["frame_index"])]
            if not rows:
                continue
            traces = all_traces.read(first, last).to_pandas()
            curves = dict(iter(traces.sort_values("step").groupby(["frame_index", "person_id"])))
            for row, vertices in zip(rows, _posed_vertices(body, rows), strict=True):
                curve = curves.get((row["frame_index"], row["person_id"]))
                losses = {} if curve is None else {t: curve[t].to_numpy() for t in curve if t not in per_step}
                joints = np.asarray(row["joints3d"])
                visual = BodyVisual(row["person_id"], row["frame_of_reference"], joints, vertices)
                yield row["frame_index"], row["timestamp_ns"], visual, losses

    run.rrd.write_people(people())


def _posed_vertices(body: BodyModel, rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """The mesh (V, 3) of each track row (metres, in its frame of reference): ``body`` posed by the
    row's axis-angle ``global_orient`` and ``body_pose``, ``shape`` and ``transl``."""
    device = body.faces.device

    def column(name: str, *shape: int) -> torch.Tensor:
        values = np.asarray([r[name] for r in rows], dtype=np.float32).reshape(len(rows), *shape)
        return torch.as_tensor(values, device=device)

    with torch.no_grad():
        out = body(
            column("global_orient", 3),
            column("body_pose", -1, 3),
            column("shape", -1),
            column("transl", 3),
            rotation="axis_angle",
        )
    return out.vertices.cpu().numpy()


def _landmarks(
    stages: Pipeline,
    options: ProcessOptions,
    ingest: IngestOptions,
    total: Any,
    path: Path,
    resuming: bool,
    say: Any,
    warnings: list[str],
) -> dict[str, Any] | None:
    """The run's landmark self-calibration (tta/landmarks.py), for run.json: computed from
    ``landmark_frames`` frame sets spread evenly over the run and saved to ``path``, or, when
    resuming, the one saved there. None where the run does not calibrate. A calibration that fails
    is skipped with a line in ``warnings``: the run keeps the model's own keypoints."""
    from mvhmr_logs.tta.landmarks import POINT_SCOPES, LandmarkCalibration, apply_landmarks

    config = stages.tta_config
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
        say(f"landmark calibration: the one in {path} ({len(calibration.terms)} points)")
        return {**calibration.summary(), "source": str(path)}
    t0 = time.perf_counter()
    failed: list[str] = []
    calibration = optional_stage(
        "landmark calibration",
        failed,
        say,
        lambda: stages.calibrate_landmarks(
            _sample(options, ingest, total, config.landmark_frames), _Timer(RunStats())
        ),
    )
    seconds = time.perf_counter() - t0
    warnings += failed
    if failed:
        path.unlink(missing_ok=True)
        stages.restore_people(None)  # the run's own subject tracking starts afresh
        return {"points": 0, "seconds": round(seconds, 2), "skipped": failed[0]}
    if calibration is None:
        path.unlink(missing_ok=True)  # an older run's file must not reach this run's workers or resumes
        say("landmark calibration: too few frame sets see the subject; keeping the model's keypoints")
        return {"points": 0, "seconds": round(seconds, 2)}
    calibration.save(path)
    shifts = sorted(calibration.shift_mm.values())
    say(
        f"landmark calibration: {len(calibration.terms)} points from {calibration.frames} frame sets, "
        f"median shift {shifts[len(shifts) // 2]:.0f} mm ({seconds:.0f} s)"
    )
    return {**calibration.summary(), "seconds": round(seconds, 2), "source": str(path)}


def _sample(options: ProcessOptions, ingest: IngestOptions, total: Any, n: int) -> list[FrameSet]:
    """``n`` frame sets spread evenly over the run (the first ``n`` when its length is unknown);
    images are decoded only for the frame sets kept."""
    n = max(1, n)
    wanted = (
        set(np.linspace(0, total - 1, n).round().astype(int)) if isinstance(total, int) else set(range(n))
    )
    sample = open_recording(options.input, ingest).iter_framesets()
    return [fs for i, fs in enumerate(itertools.islice(sample, max(wanted) + 1)) if i in wanted]


def _rig(run: _Run, total: Any, path: Path, resuming: bool, say: Any) -> dict[str, Any]:
    """A self-calibrated run's camera poses (calib/rig.py), put to use everywhere the run has
    cameras: recovered from ``RIG_FRAMES`` frame sets spread over the run and saved to ``path``,
    or, when resuming (or in a worker), the ones saved there. Where they cannot be recovered, the run
    goes on calibration-free (``run.mode``), one warning says why and ``path`` records it, so that a
    resume goes on the same way. Returns what run.json reports."""
    from mvhmr_logs.calib.rig import Rig

    t0 = time.perf_counter()
    if resuming:
        if not path.exists():
            raise ConfigError(
                f"{path} is missing: the finished chunks in {run.out} were fitted on the poses it held; "
                "pass --overwrite to start again"
            )
        skipped = json.loads(path.read_text()).get(RIG_SKIPPED_KEY)
        if skipped is not None:  # the finished chunks were fitted calibration-free
            run.mode = "calibration-free"
            return {RIG_SKIPPED_KEY: skipped, "source": str(path)}
        rig = Rig.load(path)
        say(f"self-calibration: the camera poses in {path} (reference {rig.reference})")
    else:
        assert run.stages is not None
        stages = run.stages
        rig = optional_stage(
            "self-calibration (camera poses from the person)",
            run.warnings,
            say,
            lambda: stages.recover_rig(_sample(run.options, run.ingest, total, RIG_FRAMES)),
        )
        if rig is None:
            path.write_text(json.dumps({RIG_SKIPPED_KEY: run.warnings[-1]}))
            run.mode = "calibration-free"
            return {RIG_SKIPPED_KEY: run.warnings[-1], "source": str(path)}
        rig.save(path)
        errors = ", ".join(f"{c} {e:.1f}" for c, e in sorted(rig.median_error_px.items()))
        say(
            f"self-calibration: camera poses from {rig.frames} frame sets, world = {rig.reference}'s frame, "
            f"median reprojection px {errors} ({time.perf_counter() - t0:.0f} s)"
        )
    cameras = rig.apply(run.cameras)
    run.cameras = cameras
    if run.stages is not None:
        run.stages.cameras, run.stages.mode, run.stages.frame_label = cameras, "calibrated", rig.reference
    run.rrd.cameras = cameras
    run.rrd.reference_frame = frame_name(cameras[rig.reference])
    return {**rig.summary(), "seconds": round(time.perf_counter() - t0, 2), "source": str(path)}


def _extra(
    mode: str,
    device: str,
    rec: Any,
    summary: dict[str, Any],
    tracks: TracksWriter,
    resumed_after: int | None,
    landmarks: dict[str, Any] | None,
    warnings: Sequence[str],
) -> dict[str, Any]:
    return {
        "landmark_calibration": landmarks,
        "rerun": {"application_id": APPLICATION_ID, "recording_id": _recording_id(Path(rec.path))},
        "mode": mode,
        "device": device,
        "warnings": [*rec.warnings, *warnings],
        "non_finite": tracks.nan_report.summary(),
        "resumed_after_frame": resumed_after,
        "ingest": summary,
    }


def _joint_names(body: BodyModel) -> list[str]:
    """The names of TTA's ``joints3d`` before the first result says so (coco17, root, posed joints)."""
    from mvhmr_logs.body.keypoints import get_layout

    root = getattr(body, "root_joint_name", "root")
    return [*get_layout("coco17").names, root, *body.body_pose_joint_names]


class RichProgress:
    """A rich progress bar with frame sets/s and ETA; ``quiet`` prints nothing."""

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self._progress: Any = None
        self._task: Any = None

    def message(self, text: str) -> None:
        if self.quiet:
            return
        from rich.console import Console

        (self._progress.console if self._progress is not None else Console(stderr=True)).print(text)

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
            console=Console(stderr=True),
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
