"""``open_recording``: one MCAP file → cameras + a stream of synchronised ``FrameSet``s.

Two streaming passes over the selected image topics (bounded memory, the file
is never loaded): the first decodes only message headers to collect per-camera
stamps and synchronise them; the second hands out ``FrameSet``s whose images
hold the still-encoded message and decode on demand.
"""

from __future__ import annotations

import functools
import math
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.ingest import messages as M
from mvhmr_logs.ingest.discovery import discover
from mvhmr_logs.ingest.images import ImageDecodeError, decode_compressed, decode_raw
from mvhmr_logs.ingest.naming import CameraStream
from mvhmr_logs.ingest.source import ChannelInfo, McapSource
from mvhmr_logs.ingest.sync import ABSENT, SyncResult, SyncTable, count_sets, frame_rate, group, row_medians
from mvhmr_logs.ingest.transforms import TFCycleError
from mvhmr_logs.types import CameraModel, FrameSet, LazyImage

TIME_SOURCES = ("header", "log")
# Frames this far outside a --start/--end window are still read so that sets at the edges stay whole.
_WINDOW_MARGIN_NS = 500_000_000
_INT64_END = 1 << 63  # stamps are held as int64 ns; a damaged uint64 stamp beyond it is a broken message


@dataclass(frozen=True)
class IngestOptions:
    """Which part of the recording to read and how to synchronise it.

    ``start_s``/``end_s``: seconds from the recording start (MCAP log time of
    its first message); ``every``: keep every N-th frame set; ``min_views``:
    sets with fewer cameras are dropped; ``time_source``: 'header' (message
    stamp, log time where a message has none) or 'log'; ``tolerance_ms``:
    synchroniser tolerance (default half the median frame interval).
    """

    cameras: Sequence[str] | None = None
    start_s: float | None = None
    end_s: float | None = None
    every: int = 1
    min_views: int = 2
    world_frame: str = "world"
    time_source: str = "header"
    tolerance_ms: float | None = None

    def validate(self) -> None:
        limits = (("--start", self.start_s), ("--end", self.end_s), ("sync tolerance", self.tolerance_ms))
        for flag, value in limits:
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"{flag} must be a finite number, got {value}")
        if self.time_source not in TIME_SOURCES:
            raise ConfigError(f"--time-source must be one of {', '.join(TIME_SOURCES)}, "
                              f"not {self.time_source!r}")
        if self.every < 1:
            raise ConfigError(f"--every must be >= 1, got {self.every}")
        if self.min_views < 1:
            raise ConfigError(f"--min-views must be >= 1, got {self.min_views}")
        if self.start_s is not None and self.start_s < 0:
            raise ConfigError(f"--start must be >= 0 seconds, got {self.start_s}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ConfigError(f"--end ({self.end_s}) must be after --start ({self.start_s})")
        if self.tolerance_ms is not None and self.tolerance_ms <= 0:
            raise ConfigError(f"sync tolerance must be > 0 ms, got {self.tolerance_ms}")


@dataclass
class _Scan:
    """Pass-1 result, as flat int64 arrays (8 bytes per frame and camera, whatever the length).

    Per camera: the kept frames' stamps, log times and message ordinals (position
    among that topic's messages in the read range). ``sync`` holds the kept sets
    of the window (before ``--every``); ``rows`` the ones handed out, with their
    ``frame_index``.
    """

    stamps: dict[str, np.ndarray] = field(default_factory=dict)
    log_times: dict[str, np.ndarray] = field(default_factory=dict)
    ordinals: dict[str, np.ndarray] = field(default_factory=dict)
    sync: SyncResult | None = None
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # rows of sync.table
    frame_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    frames: dict[str, int] = field(default_factory=dict)  # frames per camera inside the time window

    @property
    def table(self) -> SyncTable:
        assert self.sync is not None
        return self.sync.table


class Recording:
    """An opened multi-camera recording. Build with :func:`open_recording`.

    ``cameras``: selected camera name → ``CameraModel`` (world→camera extrinsics
    when TF has them); ``streams``: name → ``CameraStream``; ``warnings``: one line
    each, for things that degrade but do not stop the ingest; ``skipped``: topics
    not used, with why.
    """

    def __init__(self, source: McapSource, options: IngestOptions) -> None:
        self.source = source
        self.path = source.path
        self.options = options
        self.cameras: dict[str, CameraModel] = {}
        self.streams: dict[str, CameraStream] = {}
        self.all_cameras: list[str] = []
        self.all_models: dict[str, CameraModel] = {}
        self.annotation_topics: dict[str, str] = {}
        self.skipped: list[dict[str, str]] = []
        self.warnings: list[str] = list(source.warnings)
        self.tf_frames: list[str] = []
        self.world_frame = options.world_frame
        self._scan: _Scan | None = None

    # -- time window ---------------------------------------------------------------------------
    @property
    def start_ns(self) -> int:
        return int(self.source.start_ns or 0)

    def _window(self) -> tuple[int | None, int | None]:
        o = self.options
        lo = None if o.start_s is None else self.start_ns + int(round(o.start_s * 1e9))
        hi = None if o.end_s is None else self.start_ns + int(round(o.end_s * 1e9))
        return lo, hi

    def _read_range(self) -> tuple[int | None, int | None]:
        lo, hi = self._window()
        margin = _WINDOW_MARGIN_NS
        return (None if lo is None else lo - margin, None if hi is None else hi + margin)

    # -- pass 1 -------------------------------------------------------------------------------
    def _stamp(self, stream: CameraStream, info: ChannelInfo, message: Any) -> int:
        if self.options.time_source == "log":
            return int(message.log_time)
        decoded = self.source.decoder(info)(message.data)
        stamp = M.read_image(stream.schema_name, decoded).stamp_ns
        return int(stamp) if stamp is not None else int(message.log_time)

    def _scan_stamps(self) -> _Scan:
        if self._scan is not None:
            return self._scan
        scan = _Scan()
        by_topic = {s.topic: s for s in self.streams.values() if s.name in self.cameras}
        stamps_buf = {name: array("q") for name in self.cameras}
        logs_buf = {name: array("q") for name in self.cameras}
        ords_buf = {name: array("q") for name in self.cameras}
        counters = dict.fromkeys(self.cameras, 0)
        rejected: dict[str, list[int]] = {name: [0, 0, 0] for name in self.cameras}  # dup, back, first log
        broken: dict[str, list[Any]] = {}  # camera → [count, first log time, error]
        lo, hi = self._read_range()
        for info, message in self.source.iter_messages(by_topic, lo, hi):
            stream = by_topic[info.topic]
            name = stream.name
            ordinal = counters[name]
            counters[name] += 1
            try:
                stamp = self._stamp(stream, info, message)
                if not (0 <= stamp < _INT64_END and 0 <= int(message.log_time) < _INT64_END):
                    raise ValueError(f"time stamp {stamp} / log time {message.log_time} ns out of range")
            except Exception as error:  # noqa: BLE001 - a broken message is skipped, not fatal
                broken.setdefault(name, [0, message.log_time, f"{type(error).__name__}: {error}"])[0] += 1
                continue
            stamps = stamps_buf[name]
            if stamps and stamp <= stamps[-1]:
                r = rejected[name]
                r[0 if stamp == stamps[-1] else 1] += 1
                r[2] = r[2] or message.log_time
                continue
            stamps.append(stamp)
            logs_buf[name].append(int(message.log_time))
            ords_buf[name].append(ordinal)
        for name in self.cameras:
            scan.stamps[name] = np.frombuffer(stamps_buf[name], dtype=np.int64)
            scan.log_times[name] = np.frombuffer(logs_buf[name], dtype=np.int64)
            scan.ordinals[name] = np.frombuffer(ords_buf[name], dtype=np.int64)
        self._warn_scanned(scan, broken, rejected)
        tol = None if self.options.tolerance_ms is None else int(round(self.options.tolerance_ms * 1e6))
        grouped = group(scan.stamps, tolerance_ns=tol)
        lo_w, hi_w = self._window()

        def in_window(log_t: np.ndarray) -> np.ndarray:
            ok = np.ones(log_t.shape, dtype=bool)
            if lo_w is not None:
                ok &= log_t >= lo_w
            if hi_w is not None:
                ok &= log_t < hi_w
            return ok

        present = grouped.present
        logs = np.zeros_like(grouped.members)
        for j, cam in enumerate(grouped.cameras):
            logs[present[:, j], j] = scan.log_times[cam][grouped.members[present[:, j], j]]
        window = grouped.select(np.flatnonzero(in_window(row_medians(logs, present))))
        n_cams = sum(1 for name in self.cameras if scan.stamps[name].size)
        scan.sync = count_sets(window, self.options.min_views, n_cams)
        scan.frames = {name: int(in_window(scan.log_times[name]).sum()) for name in self.cameras}
        index = np.arange(len(scan.sync.table))
        scan.rows = index[index % self.options.every == 0]
        scan.frame_index = scan.rows.copy()
        if scan.sync.n_dropped and self.options.min_views > 1:
            self.warnings.append(f"{scan.sync.n_dropped} frame set(s) with fewer than "
                                 f"{self.options.min_views} views dropped (--min-views)")
        self._scan = scan
        return scan

    def _warn_scanned(
        self, scan: _Scan, broken: dict[str, list[Any]], rejected: dict[str, list[int]]
    ) -> None:
        """Warnings after pass 1: messages that did not decode (``broken``: camera → [count, first log
        time, error]), stamps out of order (``rejected``: camera → [duplicates, backwards, first log
        time]), cameras without frames in range, clock problems between the cameras."""
        for name, (count, first, error) in broken.items():
            self.warnings.append(f"{self.streams[name].topic}: {count} message(s) do not decode and were "
                                 f"left out (first at log time {first} ns: {error})")
        clock = "header stamps" if self.options.time_source == "header" else "log times"
        for name, (dup, back, first) in rejected.items():
            if dup or back:
                self.warnings.append(
                    f"{self.streams[name].topic}: {dup} frame(s) with duplicate and {back} with "
                    f"non-monotonic {clock} left out (first at log time {first} ns)")
        empty = [name for name in self.cameras if not scan.stamps[name].size]
        if empty and len(empty) == len(self.cameras):
            self.warnings.append(f"{self.path}: no camera has frames in the selected time range")
        for name in empty if len(empty) < len(self.cameras) else ():
            self.warnings.append(f"{self.streams[name].topic}: camera {name} has zero frames in the "
                                 f"selected time range")
        self.warnings += clock_warnings({self.streams[n].topic: s for n, s in scan.stamps.items()})

    # -- pass 2 -------------------------------------------------------------------------------
    def _lazy_image(self, stream: CameraStream, info: ChannelInfo, data: bytes, log_time: int) -> LazyImage:
        camera = self.cameras[stream.name]
        decode_msg = self.source.decoder(info)
        path = self.path

        @functools.lru_cache(maxsize=1)
        def decode() -> np.ndarray:
            try:
                img = M.read_image(stream.schema_name, decode_msg(data))
            except Exception as error:  # noqa: BLE001 - the decoder packages raise their own types
                raise InputError(f"{path}: {stream.topic}: message at log time {log_time} ns does not "
                                 f"decode ({type(error).__name__}: {str(error)[:120]})") from None
            try:
                if img.compressed:
                    rgb = decode_compressed(img.data)
                else:
                    rgb = decode_raw(img.data, img.width, img.height, img.format, img.step, img.big_endian)
            except ImageDecodeError as error:
                raise InputError(f"{path}: {stream.topic}: image at log time {log_time} ns: "
                                 f"{error}") from None
            h, w = rgb.shape[:2]
            if camera.width and camera.height and (w, h) != (camera.width, camera.height):
                raise InputError(f"{path}: {stream.topic}: image at log time {log_time} ns is {w}x{h}, "
                                 f"but the camera is {camera.width}x{camera.height}")
            return rgb

        return LazyImage(decoder=decode, encoding=stream.encoding, width=camera.width, height=camera.height)

    def frame_indices(self) -> np.ndarray:
        """The ``frame_index`` of every frame set ``iter_framesets`` will yield, in order (no images read)."""
        return self._scan_stamps().frame_index.copy()

    def iter_framesets(self) -> Iterator[FrameSet]:
        """Synchronised frame sets in time order; images decode only when asked.

        ``frame_index`` counts the synchronised sets of the selected time window
        from 0 (``--every N`` keeps indices 0, N, 2N, ...).
        """
        scan = self._scan_stamps()
        table = scan.table
        if not scan.rows.size:
            return
        # per camera: kept-frame index → position in scan.rows (-1: not handed out)
        position = {cam: np.full(scan.stamps[cam].size, -1, np.int64) for cam in table.cameras}
        members = table.members[scan.rows]
        for j, cam in enumerate(table.cameras):
            has = members[:, j] != ABSENT
            position[cam][members[has, j]] = np.flatnonzero(has)
        expected = (members != ABSENT).sum(axis=1)
        pending: dict[int, dict[str, LazyImage]] = {}
        next_pos = 0
        by_topic = {s.topic: s for s in self.streams.values() if s.name in self.cameras}
        counters = dict.fromkeys(self.cameras, 0)
        lo, hi = self._read_range()
        for info, message in self.source.iter_messages(by_topic, lo, hi):
            name = by_topic[info.topic].name
            ordinal = counters[name]
            counters[name] += 1
            ords = scan.ordinals[name]
            k = int(np.searchsorted(ords, ordinal))
            if k >= ords.size or ords[k] != ordinal or position[name][k] < 0:
                continue
            pos = int(position[name][k])
            pending.setdefault(pos, {})[name] = self._lazy_image(by_topic[info.topic], info, message.data,
                                                                 message.log_time)
            while next_pos < len(expected) and len(pending.get(next_pos, ())) == expected[next_pos]:
                yield self._frameset(next_pos, pending.pop(next_pos))
                next_pos += 1
        if next_pos < len(expected):
            raise InputError(f"{self.path}: the file changed while it was read "
                             f"(frame set {next_pos} incomplete)")

    def _frameset(self, pos: int, images: dict[str, LazyImage]) -> FrameSet:
        scan = self._scan
        assert scan is not None
        row = int(scan.rows[pos])
        s = scan.table.set(row)
        order = [c for c in self.cameras if c in images]
        return FrameSet(frame_index=int(scan.frame_index[pos]), timestamp_ns=s.timestamp_ns,
                        images={c: images[c] for c in order},
                        cameras={c: self.cameras[c] for c in order},
                        stamps_ns={c: int(s.stamps_ns[c]) for c in order}, skew_ns=s.skew_ns)

    # -- annotations (keypoints already in the log) ------------------------------------------------
    def iter_annotations(self) -> Iterator[tuple[int, str, np.ndarray, str]]:
        """(frame_index, camera, keypoints (P, K, 3) x/y px + confidence, layout) for each
        ``foxglove.ImageAnnotations`` message whose stamp matches that camera's frame in a set."""
        scan = self._scan_stamps()
        topics = {t: c for c, t in self.annotation_topics.items() if c in self.cameras}
        if not topics or not scan.rows.size:
            return
        table = scan.table
        lookup: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for cam in topics.values():
            j = table.cameras.index(cam)
            has = table.members[scan.rows, j] != ABSENT
            stamps = table.stamps[scan.rows, j][has]
            order = np.argsort(stamps, kind="stable")
            lookup[cam] = (stamps[order], scan.frame_index[has][order])
        tol = max(table.tolerance_ns, 1)
        lo, hi = self._read_range()
        for info, message in self.source.iter_messages(topics, lo, hi):
            cam = topics[info.topic]
            decoded = self.source.decoder(info)(message.data)
            stamp = M.stamp_to_ns(getattr(decoded.points[0], "timestamp", None)) if getattr(
                decoded, "points", None) else None
            if self.options.time_source == "log" or stamp is None:
                stamp = int(message.log_time)
            stamps, indices = lookup[cam]
            if stamps.size == 0:
                continue
            j = int(np.clip(np.searchsorted(stamps, stamp), 0, stamps.size - 1))
            best = min((k for k in (j - 1, j) if 0 <= k < stamps.size), key=lambda k: abs(stamps[k] - stamp))
            if abs(int(stamps[best]) - stamp) < tol:
                keypoints, layout = M.read_annotations(decoded)
                yield int(indices[best]), cam, keypoints, layout

    # -- summary ----------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The ``inspect`` report as a JSON-able dict (runs the stamp pass if not done yet)."""
        scan = self._scan_stamps()
        table = scan.table
        centre = table.timestamps_ns
        offsets: dict[str, float | None] = {}
        for j, name in enumerate(table.cameras):
            has = table.members[:, j] != ABSENT
            offsets[name] = round(float(np.median(table.stamps[has, j] - centre[has])) / 1e6, 3) \
                if has.any() else None
        cams = []
        for name in self.all_cameras:
            st = self.streams[name]
            cam = self.all_models.get(name)
            stamps = scan.stamps.get(name, [])
            fps = frame_rate(stamps)
            cams.append({
                "name": name, "topic": st.topic, "schema": st.schema_name, "encoding": st.encoding,
                "width": st.width, "height": st.height,
                "fps": round(fps, 3) if fps else None,
                "frames": scan.frames[name] if name in self.cameras else st.message_count,
                "selected": name in self.cameras,
                "sync_offset_ms": offsets.get(name),
                "frame_id": st.frame_id,
                "calibration": bool(cam is not None and cam.has_intrinsics),
                "calibration_topic": st.calibration_topic,
                "distortion_model": cam.distortion_model if cam is not None else "",
                "extrinsics": bool(cam is not None and cam.has_extrinsics),
                "extrinsics_source": st.extrinsics_source,
                "annotations_topic": self.annotation_topics.get(name, ""),
            })
        sync = scan.sync
        assert sync is not None
        times = sync.table.timestamps_ns[scan.rows] if scan.rows.size else []
        start, end = self.source.start_ns, self.source.end_ns
        return {
            "file": str(self.path),
            "indexed": self.source.indexed,
            "truncated_at": self.source.truncated_at,
            "start_ns": start, "end_ns": end,
            "duration_s": round((end - start) / 1e9, 6) if start is not None and end is not None else 0.0,
            "world_frame": self.world_frame, "time_source": self.options.time_source,
            "cameras": cams,
            "sync": {
                "frame_sets": int(scan.rows.size), "in_window": len(sync.table),
                "complete": sync.n_complete, "partial": sync.n_partial, "dropped": sync.n_dropped,
                "max_skew_ms": round(sync.max_skew_ns / 1e6, 3),
                "tolerance_ms": round(sync.tolerance_ns / 1e6, 3),
                "min_views": self.options.min_views, "every": self.options.every,
                "first_ns": int(times[0]) if len(times) else None,
                "last_ns": int(times[-1]) if len(times) else None,
            },
            "tf_frames": self.tf_frames,
            "metadata": {m.name: dict(m.metadata) for m in self.source.metadata},
            "skipped_topics": self.skipped,
            "warnings": list(dict.fromkeys(self.warnings)),
        }


def clock_warnings(stamps_by_topic: dict[str, np.ndarray], limit_s: float = 1.0) -> list[str]:
    """A warning per camera whose first stamp is more than ``limit_s`` from the others' median: its
    clock is off (or it started late), and frame sets pair its frames with the wrong moments."""
    firsts = {topic: int(s[0]) for topic, s in stamps_by_topic.items() if s.size}
    if len(firsts) < 2:
        return []
    out = []
    for topic, first in firsts.items():
        others = [v for t, v in firsts.items() if t != topic]
        gap_s = (first - float(np.median(others))) / 1e9
        if abs(gap_s) > limit_s:
            out.append(f"{topic}: its first stamp is {abs(gap_s):.1f} s {'after' if gap_s > 0 else 'before'} "
                       "the other cameras' (clocks not synchronised, or a late start?)")
    return out


# ----------------------------------------------------------------------------------------------
def open_recording(path: str | Path, options: IngestOptions | None = None) -> Recording:
    """Open ``path`` and discover its cameras (cheap: reads first messages, calibration and TF only).

    Raises ``InputError`` (one line naming the file/topic) for files that cannot be used
    and ``ConfigError`` for options that do not fit the file.
    """
    options = options or IngestOptions()
    options.validate()
    source = McapSource.open(path)
    rec = Recording(source, options)
    if options.start_s is not None and source.start_ns is not None and source.end_ns is not None:
        duration = (source.end_ns - source.start_ns) / 1e9
        if options.start_s >= duration:
            raise ConfigError(f"--start {options.start_s:g} s is past the end of {source.path} "
                              f"({duration:.3f} s long)")
    try:
        discover(rec)
    except TFCycleError as error:
        raise InputError(f"{source.path}: {error}") from None
    return rec
