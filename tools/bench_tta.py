"""Benchmark TTA: F frames in one batch against the same implementation called one frame at a time.

    python tools/bench_tta.py [--frames 64] [--views 4] [--steps 200] [--loop-frames 4] [--profile]

Scenes are the seeded synthetic ones of mvhmr_logs/eval/tta_scenes.py (Anny, ring
cameras, noisy per-view estimates and 2D); the backbone is the explicit-params
one. The per-frame loop is timed on ``--loop-frames`` frames (the loop at
F = 64 takes minutes on 2 cores) and reported per frame, which is what the
ratio compares. On a shared, loaded machine wall time mixes in other
processes; the process CPU time (also printed) with ``--threads 1`` is the
better estimate of an idle machine's wall time. ``--profile`` adds a torch profiler table of a few batched
steps. ``--full-mesh`` also runs the vertex terms on the full mesh (the
subset ablation) and reports the accuracy difference.
The last line printed is one JSON object with the figures.

Tried and not kept (``torch.compile`` of the step): docs/notes/tta-compile.md.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.body import load_body_model
from mvhmr_logs.config import tta_defaults
from mvhmr_logs.eval.tta_scenes import gt_joints_in_output_frame, make_scene, mpjpe_mm, pa_mpjpe_mm
from mvhmr_logs.tta import build_batch, run_tta

PAPER_S_PER_IMAGE = 2.5  # supplementary, CameraHMR, 200 steps, star graph, one RTX A5000


def _errors(result, scene, frames) -> tuple[float, float]:
    n = scene.gt_joints_world.shape[1]
    pred = result.joints3d[:, -n:]
    gt = gt_joints_in_output_frame(scene, result.frame_of_reference, frames)
    return mpjpe_mm(pred, gt), pa_mpjpe_mm(pred, gt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--loop-frames", type=int, default=4, help="frames timed in the per-frame loop")
    ap.add_argument("--mode", default="calibrated", choices=["calibrated", "calibration-free"])
    ap.add_argument("--graph", default=None, choices=["full", "star"])
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--full-mesh", action="store_true", help="also run with vertex_subset=0 (full mesh)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    body = load_body_model("anny")
    backbone = ExplicitParamsBackbone(body)
    config = tta_defaults("blazepose-fit").with_overrides(steps=args.steps)
    if args.graph:
        config = config.with_overrides(graph=args.graph)
    scene = make_scene(body, frames=args.frames, views=args.views, seed=0)
    batch = build_batch(scene.frames, body)
    run_tta(backbone, body, batch.select([0]), config.with_overrides(steps=2), mode=args.mode)  # warm caches

    t0, c0 = time.perf_counter(), time.process_time()
    result = run_tta(backbone, body, batch, config, mode=args.mode)
    t_batch, c_batch = time.perf_counter() - t0, time.process_time() - c0
    n_loop = min(args.loop_frames, args.frames)
    t0, c0 = time.perf_counter(), time.process_time()
    for f in range(n_loop):
        run_tta(backbone, body, batch.select([f]), config, mode=args.mode)
    t_loop, c_loop = time.perf_counter() - t0, time.process_time() - c0
    batched_fps = args.frames / t_batch
    loop_fps = n_loop / t_loop
    mp, pa = _errors(result, scene, slice(None))
    init = run_tta(backbone, body, batch, config.with_overrides(steps=0), mode=args.mode)
    mp0, pa0 = _errors(init, scene, slice(None))

    print(
        f"TTA bench: {args.frames} frames x {args.views} views, {args.steps} steps, {body.name}, {args.mode}"
    )
    print(
        f"  batched      {t_batch:8.2f} s  {batched_fps:8.2f} frames/s  "
        f"({1000 * t_batch / args.frames:.1f} ms/frame)"
    )
    print(f"  per-frame    {t_loop:8.2f} s  {loop_fps:8.2f} frames/s  (loop over {n_loop} frames)")
    print(f"  ratio        {batched_fps / loop_fps:8.1f}x")
    print(
        f"  CPU time     batched {c_batch:.2f} s ({args.frames / c_batch:.2f} frames per CPU-s), "
        f"loop {c_loop:.2f} s ({n_loop / c_loop:.3f} frames per CPU-s), "
        f"ratio {(args.frames / c_batch) / (n_loop / c_loop):.1f}x"
    )
    print(
        f"  paper        {PAPER_S_PER_IMAGE:.2f} s/image = {4 * PAPER_S_PER_IMAGE:.1f} s "
        "per 4-view frame (RTX A5000)"
    )
    print(
        f"  ours         {t_batch / args.frames / args.views:.3f} s/image batched "
        f"(CPU, {torch.get_num_threads()} threads)"
    )
    print(f"  MPJPE {mp0:.1f} -> {mp:.1f} mm, PA-MPJPE {pa0:.1f} -> {pa:.1f} mm (init -> TTA)")
    figures = {
        "frames": args.frames,
        "views": args.views,
        "steps": args.steps,
        "mode": args.mode,
        "graph": config.graph,
        "batched_s": round(t_batch, 3),
        "batched_frames_per_s": round(batched_fps, 3),
        "loop_frames": n_loop,
        "loop_frames_per_s": round(loop_fps, 4),
        "ratio": round(batched_fps / loop_fps, 2),
        "batched_cpu_s": round(c_batch, 3),
        "loop_cpu_s": round(c_loop, 3),
        "batched_frames_per_cpu_s": round(args.frames / c_batch, 3),
        "loop_frames_per_cpu_s": round(n_loop / c_loop, 4),
        "ratio_cpu": round((args.frames / c_batch) / (n_loop / c_loop), 2),
        "paper_s_per_image": PAPER_S_PER_IMAGE,
        "ours_s_per_image": round(t_batch / args.frames / args.views, 4),
        "threads": torch.get_num_threads(),
        "mpjpe_init_mm": round(mp0, 2),
        "mpjpe_mm": round(mp, 2),
        "pa_mpjpe_init_mm": round(pa0, 2),
        "pa_mpjpe_mm": round(pa, 2),
    }
    if args.full_mesh:
        t0 = time.perf_counter()
        full = run_tta(backbone, body, batch, config.with_overrides(vertex_subset=0), mode=args.mode)
        t_full = time.perf_counter() - t0
        mpf, paf = _errors(full, scene, slice(None))
        diff = float(np.linalg.norm(full.joints3d - result.joints3d, axis=-1).mean() * 1000)
        print(
            f"  full mesh    {t_full:8.2f} s, MPJPE {mpf:.1f} mm, PA-MPJPE {paf:.1f} mm, "
            f"mean joint difference to the subset run {diff:.2f} mm"
        )
        figures.update(
            full_mesh_s=round(t_full, 3),
            full_mesh_mpjpe_mm=round(mpf, 2),
            full_mesh_pa_mpjpe_mm=round(paf, 2),
            subset_vs_full_joint_diff_mm=round(diff, 3),
        )
    if args.profile:
        from torch.profiler import ProfilerActivity, profile  # noqa: PLC0415

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            run_tta(backbone, body, batch, config.with_overrides(steps=5, warmup_steps=1), mode=args.mode)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
