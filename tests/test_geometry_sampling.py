"""geometry.sampling.farthest_point_sampling gives the indices the four loops it replaced gave."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mvhmr_logs.geometry.sampling import farthest_point_sampling


def _old_numpy_loop(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """tta/vertices.py's loop before geometry/sampling.py."""
    n = min(n, points.shape[0])
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = start
    d = np.linalg.norm(points - points[start], axis=1)
    for i in range(1, n):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def _old_torch_loop(pts: torch.Tensor, first: int, n: int) -> list[int]:
    """body/anny_layouts.py's, body/smpl.py's and tta/landmarks.py's loop before geometry/sampling.py."""
    chosen = [first]
    dist = torch.linalg.norm(pts - pts[first], dim=-1)
    for _ in range(n - 1):
        nxt = int(torch.argmax(dist))
        chosen.append(nxt)
        dist = torch.minimum(dist, torch.linalg.norm(pts - pts[nxt], dim=-1))
    return chosen


def _clouds() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    blob = rng.normal(size=(500, 3)) * np.array([0.3, 0.9, 0.2])
    grid = np.stack(np.meshgrid(*[np.arange(5.0)] * 3, indexing="ij"), -1).reshape(-1, 3)  # exact ties
    mirrored = np.concatenate([blob[:200], blob[:200] * np.array([-1.0, 1.0, 1.0])])  # left/right twins
    return [blob, grid, mirrored]


@pytest.mark.parametrize("cloud", range(3))
@pytest.mark.parametrize("start", [0, 17])
def test_same_indices_as_the_loops_it_replaced(cloud: int, start: int) -> None:
    points = _clouds()[cloud]
    for dtype in (torch.float64, torch.float32):
        pts = torch.as_tensor(points, dtype=dtype)
        new = farthest_point_sampling(pts, 64, start=start)
        assert new.dtype == torch.int64 and new.shape == (64,)
        assert new.tolist() == _old_torch_loop(pts, start, 64)
        assert len(set(new.tolist())) == 64
    np.testing.assert_array_equal(farthest_point_sampling(torch.as_tensor(points), 64, start).numpy(),
                                  _old_numpy_loop(points, 64, start))


def test_spreads_out_and_clips_to_the_cloud() -> None:
    corners = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0]])
    assert farthest_point_sampling(corners, 3).tolist() == [0, 2, 3]
    assert sorted(farthest_point_sampling(corners, 99).tolist()) == [0, 1, 2, 3, 4]
