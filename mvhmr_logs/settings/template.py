"""``mvhmr-logs config --dump``: a commented TOML template of every setting with its default.

The ``[process]`` keys are written with their defaults (a setting whose default is None, commented
out, with an example value). The ``[tta]`` and ``[tta.weights]`` keys are written commented out:
their defaults are the default backbone's column (config.py), and each backbone has its own, so a
key only overrides that column once it is uncommented. Loading the template unchanged gives the
defaults (tests/test_settings.py).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mvhmr_logs.config import TTAConfig, tta_defaults
from mvhmr_logs.settings.fields import settings_of, toml_key
from mvhmr_logs.settings.process import ProcessOptions

# One line per TTA setting (config.py's TTAConfig and LossWeights hold the values and the reasons).
TTA_HELP = {
    "steps": "Adam steps per frame set (--steps wins)",
    "warmup_steps": "steps of linear learning-rate warm-up",
    "clip_grad_norm": "gradient norm clipped per frame",
    "lr": "learning rate of each view's optimisable component (eta)",
    "lr_virtual": "learning rate of the virtual view (eta_virtual)",
    "confidence_threshold": "keypoints below this confidence are not fitted",
    "init_strategy": "virtual view's start: weighted | averaged | tpose | none",
    "component": "what the backbone optimises: learned_token | query_token | decoder | params (--component)",
    "graph": "consistency graph between views: full | star",
    "virtual_components": "what the virtual view holds: pose | pose+orient | pose+orient+shape",
    "use_keypoints": "the 2D keypoint term",
    "use_anatomical": "the anatomical term",
    "use_consistency": "the cross-view consistency terms",
    "use_regulariser": "the regularisation terms",
    "use_virtual_view": "the virtual (fused) view",
    "vertex_subset": "vertices compared by the vertex terms (0: the full mesh)",
    "views": "camera names used by TTA (default: all)",
    "landmark_calibration": "calibrated runs: redefine the detector's keypoints on the body first",
    "landmark_points": "what the landmark calibration may redefine: face | all-but-hips | all",
    "landmark_frames": "frame sets spread over the run that the landmark calibration fits",
    "landmark_ridge": "pull of each new landmark towards its old definition (m^2)",
    "landmark_min_steps": "the landmark calibration's first fit runs max(steps, this) steps",
    "virtual_con_triangulated": "factor on the virtual view's ties where 2+ calibrated cameras see it",
    "view_outlier": "drop a view's keypoint this many box sides off the others' triangulation (0: off)",
    "warm_steps": "steps of a frame set started from its neighbours' fits (0: all cold, the paper)",
    "warm_every": "a frame set fitted cold (an anchor) at least every this many frames",
    "warm_motion": "anchors closer where the 2D strays from a straight blend by more (box sides)",
    "lr_decay": "share of the last steps over which the learning rates fall to zero (0: the paper)",
    "temporal_max_gap_s": "frame sets further apart (s) neither start from nor are tied to one another",
}

HEADER = """\
# mvhmr-logs process settings (mvhmr-logs config --dump): every setting with its default.
# Use: mvhmr-logs process capture.mcap --config this.toml (flags given on the command line win).
# Keys may also be written with '-' (min-views) or at the top level instead of under [process].
"""


def toml_value(value: Any) -> str:
    """``value`` (str, bool, int, float, path, list or tuple of those) as a TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return json.dumps(str(value))  # a TOML basic string: JSON's escapes are TOML's


def _process_lines() -> Iterator[str]:
    yield "[process]"
    for name, meta in settings_of(ProcessOptions).items():
        flag = f" ({meta.long_flag})" if meta.long_flag else ""
        yield f"# {meta.help}{flag}"
        default = ProcessOptions.__dataclass_fields__[name].default
        key = toml_key(name, meta)
        if default is None:
            yield f"# {key} = {toml_value(meta.example)}"
        else:
            yield f"{key} = {toml_value(default)}"


def _commented(config: Any, helps: dict[str, str] | None) -> Iterator[str]:
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            continue
        shown = toml_value(value) if value is not None else '["cam01", "cam02"]'
        yield f"# {f.name} = {shown}" + (f"  # {helps[f.name]}" if helps is not None else "")


def dump_template(backbone: str = ProcessOptions.__dataclass_fields__["backbone"].default) -> str:
    """The commented TOML template: ``[process]`` with every setting's default, ``[tta]`` and
    ``[tta.weights]`` with ``backbone``'s TTA column, commented out."""
    tta: TTAConfig = tta_defaults(backbone)
    lines = [HEADER, *_process_lines(), ""]
    lines += [
        "[tta]",
        f"# TTA settings, shown with --backbone {backbone}'s defaults; uncomment a key to override it.",
        *_commented(tta, TTA_HELP),
        "",
        "[tta.weights]",
        f"# The weight (lambda) of each TTA loss term (the paper's subscripts), {backbone}'s column.",
        *_commented(tta.weights, None),
    ]
    return "\n".join(lines) + "\n"


def write_template(path: Path | None) -> str:
    """``dump_template()`` written to ``path``, or returned for stdout when ``path`` is None."""
    text = dump_template()
    if path is not None:
        Path(path).write_text(text)
    return text

