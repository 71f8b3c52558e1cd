"""``make_backbone``: a single-view backbone by name, from the files the user gives.

``BACKBONES`` maps each name to the module whose ``build(spec: BackboneSpec)`` makes it, imported
only when that backbone is built (so importing this module loads no checkpoint code); a new
backbone is one new module and one line here. ``blazepose-fit`` is the embedded default (no
files); ``hmr2``, ``camerahmr`` and ``tokenhmr`` load their checkpoints unchanged, each failing
with a one-line error naming the file to get when one is missing. No downloads.
"""

from __future__ import annotations

from typing import Any

from mvhmr_logs import registry
from mvhmr_logs.backbones.base import Backbone
from mvhmr_logs.backbones.spec import BackboneSpec
from mvhmr_logs.body.base import BodyModel

BACKBONES: dict[str, str] = {
    "blazepose-fit": "mvhmr_logs.backbones.blazepose_fit",
    "hmr2": "mvhmr_logs.backbones.hmr2",
    "camerahmr": "mvhmr_logs.backbones.camerahmr",
    "tokenhmr": "mvhmr_logs.backbones.tokenhmr",
}


def build_backbone(name: str, spec: BackboneSpec) -> Backbone:
    """The backbone called ``name`` (a key of ``BACKBONES``) built from ``spec``."""
    return registry.build(BACKBONES, "backbone", name, spec)


def make_backbone(name: str, body_model: BodyModel | None, **settings: Any) -> Backbone:
    """The backbone called ``name`` for ``body_model``; ``settings`` are ``BackboneSpec``'s other
    fields (checkpoint, smpl_model, mean_params, fov_checkpoint, tokenizer_checkpoint, device,
    component, fp16, focal_source)."""
    return build_backbone(name, BackboneSpec(body_model=body_model, **settings))
