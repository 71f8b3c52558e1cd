"""Keypoints already in the recording (``--detector log``): a user's own detector, run upstream.

Accepted per camera: ``foxglove.ImageAnnotations`` (protobuf or JSON message
encoding) on the camera's annotation topic (``/<cam>/annotations``,
``/<cam>/keypoints``, ...; see ``schemas/keypoint_annotations.schema.json``):
one ``POINTS`` annotation per person, the points in pixels of the original
image, and metadata ``layout`` (keypoint layout name), ``confidence``
(comma-separated, one per point; 1.0 when absent) and optionally ``person``.
A message belongs to the image whose stamp it carries (within
``tolerance_ns``), so any time window or frame stride of the recording works.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.detect.base import Detector, DetectorSpec
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.ingest import IngestOptions, Recording, open_recording
from mvhmr_logs.ingest import messages as ingest_messages
from mvhmr_logs.types import CameraModel, Detections, FrameSet, PersonDetection


def _names_for(layout: str, count: int) -> tuple[str, ...]:
    """Keypoint names of ``layout`` when the body room knows it (for swap fixing), else ()."""
    try:
        names = tuple(get_layout(layout).names)
    except KeyError:
        return ()
    return names if len(names) == count else ()


class LogDetector(Detector):
    """Persons from keypoint annotations stored in ``recording`` (a path or an opened ``Recording``)."""

    name = "log"

    def __init__(self, recording: str | Path | Recording, max_people: int = 1, *,
                 tolerance_ns: int = 2_000_000) -> None:
        super().__init__(max_people=max_people)
        rec = recording if isinstance(recording, Recording) else open_recording(
            recording, IngestOptions(min_views=1))
        self.tolerance_ns = int(tolerance_ns)
        self._index: dict[str, tuple[list[int], list[np.ndarray]]] = {}
        layouts: set[str] = set()
        topics = {topic: cam for cam, topic in rec.annotation_topics.items()}
        if not topics:
            raise InputError(f"{rec.path}: no keypoint annotations (foxglove.ImageAnnotations per camera, "
                             "see schemas/keypoint_annotations.schema.json); use --detector blazepose")
        entries: dict[str, list[tuple[int, np.ndarray]]] = {}
        for info, message in rec.source.iter_messages(topics):
            decoded = rec.source.decoder(info)(message.data)
            keypoints, layout = ingest_messages.read_annotations(decoded)
            points = _field(decoded, "points") or []
            stamp = ingest_messages.stamp_to_ns(_field(points[0], "timestamp")) if points else None
            entries.setdefault(topics[info.topic], []).append(
                (int(stamp if stamp is not None else message.log_time), keypoints))
            if layout:
                layouts.add(layout)
        for camera, items in entries.items():
            items.sort(key=lambda e: e[0])
            self._index[camera] = ([s for s, _ in items], [k for _, k in items])
        if len(layouts) > 1:
            raise InputError(f"{rec.path}: keypoint annotations mix layouts {sorted(layouts)}; "
                             "one layout per recording")
        self.layout = layouts.pop() if layouts else "unknown"
        count = max((k.shape[1] for _, ks in self._index.values() for k in ks if k.size), default=0)
        self.keypoint_names = _names_for(self.layout, count)

    def detect(self, frameset: FrameSet) -> Detections:
        """Look the frame set's cameras up by their image stamps (no image is decoded)."""
        per_camera = {}
        for camera in frameset.images:
            persons = self.persons_at(camera, frameset.stamps_ns.get(camera, frameset.timestamp_ns))
            per_camera[camera] = tuple(persons[: self.max_people])
        return Detections(frame_index=frameset.frame_index, per_camera=per_camera)

    def _detect_view(self, camera_name: str, image_rgb: np.ndarray, camera: CameraModel | None,
                     frameset: FrameSet) -> list[PersonDetection]:
        return self.persons_at(camera_name, frameset.stamps_ns.get(camera_name, frameset.timestamp_ns))

    def persons_at(self, camera: str, stamp_ns: int) -> list[PersonDetection]:
        """Persons annotated on ``camera``'s image stamped ``stamp_ns`` (nearest within tolerance)."""
        stamps, keypoints = self._index.get(camera, ([], []))
        if not stamps:
            return []
        j = bisect.bisect_left(stamps, stamp_ns)
        best = min((k for k in (j - 1, j) if 0 <= k < len(stamps)), key=lambda k: abs(stamps[k] - stamp_ns))
        if abs(stamps[best] - stamp_ns) > self.tolerance_ns:
            return []
        persons = []
        for index, kp in enumerate(keypoints[best]):
            seen = kp[kp[:, 2] > 0] if np.any(kp[:, 2] > 0) else kp
            if seen.size == 0:
                continue
            box = np.concatenate([seen[:, :2].min(axis=0), seen[:, :2].max(axis=0)])
            score = float(np.mean(kp[:, 2]))
            persons.append(PersonDetection(box, kp.copy(), self.layout, score, None, index))
        return persons


def _field(msg: Any, name: str) -> Any:
    return msg.get(name) if isinstance(msg, Mapping) else getattr(msg, name, None)


def build(spec: DetectorSpec) -> LogDetector:
    """The keypoints stored in ``spec.recording``."""
    spec.refuse_flip_test("log")
    if spec.recording is None:
        raise ConfigError("--detector log needs the recording to read keypoints from")
    return LogDetector(spec.recording, max_people=spec.max_people, **spec.options)
