"""Small synthetic multi-view scenes with ground truth, for the TTA tests and benchmark (tools/bench_tta.py).

A body posed with known parameters in a world frame (z up), cameras on a ring
looking at it, per-view estimates = ground truth in each camera's frame plus
noise (orientation, per-joint pose, shape, and mostly depth for translation,
as single-view estimators err), and noisy 2D observations of the body model's
keypoint layouts. Everything is seeded.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.geometry.projection import look_at
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat
from mvhmr_logs.types import CameraModel, Detections, PersonDetection

WIDTH, HEIGHT, FOCAL = 1280, 720, 900.0
MOTION_PERIOD_S = 2.0  # make_motion_scene: the time from one pose to the other


def ring_cameras(
    n: int, radius: float = 3.5, height: float = 1.3, phase: float = 0.3
) -> dict[str, CameraModel]:
    K = np.array([[FOCAL, 0, WIDTH / 2 - 0.5], [0, FOCAL, HEIGHT / 2 - 0.5], [0, 0, 1.0]])
    cams = {}
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        R, t = look_at(np.array([radius * np.cos(a), radius * np.sin(a), height]), np.array([0.0, 0.0, 1.0]))
        name = f"cam{i}"
        cams[name] = CameraModel(name, WIDTH, HEIGHT, K, R_world_to_cam=R, t_world_to_cam=t)
    return cams


@dataclass
class Scene:
    """Frames of one synthetic capture: inputs for ``build_batch`` plus ground truth (world frame)."""

    frames: list  # [(cameras, detections, estimates)]
    gt_joints_world: np.ndarray  # [F, J+1, 3]
    gt_params_world: list[dict[str, np.ndarray]]
    cameras: dict[str, CameraModel]
    layout: str
    timestamps_ns: list[int] | None = None  # per frame (motion scenes), else None


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    return axis_angle_to_rotmat(torch.as_tensor(axis_angle, dtype=torch.float64)).numpy()


def _body(body: BodyModel, go, bp, sh, tr, layouts=()):
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)[None]  # noqa: E731
    with torch.no_grad():
        out = body(t(go), t(bp), t(sh), t(tr), rotation="rotmat", layouts=layouts, vertex_ids=())
    return out.joints[0].double().numpy(), {k: v[0].double().numpy() for k, v in out.keypoints.items()}


def make_scene(
    body: BodyModel, frames: int = 2, views: int = 4, seed: int = 0,
    orient_noise: float = 0.15, pose_noise: float = 0.15, shape_noise: float = 0.5, depth_noise: float = 0.12,
    px_noise: float = 2.0, layouts: tuple[str, ...] = ("coco17", "anatomical35"),
) -> Scene:
    """``frames`` independent poses seen by ``views`` ring cameras, with noisy per-view estimates and 2D."""
    rng = np.random.default_rng(seed)
    J, S = body.num_body_joints, body.shape_dim
    up = _rot(np.array([np.pi / 2, 0.0, 0.0]))  # body y-up → world z-up

    def truth() -> Iterator[tuple[np.ndarray, ...]]:  # drawn frame by frame, between the frames' noise
        for _ in range(frames):
            go_w = _rot(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])) @ up
            bp = np.stack([_rot(rng.normal(0, 0.25, 3)) for _ in range(J)])
            sh = rng.normal(0, 0.5, S)
            yield go_w, bp, sh, np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])

    noise = (orient_noise, pose_noise, shape_noise, depth_noise, px_noise)
    return _observed(body, truth(), ring_cameras(views), rng, noise, layouts)


def make_motion_scene(
    body: BodyModel, frames: int = 12, views: int = 4, seed: int = 0, fps: float = 30.0,
    orient_noise: float = 0.15, pose_noise: float = 0.15, shape_noise: float = 0.5, depth_noise: float = 0.12,
    px_noise: float = 2.0, layouts: tuple[str, ...] = ("coco17", "anatomical35"),
) -> Scene:
    """One person moving smoothly over ``frames`` frame sets (``fps``): turning at 0.8 rad/s, walking
    at 1 m/s and going from one pose to another over ``MOTION_PERIOD_S`` (ease in, ease out), the
    per-view estimates and 2D independently noisy in every frame (as single-view estimators are:
    their errors do not follow the motion)."""
    rng = np.random.default_rng(seed)
    J, S = body.num_body_joints, body.shape_dim
    up = _rot(np.array([np.pi / 2, 0.0, 0.0]))
    pose_a, pose_b = rng.normal(0, 0.25, (J, 3)), rng.normal(0, 0.25, (J, 3))
    sh = rng.normal(0, 0.5, S)
    yaw0 = rng.uniform(-np.pi, np.pi)
    truth = []
    for f in range(frames):
        t = f / fps
        blend = 0.5 - 0.5 * np.cos(np.pi * min(t / MOTION_PERIOD_S, 1.0))
        go_w = _rot(np.array([0.0, 0.0, yaw0 + 0.8 * t])) @ up
        bp = np.stack([_rot((1 - blend) * pose_a[j] + blend * pose_b[j]) for j in range(J)])
        truth.append((go_w, bp, sh, np.array([-0.3 + 1.0 * t, 0.1 * np.sin(2 * t), 1.0])))
    noise = (orient_noise, pose_noise, shape_noise, depth_noise, px_noise)
    scene = _observed(body, truth, ring_cameras(views), rng, noise, layouts)
    stamps = [round(f * 1e9 / fps) for f in range(frames)]
    return dataclasses.replace(scene, timestamps_ns=stamps)


def _observed(
    body: BodyModel,
    truth: Iterable[tuple[np.ndarray, ...]],
    cams: dict[str, CameraModel],
    rng: np.random.Generator,
    noise: tuple[float, float, float, float, float],
    layouts: tuple[str, ...],
) -> Scene:
    """The scene of the true (world orientation, body pose, shape, root position) of each frame."""
    orient_noise, pose_noise, shape_noise, depth_noise, px_noise = noise
    backbone = ExplicitParamsBackbone(body)
    J, S = body.num_body_joints, body.shape_dim
    layout = "+".join(layouts)
    out_frames, gt_joints, gt_params = [], [], []
    for f, (go_w, bp, sh, root_w) in enumerate(truth):
        joints0, _ = _body(body, go_w, bp, sh, np.zeros(3))
        tr_w = root_w - joints0[0]
        joints_w, kps_w = _body(body, go_w, bp, sh, tr_w, layouts)
        gt_joints.append(joints_w)
        gt_params.append({"global_orient": go_w, "body_pose": bp, "shape": sh, "transl": tr_w})
        per_camera, estimates = {}, []
        for name, cam in cams.items():
            R, t = cam.R_world_to_cam, cam.t_world_to_cam
            go_c = R @ go_w
            root_c0, _ = _body(body, go_c, bp, sh, np.zeros(3))
            tr_c = R @ joints_w[0] + t - root_c0[0]
            pts = np.concatenate([kps_w[name_l] for name_l in layouts]) @ R.T + t
            uv = pts[:, :2] / pts[:, 2:3] * FOCAL + np.array([WIDTH / 2 - 0.5, HEIGHT / 2 - 0.5])
            uv = uv + rng.normal(0, px_noise, uv.shape)
            conf = np.where(rng.uniform(size=len(uv)) < 0.1, 0.3, 0.97)
            bbox = np.array([*uv.min(0), *uv.max(0)])
            per_camera[name] = (PersonDetection(bbox, np.concatenate([uv, conf[:, None]], 1), layout),)
            # Noisy single-view estimate: rotation noise, per-joint noise, shape noise, depth error.
            go_n = _rot(rng.normal(0, orient_noise, 3)) @ go_c
            bp_n = np.stack([bp[j] @ _rot(rng.normal(0, pose_noise, 3)) for j in range(J)])
            sh_n = sh + rng.normal(0, shape_noise, S)
            tr_n = tr_c * (1 + rng.normal(0, depth_noise)) + rng.normal(0, 0.02, 3)
            params = {"global_orient": go_n, "body_pose": bp_n, "shape": sh_n, "transl": tr_n}
            estimates.append(backbone.view_estimate(name, 0, params, cam.K))
        out_frames.append((cams, Detections(f, per_camera), estimates))
    return Scene(out_frames, np.stack(gt_joints), gt_params, cams, layout)


def mpjpe_mm(pred: np.ndarray, gt: np.ndarray) -> float:
    """Root-aligned mean joint error, millimetres (``[F, J, 3]``)."""
    p = pred - pred[:, :1]
    g = gt - gt[:, :1]
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)


def pa_mpjpe_mm(pred: np.ndarray, gt: np.ndarray) -> float:
    """Procrustes-aligned (similarity) mean joint error, millimetres."""
    errs = []
    for p, g in zip(pred, gt, strict=True):
        pc, gc = p - p.mean(0), g - g.mean(0)
        U, s, Vt = np.linalg.svd(pc.T @ gc)
        d = np.sign(np.linalg.det(U @ Vt))
        D = np.diag([1, 1, d])
        R = U @ D @ Vt
        scale = (s * np.diag(D)).sum() / (pc**2).sum()
        errs.append(np.linalg.norm(scale * pc @ R - gc, axis=-1).mean())
    return float(np.mean(errs) * 1000)


def gt_joints_in_output_frame(scene: Scene, frame_of_reference: list[str], frames=slice(None)) -> np.ndarray:
    """Ground-truth joints ``[F, J+1, 3]`` expressed in each frame's output frame (world or a camera)."""
    gt = scene.gt_joints_world[frames]
    out = []
    for g, name in zip(gt, frame_of_reference, strict=True):
        if name == "world":
            out.append(g)
        else:
            cam = scene.cameras[name]
            out.append(g @ cam.R_world_to_cam.T + cam.t_world_to_cam)
    return np.stack(out)
