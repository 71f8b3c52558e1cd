"""run.json: what ran (version, config, input, frame-set counts with skip reasons, timings per stage).

``RunStats`` is also what each finished chunk records in its Parquet part, so a
resumed run reports the totals of the whole output, not only of its own part.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvhmr_logs import __version__
from mvhmr_logs.errors import writing_to
from mvhmr_logs.ingest.bad_frames import decode_warnings


@dataclass
class RunStats:
    """Counters of one run (or one chunk); ``merge`` adds another's."""

    framesets_read: int = 0
    framesets_used: int = 0
    rows: int = 0
    skipped: Counter = field(default_factory=Counter)
    timings_s: Counter = field(default_factory=Counter)
    view_errors_px: dict[str, list[float]] = field(default_factory=dict)
    # camera → reason → how many times a person's view there was left out of the fit
    views_dropped: dict[str, Counter] = field(default_factory=dict)
    # one subject's run: where the tracked person changed (frame_index, from and to person id)
    subject_switches: list[dict[str, int]] = field(default_factory=list)
    # no camera poses: frame sets with several people in a view (not told apart across views)
    crowded_framesets: int = 0

    def skip(self, reason: str, n: int = 1) -> None:
        self.skipped[reason] += n

    def drop_view(self, camera: str, reason: str, n: int = 1) -> None:
        self.views_dropped.setdefault(camera, Counter())[reason] += n

    def add_view_error(self, camera: str, error_px: float) -> None:
        if np.isfinite(error_px):
            self.view_errors_px.setdefault(camera, []).append(float(error_px))

    def merge(self, other: RunStats) -> None:
        self.framesets_read += other.framesets_read
        self.framesets_used += other.framesets_used
        self.rows += other.rows
        self.skipped.update(other.skipped)
        self.timings_s.update(other.timings_s)
        for cam, errs in other.view_errors_px.items():
            self.view_errors_px.setdefault(cam, []).extend(errs)
        for cam, reasons in other.views_dropped.items():
            self.views_dropped.setdefault(cam, Counter()).update(reasons)
        self.subject_switches += other.subject_switches
        self.crowded_framesets += other.crowded_framesets

    def to_json(self) -> dict[str, Any]:
        return {
            "framesets_read": self.framesets_read,
            "framesets_used": self.framesets_used,
            "rows": self.rows,
            "skipped": dict(self.skipped),
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
            "view_errors_px": self.view_errors_px,
            "views_dropped": {c: dict(r) for c, r in sorted(self.views_dropped.items())},
            "subject_switches": self.subject_switches,
            "crowded_framesets": self.crowded_framesets,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunStats:
        return cls(
            framesets_read=int(data.get("framesets_read", 0)),
            framesets_used=int(data.get("framesets_used", 0)),
            rows=int(data.get("rows", 0)),
            skipped=Counter(data.get("skipped", {})),
            timings_s=Counter(data.get("timings_s", {})),
            view_errors_px={k: list(v) for k, v in data.get("view_errors_px", {}).items()},
            views_dropped={k: Counter(v) for k, v in data.get("views_dropped", {}).items()},
            subject_switches=[dict(s) for s in data.get("subject_switches", [])],
            crowded_framesets=int(data.get("crowded_framesets", 0)),
        )

    def reprojection_summary(self) -> dict[str, dict[str, float]]:
        """Per camera: frame sets, mean and median of the fused body's reprojection error (px)."""
        out = {}
        for cam in sorted(self.view_errors_px):
            e = np.asarray(self.view_errors_px[cam])
            out[cam] = {
                "framesets": int(e.size),
                "mean_px": round(float(e.mean()), 3),
                "median_px": round(float(np.median(e)), 3),
            }
        return out


def write_run_json(
    path: Path,
    *,
    config: dict[str, Any],
    input_path: Path,
    stats: RunStats,
    status: str,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write run.json atomically; returns what was written."""
    input_path = Path(input_path)
    total = stats.timings_s.get("total", 0.0)
    data = {
        "mvhmr_logs_version": __version__,
        "status": status,
        "input": {
            "path": str(input_path.resolve()),
            "size_bytes": input_path.stat().st_size if input_path.exists() else None,
        },
        "config": config,
        "framesets": {
            "read": stats.framesets_read,
            "used": stats.framesets_used,
            "skipped": sum(stats.skipped.values()),
            "skipped_by_reason": dict(stats.skipped),
        },
        "rows": stats.rows,
        "timings_s": {k: round(v, 3) for k, v in sorted(stats.timings_s.items())},
        "seconds_per_frameset": round(total / stats.framesets_read, 4) if stats.framesets_read else None,
        "reprojection_error_px_per_view": stats.reprojection_summary(),
        "views_dropped": {c: dict(r) for c, r in sorted(stats.views_dropped.items())},
        "subject_switches": stats.subject_switches,
        **(extra or {}),
    }
    left_out = decode_warnings(stats.skipped) + tracking_warnings(stats)  # said where the run ends too
    if left_out:
        data["warnings"] = [*data.get("warnings", []), *left_out]
    tmp = Path(path).with_suffix(".json.tmp")
    with writing_to(tmp):
        tmp.write_text(json.dumps(data, indent=2, default=str))
        os.replace(tmp, path)
    return data


def tracking_warnings(stats: RunStats) -> list[str]:
    """One line per change of the tracked subject, and one if people could not be told apart."""
    out = [
        f"frame {s['frame_index']}: the subject (person {s['from']}) was lost; person {s['to']} is "
        "followed from here"
        for s in stats.subject_switches
    ]
    if stats.crowded_framesets:
        out.append(
            f"{stats.crowded_framesets} frame set(s) had several people in a view: without camera poses "
            "they are not told apart across views, and each view follows one person over time "
            "(recorded extrinsics or --mode self-calibrated tell them apart)"
        )
    return out
