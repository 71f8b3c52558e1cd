"""Headless rasterisation of body meshes into camera images (moderngl on EGL, Mesa llvmpipe on a CPU).

The projection is built from the OpenCV intrinsics ``K`` directly: pixel
``u = fx X/Z + cx`` with the centre of the top-left pixel at (0, 0), so the
framebuffer reads back top-down with no flip (see reference/tooling-notes.md).
Distortion is not rendered: images are ideal pinhole images of ``K``.
Shading is Lambert (|n·l|, because the y-down projection mirrors winding and
culling is off) from one directional light plus ambient; colours are per vertex.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from mvhmr_logs.types import CameraModel

_VERTEX_SHADER = """
#version 330
uniform mat4 world_to_clip;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_normal;
out vec3 v_color;
void main() {
    gl_Position = world_to_clip * vec4(in_pos, 1.0);
    v_normal = in_normal;
    v_color = in_color;
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 light_dir;
uniform float ambient;
in vec3 v_normal;
in vec3 v_color;
out vec4 f_color;
void main() {
    float lambert = abs(dot(normalize(v_normal), light_dir));
    f_color = vec4(v_color * (ambient + (1.0 - ambient) * lambert), 1.0);
}
"""

_MASK_FRAGMENT_SHADER = """
#version 330
in vec3 v_normal;
in vec3 v_color;
out vec4 f_color;
void main() { f_color = vec4(1.0, 1.0, 1.0, 1.0); }
"""


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in world coordinates: ``vertices`` (V, 3) metres, ``faces`` (F, 3) int,
    ``colors`` (V, 3) linear RGB in [0, 1]."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh (sign follows the winding)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, f[:, corner], face_n)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.maximum(norm, 1e-12)).astype(np.float32)


def opencv_projection(
    K: np.ndarray, width: int, height: int, near: float = 0.05, far: float = 100.0
) -> np.ndarray:
    """4x4 camera→clip matrix for OpenCV camera coordinates and intrinsics ``K`` (pixels).

    Maps pixel ``u`` to window x ``u + 0.5`` (pixel centres at integer pixels) and keeps y
    down, so row 0 of the read-back framebuffer is the top image row.
    """
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    proj = np.zeros((4, 4))
    proj[0, 0] = 2.0 * fx / width
    proj[0, 1] = 2.0 * skew / width
    proj[0, 2] = 2.0 * (cx + 0.5) / width - 1.0
    proj[1, 1] = 2.0 * fy / height
    proj[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    proj[2, 2] = (far + near) / (far - near)
    proj[2, 3] = -2.0 * far * near / (far - near)
    proj[3, 2] = 1.0
    return proj


def world_to_clip(camera: CameraModel, near: float = 0.05, far: float = 100.0) -> np.ndarray:
    """4x4 world→clip matrix of a calibrated camera (needs extrinsics)."""
    if not camera.has_extrinsics:
        raise ValueError(f"camera {camera.name!r} has no extrinsics to render with")
    extr = np.eye(4)
    extr[:3, :3] = camera.R_world_to_cam
    extr[:3, 3] = np.asarray(camera.t_world_to_cam).reshape(3)
    return (
        opencv_projection(np.asarray(camera.K, dtype=np.float64), camera.width, camera.height, near, far)
        @ extr
    )


def floor_mesh(
    center_xy: tuple[float, float] = (0.0, 0.0),
    size_m: float = 12.0,
    tiles: int = 24,
    colors: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.55, 0.52, 0.48),
        (0.47, 0.44, 0.40),
    ),
    z: float = 0.0,
) -> Mesh:
    """A square tiled floor in the plane ``z`` (world z up), two alternating tile colours."""
    half = size_m / 2.0
    step = size_m / tiles
    verts, faces, cols = [], [], []
    for i in range(tiles):
        for j in range(tiles):
            x0 = center_xy[0] - half + i * step
            y0 = center_xy[1] - half + j * step
            base = len(verts)
            verts += [(x0, y0, z), (x0 + step, y0, z), (x0 + step, y0 + step, z), (x0, y0 + step, z)]
            cols += [colors[(i + j) % 2]] * 4
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return Mesh(np.asarray(verts, np.float32), np.asarray(faces, np.int32), np.asarray(cols, np.float32))


def _egl_context():  # noqa: ANN202 - moderngl.Context, imported lazily
    import moderngl

    os.environ.setdefault("GLCONTEXT_LINUX_LIBEGL", "libEGL.so.1")
    os.environ.setdefault("GLCONTEXT_LINUX_LIBGL", "libGL.so.1")
    return moderngl.create_standalone_context(backend="egl")


class Renderer:
    """Renders meshes into ``width`` x ``height`` RGB images of calibrated cameras.

    One EGL context per instance; ``samples`` > 0 turns on MSAA for the colour
    renders (masks are always single-sample, so they are exact per pixel centre).
    """

    def __init__(
        self,
        width: int,
        height: int,
        samples: int = 4,
        background: tuple[float, float, float] = (0.80, 0.82, 0.85),
        light_dir_world: tuple[float, float, float] = (0.3, -0.5, 0.8),
        ambient: float = 0.35,
    ) -> None:
        self.width, self.height = int(width), int(height)
        self.background = background
        light = np.asarray(light_dir_world, dtype=np.float64)
        self.light_dir_world = (light / np.linalg.norm(light)).astype(np.float32)
        self.ambient = float(ambient)
        self.ctx = _egl_context()
        self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.mask_program = self.ctx.program(
            vertex_shader=_VERTEX_SHADER, fragment_shader=_MASK_FRAGMENT_SHADER
        )
        size = (self.width, self.height)
        self.fbo = self.ctx.framebuffer(self.ctx.renderbuffer(size), self.ctx.depth_renderbuffer(size))
        self.msaa_fbo = None
        if samples > 0:
            self.msaa_fbo = self.ctx.framebuffer(
                self.ctx.renderbuffer(size, samples=samples),
                self.ctx.depth_renderbuffer(size, samples=samples),
            )

    def _draw(self, program, fbo, meshes: list[Mesh], camera: CameraModel, clear: tuple) -> None:  # noqa: ANN001
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(
                f"camera {camera.name!r} is {camera.width}x{camera.height}, renderer is "
                f"{self.width}x{self.height}"
            )
        import moderngl

        fbo.use()
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        fbo.clear(*clear, 1.0)
        program["world_to_clip"].write(world_to_clip(camera).T.astype(np.float32).tobytes())
        if "light_dir" in program:
            program["light_dir"].value = tuple(float(x) for x in self.light_dir_world)
            program["ambient"].value = self.ambient
        for mesh in meshes:
            verts = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
            normals = vertex_normals(verts, mesh.faces)
            data = np.hstack([verts, normals, np.asarray(mesh.colors, np.float32)]).astype(np.float32)
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(np.ascontiguousarray(mesh.faces, dtype=np.int32).tobytes())
            names = ["in_pos", "in_normal", "in_color"] if "in_normal" in program else ["in_pos"]
            layout = "3f 3f 3f" if len(names) == 3 else "3f 24x"
            vao = self.ctx.vertex_array(
                program, [(vbo, layout, *names)], index_buffer=ibo, index_element_size=4
            )
            vao.render(moderngl.TRIANGLES)
            vao.release()
            vbo.release()
            ibo.release()

    def _read(self, fbo) -> np.ndarray:  # noqa: ANN001
        raw = fbo.read(components=3, alignment=1)
        return np.frombuffer(raw, dtype=np.uint8).reshape(self.height, self.width, 3).copy()

    def render(self, camera: CameraModel, meshes: list[Mesh]) -> np.ndarray:
        """HxWx3 uint8 RGB image of ``meshes`` (world coordinates) seen by ``camera``."""
        # this renderer's context made current: GL calls go to the current one, and with two
        # renderers of different sizes (the demo's 544- and 540-wide cameras) the wider one's
        # images were drawn into a 540-pixel viewport, their last columns left undefined
        with self.ctx:
            target = self.msaa_fbo or self.fbo
            self._draw(self.program, target, meshes, camera, self.background)
            if target is not self.fbo:
                self.ctx.copy_framebuffer(self.fbo, target)
            return self._read(self.fbo)

    def silhouette(self, camera: CameraModel, mesh: Mesh) -> np.ndarray:
        """HxW bool mask of the pixels whose centre the mesh covers."""
        with self.ctx:
            self._draw(self.mask_program, self.fbo, [mesh], camera, (0.0, 0.0, 0.0))
            return self._read(self.fbo)[..., 0] > 127

    def release(self) -> None:
        """Free the GL context (the instance is unusable afterwards)."""
        self.ctx.release()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
