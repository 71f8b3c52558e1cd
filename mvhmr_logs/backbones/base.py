"""The one single-view backbone interface.

``estimate`` runs the expensive part once per view (image encoder, or a fit)
and returns a ``ViewEstimate`` per camera and person whose ``state`` holds the
optimisable component as tensors. ``decode`` maps a (possibly optimised) state
back to body parameters, differentiably and cheaply (no image encoder), so TTA
calls it every step; it is batched over any leading dims of the state tensors.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.config import COMPONENTS
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.types import Detections, FrameSet, ViewEstimate

__all__ = ["COMPONENTS", "Backbone", "DecodedBody", "check_component"]

def check_component(backbone: str, supported: tuple[str, ...], component: str) -> None:
    """A one-line ``ConfigError`` when ``component`` is not one of ``COMPONENTS`` or ``backbone`` lacks it
    (the paper's component ablation: ``[tta] component`` / ``--component``)."""
    if component not in COMPONENTS:
        raise ConfigError(
            f"unknown optimisable component {component!r} ([tta] component / --component); "
            f"choose one of {', '.join(COMPONENTS)}"
        )
    if component not in supported:
        raise ConfigError(
            f"--backbone {backbone} cannot optimise component {component!r} ([tta] component / "
            f"--component); it can: {', '.join(supported)}"
        )


@dataclass
class DecodedBody:
    """Body parameters in the view's camera frame, batched ``[...]``.

    ``global_orient`` ``[..., 3, 3]`` body→camera, ``body_pose`` ``[..., J, 3, 3]``,
    ``shape`` ``[..., S]``, ``transl`` ``[..., 3]`` metres (camera frame).
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    shape: torch.Tensor
    transl: torch.Tensor


class Backbone(ABC):
    """A single-view body estimator whose output is re-decodable from its state."""

    name: str
    components: tuple[str, ...]  # which of COMPONENTS this backbone can optimise

    def __init__(self, body_model: BodyModel, component: str | None = None) -> None:
        self.body_model = body_model
        self.component = component or self.components[0]
        check_component(self.name, self.components, self.component)

    @abstractmethod
    def estimate(self, frameset: FrameSet, detections: Detections) -> list[ViewEstimate]:
        """One estimate per camera (and person) that has a detection."""

    def estimate_batch(
        self, framesets: list[FrameSet], detections: list[Detections]
    ) -> list[list[ViewEstimate]]:
        """``estimate`` over several frame sets; implementations batch it where they can."""
        return [self.estimate(fs, det) for fs, det in zip(framesets, detections, strict=True)]

    @abstractmethod
    def decode(self, state: Mapping[str, torch.Tensor]) -> DecodedBody:
        """Body parameters from ``state`` (tensors with equal leading dims)."""

    def trainable_state(self, state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The entries of ``state`` that TTA optimises (the rest are constants)."""
        return {k: v for k, v in state.items() if not k.startswith("const_")}
