"""One optimiser step of TTA: per-frame gradient clipping and the linear learning-rate warm-up.

Both keep frames apart, so a batch of frames steps as each frame alone would: the clipping norm is
taken over one frame's gradients only, and Adam's update is per element.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


def clip_per_frame(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale each frame's gradients (dim 0 of every tensor) so their joint L2 norm is ≤ ``max_norm``.

    Same rule as ``torch.nn.utils.clip_grad_norm_`` (coefficient ``max_norm / (norm + 1e-6)``,
    capped at 1) applied to every frame separately. Returns the per-frame norms ``[F]`` before clipping.
    """
    grads = [p.grad for p in params if p.grad is not None]
    F = grads[0].shape[0]
    # Accumulated in float64: the reduction order of a row may depend on the batch size, and
    # one ulp in the coefficient, amplified over 200 Adam steps, would break batch == per-frame.
    sq = torch.zeros(F, dtype=torch.float64, device=grads[0].device)
    for g in grads:
        sq = sq + g.reshape(F, -1).double().pow(2).sum(1)
    norm = sq.sqrt()
    coef = (max_norm / (norm + 1e-6)).clamp(max=1.0).to(grads[0].dtype)
    for g in grads:
        g.mul_(coef.reshape((F,) + (1,) * (g.dim() - 1)))
    return norm.to(grads[0].dtype)


def warmup_factor(step: int, warmup_steps: int) -> float:
    """Linear warm-up: ``(step + 1) / warmup_steps`` for the first ``warmup_steps`` steps, then 1."""
    if warmup_steps <= 0:
        return 1.0
    return min(1.0, (step + 1) / warmup_steps)


def decay_factor(step: int, steps: int, share: float) -> float:
    """Linear decay to zero over the last ``share`` of ``steps`` (1 before; ``share`` 0: never), so
    that Adam's last steps, each about the learning rate long whatever the gradient, settle."""
    if share <= 0 or steps <= 0:
        return 1.0
    span = max(share * steps, 1.0)
    return min(1.0, (steps - step) / span)


def clipped_step(
    optimiser: torch.optim.Optimizer, params: Sequence[torch.Tensor], clip: float | None, lr: float
) -> None:
    """Clip ``params``' gradients per frame (``clip``: max norm, None: off), set the learning rate to
    ``lr`` (the warmed-up one, ``warmup_factor``) and take the step."""
    if clip is not None:
        clip_per_frame(params, clip)
    for group in optimiser.param_groups:
        group["lr"] = lr
    optimiser.step()
