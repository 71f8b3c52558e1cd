"""One TTA step, by part: milliseconds per step in the body model's forward, autograd's backward, the
losses, the optimiser and the rest, for this checkout and (``--baseline-src DIR``, another checkout,
e.g. a ``git worktree`` of an older commit) for that one, in the same run.

    python tools/bench_tta_step.py [--frames 1,8,64] [--steps 30] [--baseline-src ../old]

The scene is ``eval/tta_scenes.make_scene``'s seeded poses (Anny, 4 views; in every checkout),
blazepose-fit's column, every frame set cold (``run_tta``). Parts are the cumulative times of
cProfile (which adds its own overhead to Python calls, so the total is a little above the plain
wall time, printed beside it). The last line printed is one JSON object:
``{"this": {"F": {"wall_ms_per_step", "body_forward", "backward", "losses", "optimiser", "other"}},
"baseline": {...} | null, "ratio": {"F": this / baseline wall}}``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path

PARTS = {
    "body_forward": ("body/anny.py", "forward"),
    "backward": ("~", "<method 'run_backward' of 'torch._C._EngineBase' objects>"),
    "losses": ("tta/losses.py", ("view_losses", "virtual_losses")),
    "optimiser": ("tta/schedule.py", "clipped_step"),
}


def measure(frames: list[int], steps: int) -> dict[str, dict[str, float]]:
    """ms per step by part for each batch size, in this process's mvhmr_logs."""
    from mvhmr_logs.backbones.params import ExplicitParamsBackbone
    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.config import tta_defaults
    from mvhmr_logs.eval.tta_scenes import make_scene
    from mvhmr_logs.tta import build_batch, run_tta

    body = load_body_model("anny")
    backbone = ExplicitParamsBackbone(body)
    config = tta_defaults("blazepose-fit")
    fields = {f for f in ("landmark_calibration", "warm_steps") if hasattr(config, f)}
    config = config.with_overrides(
        steps=steps, **{f: (False if f == "landmark_calibration" else 0) for f in fields}
    )
    scene = make_scene(body, frames=max(frames), views=4, seed=0)
    batch = build_batch(scene.frames, body)
    run_tta(backbone, body, batch.select([0]), config.with_overrides(steps=3))
    out: dict[str, dict[str, float]] = {}
    for F in frames:
        sub = batch.select(list(range(F)))
        t0 = time.perf_counter()
        run_tta(backbone, body, sub, config)
        wall = (time.perf_counter() - t0) / steps * 1000
        profile = cProfile.Profile()
        profile.enable()
        run_tta(backbone, body, sub, config)
        profile.disable()
        stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
        total = sum(v[3] for k, v in stats.items() if k[2] == "run_tta")
        parts = {name: 0.0 for name in PARTS}
        for (path, _, func), (_, _, _, cum, _) in stats.items():
            for name, (where, funcs) in PARTS.items():
                names = funcs if isinstance(funcs, tuple) else (funcs,)
                if path.endswith(where) and func in names:
                    parts[name] += cum
        row = {name: round(v / steps * 1000, 2) for name, v in parts.items()}
        row["other"] = round((total - sum(parts.values())) / steps * 1000, 2)
        row["wall_ms_per_step"] = round(wall, 2)
        out[str(F)] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", default="1,8,64")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--baseline-src", type=Path, default=None)
    ap.add_argument("--only-this", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    frames = [int(x) for x in args.frames.split(",")]
    this = measure(frames, args.steps)
    if args.only_this:
        print(json.dumps(this))
        return
    baseline = None
    if args.baseline_src is not None:
        env = {**os.environ, "PYTHONPATH": str(args.baseline_src.resolve())}
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--frames",
            args.frames,
            "--steps",
            str(args.steps),
            "--only-this",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(args.baseline_src))
        if proc.returncode != 0:
            raise SystemExit(f"baseline failed: {proc.stderr.strip().splitlines()[-1:]}")
        baseline = json.loads(proc.stdout.strip().splitlines()[-1])
    for F, row in this.items():
        print(f"F={F}: this {row}" + (f"\n      baseline {baseline[F]}" if baseline else ""))
    ratio = None
    if baseline:
        ratio = {F: round(this[F]["wall_ms_per_step"] / baseline[F]["wall_ms_per_step"], 3) for F in this}
    print(json.dumps({"this": this, "baseline": baseline, "ratio": ratio}))


if __name__ == "__main__":
    main()
