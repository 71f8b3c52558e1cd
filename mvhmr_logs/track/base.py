"""The one interface of the trackers: people across views and over time.

A ``Tracker`` takes each frame set's ``Detections`` in time order (``update``) and returns person id
→ that person's detections (first in each view that sees them). ``state`` / ``restore`` carry what
it remembers over a resume, JSON-ready. The keypoint layout is learned from the first detections
that have a person, so a tracker is built before anything is detected, once per run.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.types import CameraModel, Detections, FrameSet


class _Memory(Protocol):
    """What a tracker keeps per layout: the selector of one subject, or the tracker of several."""

    def state(self) -> dict[str, Any]: ...

    def restore(self, state: Mapping[str, Any]) -> None: ...


Inner = TypeVar("Inner", bound=_Memory)


@dataclass(frozen=True)
class Sample:
    """Frame sets sampled for calibration with their raw detections, the detections' keypoint
    ``names``, and ``keep``: the keypoints that pair people across views without camera poses."""

    raw: Sequence[tuple[FrameSet, Detections]]
    names: Sequence[str]
    keep: Sequence[int]


@dataclass
class TrackingEvents:
    """What a tracker did since it was last asked that run.json reports: ``subject_switches`` (one
    subject's run: frame_index, from and to person id) and ``crowded_framesets`` (frame sets with
    several people in a view that could not be told apart, no camera poses)."""

    subject_switches: list[dict[str, int]] = field(default_factory=list)
    crowded_framesets: int = 0


class Tracker(ABC, Generic[Inner]):
    """People across views and time; subclasses say how one layout's people are followed."""

    several_people: bool = False  # ids beyond 0, stitched across tracking segments (track/stitching.py)

    def __init__(self) -> None:
        self._inner: Inner | None = None
        self._pending: Mapping[str, Any] | None = None  # restored before the layout was known

    def update(self, detections: Detections, cameras: Mapping[str, CameraModel]) -> dict[int, Detections]:
        """Person id → that person's detections in this frame set (call once per frame set, in order)."""
        if self._inner is None:
            layout = next((p[0].layout for p in detections.per_camera.values() if p), None)
            if layout is None:
                return self._nobody(detections)
            self._inner = self._make(get_layout(layout).names)
            if self._pending is not None:
                self._inner.restore(self._pending)
        return self._track(self._inner, detections, cameras)

    def state(self) -> Mapping[str, Any] | None:
        """What the frame sets so far left the tracker remembering, for ``restore``."""
        return self._inner.state() if self._inner is not None else self._pending

    def restore(self, state: Mapping[str, Any] | None) -> None:
        """Go on from ``state`` (what ``state`` gave), or start afresh with None."""
        self._inner, self._pending = None, state

    def take_events(self) -> TrackingEvents:
        """What happened since the last call that run.json reports (and forget it)."""
        return TrackingEvents()

    def ids_final(self, segment: Mapping[str, Any]) -> bool:
        """Whether the ids given in tracking ``segment`` are the run's (else stitching renumbers them)."""
        return not self.several_people or bool(segment["first"])

    @abstractmethod
    def _make(self, names: Sequence[str]) -> Inner:
        """A fresh memory for keypoints named ``names``."""

    @abstractmethod
    def _track(
        self, inner: Inner, detections: Detections, cameras: Mapping[str, CameraModel]
    ) -> dict[int, Detections]:
        """``update`` once the layout is known."""

    @abstractmethod
    def _nobody(self, detections: Detections) -> dict[int, Detections]:
        """``update``'s answer for detections without a single person (layout still unknown)."""

    @abstractmethod
    def sample_people(
        self, sample: Sample, cameras: Mapping[str, CameraModel], posed: bool, min_confidence: float
    ) -> list[tuple[FrameSet, Detections]]:
        """One (frame set, detections) per person and frame set of a calibration ``sample``, that
        person first in every view that has them, by fresh trackers (this one's memory is left
        alone). ``posed``: ``cameras`` carry (recovered) extrinsics."""
