"""Where a TTA batch starts: the backbone's cold estimate, or, warm, a converged fit nearby in time.

A frame set that starts warm begins at the converged fit of the same person's neighbouring frame
sets (``tta/sequence.py``, interpolated between them), and the virtual body is placed in the world
from that frame set's own 2D, so the person's motion since is taken from what the cameras see. The
cold estimate stays the regularisation target, so the paper's losses are unchanged; only the
starting point moves.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch


@dataclass
class WarmStart:
    """Starting values of a batch where ``view_mask`` / ``frame_mask`` say so, else the cold start.

    ``view``: the backbone's trainable state entries ``[F, V, ...]`` (``Backbone.trainable_state``),
    used where ``view_mask`` ``[F, V]``; the virtual view's ``orient6`` ``[F, 6]`` (calibrated,
    body→world) or ``[F, V, 6]`` (calibration-free, per view), ``pose6`` ``[F, J, 6]``, ``shape``
    ``[F, S]``, used where ``frame_mask`` ``[F]``.
    """

    view: dict[str, torch.Tensor]
    view_mask: torch.Tensor
    orient6: torch.Tensor
    pose6: torch.Tensor
    shape: torch.Tensor
    frame_mask: torch.Tensor

    def to(self, device: torch.device | str) -> WarmStart:
        return WarmStart(
            {k: v.to(device) for k, v in self.view.items()},
            self.view_mask.to(device),
            self.orient6.to(device),
            self.pose6.to(device),
            self.shape.to(device),
            self.frame_mask.to(device),
        )

    def view_start(self, key: str, cold: torch.Tensor) -> torch.Tensor:
        """Entry ``key``'s start ``[F, V, ...]``: warm where the view is, else ``cold``."""
        m = self.view_mask.reshape(self.view_mask.shape + (1,) * (cold.dim() - 2))
        return torch.where(m, self.view[key].to(cold.dtype), cold)

    def virtual_start(self, name: str, cold: torch.Tensor) -> torch.Tensor:
        """The virtual view's ``orient6`` / ``pose6`` / ``shape`` start: warm where the frame is."""
        m = self.frame_mask.reshape((-1,) + (1,) * (cold.dim() - 1))
        return torch.where(m, getattr(self, name).to(cold.dtype), cold)


@dataclass
class Converged:
    """One person's converged fit at one frame set, what the frame sets after it start from.

    ``frame_index``, ``timestamp_ns``: the frame set's; ``views``: camera → the optimised value of
    each trainable state entry of that view (one view's arrays); ``virtual``: the virtual view's
    optimised values (``orient6``: ``[6]`` body→world, or camera → ``[6]`` calibration-free, under
    ``orient6.<camera>``; ``pose6`` ``[J, 6]``; ``shape`` ``[S]``); ``joints`` ``[J, 3]`` the fused
    skeleton joints in the output frame (the temporal term's constant neighbour), metres; ``seen``:
    camera → the 2D points fitted there ``[K, 4]`` (u, v px, weight, the subject's box side px), what
    the next chunk's anchors are placed by (``anchors.place_anchors``).
    """

    frame_index: int
    timestamp_ns: int
    views: dict[str, dict[str, np.ndarray]]
    virtual: dict[str, np.ndarray]
    joints: np.ndarray
    seen: dict[str, np.ndarray] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "frame_index": self.frame_index,
            "timestamp_ns": self.timestamp_ns,
            "views": {c: {k: v.tolist() for k, v in s.items()} for c, s in self.views.items()},
            "virtual": {k: v.tolist() for k, v in self.virtual.items()},
            "joints": self.joints.tolist(),
            "seen": {c: v.tolist() for c, v in self.seen.items()},
        }

    @staticmethod
    def from_json(d: Mapping[str, Any]) -> Converged:
        return Converged(
            frame_index=int(d["frame_index"]),
            timestamp_ns=int(d["timestamp_ns"]),
            views={
                c: {k: np.asarray(v, dtype=np.float32) for k, v in s.items()} for c, s in d["views"].items()
            },
            virtual={k: np.asarray(v, dtype=np.float32) for k, v in d["virtual"].items()},
            joints=np.asarray(d["joints"], dtype=np.float64),
            seen={c: np.asarray(v, dtype=np.float64) for c, v in d.get("seen", {}).items()},
        )


def carry_to_json(carry: Mapping[int, Converged]) -> dict[str, Any]:
    """A person id → ``Converged`` map as JSON (a chunk record's)."""
    return {str(p): c.to_json() for p, c in carry.items()}


def carry_from_json(d: Mapping[str, Any] | None) -> dict[int, Converged]:
    return {int(p): Converged.from_json(c) for p, c in (d or {}).items()}
