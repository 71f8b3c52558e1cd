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
    # Ours (0 = the paper; calibrated runs with virtual_2d > 0): each person's consecutive frame sets
    # tied by the virtual body's joint acceleration in the world frame (tta/temporal.py).
    temporal: float = 0.0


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
    # Ours (tta/sequence.py; 0 = every frame set from the backbone's cold start, the paper): the steps
    # of a frame set that starts warm, from the converged fit of the same person's neighbouring
    # frame sets ("anchors", fitted cold with ``steps``, one at least every ``warm_every`` frames).
    warm_steps: int = 0
    warm_every: int = 8
    # An anchor's neighbours start warm only while their 2D looks like the straight-line blend of the
    # anchors' 2D: 90 % of the points within this many box sides (``tta/anchors.place_anchors``).
    warm_motion: float = 0.03
    # Ours (0 = the paper's constant rate after the warm-up): the learning rate falls linearly to zero
    # over this share of the last steps.
    lr_decay: float = 0.0
    # Frame sets of one person further apart than this (seconds) are neither warm-started from one
    # another nor tied by the temporal term.
    temporal_max_gap_s: float = 0.5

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


# Why each value, and what was tried and not kept: docs/notes/blazepose-fit-tta.md.
BLAZEPOSE_FIT_TTA: TTAConfig = dataclasses.replace(
    PAPER_TTA_DEFAULTS["camerahmr"],
    component="params",
    lr=3e-2,
    confidence_threshold=0.5,
    landmark_calibration=True,
    landmark_ridge=1e-5,
    warm_steps=40,
    warm_every=8,
    lr_decay=0.5,
    weights=dataclasses.replace(
        PAPER_TTA_DEFAULTS["camerahmr"].weights,
        kp=1e2,
        ana=1e2,
        reg_orient=3e0,
        con_pose=1.5e1,
        virtual_orient=3e1,
        virtual_2d=1e2,
        temporal=1e2,
    ),
)
