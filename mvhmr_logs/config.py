"""One typed configuration for a run, and the paper's per-backbone TTA hyper-parameters.

The TTA table is the supplementary's "Hyper-parameters for each model" (CameraHMR,
HMR2.0, TokenHMR columns verbatim). The ``blazepose-fit`` column is ours, tuned
on the synthetic benchmark (see tools/eval_synthetic.py and the TTA notes).
Every ablation of the paper is a field here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mvhmr_logs.errors import ConfigError

# The optimisable components of the paper's component ablation (Sec. 3.4, tab:ablation_tta_component):
# the learned SMPL token, the query token, the decoder's weights, the explicit body parameters.
COMPONENTS = ("learned_token", "query_token", "decoder", "params")
# Named starting points for a run's TTA settings (``--preset``); see ``preset_tta``.
PRESETS = ("paper",)


@dataclass(frozen=True)
class LossWeights:
    """λ weights of every TTA loss term (names follow the paper's subscripts)."""

    kp: float = 3e-1
    ana: float = 3e-1
    reg_orient: float = 3e1
    reg_pose: float = 1e-1
    reg_betas: float = 2e-2
    reg_vertice: float = 1e-2
    con_orient: float = 5e0
    con_pose: float = 5e0
    con_betas: float = 5e0
    con_vertice: float = 3e-1
    virtual_orient: float = 3e2
    virtual_pose: float = 1e1
    virtual_vertice: float = 1e-1
    virtual_betas: float = 1e0
    # Ours, not the paper's (0 = the paper): calibrated runs only, the virtual body placed in the
    # world and reprojected into every calibrated camera (see mvhmr_logs/tta/__init__.py).
    virtual_2d: float = 0.0


@dataclass(frozen=True)
class TTAConfig:
    """Test-time adaptation settings. Defaults are the paper's CameraHMR column."""

    steps: int = 200
    warmup_steps: int = 20
    clip_grad_norm: float | None = 0.1
    lr: float = 6e-2  # η, per-view optimisable component
    lr_virtual: float = 1e-2  # η_virtual
    weights: LossWeights = field(default_factory=LossWeights)
    confidence_threshold: float = 0.9
    init_strategy: str = "weighted"  # weighted | averaged | tpose | none
    component: str = "learned_token"  # one of COMPONENTS: what the backbone optimises
    graph: str = "full"  # full | star
    virtual_components: str = "pose+orient+shape"  # pose | pose+orient | pose+orient+shape
    use_keypoints: bool = True
    use_anatomical: bool = True
    use_consistency: bool = True
    use_regulariser: bool = True
    use_virtual_view: bool = True
    vertex_subset: int = 256  # vertices compared by the vertex terms (fixed subset); 0 = full mesh
    views: tuple[str, ...] | None = None  # the "views used" ablation: camera names kept (None = all)
    # Ours, not the paper's (tta/landmarks.py; calibrated runs only): refit the detector's keypoint
    # definitions from a first fit of ``landmark_frames`` frame sets spread over the run, ridge in m².
    landmark_calibration: bool = False
    landmark_points: str = "all-but-hips"  # face | all-but-hips | all: the points it may redefine
    landmark_frames: int = 32
    landmark_ridge: float = 1e-4
    # The steps of that first fit: ``steps``, but at least this many (an unconverged first fit would
    # teach its own errors as landmark offsets): ``landmark_fit_steps()``.
    landmark_min_steps: int = 100
    # Ours (calibrated runs with virtual_2d > 0): the factor on the virtual view's consistency terms
    # (L_virtual_con) in a frame where L_virtual_2d sees the subject in two calibrated cameras or more.
    # 1 = the paper's tie to the per-view bodies; 0 = the fused body follows the cameras' 2D alone,
    # from the 1-δ filtered start (frames seen by one calibrated camera keep the tie: depth needs it).
    virtual_con_triangulated: float = 1.0
    # Ours (calibrated runs): drop a view's keypoint that disagrees with the other calibrated views'
    # triangulation by more than this many subject box sides (Pose2Sim's camera exclusion; 0 = off).
    view_outlier: float = 0.0

    def landmark_fit_steps(self) -> int:
        """TTA steps of the landmark calibration's first fit: ``max(steps, landmark_min_steps)``."""
        return max(self.steps, self.landmark_min_steps)

    def with_overrides(self, **changes: object) -> TTAConfig:
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"unknown TTA setting(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def with_table(self, table: Mapping[str, Any]) -> TTAConfig:
        """Overrides from a TOML ``[tta]`` table: TTAConfig fields, and loss weights under ``weights``
        (e.g. ``{"steps": 100, "weights": {"virtual_2d": 0.0}}``). Unknown names are ConfigErrors."""
        table = dict(table)
        weights = table.pop("weights", None) or {}
        if not isinstance(weights, Mapping):
            raise ConfigError("TTA setting 'weights' must be a table of loss weights")
        unknown_w = set(weights) - {f.name for f in dataclasses.fields(LossWeights)}
        if unknown_w:
            raise ConfigError(f"unknown TTA loss weight(s): {', '.join(sorted(unknown_w))}")
        if "views" in table and table["views"] is not None:
            table["views"] = tuple(table["views"])
        config = self.with_overrides(**table)
        if weights:
            for k, v in weights.items():
                _check_number(f"weights.{k}", v, "float")
            config = dataclasses.replace(
                config,
                weights=dataclasses.replace(config.weights, **{k: float(v) for k, v in weights.items()}),
            )
        for f in dataclasses.fields(config):
            if f.name in table:
                _check_setting(f.name, getattr(config, f.name), str(f.type))
        return config


def _check_number(name: str, value: Any, kind: str) -> None:
    """A finite, non-negative number of ``kind`` ('int' or 'float'); ConfigError naming the setting."""
    ok = isinstance(value, int) if kind == "int" else isinstance(value, int | float)
    if isinstance(value, bool) or not ok:
        raise ConfigError(f"TTA setting {name!r} must be a{'n integer' if kind == 'int' else ' number'}, "
                          f"got {value!r}")
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"TTA setting {name!r} must be a finite number >= 0, got {value!r}")


def _check_setting(name: str, value: Any, kind: str) -> None:
    """One TTA setting from a config file against its field's type (``kind``, as annotated)."""
    if value is None and "None" in kind:
        return
    base = kind.split("|")[0].strip()
    if base in ("int", "float"):
        _check_number(name, value, base)
        if name in ("steps", "lr", "lr_virtual") and value <= 0:
            raise ConfigError(f"TTA setting {name!r} must be > 0, got {value!r}")
    elif base == "bool" and not isinstance(value, bool):
        raise ConfigError(f"TTA setting {name!r} must be true or false, got {value!r}")
    elif base == "str" and not isinstance(value, str):
        raise ConfigError(f"TTA setting {name!r} must be a string, got {value!r}")


def _paper_column(lr: float, reg_orient: float, con: float, con_vertice: float) -> TTAConfig:
    weights = LossWeights(
        reg_orient=reg_orient, con_orient=con, con_pose=con, con_betas=con, con_vertice=con_vertice
    )
    return TTAConfig(lr=lr, weights=weights)


PAPER_TTA_DEFAULTS: dict[str, TTAConfig] = {
    "camerahmr": _paper_column(lr=6e-2, reg_orient=3e1, con=5e0, con_vertice=3e-1),
    "hmr2": _paper_column(lr=1e-1, reg_orient=1e1, con=5e0, con_vertice=3e-1),
    "tokenhmr": _paper_column(lr=6e-2, reg_orient=1e1, con=1e0, con_vertice=1.5e-1),
}


def tta_defaults(backbone: str) -> TTAConfig:
    """The TTA hyper-parameters for ``backbone`` (paper table, or ours for blazepose-fit)."""
    table = {**PAPER_TTA_DEFAULTS, "blazepose-fit": BLAZEPOSE_FIT_TTA}
    if backbone not in table:
        raise ConfigError(f"no TTA defaults for backbone {backbone!r}; choose one of {', '.join(table)}")
    return table[backbone]


def paper_tta(backbone: str) -> TTAConfig:
    """The paper's own configuration for ``backbone`` (``--preset paper``): its column of the
    supplementary's table (blazepose-fit, which the paper does not have, takes the CameraHMR column
    the paper tuned first, on its only component, the explicit parameters), every addition of ours
    off: no landmark calibration, no ``virtual_2d``, no ``view_outlier``, the virtual view tied to
    the per-view bodies everywhere, the vertex terms over the full mesh; confidence 0.9, the full
    consistency graph. (BlazePose's flip test, a detector setting, is off too: ProcessOptions.)"""
    if backbone not in (*PAPER_TTA_DEFAULTS, "blazepose-fit"):
        raise ConfigError(f"no paper configuration for backbone {backbone!r}")
    column = PAPER_TTA_DEFAULTS.get(backbone, PAPER_TTA_DEFAULTS["camerahmr"])
    return dataclasses.replace(
        column,
        component="params" if backbone == "blazepose-fit" else "learned_token",
        confidence_threshold=0.9,
        graph="full",
        vertex_subset=0,
        landmark_calibration=False,
        view_outlier=0.0,
        virtual_con_triangulated=1.0,
        weights=dataclasses.replace(column.weights, virtual_2d=0.0),
    )


def preset_tta(backbone: str, preset: str | None) -> TTAConfig:
    """The TTA settings a run starts from: ``tta_defaults(backbone)``, or a named preset's."""
    if preset is None:
        return tta_defaults(backbone)
    if preset == "paper":
        return paper_tta(backbone)
    raise ConfigError(f"unknown --preset {preset!r}; choose one of {', '.join(PRESETS)}")


def resolve_tta(
    backbone: str,
    table: Mapping[str, Any] | None = None,
    *,
    preset: str | None = None,
    component: str | None = None,
    steps: int | None = None,
) -> TTAConfig:
    """A run's TTA settings: the preset's (or the backbone's defaults) ← the TOML ``[tta]`` table ←
    the ``--component`` and ``--steps`` flags. Raises ``ConfigError`` for an unknown component."""
    config = preset_tta(backbone, preset).with_table(table or {})
    if component is not None:
        config = config.with_overrides(component=component)
    if steps is not None:
        config = config.with_overrides(steps=steps)
    if config.component not in COMPONENTS:
        raise ConfigError(
            f"unknown optimisable component {config.component!r} ([tta] component / --component); "
            f"choose one of {', '.join(COMPONENTS)}"
        )
    return config


# Tuned on the synthetic benchmark by the TTA work; the reasons are in BLAZEPOSE_FIT_TTA_NOTES.
BLAZEPOSE_FIT_TTA: TTAConfig = dataclasses.replace(
    PAPER_TTA_DEFAULTS["camerahmr"],
    component="params",
    lr=3e-2,
    confidence_threshold=0.5,
    landmark_calibration=True,
    landmark_ridge=1e-5,
    weights=dataclasses.replace(
        PAPER_TTA_DEFAULTS["camerahmr"].weights,
        kp=1e2,
        ana=1e2,
        reg_orient=3e0,
        con_pose=1.5e1,
        virtual_orient=3e1,
        virtual_2d=1e2,
    ),
)
BLAZEPOSE_FIT_TTA_NOTES = """
(Every real-detector figure in these notes was measured without BlazePose's flip test, which is on by default
for one person since 2026-12-21: detect/blazepose.py, README.)
Tuned on mvhmr_logs.eval.synthetic scenes (8 scenes, 4 views, blazepose33 2D, EstimatorNoise x1.5,
both modes), then checked on the shared real recording. blazepose-fit optimises explicit body
parameters (its own state), not a learned token, so the paper's CameraHMR column does not carry over:
- kp = ana = 100 (paper 0.3): the 2D residual is in crop units (px / box side) and is the only
  evidence that moves explicit parameters towards the truth. Calibrated MPJPE (78 mm at step 0):
  kp 0.3 / 3 / 10 / 30 -> 57 / 42 / 34 / 29 mm (lr 0.03, reg_orient 30); with reg_orient 3,
  kp 10 / 30 / 100 -> 28 / 23 / 22 mm.
- reg_orient = 3 (paper 30): the fit's global orientation is its least reliable part (monocular);
  30 pins it to the step-0 value (+6 mm MPJPE); 0.3 is no better than 3.
- con_pose = 15 (paper 5): with the strong 2D term the views' poses need a stronger pull together;
  calibration-free MPJPE 40 -> 35 mm, calibrated 22.4 -> 20.5 mm (kp 100).
- lr = 0.03 (paper 0.06): Adam steps are in parameter units (6D, shape, metres); 0.01 is too slow,
  0.06 overshoots (+1-3 mm).
- virtual_2d = 100 (ours; the paper has no such term): calibrated runs also fit the fused body itself
  to every calibrated camera's 2D (same units and λ as kp). On the shared recording's held-out-camera
  check (every 2nd frame set, tools/heldout_camera.py) the tracks' median error in the unseen camera,
  minus plain DLT's, goes +1.43 -> +1.06 px; synthetic MPJPE 19.7 -> 19.5 mm. 300 or 1000 gain nothing
  more on the real recording and cost 1.4 / 2.4 mm on the synthetic one; dropping the virtual view's
  consistency terms altogether (a plain multi-view fit) reaches +0.4 px but costs 4 mm MPJPE.
  `mvhmr-logs demo` (rendered images, real BlazePose, ground truth): MPJPE / PA-MPJPE 41.1 / 21.0 mm
  with the paper's virtual view, 27.0 / 20.1 with virtual_2d = 100, 25.7 / 18.3 with confidence 0.5 too
  (confidence 0.5 alone: 37.8 / 18.2).
  Its residuals, and the Huber threshold of the translation solve, count by the distance they mean at
  the subject, not by pixels (2026-12-20; `_Problem.scale_world_terms`), as the triangulation does: a
  camera's resolution then changes nothing (tests/test_tta.py). On the shared recording a pixel
  least-squares triangulation predicts the held-out cameras worse than the metre-weighted one (mean
  11.02 against 10.91 px); for the tracks the change is within the run-to-run noise (mean gap to DLT
  +0.21 -> +0.22 px, body joints +0.12 -> +0.12), `mvhmr-logs demo` seeds 0 / 1 / 2 MPJPE 27.6 / 20.4 /
  29.9 -> 26.9 / 20.3 / 30.1 mm.
- confidence_threshold = 0.5 (paper 0.9): BlazePose's visibility scores sit lower than ViTPose's;
  0.9 throws away half-occluded points that triangulation still uses. Held-out +1.06 -> +0.85 px
  (with virtual_2d), synthetic MPJPE 19.5 -> 19.5 mm but MPVPE 24.4 -> 28.2 mm (the simulated
  low-confidence points are noisier than BlazePose's; the demo's real detector gains from it).
- landmark_calibration = True, landmark_points = "all-but-hips" (ours; process only, calibrated
  runs; tta/landmarks.py): the detector's keypoints but the hips are redefined on the body where the
  cameras triangulate them, from a first fit of 32 frame sets spread over the run. Held-out-camera
  mean gap to DLT +0.83 -> +0.36 px (tools/heldout_camera.py); `mvhmr-logs demo` MPJPE / PA-MPJPE
  25.7 / 18.3 -> 26.3 / 18.4 mm (face only 25.4 / 17.9, all 30.9 / 20.2: see landmarks.POINT_SCOPES).
  The synthetic benchmark calls run_tta directly and is unaffected.
- landmark_ridge = 1e-5 and virtual_orient = 30 (until 2026-12-20: 1e-4, and the paper's 300; measured
  that day, AMD EPYC, 2 cores): a weaker pull of each new landmark towards its old definition lets it
  reach where the cameras put it, and a weaker tie of the fused body's orientation to the per-view
  bodies' (each from one view) lets the cameras' 2D turn it. Held-out-camera gap to DLT, cam01 / cam02 /
  cam03 / cam04 px: +0.19 / -0.11 / +0.18 / +0.55 (mean +0.21, body joints +0.08) -> -0.14 / -0.01 /
  +0.07 / +0.15 (+0.02; body joints -0.10); ridge 1e-5 alone +0.02 (body +0.06), 1e-6 +0.10 (cam03's body
  joints +0.82), virtual_orient 30 alone +0.17 (body -0.05). `mvhmr-logs demo` seeds 0 / 1 / 2 MPJPE /
  PA-MPJPE 27.4 / 18.9, 20.3 / 15.4, 29.4 / 20.7 -> 25.7 / 18.8, 19.6 / 15.3, 29.7 / 20.7 mm; the
  side-by-side two-person demo 27.6 / 20.6 and 16.2 / 12.8 -> 26.6 / 20.2 and 15.6 / 12.4, the crossing
  one 67.0 / 56.1 and 63.5 / 63.3 -> 66.5 / 55.2 and 63.1 / 62.8; synthetic (8 scenes, virtual_orient
  only: no landmarks there) seeds 0 / 1 MPJPE 17.7 / 13.5 -> 16.9 / 13.7 mm, MPVPE 25.3 / 20.3 -> 24.1 /
  20.8. Every other figure in these notes was measured with the old two values. Lower still (same day):
  virtual_orient 10 gives a held-out mean gap of -0.09 px (cam03 / cam04 +0.02 / +0.01), but `mvhmr-logs
  demo` seeds 0 / 1 / 2 MPJPE 25.8 / 20.7 / 30.2 mm and synthetic 17.1 / 14.0; 3 gives +0.06 px; so 30 stays
  (tools/heldout_camera.py lists these and the other settings tried with these defaults).
- virtual_con_triangulated = 1 (the paper's tie of the virtual view to the per-view bodies; 0 is
  ours, `[tta] virtual_con_triangulated = 0`, measured 2026-12-20): cutting the tie where two calibrated
  cameras see the subject gives `mvhmr-logs demo` seeds 0 / 1 / 2 MPJPE 27.4 / 20.3 / 29.4 -> 21.4 / 19.6 /
  23.4 mm (PA-MPJPE 18.9 / 15.4 / 20.7 -> 17.5 / 15.2 / 19.7; on the renders before the renderer's fix of
  2026-12-20, 26.9 / 20.3 / 30.1 -> 21.1 / 19.5 / 23.8, a factor 0.1: 25.0 / 20.4 / 27.0, 0.3: 26.9 / 20.2 /
  29.4) and the shared recording's held-out gap to DLT over the body joints +0.12 -> +0.02 px (all
  joints +0.22 -> +0.21), but the synthetic benchmark (4 scenes, 2-8 views, simulated estimator noise)
  MPJPE 25.4 -> 30.6 mm (MPVPE 37.6 -> 50.4) and the crossing two-person demo (each hides the other in
  some views) PA-MPJPE 56.1 / 63.3 -> 59.5 / 67.0 mm (54.6 / 56.3 -> 65.2 / 68.2 on the old renders;
  the side-by-side two-person demo 20.6 / 12.8 -> 20.6 / 14.8). On 8 synthetic scenes (seed 0; 2, 3, 5, 5,
  6, 6, 7, 8 views) it costs MPJPE in six, the 6- and 7-view ones too (mean 17.7 -> 20.9 mm, MPVPE 25.3 ->
  37.2), so no view count alone says where it is safe. The per-view bodies hold the fused one where the views
  are few or wrong, so the default keeps the tie.
  On the shared recording the tie shows in the knee: over frame sets 36-66 the default's right knee is
  bent 14-19 deg where the 4-camera DLT of BlazePose's keypoints and Pose2Sim's own OpenPose triangulation
  both say 25-41 deg (RMS difference of knee flexion to the DLT over all frame sets 11.3 deg; 5.2 with the
  tie cut; left knee 4.8 and 2.5; tools/compare_pose2sim.py gives the flexions). Held out of the run, the
  per-view body of cam02 is what holds the knee straight (without cam02: 7.6 deg), which a per-joint tie
  only to the views whose own keypoints that joint moves did not change (BlazePose is confident about the
  occluded leg too: 11.1 deg); a tie cut on the pose term alone reaches 9.5 deg. Nor is it the depth a single
  view cannot see: a tie that compares the bodies' vertices across each view's image plane only (at the
  fused body's size, the shape tie kept; tried 2026-12-20, not kept) leaves the knee at 10.7 deg, and the
  shape tie alone (the orientation, pose and vertex ties cut) at 7.7: the per-view bodies, pulled
  together by con_pose, hold the knee straighter than their own cameras' 2D do (the paper's con_pose = 5:
  9.6 deg). That tie (weight 100, metres) gave `mvhmr-logs demo` seeds 0 / 1 / 2 MPJPE 25.0 / 20.6 / 26.4
  mm, the crossing demo 68.7 / 55.5 and 67.7 / 64.7, synthetic seeds 0 / 1 16.3 / 14.5 (17.7 / 13.5), the
  held-out gap +0.18 px but +0.26 over the body joints (cam03's +1.2); compared at the per-view bodies'
  own size (unscaled) it shrank the demo's person by 9% (MPJPE 65 mm).
- view_outlier = 0 (off; ours, `[tta] view_outlier = 0.2` turns it on, measured 2026-12-20): before the fit,
  a calibrated view's keypoint is dropped where it disagrees with the other calibrated views' triangulation
  by more than that many subject box sides, one view at a time while more than two see the point, the view
  left out being the one whose removal leaves the others agreeing best (Pose2Sim's camera exclusion; the
  view of largest residual can be a good one, pulled off by the bad). Where the views agree it changes
  nothing (`mvhmr-logs demo` seeds 0 / 1 / 2: the same figures, to the bit). 0.2: the side-by-side
  two-person demo MPJPE / PA-MPJPE 27.6 / 20.6 and 16.2 / 12.8 -> 25.6 / 19.5 and 16.2 / 12.4 mm, the
  crossing demo 67.0 / 56.1 and 63.5 / 63.3 -> 65.3 / 54.5 and 62.7 / 62.7; synthetic (8 scenes, seeds 0
  / 1) 17.7 / 13.5 -> 17.6 / 13.7 mm; the shared recording's held-out gap to DLT +0.21 -> +0.18 px (body
  joints +0.08 -> +0.06; cam02 and cam04 unchanged), its reprojection errors within 0.3 px. 0.1 drops more:
  the same crossing gain (64.7 / 54.5, 60.1 / 60.7) but the side-by-side second person 19.6 / 17.8 and
  synthetic seed 1 14.7 mm. It stays off by default until every figure measured with the default is
  measured again with it.
Everything else (warm-up 20, clipping 0.1, 200 steps, virtual-view weights, η_virtual) is the paper's.
"""
