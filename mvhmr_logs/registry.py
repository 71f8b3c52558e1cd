"""Plug-in registries: each maps a name to the module whose ``build(spec)`` makes that plug-in.

``detect.DETECTORS``, ``backbones.factory.BACKBONES`` and ``body.BODY_MODELS`` are such dicts; a
module is imported only when its plug-in is built, so importing a registry loads no model code.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import import_module
from typing import Any

from mvhmr_logs.errors import ConfigError


def build(registry: Mapping[str, str], kind: str, name: str, spec: Any) -> Any:
    """``build(spec)`` of the module ``registry[name]``; an unknown ``name`` is a one-line
    ``ConfigError`` naming the ``kind`` (``"detector"``, ...) and the known names."""
    if name not in registry:
        raise ConfigError(f"unknown {kind} {name!r}; choose one of {', '.join(registry)}")
    return import_module(registry[name]).build(spec)
