"""Where a TTA batch starts: the backbone's cold estimate, or, warm, a converged fit nearby in time.

A frame set that starts warm begins at the converged fit of the same person's neighbouring frame
sets (``tta/sequence.py``, interpolated between them), and the virtual body is placed in the world
from that frame set's own 2D, so the person's motion since is taken from what the cameras see. The
cold estimate stays the regularisation target, so the paper's losses are unchanged; only the
starting point moves.
"""

from __future__ import annotations

from dataclasses import dataclass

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
