"""Does ``process`` keep its pace and its memory over a long recording? (hours of footage, scaled down)

    python tools/bench_long_run.py [--frames 2000] [--steps 10] [--rrd-every 1] [--keep DIR]

Writes a synthetic 4-camera Foxglove MCAP of ``--frames`` frame sets (the demo's body walking on a
treadmill, one gait cycle per 60 frame sets; the demo's camera rig at 540x960; flat grey JPEG images;
BlazePose-33 keypoint annotations projected from the body with 1 px noise), then runs ``process`` on it with
keypoints from the log (``--detector log``, so no detector time hides the rest) and ``--steps`` TTA
steps, chunks of 32, thumbnails in ``run.rrd``. Few steps on purpose: what grows with the length of
a run (merging ``run.rrd``, rebuilding ``tracks.parquet``, the resume records) is then a larger
share of each chunk than in a default run, so a growth shows here first.

Reported, from the progress calls ``process`` makes after every chunk: seconds per frame set over
the first and the last quarter of the run and their ratio (1: the pace holds), the resident memory
at the end of each quarter, and the largest over the first quarter's (1: memory bounded), the wall
time, and the output sizes per frame set. The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mvhmr_logs.body import load_body_model  # noqa: E402
from mvhmr_logs.eval.demo import T0_NS, demo_motion  # noqa: E402
from mvhmr_logs.eval.rigs import make_rig  # noqa: E402
from mvhmr_logs.eval.synthetic import pose_body  # noqa: E402
from mvhmr_logs.export.views import project_into  # noqa: E402
from mvhmr_logs.ingest.writer import FoxgloveMcapWriter  # noqa: E402
from mvhmr_logs.pipeline import process  # noqa: E402
from mvhmr_logs.settings import ProcessOptions  # noqa: E402

LAYOUT = "blazepose33"
CYCLE_FRAMES = 60
FPS = 30.0


def resident_bytes() -> int:
    """This process's resident set size now (Linux ``/proc``), bytes."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def write_long_recording(path: Path, frames: int, seed: int = 0) -> None:
    """The walking body's keypoints in the demo rig, ``frames`` frame sets (see the module docstring)."""
    body = load_body_model("anny")
    cycle = demo_motion(body, CYCLE_FRAMES, seed)
    for params in cycle:  # on a treadmill: the walk's translation stays where it starts
        params["transl"] = cycle[0]["transl"]
    rng = np.random.default_rng(seed)
    verts = np.concatenate([pose_body(body, p)[1][::40] for p in cycle[:: CYCLE_FRAMES // 6]])
    cameras = make_rig(rng, 4, "pose2sim", verts, margin_px=25.0)
    grey = {(c.width, c.height): np.full((c.height, c.width, 3), 110, np.uint8) for c in cameras.values()}
    with FoxgloveMcapWriter(path) as writer:
        writer.write_camera_extrinsics(list(cameras.values()), T0_NS - 5_000_000)
        for i in range(frames):
            keypoints = pose_body(body, cycle[i % CYCLE_FRAMES], layouts=(LAYOUT,))[2][LAYOUT]
            t_ns = T0_NS + round(i * 1e9 / FPS)
            for name, cam in cameras.items():
                uv = project_into(cam, keypoints, "world") + rng.normal(0, 1.0, (len(keypoints), 2))
                writer.write_calibration(cam, t_ns)
                writer.write_image(name, grey[(cam.width, cam.height)], t_ns, fmt="jpeg", quality=80)
                writer.write_annotations(name, np.c_[uv, np.full(len(uv), 0.9)], t_ns, layout=LAYOUT)


class ChunkClock:
    """A ``process`` progress sink that notes the time, frame sets done and memory after each chunk."""

    def __init__(self) -> None:
        self.marks: list[tuple[float, int, int]] = []  # (perf_counter s, frame sets done, RSS bytes)
        self._done = 0

    def start(self, total: int | None, done: int = 0) -> None:
        self._done = done

    def advance(self, n: int, info: str = "") -> None:
        self._done += n
        self.marks.append((time.perf_counter(), self._done, resident_bytes()))

    def stop(self) -> None:
        pass


def quarter_rates(marks: list[tuple[float, int, int]]) -> tuple[float, float]:
    """Seconds per frame set over the chunks of the first and of the last quarter of the run."""
    q = max(1, len(marks) // 4)

    def rate(a: tuple[float, int, int], b: tuple[float, int, int]) -> float:
        return (b[0] - a[0]) / max(b[1] - a[1], 1)

    return rate(marks[0], marks[q]), rate(marks[-1 - q], marks[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--rrd-every", type=int, default=1)
    parser.add_argument("--keep", type=Path, default=None, help="write here, and keep (default: a temp dir)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # the run's messages, as they come
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        recording = work / "long.mcap"
        t = time.perf_counter()
        write_long_recording(recording, args.frames)
        print(f"wrote {args.frames} frame sets ({recording.stat().st_size / 1e6:.1f} MB) "
              f"in {time.perf_counter() - t:.0f} s", flush=True)
        clock = ChunkClock()
        options = ProcessOptions(
            input=recording, out_dir=work / "out", detector="log", steps=args.steps, rrd_every=args.rrd_every,
            device="cpu", overwrite=True,
        )
        t = time.perf_counter()
        result = process(options, progress=clock)
        wall = time.perf_counter() - t
        early, late = quarter_rates(clock.marks)
        n = len(clock.marks)
        rss_quarters = [clock.marks[min(n - 1, max(1, k * n // 4))][2] for k in range(1, 5)]
        rss_max = max(m[2] for m in clock.marks)
        out = result.out_dir
        figures = {
            "frames": args.frames,
            "chunks": len(clock.marks),
            "steps": args.steps,
            "rrd_every": args.rrd_every,
            "rows": result.run["rows"],
            "wall_s": round(wall, 1),
            "s_per_frameset_first_quarter": round(early, 4),
            "s_per_frameset_last_quarter": round(late, 4),
            "pace_ratio_last_over_first": round(late / early, 3),
            "rss_at_each_quarter_mb": [round(b / 1e6, 1) for b in rss_quarters],
            "rss_max_mb": round(rss_max / 1e6, 1),
            "rss_ratio_max_over_first_quarter": round(rss_max / rss_quarters[0], 3),
            "run_rrd_kb_per_frameset": round((out / "run.rrd").stat().st_size / 1e3 / args.frames, 1),
            "tracks_kb_per_frameset": round((out / "tracks.parquet").stat().st_size / 1e3 / args.frames, 2),
        }
        print(json.dumps(figures))


if __name__ == "__main__":
    main()
