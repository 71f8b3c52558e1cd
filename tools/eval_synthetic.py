"""The synthetic multi-view benchmark: TTA on N scenes with ground truth, steps 0/50/100/150/200.

    python tools/eval_synthetic.py [--scenes 6] [--seed 0] [--ablation NAME] [--mode calibrated]

Without ``--ablation``: MPJPE / PA-MPJPE / MPVPE (mm) after 0, 50, 100, 150 and
200 TTA steps in calibrated and calibration-free mode, next to the paper's
step-0 → step-200 figures (CameraHMR on Human3.6M; compare the shape of the
curve, not the values). ``--ablation`` reproduces the structure of one of the
paper's ablation tables (rows below), in ``--mode`` (default calibrated).
The last line printed is one JSON object with the headline figures.

``--steps 0,200`` reports only the ends (2.5x fewer TTA steps). Measured figures: docs/results.md.

``--ablation`` also prints each row's gap to the table's last row (the paper's full setting): the
median over scenes of MPJPE / PA-MPJPE minus the last row's, with a 95 % bootstrap interval paired by
scene (eval/intervals.py). ``--layouts synthpose52`` simulates SynthPose's output (17 COCO keypoints
and 35 anatomical landmarks, weighted by λ_kp and λ_ana) instead of HMR2.0's 44 joints and the 35
landmarks, e.g. for the kp / ana / kp+ana rows of ``--ablation loss``.

The simulated estimator's optimisable component is the explicit parameters
(the paper's "SMPL parameters" row); the token/decoder rows of the component
table need an image backbone and are reported as not applicable.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mvhmr_logs.backbones.params import ExplicitParamsBackbone  # noqa: E402
from mvhmr_logs.body.base import BodyModel  # noqa: E402
from mvhmr_logs.config import TTAConfig, tta_defaults  # noqa: E402
from mvhmr_logs.eval.benchmark import MODE_KEYS, Scores, score_result, single_view_scores  # noqa: E402
from mvhmr_logs.eval.intervals import median_gap_interval  # noqa: E402
from mvhmr_logs.eval.synthetic import (  # noqa: E402
    PAPER_STEPS_MM,
    DetectorNoise,
    SceneConfig,
    SyntheticScene,
    epe_px,
    make_scenes,
)
from mvhmr_logs.tta import TTAResult, build_batch, run_tta  # noqa: E402

STEPS = (0, 50, 100, 150, 200)

# name → (paper table, rows: (label, TTAConfig overrides, scene overrides)).
ABLATIONS: dict[str, tuple[str, list[tuple[str, dict, dict]]]] = {
    "views": (
        "tab:ablation_number_of_views",
        [
            ("2 views", {}, {"num_views": 2}),
            ("3 views", {}, {"num_views": 3}),
            ("4 views", {}, {"num_views": 4}),
        ],
    ),
    "virtual_view": (
        "tab:ablation_virtual_view",
        [
            ("no virtual view, TTA", {"use_virtual_view": False, "init_strategy": "none"}, {}),
            ("virtual view, no TTA", {"steps": 0}, {}),
            ("virtual view, TTA", {}, {}),
        ],
    ),
    "init": (
        "tab:ablation_fusion_strategy",
        [
            ("no virtual view", {"use_virtual_view": False, "init_strategy": "none"}, {}),
            ("T-pose", {"init_strategy": "tpose"}, {}),
            ("averaged", {"init_strategy": "averaged"}, {}),
            ("weighted", {"init_strategy": "weighted"}, {}),
        ],
    ),
    "loss": (
        "tab:ablation_tta_guidance",
        [
            (
                "anatomical (ana)",
                {"use_keypoints": False, "use_consistency": False, "use_regulariser": False},
                {},
            ),
            (
                "keypoint (kp)",
                {"use_anatomical": False, "use_consistency": False, "use_regulariser": False},
                {},
            ),
            ("kp+ana", {"use_consistency": False, "use_regulariser": False}, {}),
            ("kp+ana+con", {"use_regulariser": False}, {}),
            ("kp+ana+con+reg", {}, {}),
        ],
    ),
    "component": (
        "tab:ablation_tta_component",
        [
            ("SMPL parameters (explicit params)", {"component": "params"}, {}),
            ("decoder", None, {}),
            ("learnable (query) tokens", None, {}),
            ("learned tokens", None, {}),
        ],
    ),
    "virtual_component": (
        "tab:ablation_consistent_component",
        [
            ("pose", {"virtual_components": "pose"}, {}),
            ("pose+orient", {"virtual_components": "pose+orient"}, {}),
            ("pose+orient+shape", {"virtual_components": "pose+orient+shape"}, {}),
        ],
    ),
    "lr": ("tab:ablation_learning_rate", [(f"lr {lr:g}", {"lr": lr}, {}) for lr in (1e-2, 3e-2, 6e-2, 1e-1)]),
    "steps": ("tab:ablation_tta_steps", [(f"{k} steps", {"steps": k}, {}) for k in (50, 100, 150, 200, 250)]),
    "clip": (
        "tab:ablation_clip",
        [("w/o gradient clip", {"clip_grad_norm": None}, {}), ("w/ clip 0.1", {"clip_grad_norm": 0.1}, {})],
    ),
    "graph": (
        "tab:re_ablation_tta_steps (full vs star)",
        [("full graph", {"graph": "full"}, {}), ("star graph", {"graph": "star"}, {})],
    ),
    "detector": (
        "tab:ablation_2d_detector (EPE 5.94/5.05/4.74/2.41/0)",
        [(f"2D noise x{f:g}", {}, {"detector_scale": f}) for f in (1.0, 0.85, 0.8, 0.4, 0.0)],
    ),
}


def run_scenes(
    scenes: Sequence[SyntheticScene],
    body: BodyModel,
    config: TTAConfig,
    mode: str,
    num_views: int | None = None,
) -> TTAResult:
    """TTA on all ``scenes`` at once in ``mode``; ``num_views`` keeps only each scene's first k cameras.

    One batch: frames = scenes, view slots = the union of camera names, masked where a scene has
    fewer cameras; TTA optimises each frame independently, so this equals per-scene runs.
    """
    frames = []
    for scene in scenes:
        keep = None if num_views is None else list(scene.camera_names)[:num_views]
        frames.append(scene.frame_input(calibrated=(mode == "calibrated"), views=keep))
    batch = build_batch(frames, body)
    backbone = ExplicitParamsBackbone(body)
    return run_tta(backbone, body, batch, config, mode=mode)


def steps_curve(
    scenes: Sequence[SyntheticScene],
    body: BodyModel,
    config: TTAConfig,
    mode: str,
    steps: Sequence[int] = (0, 50, 100, 150, 200),
    num_views: int | None = None,
) -> dict[int, Scores]:
    """Scores after each number of steps in ``steps``: separate runs with ``steps = k`` (the optimiser's
    schedule, warm-up and Adam, depends only on the step index, so a k-step run is the first k steps
    of a longer one)."""
    out = {}
    for k in steps:
        result = run_scenes(scenes, body, dataclasses.replace(config, steps=int(k)), mode, num_views)
        out[int(k)] = score_result(result, scenes, body)
    return out


def _detector(scale: float) -> DetectorNoise:
    if scale == 0.0:
        return DetectorNoise(
            sigma_px=0.0, low_conf_rate=0.0, outlier_rate=0.0, missing_rate=0.0, occluded_view_rate=0.0
        )
    d = DetectorNoise()
    return dataclasses.replace(d, sigma_px=d.sigma_px * scale, outlier_rate=d.outlier_rate * scale)


def _gaps(out_rows: list[dict], per_scene: dict[str, Scores]) -> None:
    """Each row against the table's last measured row (the paper's full setting): the gap between
    the medians over scenes of MPJPE and PA-MPJPE, with its 95 % interval (eval/intervals.py; the
    scenes are independent draws, so blocks of one, paired by scene). Printed and added to ``out_rows``."""
    if len(per_scene) < 2 or len(next(iter(per_scene.values())).per_scene_mpjpe) < 2:
        return
    ref_label = list(per_scene)[-1]
    ref = per_scene[ref_label]
    print(f"\n  median over scenes minus {ref_label!r}'s, mm [95 % interval]")
    for row in out_rows:
        sc = per_scene.get(row["row"])
        if sc is None or row["row"] == ref_label:
            continue
        for name, a, b in (
            ("mpjpe", sc.per_scene_mpjpe, ref.per_scene_mpjpe),
            ("pa_mpjpe", sc.per_scene_pa_mpjpe, ref.per_scene_pa_mpjpe),
        ):
            row[f"{name}_gap"] = median_gap_interval(np.asarray(a), np.asarray(b), block=1).to_json()
        g, h = row["mpjpe_gap"], row["pa_mpjpe_gap"]
        print(
            f"  {row['row']:38s}  MPJPE {g['gap']:+6.1f} [{g['low']:+6.1f}, {g['high']:+6.1f}]"
            f"   PA-MPJPE {h['gap']:+6.1f} [{h['low']:+6.1f}, {h['high']:+6.1f}]",
            flush=True,
        )
    for row in out_rows:
        sc = per_scene.get(row["row"])
        if sc is not None:
            row["median_mpjpe"] = round(float(np.median(sc.per_scene_mpjpe)), 2)
            row["median_pa_mpjpe"] = round(float(np.median(sc.per_scene_pa_mpjpe)), 2)


def _fmt(v: float) -> str:
    return f"{v:7.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6, help="number of scenes (default 6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ablation", choices=sorted(ABLATIONS), default=None)
    ap.add_argument("--mode", choices=sorted(MODE_KEYS), default="calibrated", help="mode of --ablation runs")
    ap.add_argument(
        "--views", type=int, default=None, help="cameras per scene (default 2..8 at random; 4 for --ablation)"
    )
    ap.add_argument("--rig-style", default=None, help="rig style (default: random per scene)")
    ap.add_argument(
        "--layouts",
        default=None,
        help="comma-separated 2D layouts the simulated detector gives (default: openpose25+19,anatomical35; "
        "synthpose52: SynthPose's 17 COCO keypoints and 35 landmarks)",
    )
    ap.add_argument("--body", default="anny", help="body model (anny)")
    ap.add_argument("--tta", default="camerahmr", help="TTA hyper-parameter column (config.tta_defaults)")
    ap.add_argument(
        "--steps",
        default=",".join(map(str, STEPS)),
        help="comma-separated step counts to report (default 0,50,100,150,200)",
    )
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    args = ap.parse_args(argv)
    args.layouts = tuple(x for x in args.layouts.split(",") if x) if args.layouts else None
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from mvhmr_logs.body import load_body_model

    t0 = time.perf_counter()
    body = load_body_model(args.body)
    base = dataclasses.replace(tta_defaults(args.tta), component="params")
    print(
        f"body {body.name}: J={body.num_body_joints} S={body.shape_dim} V={body.num_vertices}; "
        f"TTA column {args.tta}; seed {args.seed}; {args.scenes} scenes",
        flush=True,
    )
    if args.ablation:
        return _ablation(args, body, base, t0)

    steps = sorted({int(k) for k in args.steps.split(",") if k})
    scenes = make_scenes(
        body,
        args.scenes,
        args.seed,
        SceneConfig(num_views=args.views, rig_style=args.rig_style, layouts=args.layouts),
    )
    views = [len(s.cameras) for s in scenes]
    styles = sorted({s.rig_style for s in scenes})
    print(
        f"scenes: views {min(views)}-{max(views)} (mean {sum(views) / len(views):.1f}), "
        f"rigs {', '.join(styles)}, "
        f"archetypes {', '.join(sorted({s.archetype for s in scenes}))}",
        flush=True,
    )
    sv = single_view_scores(scenes, body)
    print(
        f"single-view estimates (per view, own camera frame): MPJPE {sv.mpjpe:.1f}  "
        f"PA-MPJPE {sv.pa_mpjpe:.1f}  "
        f"MPVPE {sv.mpvpe:.1f} mm",
        flush=True,
    )
    summary: dict[str, object] = {"scenes": args.scenes, "seed": args.seed}
    for mode, key in MODE_KEYS.items():
        print(f"\n{mode} (mm)      MPJPE  PA-MPJPE    MPVPE   | paper MPJPE  PA-MPJPE", flush=True)
        curve: dict[int, Scores] = {}
        for k in steps:
            sc = steps_curve(scenes, body, base, mode, (k,))[k]
            curve[k] = sc
            paper = PAPER_STEPS_MM.get(k)
            ref = (
                f"{paper[0]:8.2f}  {paper[1]:8.2f}"
                if paper and mode == "calibrated"
                else "       -         -"
            )
            print(
                f"  step {k:3d}       {_fmt(sc.mpjpe)}  {_fmt(sc.pa_mpjpe)}  {_fmt(sc.mpvpe)}   | {ref}",
                flush=True,
            )
        first, last = curve[steps[0]], curve[steps[-1]]
        summary[key] = {
            "mpjpe_init": round(first.mpjpe, 2),
            "mpjpe_final": round(last.mpjpe, 2),
            "pa_mpjpe_init": round(first.pa_mpjpe, 2),
            "pa_mpjpe_final": round(last.pa_mpjpe, 2),
            "mpvpe_init": round(first.mpvpe, 2),
            "mpvpe_final": round(last.mpvpe, 2),
        }
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    print(f"\n(took {summary['seconds']} s on {os.cpu_count()} cores)")
    print(json.dumps(summary))
    return 0


def _ablation(args: argparse.Namespace, body, base: TTAConfig, t0: float) -> int:  # noqa: ANN001
    table, rows = ABLATIONS[args.ablation]
    views = args.views or 4
    print(f"ablation {args.ablation} ({table}), {args.mode}, {views} views per scene")
    cache: dict[tuple, list] = {}
    out_rows = []
    per_scene: dict[str, Scores] = {}
    print(f"  {'row':38s}    MPJPE  PA-MPJPE    MPVPE (mm)")
    for label, overrides, scene_over in rows:
        if overrides is None:
            print(f"  {label:38s}      n/a (needs an image backbone; the simulated one has explicit params)")
            out_rows.append({"row": label, "mpjpe": None, "pa_mpjpe": None, "mpvpe": None})
            continue
        num_views = scene_over.get("num_views")
        det_scale = scene_over.get("detector_scale", 1.0)
        key = (det_scale,)
        if key not in cache:
            config = SceneConfig(
                num_views=max(views, num_views or 0),
                rig_style=args.rig_style,
                detector=_detector(det_scale),
                layouts=args.layouts,
            )
            cache[key] = make_scenes(body, args.scenes, args.seed, config)
        scenes = cache[key]
        config = base.with_overrides(**overrides)
        sc = score_result(run_scenes(scenes, body, config, args.mode, num_views), scenes, body)
        epe = float(np.mean(np.concatenate([epe_px(s) for s in scenes])))
        print(
            f"  {label:38s}  {_fmt(sc.mpjpe)}  {_fmt(sc.pa_mpjpe)}  {_fmt(sc.mpvpe)}   2D EPE {epe:.2f} px",
            flush=True,
        )
        out_rows.append(
            {"row": label, **{k: round(v, 2) for k, v in sc.as_dict().items()}, "epe_px": round(epe, 2)}
        )
        per_scene[label] = sc
    _gaps(out_rows, per_scene)
    print(f"(took {time.perf_counter() - t0:.1f} s)")
    print(
        json.dumps(
            {
                "scenes": args.scenes,
                "seed": args.seed,
                "ablation": args.ablation,
                "mode": args.mode,
                "rows": out_rows,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
