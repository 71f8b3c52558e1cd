"""Safe loading of the official HMR-family checkpoint files.

Checkpoints are untrusted: they are read through ``safe_pickle.load_torch``
(``torch.load(weights_only=True)``) with one config class added to its
allow-list (yacs' ``CfgNode``, in the Lightning ``hyper_parameters`` and in
TokenHMR's ``tokenizer.pth`` ``hparams``). Any other pickled class makes the load fail with
a message naming it; nothing else is ever unpickled.

``CfgNode`` is a ``dict`` subclass, and the weights-only unpickler only fills
plain dicts, so the allow-listed name ``yacs.config.CfgNode`` is bound to a
stand-in whose constructor hands back an ``OrderedDict``: the config arrives
as nested (ordered) dicts, yacs itself is never imported, and no method of it
runs. Weights are then matched to a module strictly (every key, every shape),
with one error listing what is missing, unexpected or mis-shaped.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.safe_pickle import load_torch

# The pickled global names the allow-list admits, and what each becomes.
ALLOWED_CONFIG_CLASSES = ("yacs.config.CfgNode",)


class _CfgNodeAsDict:
    """Stand-in for ``yacs.config.CfgNode``: unpickles to a plain ``OrderedDict``."""

    def __new__(cls, *args: Any, **kwargs: Any) -> OrderedDict:  # type: ignore[misc]
        return OrderedDict()


_STAND_INS = {"yacs.config.CfgNode": _CfgNodeAsDict}


def safe_load(path: str | Path, what: str) -> dict[str, Any]:
    """Read a checkpoint file as plain containers and tensors (never arbitrary objects).

    ``what`` names the file for error messages (e.g. ``"HMR2.0 checkpoint"``).
    Raises ``ModelFileError`` (one line) when the file is missing, unreadable,
    pickles a class outside the allow-list (``safe_pickle.load_torch``), or is not a dict.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ModelFileError(f"{what} not found: {p}")
    obj = load_torch(p, what, _STAND_INS)
    if not isinstance(obj, dict):
        raise ModelFileError(f"{what} {p} holds a {type(obj).__name__}, not a checkpoint dict")
    return obj


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def as_plain_dict(cfg: Any) -> Any:
    """Nested (ordered) dicts → plain dicts, recursively; other values unchanged."""
    if isinstance(cfg, Mapping):
        return {str(k): as_plain_dict(v) for k, v in cfg.items()}
    return cfg


def cfg_get(cfg: Mapping[str, Any] | None, dotted: str, default: Any = None) -> Any:
    """``cfg["A"]["B"]`` for ``"A.B"``, or ``default`` when any level is absent."""
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


SIDECAR_CONFIGS = ("model_config.yaml", "../model_config.yaml")


def sidecar_config(checkpoint: str | Path) -> dict | None:
    """The ``model_config.yaml`` the original loaders read beside the checkpoint (or one level up,
    4D-Humans' ``checkpoints/`` layout), parsed as plain YAML; None when there is none."""
    import yaml

    base = Path(checkpoint).expanduser().parent
    for rel in SIDECAR_CONFIGS:
        p = (base / rel).resolve()
        if p.is_file():
            try:
                data = yaml.safe_load(p.read_text())
            except (yaml.YAMLError, UnicodeDecodeError) as exc:
                raise ModelFileError(f"model config {p} is not readable YAML: {_first_line(exc)}") from None
            return as_plain_dict(data) if isinstance(data, Mapping) else None
    return None


def lightning_parts(ckpt: Mapping[str, Any], what: str, path: str | Path) -> tuple[dict, dict]:
    """``(state_dict, cfg)`` of a Lightning checkpoint.

    ``cfg`` is the ``model_config.yaml`` beside the file when there is one (what
    the original loaders use), else ``hyper_parameters["cfg"]``, else ``{}``.
    """
    sd = ckpt.get("state_dict")
    if not isinstance(sd, Mapping):
        raise ModelFileError(f"{what} {path} has no 'state_dict' (not a Lightning checkpoint)")
    side = sidecar_config(path)
    if side is not None:
        return dict(sd), side
    hp = ckpt.get("hyper_parameters") or {}
    cfg = hp.get("cfg", hp) if isinstance(hp, Mapping) else {}
    return dict(sd), as_plain_dict(cfg) if isinstance(cfg, Mapping) else {}


def select_prefixes(
    state_dict: Mapping[str, torch.Tensor], prefixes: Iterable[str], what: str = "", path: str | Path = ""
) -> dict[str, torch.Tensor]:
    """Entries whose key starts with one of ``prefixes`` (kept whole); the rest are ignored.

    With ``what`` given, finding none of them is an error naming the prefixes the file has.
    """
    prefixes = tuple(prefixes)
    out = {k: v for k, v in state_dict.items() if k.startswith(prefixes)}
    if not out and what:
        found = sorted({k.split(".", 1)[0] + "." for k in state_dict})
        raise ModelFileError(
            f"{what} {path} has no {'/'.join(prefixes)} weights (its keys start with: "
            f"{', '.join(found[:8]) or 'nothing'})"
        )
    return out


def load_strict(
    module: torch.nn.Module, state_dict: Mapping[str, torch.Tensor], what: str, path: str | Path
) -> None:
    """Copy ``state_dict`` into ``module``; every key and shape must match exactly.

    Raises ``ModelFileError`` listing missing, unexpected and mis-shaped keys
    (the first few of each, with counts) so a renamed or resized layer is named.
    """
    expected = module.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    mismatched = [
        f"{k} {tuple(state_dict[k].shape)}≠{tuple(v.shape)}"
        for k, v in expected.items()
        if k in state_dict and tuple(state_dict[k].shape) != tuple(v.shape)
    ]
    if missing or unexpected or mismatched:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("shape mismatch", mismatched)):
            if keys:
                shown = ", ".join(keys[:6]) + (f", … (+{len(keys) - 6})" if len(keys) > 6 else "")
                parts.append(f"{label} {len(keys)}: {shown}")
        raise ModelFileError(f"{what} {path} does not match the model: " + "; ".join(parts))
    module.load_state_dict(dict(state_dict), strict=True)
