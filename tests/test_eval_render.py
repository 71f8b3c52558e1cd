"""The EGL renderer: OpenCV-K projection (silhouette = projected mesh to ~1 px), shading, colours."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mvhmr_logs.eval.appearance import body_regions, body_vertex_colors
from mvhmr_logs.eval.render import Mesh, Renderer, floor_mesh
from mvhmr_logs.eval.synthetic import body_frames, make_scene, pose_body, project
from mvhmr_logs.geometry.projection import look_at
from mvhmr_logs.types import CameraModel


def _camera(width=320, height=240, f=300.0, cx=None, cy=None, center=(0.3, -3.0, 1.2), target=(0, 0, 0.9)):
    R, t = look_at(np.array(center, float), np.array(target, float))
    K = np.array(
        [
            [f, 0, width / 2 - 0.5 if cx is None else cx],
            [0, f * 1.01, height / 2 - 0.5 if cy is None else cy],
            [0, 0, 1.0],
        ]
    )
    return CameraModel("c", width, height, K, R_world_to_cam=R, t_world_to_cam=t)


@pytest.fixture(scope="module")
def renderer():
    try:
        r = Renderer(320, 240)
    except Exception as exc:  # noqa: BLE001 - no EGL on this machine
        pytest.skip(f"no EGL context: {exc}")
    yield r
    r.release()


def _inside_mask(uv: np.ndarray, faces: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixels whose centre lies inside any projected triangle (exact barycentric test per bounding box)."""
    inside = np.zeros((height, width), dtype=bool)
    for a, b, c in uv[faces]:
        v0, v1 = b - a, c - a
        det = v0[0] * v1[1] - v0[1] * v1[0]
        if abs(det) < 1e-12:
            continue
        lo = np.maximum(np.ceil(np.minimum(np.minimum(a, b), c)), 0).astype(int)
        hi = np.minimum(np.floor(np.maximum(np.maximum(a, b), c)), [width - 1, height - 1]).astype(int)
        if (hi < lo).any():
            continue
        ys, xs = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
        dx, dy = xs - a[0], ys - a[1]
        s = (dx * v1[1] - dy * v1[0]) / det
        t = (v0[0] * dy - v0[1] * dx) / det
        inside[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1] |= (s >= 0) & (t >= 0) & (s + t <= 1)
    return inside


def test_cube_silhouette_matches_exact_projection(renderer):
    cam = _camera(cx=151.3, cy=127.8)
    corners = np.array([[x, y, z] for x in (-0.3, 0.3) for y in (-0.3, 0.3) for z in (0.6, 1.2)], np.float32)
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    mesh = Mesh(corners, faces, np.ones_like(corners))
    mask = renderer.silhouette(cam, mesh)
    uv, _ = project(cam, corners.astype(np.float64))
    expected = _inside_mask(uv, faces, cam.width, cam.height)
    diff = mask ^ expected
    assert expected.sum() > 2000
    # only boundary pixels (ties at a pixel centre on an edge) may differ
    boundary = cv2.dilate(expected.astype(np.uint8), np.ones((3, 3))) - cv2.erode(
        expected.astype(np.uint8), np.ones((3, 3))
    )
    assert not (diff & (boundary == 0)).any()
    assert diff.sum() < 0.02 * expected.sum()


def test_body_silhouette_matches_projected_vertices_to_a_pixel(renderer, anny_body):
    scene = make_scene(anny_body, 4)
    cam = _camera(f=280.0)
    mesh = Mesh(
        scene.gt_vertices_world.astype(np.float32),
        anny_body.faces.numpy(),
        np.ones_like(scene.gt_vertices_world, dtype=np.float32),
    )
    mask = renderer.silhouette(cam, mesh)
    uv, _ = project(cam, scene.gt_vertices_world)
    ref = _inside_mask(uv, anny_body.faces.numpy(), cam.width, cam.height)
    inter, union = (mask & ref).sum(), (mask | ref).sum()
    assert inter / union > 0.97
    # every disagreeing pixel is within a pixel of the exact silhouette's edge
    dist_out = cv2.distanceTransform((~ref).astype(np.uint8), cv2.DIST_L2, 5)
    dist_in = cv2.distanceTransform(ref.astype(np.uint8), cv2.DIST_L2, 5)
    diff = mask ^ ref
    assert np.maximum(dist_out, dist_in)[diff].max() <= 1.5


def test_render_is_shaded_coloured_and_has_a_floor(renderer, anny_body):
    scene = make_scene(anny_body, 4)
    frames = body_frames(anny_body)
    rest = {k: v.numpy() for k, v in anny_body.zero_params().items()}
    rest["shape"] = scene.gt["shape"]
    rj, rv, _ = pose_body(anny_body, rest)
    colors = body_vertex_colors(anny_body, frames, rv, rj, np.random.default_rng(1))
    regions = body_regions(rv, rj, frames)
    for name in ("head", "torso", "thigh", "shin", "foot", "hand", "hair", "sleeve"):
        assert regions[name].sum() > 50, name
    cam = _camera(f=280.0)
    body = Mesh(scene.gt_vertices_world.astype(np.float32), anny_body.faces.numpy(), colors)
    img = renderer.render(cam, [floor_mesh(size_m=20.0), body])
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    mask = renderer.silhouette(cam, body)
    person = img[mask].astype(float)
    assert person.std(axis=0).mean() > 15  # several colours and shading, not a flat blob
    assert np.abs(img[5, 5].astype(int) - np.array([204, 209, 217])).max() <= 3  # plain background at the top
    assert np.abs(img[-5, 5].astype(int) - img[5, 5].astype(int)).max() > 30  # the floor at the bottom


def test_renderers_of_two_sizes_in_turn_draw_what_each_draws_alone(renderer):
    """Each render makes its own GL context current: drawn in turn with a narrower renderer (the
    demo's 544- and 540-wide cameras), the wider one's images were squeezed into the narrower's
    viewport, their last columns left undefined."""
    floor = floor_mesh(size_m=10.0, tiles=20)
    wide, narrow = _camera(), _camera(width=300)
    alone = renderer.render(wide, [floor])
    with Renderer(300, 240) as other:
        other.render(narrow, [floor])
        after_other = renderer.render(wide, [floor])
    np.testing.assert_array_equal(after_other, alone)
