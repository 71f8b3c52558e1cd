"""The per-chunk stages of a run: detect → track → backbone → TTA → rows, loss traces and visuals.

``Pipeline`` is built once per run from the run's models (``Models``: body model, detector, backbone,
TTA settings), its cameras as calibration left them (pipeline/calibration.py) and its tracker
(``track.make_tracker``); ``process_chunk`` turns a chunk's frame sets into rows. Each person in each
frame set is one row of the backbone's and the TTA's batch.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import roma
import torch

from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.backbones.factory import make_backbone
from mvhmr_logs.body import load_body_model
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.observed import ObservedJoints
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.detect import make_detector
from mvhmr_logs.detect.base import Detector
from mvhmr_logs.errors import InputError
from mvhmr_logs.export.chunked import ChunkRecord
from mvhmr_logs.export.parquet import TraceRows
from mvhmr_logs.export.rrd import FrameVisual, thumbnail
from mvhmr_logs.export.runinfo import RunStats
from mvhmr_logs.ingest.bad_frames import drop_undecodable_views
from mvhmr_logs.pipeline.visuals import frame_visuals
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.track.base import Tracker
from mvhmr_logs.track.stitching import SEGMENT_KEY
from mvhmr_logs.track.trackers import make_tracker
from mvhmr_logs.tta.batch import build_batch
from mvhmr_logs.tta.output import TTAResult
from mvhmr_logs.tta.sequence import fit_sequence
from mvhmr_logs.tta.warm import Converged, carry_from_json
from mvhmr_logs.types import (
    BodyTrackRow,
    CameraModel,
    Detections,
    FrameSet,
    LazyImage,
    PersonDetection,
    ViewEstimate,
)

MIN_KEYPOINT_CONFIDENCE = 0.5
MIN_CONFIDENT_KEYPOINTS = 6  # a view "sees" the subject with at least this many confident keypoints
PEOPLE_KEY = "people"  # a chunk record's tracker state
DETECTOR_KEY = "detector"  # a chunk record's detector tracking state (BlazePose's tracked crops)
WARM_KEY = "warm"  # a chunk record's last converged fit per person (tta/sequence.py), where TTA goes on
FOLLOWS = "follows"  # take_up_tracking: this process fitted the chunk just before
NEW_SEGMENT = "new segment"  # take_up_tracking: the chunk before is another process's


class Timer:
    """``with timer(stage):`` adds the block's seconds to ``stats.timings_s[stage]``."""

    def __init__(self, stats: RunStats) -> None:
        self.stats = stats

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stats.timings_s[stage] += time.perf_counter() - start


@contextmanager
def overlapped_threads(overlap: bool, models: Models | None) -> Iterator[None]:
    """While chunks overlap (detection in a second thread), torch's intra-op threads leave one core to
    the detector (LiteRT keeps its own); as they were afterwards."""
    before = torch.get_num_threads()
    if overlap and models is not None and before > 1:
        torch.set_num_threads(before - 1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def sees_subject(det: PersonDetection | None) -> bool:
    """Whether a view's person has enough confident keypoints to take part."""
    if det is None:
        return False
    conf = np.nan_to_num(np.asarray(det.keypoints, dtype=np.float64)[:, 2])
    return int((conf >= MIN_KEYPOINT_CONFIDENCE).sum()) >= MIN_CONFIDENT_KEYPOINTS


@dataclass(frozen=True)
class Item:
    """One person in one frame set, one row of the backbone's and the TTA's batch: ``detections``
    hold that person alone (first) in each view that sees them."""

    frameset: FrameSet
    detections: Detections
    person_id: int


Fused = list[tuple[list[Item], TTAResult]]  # groups of items and their TTA result (row f: item f)


@dataclass
class DetectedChunk:
    """A chunk after detection and tracking: its frame sets, the items to fit, every frame set's
    people (id → detections), the images run.rrd logs, and the detector's and tracker's states
    right after the chunk and its tracking segment (what its record keeps for a resume)."""

    framesets: Sequence[FrameSet]
    items: list[Item]
    people: dict[int, dict[int, Detections]]
    images: dict[int, dict[str, np.ndarray]]
    detector_state: Any
    tracker_state: Any
    segment: dict[str, Any]


@dataclass(frozen=True)
class Models:
    """What a run fits with, built once: the body model, the detector, the backbone and the TTA
    settings (the backbone's table, the preset, the TOML and the flags resolved)."""

    body_model: BodyModel
    detector: Detector
    backbone: Backbone
    tta_config: TTAConfig


def build_models(options: ProcessOptions, device: str, shared: Mapping[str, Any] | None = None) -> Models:
    """The run's models on ``device``, as ``options`` name them; ``shared``: ``"body"`` and ``"detector"``
    already built for these options (a batch's, ``distributed/batch.py``), used instead of loading them."""
    shared = shared or {}
    body = shared.get("body") or load_body_model(
        options.body_model, smpl_model_path=options.smpl_model, device=device
    )
    detector = shared.get("detector") or make_detector(
        options.detector,
        models_dir=options.models_dir,
        weights=options.detector_weights,
        max_people=options.people_per_view,
        recording=options.input,
        flip_test=options.uses_flip_test(),
    )
    paths = {"checkpoint": options.checkpoint} if options.checkpoint is not None else {}
    tta = options.tta_config
    backbone = make_backbone(options.backbone, body, device=device, component=tta.component, **paths)
    return Models(body, detector, backbone, tta)


class Pipeline:
    """The stages of one run, built once; ``process_chunk`` turns frame sets into rows and visuals.

    ``cameras`` are the ones the fit uses (extrinsics only where the run may use them: recorded in a
    calibrated run, recovered in a self-calibrated one); ``mode`` how TTA fits (``calibrated`` or
    ``calibration-free``); ``frame_label`` the recovered rig's reference camera, whose frame the
    world is (self-calibrated runs), else None."""

    def __init__(
        self,
        options: ProcessOptions,
        cameras: Mapping[str, CameraModel],
        mode: str,
        device: str,
        models: Models,
        tracker: Tracker[Any],
        frame_label: str | None = None,
    ) -> None:
        self.options = options
        self.cameras = dict(cameras)
        self.frame_label = frame_label
        self.mode = mode
        self.device = device
        self.models = models
        self.body_model = models.body_model
        self.detector = models.detector
        self.backbone = models.backbone
        self.tta_config = models.tta_config
        self.tracker = tracker
        # the tracking segment (track/stitching.py) this process's tracker is in; first: ids are final
        self.segment: dict[str, Any] = {"start": 0, "first": True}
        self._observers: dict[str, ObservedJoints] = {}  # layout → ObservedJoints, made on first use
        self.carry: dict[int, Converged] = {}  # person id → their last converged fit (warm starts)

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
            self.tracker.restore(before.info.get(PEOPLE_KEY))
            if DETECTOR_KEY in before.info:  # records of older runs have none: tracking starts afresh
                self.detector.restore(before.info[DETECTOR_KEY])
            self.segment = before.info.get(SEGMENT_KEY, {"start": before.first_frame, "first": True})
        else:
            self.tracker.restore(None)
            self.segment = {"start": int(first_frame), "first": before is None}

    def take_up_fitting(self, before: ChunkRecord | None | str) -> None:
        """Where TTA of a chunk starts warm from (``take_up_tracking``'s ``before``): the finished
        chunk's last fits, nothing (the run's start, another process's chunk before), or, ``FOLLOWS``,
        the fits this process just made."""
        if before == FOLLOWS:
            return
        self.carry = carry_from_json(before.info.get(WARM_KEY)) if isinstance(before, ChunkRecord) else {}

    def ids_final(self, segment: Mapping[str, Any] | None = None) -> bool:
        """Whether ``segment``'s (default: this one's) person ids are the run's (else the owner
        stitches them later)."""
        return self.tracker.ids_final(self.segment if segment is None else segment)

    def process_chunk(
        self, framesets: Sequence[FrameSet], stats: RunStats, timer: Timer, want_images: bool
    ) -> tuple[list[BodyTrackRow], list[TraceRows], list[FrameVisual], TTAResult | None]:
        """Rows, loss traces and visuals of one chunk (frames with no usable subject give nothing)."""
        return self.fit_chunk(self.detect_chunk(framesets, stats, timer, want_images), stats, timer)

    def detect_chunk(
        self, framesets: Sequence[FrameSet], stats: RunStats, timer: Timer, want_images: bool
    ) -> DetectedChunk:
        """A chunk's detection and tracking (``detect``), with the tracking state after it: the part of
        a chunk that may run while the chunk before is fitted (pipeline/run.py)."""
        items, all_det, images = self.detect(framesets, stats, timer, want_images)
        states = copy.deepcopy((self.detector.state(), self.tracker.state(), self.segment))
        return DetectedChunk(framesets, items, all_det, images, *states)

    def fit_chunk(
        self, detected: DetectedChunk, stats: RunStats, timer: Timer
    ) -> tuple[list[BodyTrackRow], list[TraceRows], list[FrameVisual], TTAResult | None]:
        """Backbone and TTA of a detected chunk → rows, loss traces and visuals."""
        items = detected.items
        rows: list[BodyTrackRow] = []
        traces: list[TraceRows] = []
        results = self.estimate_and_fuse(items, stats, timer) if items else []
        fused: dict[tuple[int, int], tuple[TTAResult, int]] = {}
        for group, result in results:
            group_rows, group_traces = self._rows(group, result, stats)
            rows += group_rows
            traces += group_traces
            fused.update({(it.frameset.frame_index, it.person_id): (result, f) for f, it in enumerate(group)})
        visuals = frame_visuals(
            self.options,
            self.cameras,
            self.frame_label,
            detected.framesets,
            detected.people,
            detected.images,
            fused,
        )
        return rows, traces, visuals, (results[0][1] if results else None)

    def detect(
        self, framesets: Sequence[FrameSet], stats: RunStats, timer: Timer, want_images: bool
    ) -> tuple[list[Item], dict[int, dict[int, Detections]], dict[int, dict[str, np.ndarray]]]:
        """Detection and subject selection: each person seen in enough views in each frame set (frame
        order, then person id), every frame set's people (id → detections) and, with ``want_images``,
        its images as run.rrd will log them (thumbnails with ``--rrd-images thumb``). Only those are
        held for the chunk: the frame sets handed on keep their lazy images, so a chunk never holds
        its full decoded frames."""
        items: list[Item] = []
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
                people = self.tracker.update(self.detector.detect(fs), self.cameras)
            events = self.tracker.take_events()
            stats.subject_switches += events.subject_switches
            stats.crowded_framesets += events.crowded_framesets
            all_det[fs.frame_index] = people
            if want_images and self.options.in_rrd(fs.frame_index):
                images[fs.frame_index] = {c: keep(fs.images[c].decode()) for c in fs.images}
            usable, anyone = [], False
            for person_id, det in people.items():
                seen = [c for c in fs.camera_names if sees_subject(det.subject(c))]
                anyone |= bool(seen)
                if len(seen) >= self.options.min_views:
                    # only the views that see the person go on
                    per_camera = {c: (det.per_camera[c] if c in seen else ()) for c in det.per_camera}
                    usable.append(Item(source, Detections(det.frame_index, per_camera), person_id))
                    for c in fs.camera_names:
                        if c not in seen:
                            stats.drop_view(c, _unseen_reason(det.subject(c)))
            if not anyone:
                stats.skip("no person detected")
            elif not usable:
                stats.skip(f"subject seen in fewer than {self.options.min_views} views")
            items += usable
        return items, all_det, images

    def estimate_and_fuse(
        self,
        items: list[Item],
        stats: RunStats,
        timer: Timer,
        config: TTAConfig | None = None,
    ) -> Fused:
        """Backbone + TTA on the whole chunk, a TTA result row per item (in order); if an item makes
        that fail (a user-level input problem), item by item, skipping (and counting) those that fail."""
        try:
            with timer("backbone"):
                estimates = self.backbone.estimate_batch(
                    [it.frameset for it in items], [it.detections for it in items]
                )
            estimates, dropped = finite_estimates(items, estimates)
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
                out += self.estimate_and_fuse([item], stats, timer, config)
            except InputError as error:
                stats.skip(f"estimate failed: {str(error)[:120]}")
        return out

    def _fuse(
        self, items: Sequence[Item], estimates: Sequence[Sequence[ViewEstimate]], config: TTAConfig
    ) -> TTAResult:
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
        result, self.carry = fit_sequence(
            self.backbone,
            self.body_model,
            batch,
            config,
            persons=[it.person_id for it in items],
            timestamps_ns=[int(it.frameset.timestamp_ns) for it in items],
            mode=self.mode,
            device=self.device,
            before=self.carry,
        )
        return result

    def _cameras_of(self, fs: FrameSet) -> dict[str, CameraModel]:
        """The frame set's cameras, with the recovered rig's poses in a self-calibrated run."""
        if self.frame_label is None:
            return dict(fs.cameras)
        return {c: self.cameras.get(c, camera) for c, camera in fs.cameras.items()}

    def _rows(
        self, items: Sequence[Item], result: TTAResult, stats: RunStats
    ) -> tuple[list[BodyTrackRow], list[TraceRows]]:
        """A track row and a loss trace per item; ``result`` row f is ``items[f]``."""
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
                    tta_steps=result.steps_of(f),
                    loss_final=float(result.loss_final[f]),
                    joints_observed=observed,
                )
            )
            trace = result.traces_of(f)
            losses = {name: trace[:, k] for k, name in enumerate(result.term_names)}
            losses["total"] = trace.sum(axis=1)
            traces.append(TraceRows(frame_index, item.person_id, losses))
            for v, cam in enumerate(result.view_names):
                if result.view_mask[f, v]:
                    stats.add_view_error(cam, float(result.reprojection_error_px[f, v]))
        return rows, traces

    def _observed_joints(self, detections: Detections, views: Sequence[str], num_joints: int) -> np.ndarray:
        """``[num_joints]`` which of a row's ``joints3d`` the person's detections in ``views`` saw
        (body/observed.py); none where the detector's layout is not the body model's."""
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


def _unseen_reason(person: PersonDetection | None) -> str:
    """Why a fitted person's view takes no part: not detected there, or too little of them seen."""
    if person is None:
        return "person not detected in this view"
    return f"fewer than {MIN_CONFIDENT_KEYPOINTS} keypoints with confidence {MIN_KEYPOINT_CONFIDENCE} or more"


def finite_estimates(
    items: Sequence[Item], estimates: Sequence[Sequence[ViewEstimate]]
) -> tuple[list[list[ViewEstimate]], list[tuple[str, str]]]:
    """Each item's single-view estimates without the non-finite ones (one bad view must not turn
    the fused body to NaN), and (camera, reason) for every view of an item left without an estimate."""
    kept: list[list[ViewEstimate]] = []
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


def _finite_estimate(estimate: ViewEstimate) -> bool:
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


def build_stages(
    options: ProcessOptions, cameras: Mapping[str, CameraModel], device: str, mode: str
) -> Pipeline:
    """A run's stages with their own models and tracker, for ``cameras`` and ``mode`` as they are."""
    models = build_models(options, device)
    return Pipeline(options, cameras, mode, device, models, run_tracker(options, mode))


def run_tracker(options: ProcessOptions, mode: str) -> Tracker[Any]:
    """The tracker a run of ``mode`` follows its people with (``make_tracker``): everyone in view told
    apart in 3D where the cameras are posed (every mode but ``calibration-free``)."""
    return make_tracker(
        options.people_limit, mode != "calibration-free", options.subject, options.people_per_view
    )
