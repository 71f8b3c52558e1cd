"""The prepared device check: one call on a machine with a CUDA GPU says whether our paths are right
and how fast they are there. The last line printed is one JSON object; the exit code is 1 when a
correctness check fails (speed figures are reported, never judged).

    python tools/gpu_check.py [--frames 8] [--out gpu_check/]

1. **Tracks, CPU against CUDA**: ``mvhmr-logs process`` on the shared recording's first ``--frames``
   frame sets with ``--device cpu`` and ``--device cuda`` (defaults otherwise: warm starts, the
   temporal term), each row's joints compared; passes when the largest difference is ≤ 1 mm.
2. **TTA frames/s** on the seeded moving person (``eval/tta_scenes.make_motion_scene``, 4 views,
   Anny): the cold 200-step batch and the warm-started, tied sequence (``tta/sequence.py``) at
   F = 64 and 256 on CUDA, and F = 64 on the CPU in the same run (the ratio).
3. **fp16 encoder**: the ViT-H encoder the checkpoint backbones share (HMR2.0, CameraHMR, TokenHMR;
   randomly initialised, the real architecture) in fp32 and under fp16 autocast, as the backbones
   run it with ``fp16``: images/s at batch 16 and the largest relative difference of the features
   (passes at ≤ 1e-2).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import torch

ROOT = Path(__file__).resolve().parents[1]
SHARED_RECORDING = ROOT.parent / "shared" / "data" / "pose2sim_single_foxglove.mcap"
TRACKS_TOLERANCE_MM = 1.0
FP16_TOLERANCE = 1e-2


def tracks_cpu_vs_cuda(frames: int, out: Path) -> dict[str, Any]:
    joints = {}
    for device in ("cpu", "cuda"):
        target = out / f"tracks_{device}"
        cmd = [
            sys.executable,
            "-m",
            "mvhmr_logs.cli",
            "process",
            str(SHARED_RECORDING),
            "-o",
            str(target),
            "--overwrite",
            "--quiet",
            "--device",
            device,
            "--end",
            f"{(frames - 0.5) / 60.0:.4f}",
        ]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return {"ok": False, "error": f"{device}: {proc.stderr.strip().splitlines()[-1:]}"}
        rows = pq.read_table(target / "tracks.parquet").to_pylist()
        joints[device] = (
            {(r["frame_index"], r["person_id"]): np.asarray(r["joints3d"]) for r in rows},
            time.perf_counter() - t0,
        )
    (cpu, t_cpu), (cuda, t_cuda) = joints["cpu"], joints["cuda"]
    if set(cpu) != set(cuda):
        return {"ok": False, "error": f"rows differ: cpu {sorted(cpu)} cuda {sorted(cuda)}"}
    diff = max(float(np.linalg.norm(cpu[k] - cuda[k], axis=-1).max()) for k in cpu) * 1000
    return {
        "ok": diff <= TRACKS_TOLERANCE_MM,
        "rows": len(cpu),
        "max_joint_diff_mm": round(diff, 3),
        "wall_s_cpu": round(t_cpu, 1),
        "wall_s_cuda": round(t_cuda, 1),
    }


def tta_rates() -> dict[str, Any]:
    from mvhmr_logs.backbones.params import ExplicitParamsBackbone
    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.config import tta_defaults
    from mvhmr_logs.eval.tta_scenes import make_motion_scene
    from mvhmr_logs.tta import build_batch, run_tta
    from mvhmr_logs.tta.sequence import fit_sequence

    config = tta_defaults("blazepose-fit").with_overrides(landmark_calibration=False)
    out: dict[str, Any] = {}
    scene_body = load_body_model("anny")  # the scenes are made on the CPU
    for device, sizes in (("cuda", (64, 256)), ("cpu", (64,))):
        body = load_body_model("anny", device=device)
        backbone = ExplicitParamsBackbone(body)
        for F in sizes:
            scene = make_motion_scene(scene_body, frames=F, views=4, seed=0, fps=30.0)
            batch = build_batch(scene.frames, body, device=device)
            run_tta(backbone, body, batch.select([0]), config.with_overrides(steps=2), device=device)
            sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
            sync()
            t0 = time.perf_counter()
            run_tta(backbone, body, batch, config.with_overrides(warm_steps=0), device=device)
            sync()
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            fit_sequence(
                backbone,
                body,
                batch,
                config,
                persons=[0] * F,
                timestamps_ns=scene.timestamps_ns,
                device=device,
            )
            sync()
            warm = time.perf_counter() - t0
            out[f"{device}_F{F}_cold_frames_per_s"] = round(F / cold, 2)
            out[f"{device}_F{F}_sequence_frames_per_s"] = round(F / warm, 2)
    out["cuda_vs_cpu_F64_cold"] = round(
        out["cuda_F64_cold_frames_per_s"] / out["cpu_F64_cold_frames_per_s"], 2
    )
    return out


def fp16_encoder() -> dict[str, Any]:
    from mvhmr_logs.backbones.vit import ViT, ViTConfig

    torch.manual_seed(0)
    vit = ViT(ViTConfig()).to("cuda").eval()
    x = torch.randn(16, 3, 256, 192, device="cuda")
    rates, feats = {}, {}
    for tag, half in (("fp32", False), ("fp16", True)):
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.float16, enabled=half):
            vit(x)
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            for _ in range(3):
                y = vit(x)
            torch.cuda.synchronize()
        rates[tag] = 3 * 16 / (time.perf_counter() - t0)
        feats[tag] = y.float()
    rel = float((feats["fp16"] - feats["fp32"]).abs().max() / feats["fp32"].abs().max())
    return {
        "ok": rel <= FP16_TOLERANCE,
        "max_relative_diff": rel,
        "fp32_images_per_s": round(rates["fp32"], 1),
        "fp16_images_per_s": round(rates["fp16"], 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("gpu_check"))
    args = ap.parse_args()
    if not torch.cuda.is_available():
        print(json.dumps({"ok": False, "error": "no CUDA device (torch.cuda.is_available() is False)"}))
        raise SystemExit(1)
    report: dict[str, Any] = {"device": torch.cuda.get_device_name(0), "torch": torch.__version__}
    report["tracks"] = tracks_cpu_vs_cuda(args.frames, args.out)
    print(json.dumps({"tracks": report["tracks"]}), flush=True)
    report["tta"] = tta_rates()
    print(json.dumps({"tta": report["tta"]}), flush=True)
    report["fp16_encoder"] = fp16_encoder()
    report["ok"] = bool(report["tracks"].get("ok") and report["fp16_encoder"]["ok"])
    print(json.dumps(report))
    raise SystemExit(0 if report["ok"] else 1)


if __name__ == "__main__":
    main()
