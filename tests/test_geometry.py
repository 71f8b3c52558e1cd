"""Geometry: rotation round trips, OpenCV-equal projection, exact triangulation, Procrustes, averaging."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import roma
import torch

from mvhmr_logs.geometry import averaging, procrustes, projection, rotations, triangulation


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(0)


def _rand_rot(n: int, gen: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    return roma.unitquat_to_rotmat(q / q.norm(dim=-1, keepdim=True))


@pytest.mark.parametrize("convention", ["columns", "rows"])
def test_sixd_round_trip(convention: str, gen: torch.Generator) -> None:
    R = _rand_rot(500, gen).reshape(5, 100, 3, 3)
    x = rotations.rotmat_to_sixd(R, convention)
    assert x.shape == (5, 100, 6)
    assert torch.allclose(rotations.sixd_to_rotmat(x, convention), R, atol=1e-6)


def test_sixd_conventions_are_transposes(gen: torch.Generator) -> None:
    x = torch.randn(50, 6, generator=gen, dtype=torch.float64)
    Rc = rotations.sixd_to_rotmat(x, "columns")
    Rr = rotations.sixd_to_rotmat(x, "rows")
    assert torch.allclose(Rc, Rr.transpose(-1, -2), atol=1e-12)
    # columns convention: the first column is the normalised first 3-vector (HMR2's b1)
    assert torch.allclose(Rc[..., :, 0], x[..., :3] / x[..., :3].norm(dim=-1, keepdim=True), atol=1e-12)
    assert torch.allclose(Rr[..., 0, :], x[..., :3] / x[..., :3].norm(dim=-1, keepdim=True), atol=1e-12)
    with pytest.raises(ValueError):
        rotations.sixd_to_rotmat(x, "diagonal")  # type: ignore[arg-type]


def test_axis_angle_and_quat_round_trips(gen: torch.Generator) -> None:
    R = _rand_rot(1000, gen)
    aa = rotations.rotmat_to_axis_angle(R)
    assert torch.allclose(rotations.axis_angle_to_rotmat(aa), R, atol=1e-6)
    q = rotations.rotmat_to_quat(R)
    assert (q[..., 3] >= 0).all()
    assert torch.allclose(rotations.quat_to_rotmat(q), R, atol=1e-6)
    assert torch.allclose(rotations.quat_to_rotmat(rotations.axis_angle_to_quat(aa)), R, atol=1e-6)
    assert torch.allclose(rotations.axis_angle_to_rotmat(rotations.quat_to_axis_angle(q)), R, atol=1e-6)
    wxyz = rotations.quat_xyzw_to_wxyz(q)
    assert torch.equal(rotations.quat_wxyz_to_xyzw(wxyz), q)
    for fmt, val in (("rotmat", R), ("6d", rotations.rotmat_to_sixd(R)), ("axis_angle", aa), ("quat", q)):
        assert torch.allclose(rotations.to_rotmat(val, fmt), R, atol=1e-6)


def _camera(gen: torch.Generator, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    K = np.array([[800.0, 0.0, 640.0], [0.0, 780.0, 360.0], [0.0, 0.0, 1.0]])
    X = np.stack([
        torch.empty(n, dtype=torch.float64).uniform_(-1.0, 1.0, generator=gen).numpy(),
        torch.empty(n, dtype=torch.float64).uniform_(-0.6, 0.6, generator=gen).numpy(),
        torch.empty(n, dtype=torch.float64).uniform_(2.0, 5.0, generator=gen).numpy(),
    ], axis=-1)
    return K, X


DISTORTIONS = {
    "plumb_bob": np.array([-0.28, 0.09, 0.001, -0.0015, -0.01]),
    "rational_polynomial": np.array([0.3, -0.1, 0.0008, 0.0012, 0.02, 0.6, -0.05, 0.04]),
}


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_projection_matches_opencv(model: str, gen: torch.Generator) -> None:
    K, X = _camera(gen)
    if model == "equidistant":
        D = np.array([0.05, -0.01, 0.004, -0.001])
        ref, _ = cv2.fisheye.projectPoints(X[None], np.zeros(3), np.zeros(3), K, D)
    else:
        D = DISTORTIONS[model]
        ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)
    ref = ref.reshape(-1, 2)
    uv = projection.project_points(torch.from_numpy(X), torch.from_numpy(K), torch.from_numpy(D), model)
    assert np.abs(uv.numpy() - ref).max() < 1e-6
    # undistortion inverts the distortion (in pixels of the ideal pinhole image)
    ideal = projection.project_points(torch.from_numpy(X), torch.from_numpy(K))
    und = projection.undistort_pixels(uv, torch.from_numpy(K), torch.from_numpy(D), model)
    assert (und - ideal).abs().max() < 1e-4


def test_undistort_matches_opencv(gen: torch.Generator) -> None:
    K, X = _camera(gen)
    D = DISTORTIONS["plumb_bob"]
    uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)
    ref = cv2.undistortPoints(uv, K, D, P=K).reshape(-1, 2)
    und = projection.undistort_pixels(torch.from_numpy(uv.reshape(-1, 2)), torch.from_numpy(K),
                                      torch.from_numpy(D), "plumb_bob")
    assert np.abs(und.numpy() - ref).max() < 1e-3


def test_world_camera_round_trip_and_batching(gen: torch.Generator) -> None:
    R = _rand_rot(4, gen)
    t = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    X = torch.randn(4, 10, 3, generator=gen, dtype=torch.float64)
    Xc = projection.world_to_camera(X, R, t)
    assert torch.allclose(Xc[2, 3], R[2] @ X[2, 3] + t[2])
    assert torch.allclose(projection.camera_to_world(Xc, R, t), X, atol=1e-12)
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=torch.float64)
    P = projection.projection_matrix(K.expand(4, 3, 3), R, t)
    uv = projection.project_world(X, K, R, t)
    Xh = torch.cat([X, torch.ones(4, 10, 1, dtype=X.dtype)], -1)
    proj = Xh @ P.transpose(-1, -2)
    Xc_z = Xc[..., 2:3]
    ok = (Xc_z > 0).squeeze(-1)
    assert torch.allclose((proj[..., :2] / proj[..., 2:])[ok], uv[ok], atol=1e-9)


def test_projection_gradients_flow(gen: torch.Generator) -> None:
    X = torch.tensor([[0.1, -0.2, 3.0], [0.0, 0.0, 2.0]], requires_grad=True)
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    for model, D in (("plumb_bob", torch.tensor([-0.2, 0.05, 0.001, 0.0, 0.0])),
                     ("equidistant", torch.tensor([0.05, -0.01, 0.0, 0.0]))):
        uv = projection.project_points(X, K, D, model)
        (g,) = torch.autograd.grad(uv.sum(), X)
        assert torch.isfinite(g).all() and g.abs().sum() > 0


def _rig(gen: torch.Generator, V: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    K = torch.tensor([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]], dtype=torch.float64)
    Rs, ts = [], []
    for i in range(V):
        ang = 2 * np.pi * i / V
        C = torch.tensor([4 * np.sin(ang), 0.3 * i - 0.5, -4 * np.cos(ang)], dtype=torch.float64)
        R = roma.rotvec_to_rotmat(torch.tensor([0.0, -ang, 0.0], dtype=torch.float64))
        Rs.append(R)
        ts.append(-R @ C)
    R = torch.stack(Rs)
    t = torch.stack(ts)
    return projection.projection_matrix(K.expand(V, 3, 3), R, t), R


def test_triangulation_exact(gen: torch.Generator) -> None:
    P, _ = _rig(gen)
    X = torch.randn(3, 17, 3, generator=gen, dtype=torch.float64) * 0.5  # [batch, K, 3]
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)
    proj = Xh.unsqueeze(-3) @ P.transpose(-1, -2)  # [3, V, K, 3]
    x = proj[..., :2] / proj[..., 2:]
    w = torch.rand(3, 4, 17, generator=gen, dtype=torch.float64) + 0.1
    res = triangulation.triangulate(P.expand(3, 4, 3, 4), x, w)
    assert res.points.shape == (3, 17, 3)
    assert (res.points - X).abs().max() < 1e-6
    assert res.valid.all()
    assert res.residual_px.max() < 1e-6
    # float32 in, float32 out (computed in float64 inside)
    X32 = triangulation.triangulate_dlt(P.float(), x.float(), w.float())
    assert X32.dtype == torch.float32 and (X32.double() - X).abs().max() < 1e-4


def test_triangulation_weights_ignore_outlier_view(gen: torch.Generator) -> None:
    P, _ = _rig(gen)
    X = torch.randn(5, 3, generator=gen, dtype=torch.float64) * 0.4
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)
    proj = Xh.unsqueeze(-3) @ P.transpose(-1, -2)
    x = (proj[..., :2] / proj[..., 2:]).clone()
    x[1] += 80.0  # a wrong view
    w = torch.ones(4, 5, dtype=torch.float64)
    w[1] = 0.0
    res = triangulation.triangulate(P, x, w)
    assert (res.points - X).abs().max() < 1e-6
    assert torch.isnan(res.residual_px[1]).all()
    w2 = torch.zeros(4, 5, dtype=torch.float64)
    w2[0] = 1.0
    assert not triangulation.triangulate(P, x, w2).valid.any()


def test_inconsistent_views_are_dropped_point_by_point_and_consistent_ones_kept(gen: torch.Generator) -> None:
    P, _ = _rig(gen)
    X = torch.randn(5, 3, generator=gen, dtype=torch.float64) * 0.4
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)
    proj = Xh.unsqueeze(-3) @ P.transpose(-1, -2)
    noise = 0.5 * torch.randn(4, 5, 2, generator=gen, dtype=torch.float64)
    x = proj[..., :2] / proj[..., 2:] + noise
    w = torch.ones(4, 5, dtype=torch.float64)
    limit = torch.tensor(10.0, dtype=torch.float64)
    # Consistent views within the limit: every weight stays.
    assert torch.equal(triangulation.reject_inconsistent_views(P, x, w, limit), w)
    # View 1 sees point 2 (another person's wrist, say) 80 px off, view 3 point 4 too.
    bad = x.clone()
    bad[1, 2] += 80.0
    bad[3, 4] -= 60.0
    kept = triangulation.reject_inconsistent_views(P, bad, w, limit)
    expected = w.clone()
    expected[1, 2] = expected[3, 4] = 0.0
    assert torch.equal(kept, expected)
    assert (triangulation.triangulate_dlt(P, bad, kept) - X).abs().max() < 5e-3
    # With two views left nothing can tell which one is wrong: both stay.
    two = torch.zeros_like(w)
    two[:2] = 1.0
    assert torch.equal(triangulation.reject_inconsistent_views(P, bad, two, limit), two)


def test_triangulation_is_the_same_whatever_the_world_frame(gen: torch.Generator) -> None:
    """Noisy pixels: moving and turning the world (cameras with it) moves the points with it and nothing
    else, and the points are the weighted least-squares fit of their distances to the views' planes."""
    P, _ = _rig(gen)
    X = torch.randn(6, 3, generator=gen, dtype=torch.float64) * 0.4
    Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)
    proj = Xh.unsqueeze(-3) @ P.transpose(-1, -2)
    x = proj[..., :2] / proj[..., 2:] + 4.0 * torch.randn(4, 6, 2, generator=gen, dtype=torch.float64)
    w = torch.rand(4, 6, generator=gen, dtype=torch.float64) + 0.2
    points = triangulation.triangulate_dlt(P, x, w)
    assert (points - X).abs().max() < 0.05  # 4 px of noise: centimetres, not the exact point
    R = _rand_rot(1, gen)[0]
    t = torch.tensor([5.0, -3.0, 2.0], dtype=torch.float64)  # new world point = R X + t
    T_inv = torch.eye(4, dtype=torch.float64)
    T_inv[:3, :3], T_inv[:3, 3] = R.T, -R.T @ t
    moved = triangulation.triangulate_dlt(P @ T_inv, x, w)
    assert (moved - (points @ R.T + t)).abs().max() < 1e-9
    # the solution is the minimum of the weighted squared point-to-plane distances
    Pv = P[:, None]  # [V, 1, 3, 4]
    rows = torch.stack([x[..., i : i + 1] * Pv[..., 2, :] - Pv[..., i, :] for i in (0, 1)], -2)
    rows = rows / torch.linalg.norm(rows[..., :3], dim=-1, keepdim=True)

    def cost(p: torch.Tensor) -> torch.Tensor:
        dist = (rows * torch.cat([p, torch.ones_like(p[..., :1])], -1)[None, :, None]).sum(-1)
        return (w[..., None] * dist).pow(2).sum((0, 2))

    for _ in range(5):
        nudged = points + 1e-3 * torch.randn(6, 3, generator=gen, dtype=torch.float64)
        assert (cost(nudged) > cost(points)).all()
    # a point no view weights, or only one, stays finite (and invalid)
    w1 = w.clone()
    w1[:, 0], w1[1:, 1] = 0.0, 0.0
    res = triangulation.triangulate(P, x, w1)
    assert torch.isfinite(res.points).all() and not res.valid[:2].any() and res.valid[2:].all()


def test_similarity_procrustes_recovers_transform(gen: torch.Generator) -> None:
    x = torch.randn(6, 30, 3, generator=gen, dtype=torch.float64)
    R = _rand_rot(6, gen)
    s = torch.rand(6, generator=gen, dtype=torch.float64) + 0.5
    t = torch.randn(6, 3, generator=gen, dtype=torch.float64)
    y = s[:, None, None] * x @ R.transpose(-1, -2) + t[:, None]
    sim = procrustes.similarity_procrustes(x, y)
    assert torch.allclose(sim.scale, s, atol=1e-9)
    assert torch.allclose(sim.R, R, atol=1e-9)
    assert torch.allclose(sim.t, t, atol=1e-9)
    assert (procrustes.procrustes_align(x, y) - y).abs().max() < 1e-9
    rigid = procrustes.similarity_procrustes(x, y, scaling=False)
    assert torch.allclose(rigid.scale, torch.ones(6, dtype=torch.float64))


def test_chordal_mean(gen: torch.Generator) -> None:
    R = _rand_rot(3, gen)
    same = R[:, None].expand(3, 5, 3, 3)
    assert torch.allclose(averaging.chordal_mean(same, dim=1), R, atol=1e-9)
    # symmetric perturbations about a rotation average back to it
    axis = torch.tensor([0.3, -0.2, 0.9], dtype=torch.float64)
    d = roma.rotvec_to_rotmat(torch.stack([axis, -axis]))
    pair = R[0] @ d
    assert torch.allclose(averaging.chordal_mean(pair, dim=0), R[0], atol=1e-9)
    # weights: a zero-weighted sample has no influence
    mixed = torch.stack([R[0], R[1]])
    w = torch.tensor([1.0, 0.0], dtype=torch.float64)
    assert torch.allclose(averaging.chordal_mean(mixed, w, dim=0), R[0], atol=1e-9)
    assert torch.allclose(averaging.chordal_mean(mixed, torch.zeros(2, dtype=torch.float64), dim=0),
                          torch.eye(3, dtype=torch.float64))
    # the chordal mean minimises the summed squared chordal distance
    many = R[0] @ roma.rotvec_to_rotmat(0.4 * torch.randn(20, 3, generator=gen, dtype=torch.float64))
    m = averaging.chordal_mean(many, dim=0)
    cost = averaging.chordal_distance(many, m).pow(2).sum()
    for _ in range(10):
        other = m @ roma.rotvec_to_rotmat(0.05 * torch.randn(3, generator=gen, dtype=torch.float64))
        assert averaging.chordal_distance(many, other).pow(2).sum() >= cost


def test_triangulate_keypoints_from_distorted_detections() -> None:
    """Per-camera detections in distorted pixels → the world points; low confidence and lone views → NaN."""
    from pipeline_scene import project, ring_cameras

    cams = ring_cameras()
    rng = np.random.default_rng(0)
    X = rng.normal([0.0, 0.0, 1.0], 0.3, (5, 3))
    kps = {c: np.concatenate([project(cam, X), np.full((5, 1), 0.9)], axis=1) for c, cam in cams.items()}
    for c in list(kps)[1:]:
        kps[c][4, 2] = 0.1  # point 4: confident in one camera only
    out = triangulation.triangulate_keypoints(cams, kps, min_confidence=0.5)
    np.testing.assert_allclose(out[:4], X[:4], atol=1e-4)
    assert np.isnan(out[4]).all()
    lone = triangulation.triangulate_keypoints(cams, {"cam01": kps["cam01"]}, min_confidence=0.5)
    assert lone.shape == (5, 3) and np.isnan(lone).all()
