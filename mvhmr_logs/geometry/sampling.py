"""Point sampling: greedy farthest-point sampling over a point cloud (pure torch, no I/O)."""

from __future__ import annotations

import torch


def farthest_point_sampling(points: torch.Tensor, n: int, start: int = 0) -> torch.Tensor:
    """Indices ``[min(n, P)]`` int64 of points of ``points`` ``(P, 3)``, in the order chosen.

    Greedy: from ``start``, each next point is the one farthest (Euclidean, in the units and
    dtype of ``points``) from those chosen so far; ties go to the lowest index.
    """
    n = min(n, points.shape[0])
    chosen = [int(start)]
    dist = torch.linalg.norm(points - points[start], dim=-1)
    for _ in range(n - 1):
        chosen.append(int(torch.argmax(dist)))
        dist = torch.minimum(dist, torch.linalg.norm(points - points[chosen[-1]], dim=-1))
    return torch.tensor(chosen, dtype=torch.int64)
