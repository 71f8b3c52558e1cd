"""TTA pieces that need no body model: init fusion, clipping, warm-up, losses, translation."""

from __future__ import annotations

import numpy as np
import torch

from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat, rotmat_to_sixd, sixd_to_rotmat
from mvhmr_logs.tta.init import averaged_6d, init_virtual, weighted_6d
from mvhmr_logs.tta.losses import orient_dist, pairwise_term, pose_dist, shape_dist, smooth_norm
from mvhmr_logs.tta.schedule import clip_per_frame, warmup_factor
from mvhmr_logs.tta.translation import rays_from_pixels, solve_translation


def _rot(v) -> torch.Tensor:
    return axis_angle_to_rotmat(torch.as_tensor(v, dtype=torch.float32))


def test_weighted_init_drops_the_outlier_view():
    good = [_rot([0.1, 0.0, 0.0]), _rot([0.12, 0.01, 0.0]), _rot([0.09, -0.01, 0.0])]
    outlier = _rot([1.5, 0.0, 0.0])
    x6 = rotmat_to_sixd(torch.stack([*good, outlier]))[None, :, None]  # [F=1, V=4, J=1, 6]
    mask = torch.ones(1, 4, dtype=torch.bool)
    w = weighted_6d(x6, mask)[0, 0]
    expected = rotmat_to_sixd(torch.stack(good)).mean(0)
    torch.testing.assert_close(w, expected)
    assert not torch.allclose(averaged_6d(x6, mask)[0, 0], expected, atol=1e-2)


def test_weighted_init_with_two_views_keeps_both_and_ignores_masked():
    x6 = rotmat_to_sixd(torch.stack([_rot([0.1, 0, 0]), _rot([0.3, 0, 0]), _rot([2.0, 0, 0])]))[None, :, None]
    mask = torch.tensor([[True, True, False]])
    torch.testing.assert_close(weighted_6d(x6, mask), x6[:, :2].mean(1))


def test_calibrated_init_fuses_world_orientations():
    R_w = _rot([0.2, -0.4, 1.0])
    Rc = torch.stack([_rot([0, 0, 0]), _rot([0, 1.2, 0]), _rot([0.3, 2.0, -0.5])])  # world→camera
    orient_cam = (Rc @ R_w)[None]
    pose = torch.eye(3).expand(1, 3, 2, 3, 3)
    shape = torch.tensor([[[0.0, 1.0], [2.0, 1.0], [1.0, 4.0]]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    v = init_virtual(orient_cam, pose, shape, mask, Rc[None], mask, "weighted", calibrated=True)
    torch.testing.assert_close(sixd_to_rotmat(v.orient_6d)[0], R_w, atol=1e-5, rtol=0)
    torch.testing.assert_close(v.shape, torch.tensor([[1.0, 2.0]]))
    free = init_virtual(orient_cam, pose, shape, mask, Rc[None], mask, "weighted", calibrated=False)
    torch.testing.assert_close(sixd_to_rotmat(free.orient_6d), orient_cam, atol=1e-5, rtol=0)
    tpose = init_virtual(orient_cam, pose, shape, mask, Rc[None], mask, "tpose", calibrated=True)
    torch.testing.assert_close(sixd_to_rotmat(tpose.pose_6d), torch.eye(3).expand(1, 2, 3, 3))


def test_clip_per_frame_clips_each_frame_alone():
    a = torch.zeros(3, 4, requires_grad=True)
    b = torch.zeros(3, 2, 5, requires_grad=True)
    a.grad = torch.tensor([[3.0, 4.0, 0, 0], [0.01, 0, 0, 0], [0, 0, 0, 0]])
    b.grad = torch.zeros(3, 2, 5)
    b.grad[2, 1, 3] = 0.5
    norms = clip_per_frame([a, b], 0.1)
    torch.testing.assert_close(norms, torch.tensor([5.0, 0.01, 0.5]))
    per_frame = torch.sqrt(a.grad.pow(2).sum(1) + b.grad.pow(2).sum((1, 2)))
    torch.testing.assert_close(per_frame, torch.tensor([0.1, 0.01, 0.1]), atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(a.grad[0], torch.tensor([0.06, 0.08, 0, 0]), atol=1e-6, rtol=1e-5)


def test_warmup_is_linear_over_the_warmup_steps():
    assert [warmup_factor(s, 20) for s in (0, 9, 19, 20, 150)] == [0.05, 0.5, 1.0, 1.0, 1.0]
    assert warmup_factor(0, 0) == 1.0


def test_norms_are_smooth_at_zero_and_euclidean_elsewhere():
    x = torch.zeros(3, requires_grad=True)
    smooth_norm(x, (-1,), 1e-4).backward()
    assert torch.isfinite(x.grad).all()
    assert abs(float(shape_dist(torch.tensor([3.0, 4.0]), torch.zeros(2))) - 5.0) < 1e-3
    R1, R2 = _rot([0.3, 0, 0]), torch.eye(3)
    chord = 2 * np.sqrt(2) * np.sin(0.15)
    assert abs(float(orient_dist(R1, R2)) - chord) < 1e-4
    assert abs(float(pose_dist(torch.stack([R1, R2]), torch.stack([R2, R2]))) - chord / 2) < 1e-4


def test_full_and_star_graphs_count_present_views_only():
    x = torch.tensor([[[0.0], [1.0], [5.0]]])  # [F=1, V=3, 1]
    mask = torch.tensor([[True, True, False]])
    d = lambda a, b: (a - b).abs().sum(-1)  # noqa: E731
    assert float(pairwise_term(x, mask, d, "full")) == 2.0  # |0-1| twice (ordered pairs)
    assert float(pairwise_term(x, mask, d, "star")) == 1.0  # each 0.5 from the mean 0.5


def test_translation_solve_recovers_the_position():
    torch.manual_seed(0)
    P = torch.randn(1, 20, 3) * 0.4  # body points, common frame, zero translation
    t_true = torch.tensor([[0.3, -0.2, 0.1]])
    Rs = torch.stack([_rot([0, a, 0]) for a in (0.0, 1.5, 3.0)])  # 3 cameras around
    ts = torch.tensor([[0, 0, 4.0], [0.2, 0, 4.0], [0, 0.1, 4.5]])
    K = torch.tensor([[800.0, 0, 640], [0, 800.0, 360], [0, 0, 1]])
    X = P + t_true[:, None]
    cam = (Rs[None, :, None] @ X[:, None, :, :, None])[..., 0] + ts[None, :, None]  # [1, 3, 20, 3]
    uv = cam[..., :2] / cam[..., 2:] * 800 + torch.tensor([640.0, 360.0])
    N = 3 * 20
    t, ok = solve_translation(
        P[:, None].expand(1, 3, 20, 3).reshape(1, N, 3),
        Rs[None, :, None].expand(1, 3, 20, 3, 3).reshape(1, N, 3, 3),
        ts[None, :, None].expand(1, 3, 20, 3).reshape(1, N, 3),
        rays_from_pixels(uv, K).reshape(1, N, 2),
        torch.ones(1, N),
        torch.zeros(1, 3),
    )
    assert bool(ok[0])
    torch.testing.assert_close(t, t_true, atol=1e-5, rtol=0)
    # Too few observations: the prior comes back, flagged.
    t2, ok2 = solve_translation(
        P[:, :2],
        Rs[:1].expand(1, 2, 3, 3),
        ts[:1, None].expand(1, 2, 3),
        torch.zeros(1, 2, 2),
        torch.ones(1, 2),
        torch.ones(1, 3),
    )
    assert not bool(ok2[0]) and torch.equal(t2, torch.ones(1, 3))
