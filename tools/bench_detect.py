"""BlazePose speed on CPU: views/s with ROI tracking against re-detecting every frame (same run).

Images are decoded once up front, so only detection is timed. The
re-detecting baseline runs the person detector and one landmark pass per
view (MediaPipe's static-image mode); tracking runs one landmark pass per
view on the ROI from the previous frame's alignment landmarks. The two modes
alternate for ``--repeats`` rounds and the best round of each counts (the
machine is shared and noisy). Also timed: tracking with the flip test
(``--flip-test``: a second landmark pass on each mirrored crop), and
``SubjectSelector`` (calibrated subject selection + swap fixing) per frame set on
the tracked detections.

    python tools/bench_detect.py ../shared/data/pose2sim_single_foxglove.mcap

The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mvhmr_logs.detect import make_detector
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.types import FrameSet, LazyImage


def decoded_framesets(path: Path, limit: int) -> list[FrameSet]:
    rec = open_recording(path, IngestOptions(min_views=1))
    out = []
    for fs in rec.iter_framesets():
        images = {c: LazyImage(lambda a=lazy.decode(): a) for c, lazy in fs.images.items()}
        out.append(FrameSet(fs.frame_index, fs.timestamp_ns, images, fs.cameras, fs.stamps_ns, fs.skew_ns))
        if len(out) >= limit:
            break
    return out


def run(detector, framesets: list[FrameSet]) -> tuple[float, list]:
    detector.reset()
    start = time.perf_counter()
    dets = [detector.detect(fs) for fs in framesets]
    return time.perf_counter() - start, dets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mcap", type=Path)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="LiteRT threads")
    args = parser.parse_args()

    framesets = decoded_framesets(args.mcap, args.frames)
    views = sum(len(fs.images) for fs in framesets)
    tracked = make_detector("blazepose", num_threads=args.threads)
    # The baseline at its cheapest: detector + one landmark pass per view (no second refining pass).
    redetect = make_detector("blazepose", num_threads=args.threads, tracking=False, refine_on_detect=False)
    flipped = make_detector("blazepose", num_threads=args.threads, flip_test=True)
    modes = (("tracking", tracked), ("redetect", redetect), ("flip_test", flipped))
    for _, detector in modes:
        run(detector, framesets[:3])  # warm-up (XNNPACK delegate set-up)
    best = {name: float("inf") for name, _ in modes}
    calls = {}
    dets = []
    for _ in range(args.repeats):
        for name, detector in modes:
            before = (detector.detector_calls, detector.landmark_calls)
            seconds, out = run(detector, framesets)
            calls[name] = (detector.detector_calls - before[0], detector.landmark_calls - before[1])
            best[name] = min(best[name], seconds)
            if name == "tracking":
                dets = out
    selector = SubjectSelector(tracked.keypoint_names)
    start = time.perf_counter()
    for fs, det in zip(framesets, dets, strict=True):
        selector.update(det, fs.cameras)
    select_s = time.perf_counter() - start

    report = {
        "frames": len(framesets), "views": views, "threads": args.threads,
        "tracking_views_per_s": round(views / best["tracking"], 1),
        "redetect_views_per_s": round(views / best["redetect"], 1),
        "speedup": round(best["redetect"] / best["tracking"], 2),
        "flip_test_time_ratio": round(best["flip_test"] / best["tracking"], 2),
        "tracking_ms_per_view": round(1000 * best["tracking"] / views, 2),
        "redetect_ms_per_view": round(1000 * best["redetect"] / views, 2),
        "detector_calls": {k: v[0] for k, v in calls.items()},
        "landmark_calls": {k: v[1] for k, v in calls.items()},
        "selection_ms_per_frameset": round(1000 * select_s / len(framesets), 2),
    }
    print(f"{views} views ({len(framesets)} frame sets), LiteRT threads {args.threads}")
    print(f"ROI tracking : {report['tracking_views_per_s']:7.1f} views/s  "
          f"({report['tracking_ms_per_view']} ms/view, detector ran {calls['tracking'][0]}×)")
    print(f"re-detecting : {report['redetect_views_per_s']:7.1f} views/s  "
          f"({report['redetect_ms_per_view']} ms/view, detector ran {calls['redetect'][0]}×)")
    print(f"flip test    : {views / best['flip_test']:7.1f} views/s  "
          f"({report['flip_test_time_ratio']}× tracking's time)")
    print(f"speed-up {report['speedup']}×; subject selection + swap fixing "
          f"{report['selection_ms_per_frameset']} ms per frame set")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
