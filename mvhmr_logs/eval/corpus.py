"""Rendered recordings with ground truth for the corpus: several people, hidden legs, odd rigs.

Each ``Scene`` is a recording users have and the shared real ones are not: two or three people
who hide each other in some views, a seated person whose legs a desk hides from every camera,
cameras mounted sideways, 6 fps with fast arms, a 2-camera and an 8-camera rig, a wide-angle lens
with strong barrel distortion. ``write_scene`` renders one (``render.py``, the demo's bodies and
clothes) and writes it in the scene's encoding (Foxglove protobuf or JSON, ROS 2, ROS 1), with
the ground truth beside it as ``<stem>.truth.json`` (the layout of ``demo.py``'s attachment:
``frames`` the first person's, ``other_people`` the others', the written cameras).

How the odd rigs are made, exactly:
- *Sideways cameras*: the upright render is turned a quarter (``np.rot90``) and the camera with it:
  for ``k = 1`` (counter-clockwise) ``K' = [[fy, 0, cy], [0, fx, W-1-cx]]`` and ``R' = Rz R``,
  ``t' = Rz t`` with ``Rz = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]``; for ``k = -1`` its mirror. Radial
  distortion is unchanged by the turn (tangential terms would not be: scenes turn radial lenses only).
- *Lens distortion*: each distorted pixel samples a pinhole render (on a canvas large enough for
  the barrel's field) at its undistorted position (``geometry.projection``, bilinear).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.eval.demo import (
    CROSSING_BEYOND_M,
    PEOPLE_SPACING_M,
    T0_NS,
    demo_motion,
    people_colors,
    truth_frame,
    truth_header,
)
from mvhmr_logs.eval.poses import body_pose_from_dofs, sample_shape
from mvhmr_logs.eval.render import Mesh, Renderer, floor_mesh
from mvhmr_logs.eval.rigs import make_rig
from mvhmr_logs.eval.synthetic import body_frames, pose_body
from mvhmr_logs.geometry.projection import undistort_normalized
from mvhmr_logs.types import CameraModel

ENCODINGS = ("foxglove-protobuf", "foxglove-json", "ros2", "ros1")
MOTIONS = ("walk", "seated", "wave")
TRUTH_SUFFIX = ".truth.json"
DESK_MARGIN_M = 0.12  # how far the desk reaches beyond the legs, and above the hips
WAVE_FRAMES_PER_CYCLE = 4  # "wave": one arm cycle every 4 frames (0.67 s at 6 fps)


@dataclass(frozen=True)
class Scene:
    """One rendered recording of the corpus (see the module docstring)."""

    name: str
    people: int = 1
    crossing: bool = False  # the second person walks across the first one's path
    motion: str = "walk"
    cameras: int = 4
    rig: str = "pose2sim"  # eval/rigs.py style
    quarter_turns: tuple[int, ...] = ()  # per camera: 0, 1 (counter-clockwise) or -1 (clockwise)
    distortion: tuple[float, ...] = ()  # plumb_bob k1 k2 p1 p2 k3 of every camera (radial only)
    desk: bool = False  # a closed desk round the legs, up to above the hips
    fps: float = 15.0
    frames: int = 16
    encoding: str = "foxglove-protobuf"
    seed: int = 0
    notes: str = field(default="", compare=False)


CORPUS: tuple[Scene, ...] = (
    Scene("two_crossing", people=2, crossing=True, encoding="foxglove-json",
          notes="two people; the second walks across the first one's path, each hides the other at times"),
    Scene("three_side_by_side", people=3, rig="h36m", encoding="ros2", seed=3,
          notes="three people 1.2 m apart, hiding each other in the cameras along their row"),
    Scene("seated_desk", motion="seated", desk=True, encoding="ros1", seed=1,
          notes="seated, reaching; a desk hides the legs from every camera"),
    Scene("sideways_cameras", quarter_turns=(0, 1, -1, 0), encoding="ros2", seed=2,
          notes="two of four cameras mounted sideways (images and calibration as stored)"),
    Scene("fast_arms_6fps", motion="wave", fps=6.0, frames=12, encoding="foxglove-protobuf", seed=4,
          notes="6 fps, arms swinging 100+ px between frames"),
    Scene("two_cameras", cameras=2, encoding="foxglove-json", seed=5, notes="a 2-camera rig"),
    Scene("ring_of_8", cameras=8, encoding="ros1", seed=6, notes="8 cameras round the person"),
    Scene("wide_angle", rig="wide", distortion=(-0.25, 0.06, 0.0, 0.0, 0.0), encoding="ros2", seed=7,
          notes="close wide-angle cameras (80-100 deg) with strong barrel distortion"),
)


def scene_by_name(name: str) -> Scene:
    for scene in CORPUS:
        if scene.name == name:
            return scene
    raise KeyError(f"no corpus scene {name!r}; there are {', '.join(s.name for s in CORPUS)}")


def read_truth(recording: str | Path) -> dict | None:
    """The ground truth beside a corpus recording (``<stem>.truth.json``), or None."""
    path = Path(recording).with_suffix(TRUTH_SUFFIX)
    return json.loads(path.read_text()) if path.is_file() else None


def write_scene(scene: Scene, out_dir: str | Path, body: BodyModel) -> Path:
    """Render ``scene`` into ``out_dir/<name>.mcap`` (and its truth beside it); returns the path."""
    if scene.motion not in MOTIONS or scene.encoding not in ENCODINGS:
        raise ValueError(f"{scene.name}: motion {scene.motion!r} / encoding {scene.encoding!r} unknown")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{scene.name}.mcap"
    rng = np.random.default_rng(scene.seed)
    motions = [_motion(body, scene, k) for k in range(scene.people)]
    posed = [[pose_body(body, p) for p in motion] for motion in motions]
    meshes_static = [floor_mesh(center_xy=(0.0, 0.0), size_m=40.0, tiles=80)]
    if scene.desk:
        meshes_static.append(_desk(posed[0], motions[0]))
    everyone = np.concatenate([v[:: max(1, len(v) // 1500)] for person in posed for _, v, _ in person])
    upright = make_rig(rng, scene.cameras, scene.rig, everyone, margin_px=25.0)
    colors = people_colors(body, motions, rng)
    turns = scene.quarter_turns or (0,) * scene.cameras
    lens = {n: _with_lens(c, scene.distortion) for n, c in upright.items()}
    written = {n: _turned(c, k) for (n, c), k in zip(lens.items(), turns, strict=True)}
    truth = truth_header(body, written, scene.people - 1)
    faces = body.faces.cpu().numpy()
    renderers: dict[tuple[int, int], Renderer] = {}
    with _writer(scene.encoding, path) as writer:
        writer.write_camera_extrinsics(list(written.values()), T0_NS - 5_000_000)
        for i in range(scene.frames):
            t_ns = T0_NS + round(i * 1e9 / scene.fps)
            bodies = [Mesh(p[i][1].astype(np.float32), faces, c) for p, c in zip(posed, colors, strict=True)]
            meshes = meshes_static + bodies
            for (name, camera), k in zip(lens.items(), turns, strict=True):
                image = _render(renderers, camera, meshes)
                writer.write_calibration(written[name], t_ns)
                turned = np.ascontiguousarray(np.rot90(image, k))
                writer.write_image(name, turned, t_ns, fmt="jpeg", quality=90)
            for k, (motion, person) in enumerate(zip(motions, posed, strict=True)):
                frame = truth_frame(i, t_ns, motion[i], person[i][0])
                (truth["frames"] if k == 0 else truth["other_people"][k - 1]).append(frame)
        writer.write_metadata("corpus", {"scene": scene.name, "notes": scene.notes, "seed": str(scene.seed)})
    for r in renderers.values():
        r.release()
    path.with_suffix(TRUTH_SUFFIX).write_text(json.dumps(truth))
    return path


# -- motion ---------------------------------------------------------------------------------------


def _motion(body: BodyModel, scene: Scene, person: int) -> list[dict[str, np.ndarray]]:
    """World-frame parameters of ``person`` over the scene's frames."""
    if scene.motion == "walk":
        motion = demo_motion(body, scene.frames, scene.seed + person)
        for i, params in enumerate(motion):
            if person == 1 and scene.crossing:  # from y = +1 m to -1 m, beyond the first one's path
                y = 1.0 - 2.0 * i / max(scene.frames - 1, 1)
                params["transl"] = np.array([CROSSING_BEYOND_M, y, params["transl"][2]])
            else:
                params["transl"] = params["transl"] + np.array([0.0, person * PEOPLE_SPACING_M, 0.0])
        return motion
    frames = body_frames(body)
    rng = np.random.default_rng(scene.seed + person)
    shape = sample_shape(rng, body)
    up = np.array([0.0, 0.0, 1.0])
    yaw = np.deg2rad(rng.uniform(-30.0, 30.0))
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    go = np.stack([np.cross(up, forward), up, forward], axis=1) @ frames.body_axes.T
    out, floor = [], None
    for i in range(scene.frames):
        dofs = _seated_dofs(i, scene.frames) if scene.motion == "seated" else _wave_dofs(i)
        pose = body_pose_from_dofs(body, frames, dofs)
        params = {"global_orient": go, "body_pose": pose, "shape": shape, "transl": np.zeros(3)}
        if floor is None:
            _, verts, _ = pose_body(body, params)
            floor = verts[:, 2].min()
        params["transl"] = np.array([0.0, person * PEOPLE_SPACING_M, -floor])
        out.append(params)
    return out


def _seated_dofs(i: int, n: int) -> dict[str, dict[str, float]]:
    """Seated (hips and knees at 90 deg), reaching forward and to the side over the clip."""
    s = np.sin(2.0 * np.pi * i / n)
    return {
        "left_hip": {"flex": 90.0, "abd": 8.0},
        "right_hip": {"flex": 90.0, "abd": 8.0},
        "left_knee": {"flex": 90.0},
        "right_knee": {"flex": 90.0},
        "spine_low": {"flex": 8.0 + 6.0 * max(0.0, s)},
        "spine_high": {"twist": 12.0 * s},
        "left_shoulder": {"flex": 45.0 + 35.0 * s, "abd": -20.0},
        "right_shoulder": {"flex": 45.0 - 35.0 * s, "abd": -10.0 + 25.0 * max(0.0, s)},
        "left_elbow": {"flex": 70.0 - 30.0 * s},
        "right_elbow": {"flex": 70.0 + 30.0 * s},
        "neck": {"flex": 10.0, "twist": 15.0 * s},
    }


def _wave_dofs(i: int) -> dict[str, dict[str, float]]:
    """Standing, both arms swinging through a wide arc every ``WAVE_FRAMES_PER_CYCLE`` frames."""
    s = np.sin(2.0 * np.pi * i / WAVE_FRAMES_PER_CYCLE + 0.4)
    return {
        "left_shoulder": {"flex": 55.0 + 60.0 * s, "abd": -15.0},
        "right_shoulder": {"flex": 55.0 - 60.0 * s, "abd": -15.0},
        "left_elbow": {"flex": 30.0 + 30.0 * max(0.0, s)},
        "right_elbow": {"flex": 30.0 + 30.0 * max(0.0, -s)},
        "left_knee": {"flex": 8.0},
        "right_knee": {"flex": 8.0},
    }


def _desk(person: list[tuple[np.ndarray, np.ndarray, Any]], motion: list[dict]) -> Mesh:
    """A closed box round everything of the person below the hips (over the whole clip), from the
    floor to ``DESK_MARGIN_M`` above the hip joints: it hides the legs from every camera."""
    hips_z = min(float(joints[0, 2]) for joints, _, _ in person)
    below = np.concatenate([v[v[:, 2] < hips_z + 0.05] for _, v, _ in person])
    lo = below.min(axis=0) - DESK_MARGIN_M
    hi = below.max(axis=0) + DESK_MARGIN_M
    lo[2], hi[2] = 0.0, hips_z + DESK_MARGIN_M
    corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    faces = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))], np.int32)
    colors = np.tile(np.array([[0.42, 0.30, 0.20]], np.float32), (8, 1))
    return Mesh(corners.astype(np.float32), faces, colors)


# -- cameras and images ---------------------------------------------------------------------------


def _with_lens(camera: CameraModel, distortion: tuple[float, ...]) -> CameraModel:
    if not distortion:
        return camera
    if len(distortion) != 5 or distortion[2] or distortion[3]:
        raise ValueError("scene distortion: plumb_bob k1 k2 0 0 k3 (radial only)")
    from dataclasses import replace

    return replace(camera, D=np.asarray(distortion, np.float64), distortion_model="plumb_bob")


def _turned(camera: CameraModel, k: int) -> CameraModel:
    """``camera`` as it is after its image is turned by ``np.rot90(image, k)``, ``k`` in {-1, 0, 1}."""
    if k == 0:
        return camera
    if k not in (-1, 1):
        raise ValueError(f"quarter turn {k}: use -1, 0 or 1")
    from dataclasses import replace

    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    if k == 1:
        K = np.array([[fy, 0.0, cy], [0.0, fx, camera.width - 1 - cx], [0.0, 0.0, 1.0]])
        Rz = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    else:
        K = np.array([[fy, 0.0, camera.height - 1 - cy], [0.0, fx, cx], [0.0, 0.0, 1.0]])
        Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return replace(
        camera,
        width=camera.height,
        height=camera.width,
        K=K,
        R_world_to_cam=Rz @ camera.R_world_to_cam,
        t_world_to_cam=Rz @ camera.t_world_to_cam,
    )


def _render(
    renderers: dict[tuple[int, int], Renderer], camera: CameraModel, meshes: list[Mesh]
) -> np.ndarray:
    """``camera``'s image (H, W, 3) uint8, with its lens distortion."""
    if camera.distortion_model == "none" or not len(camera.D):
        return _renderer(renderers, camera.width, camera.height).render(camera, meshes)
    from dataclasses import replace

    from scipy.ndimage import map_coordinates

    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    K = camera.K
    xy_d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=-1).reshape(-1, 2)
    D = torch.as_tensor(camera.D, dtype=torch.float64)
    xy = undistort_normalized(torch.as_tensor(xy_d), D, camera.distortion_model).numpy()
    pu, pv = xy[:, 0] * K[0, 0] + K[0, 2], xy[:, 1] * K[1, 1] + K[1, 2]
    pad_x = int(np.ceil(max(0.0, -pu.min(), pu.max() - camera.width + 1))) + 2
    pad_y = int(np.ceil(max(0.0, -pv.min(), pv.max() - camera.height + 1))) + 2
    if not np.isfinite([pad_x, pad_y]).all() or max(pad_x, pad_y) > 2 * max(camera.width, camera.height):
        raise ValueError(f"{camera.name}: the lens model folds over inside the image (not monotonic there)")
    canvas = replace(
        camera,
        width=camera.width + 2 * pad_x,
        height=camera.height + 2 * pad_y,
        K=K + np.array([[0.0, 0.0, pad_x], [0.0, 0.0, pad_y], [0.0, 0.0, 0.0]]),
        D=np.zeros(0),
        distortion_model="none",
    )
    pinhole = _renderer(renderers, canvas.width, canvas.height).render(canvas, meshes).astype(np.float64)
    coords = np.stack([pv + pad_y, pu + pad_x])
    out = np.stack([map_coordinates(pinhole[..., c], coords, order=1) for c in range(3)], axis=-1)
    return np.clip(out.reshape(camera.height, camera.width, 3).round(), 0, 255).astype(np.uint8)


def _renderer(renderers: dict[tuple[int, int], Renderer], width: int, height: int) -> Renderer:
    if (width, height) not in renderers:
        renderers[width, height] = Renderer(width, height)
    return renderers[width, height]


# -- writing --------------------------------------------------------------------------------------


def _writer(encoding: str, path: Path) -> Any:
    from mvhmr_logs.ingest.json_writer import FoxgloveJsonMcapWriter
    from mvhmr_logs.ingest.ros_writer import Ros1McapWriter, Ros2McapWriter
    from mvhmr_logs.ingest.writer import FoxgloveMcapWriter

    kinds = {
        "foxglove-protobuf": FoxgloveMcapWriter,
        "foxglove-json": FoxgloveJsonMcapWriter,
        "ros2": Ros2McapWriter,
        "ros1": Ros1McapWriter,
    }
    return kinds[encoding](path)
