"""Benchmark the body models: forward+backward evaluations per second on the CPU.

    python tools/bench_body.py [--repeats 3] [--threads 2] [--batches 1 256]

Timed in the same run, interleaved rounds, best of ``--repeats`` (the machine is shared; compare
ratios within one run). One "evaluation" is one body; the loss sums the outputs so every input
(global orient, body pose, shape, translation) gets a gradient.

* ``smpl_full``:   SMPLBody (smplx buffers, our restricted LBS) on an SMPL-sized model with made-up
                   numbers (6890 vertices, 24 joints; mvhmr_logs/eval/fake_smpl.py), all vertices.
* ``smplx_layer``: ``smplx.SMPLLayer`` itself on the same file (the baseline).
* ``smpl_subset``: SMPLBody with the openpose25+19 and anatomical35 layouts and the 256
                   consistency vertices only.
* ``anny_full``:   AnnyBody, all 13718 vertices plus blazepose33.
* ``anny_native``: ``anny.Anny`` itself (all vertices, its own 104-bone dense skinning), the baseline.
* ``anny_subset``: AnnyBody with blazepose33 + anatomical35 and the 256 consistency vertices only
                   (what TTA evaluates).

The last line printed is one JSON object: evals/s per model and batch, wall and process-CPU ms per
call, speed-ups against the baselines, the goal check (SMPL-sized batch 256 forward+backward under
1 s, on wall time and on CPU time) and the 1-minute load average the run saw.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mvhmr_logs.body import load_body_model  # noqa: E402
from mvhmr_logs.eval.fake_smpl import write_fake_smpl  # noqa: E402


def _inputs(J: int, S: int, B: int, seed: int = 0) -> dict[str, torch.Tensor]:
    import roma

    g = torch.Generator().manual_seed(seed)
    return {
        "global_orient": roma.rotvec_to_rotmat(torch.randn(B, 3, generator=g)).requires_grad_(),
        "body_pose": roma.rotvec_to_rotmat(0.3 * torch.randn(B, J, 3, generator=g)).requires_grad_(),
        "shape": (0.1 * torch.randn(B, S, generator=g)).requires_grad_(),
        "transl": torch.randn(B, 3, generator=g).requires_grad_(),
    }


def _body_step(body, B: int, **kw) -> Callable[[], None]:
    p = _inputs(body.num_body_joints, body.shape_dim, B)

    def step() -> None:
        out = body(**p, **kw)
        loss = out.joints.sum()
        if out.vertices is not None:
            loss = loss + out.vertices.sum()
        for k in out.keypoints.values():
            loss = loss + k.sum()
        loss.backward()

    return step


def _smplx_step(layer, B: int) -> Callable[[], None]:
    p = _inputs(23, 10, B)

    def step() -> None:
        out = layer(betas=p["shape"], global_orient=p["global_orient"], body_pose=p["body_pose"],
                    transl=p["transl"])
        (out.vertices.sum() + out.joints.sum()).backward()

    return step


def _anny_native_step(src, anny_body, B: int) -> Callable[[], None]:
    p = _inputs(anny_body.num_body_joints, anny_body.shape_dim, B)
    C = anny_body.C
    idx = torch.tensor([src.bone_labels.index(b) for b in anny_body.body_pose_joint_names])

    def step() -> None:
        deltas = torch.eye(4).repeat(B, src.bone_count, 1, 1)
        deltas[:, idx, :3, :3] = C.T @ p["body_pose"] @ C
        out = src(pose_parameters=deltas, phenotype_kwargs=anny_body.phenotype(p["shape"]))
        v = out["vertices"] @ p["global_orient"].transpose(-1, -2) + p["transl"][:, None]
        v.sum().backward()

    return step


def _time(step: Callable[[], None], iters: int) -> tuple[float, float]:
    """Wall and process-CPU seconds per call."""
    step()  # warm-up (plans, caches, allocator)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(iters):
        step()
    return (time.perf_counter() - t) / iters, (time.process_time() - c) / iters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    import smplx

    from mvhmr_logs.body.anny import _load_anny_source

    with tempfile.TemporaryDirectory() as tmp:
        smpl_path = write_fake_smpl(Path(tmp) / "SMPL_NEUTRAL.pkl")
        smpl = load_body_model("smpl", smpl_model_path=smpl_path)
        layer = smplx.SMPLLayer(model_path=str(smpl_path))
    anny = load_body_model("anny")
    src = _load_anny_source().to(torch.float32)
    src.reference_bone_orientations = None

    steps: dict[tuple[str, int], Callable[[], None]] = {}
    for B in args.batches:
        steps[("smplx_layer", B)] = _smplx_step(layer, B)
        steps[("smpl_full", B)] = _body_step(smpl, B)
        steps[("smpl_subset", B)] = _body_step(smpl, B, layouts=["openpose25+19", "anatomical35"],
                                               vertex_ids=smpl.consistency_vertex_ids())
        steps[("anny_native", B)] = _anny_native_step(src, anny, B)
        steps[("anny_full", B)] = _body_step(anny, B, layouts=["blazepose33"])
        steps[("anny_subset", B)] = _body_step(anny, B, layouts=["blazepose33", "anatomical35"],
                                               vertex_ids=anny.consistency_vertex_ids())
    best: dict[tuple[str, int], float] = {}
    cpu: dict[tuple[str, int], float] = {}
    for _ in range(args.repeats):
        for key, step in steps.items():
            iters = 20 if key[1] <= 8 else 2
            dt, dc = _time(step, iters)
            best[key] = min(best.get(key, float("inf")), dt)
            cpu[key] = min(cpu.get(key, float("inf")), dc)

    # On a loaded machine wall time counts other processes' turns; process CPU time counts only this
    # one's work (summed over its threads), so cpu_ms / threads approximates the wall time on idle cores.
    print(f"{'model':<12} {'batch':>5} {'ms/call':>10} {'cpu ms':>10} {'evals/s':>10}")
    result: dict[str, object] = {"threads": args.threads, "repeats": args.repeats}
    for (name, B), dt in best.items():
        print(f"{name:<12} {B:>5} {dt * 1e3:>10.1f} {cpu[(name, B)] * 1e3:>10.1f} {B / dt:>10.0f}")
        result[f"{name}_b{B}_ms"] = round(dt * 1e3, 2)
        result[f"{name}_b{B}_cpu_ms"] = round(cpu[(name, B)] * 1e3, 2)
        result[f"{name}_b{B}_evals_per_s"] = round(B / dt, 1)
    big = max(args.batches)
    for a, b in (("smpl_full", "smplx_layer"), ("anny_full", "anny_native"), ("anny_subset", "anny_full"),
                 ("anny_subset", "anny_native"), ("smpl_subset", "smpl_full")):
        result[f"speedup_{a}_vs_{b}_b{big}"] = round(best[(b, big)] / best[(a, big)], 2)
    result["goal_smpl_b256_under_1s"] = bool(best.get(("smpl_full", 256), float("inf")) < 1.0)
    result["goal_smpl_b256_under_1s_cpu_time"] = bool(cpu.get(("smpl_full", 256), float("inf")) < 1.0)
    load = Path("/proc/loadavg")
    if load.is_file():
        result["loadavg_1min"] = float(load.read_text().split()[0])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
