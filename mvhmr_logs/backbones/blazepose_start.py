"""Where the per-view BlazePose fit starts: the observations batched, and the initial body.

``observations`` stacks BlazePose detections and their cameras into ``ViewObservations`` (the 3D
landmarks turned onto the ray through the person, ``ray_rotation``); ``initial_orientation``,
``initial_limb_pose`` and ``initial_root_position`` are steps 1 to 3 of the fit described in
``backbones.blazepose_fit``. Camera frames are OpenCV's, metres and pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.geometry.projection import undistort_pixels
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat, geodesic_angle, sixd_to_rotmat
from mvhmr_logs.types import CameraModel, PersonDetection

NUM_LANDMARKS = 33
L_SHOULDER, R_SHOULDER, L_HIP, R_HIP = 11, 12, 23, 24
TORSO = (L_SHOULDER, R_SHOULDER, L_HIP, R_HIP)
# Limb bones whose rotation sets the direction of one landmark segment, as
# (Anny bone, SMPL joint, from landmark, to landmark, parent row or -1); the
# parent row is the nearest posed ancestor among these rows (earlier rows).
LIMB_SEGMENTS: tuple[tuple[str, str, int, int, int], ...] = (
    ("upperarm01.L", "left_shoulder", 11, 13, -1),
    ("lowerarm01.L", "left_elbow", 13, 15, 0),
    ("upperarm01.R", "right_shoulder", 12, 14, -1),
    ("lowerarm01.R", "right_elbow", 14, 16, 2),
    ("upperleg01.L", "left_hip", 23, 25, -1),
    ("lowerleg01.L", "left_knee", 25, 27, 4),
    ("foot.L", "left_ankle", 29, 31, 5),
    ("upperleg01.R", "right_hip", 24, 26, -1),
    ("lowerleg01.R", "right_knee", 26, 28, 7),
    ("foot.R", "right_ankle", 30, 32, 8),
)
# Hinges: row of the proximal bone → (row of the distal bone, +1 when the joint
# flexes towards the body's front (elbows), -1 towards its back (knees)).
HINGES: dict[int, tuple[int, float]] = {0: (1, 1.0), 2: (3, 1.0), 4: (5, -1.0), 7: (8, -1.0)}
MIN_BEND_SIN = 0.2  # a limb straighter than ~12 degrees gives no bend plane


@dataclass
class ViewObservations:
    """BlazePose observations of ``B`` views, batched, on one device.

    ``keypoints_px`` ``[B, 33, 2]`` pixels of the distorted image, ``confidence``
    ``[B, 33]`` in [0, 1] (0 for missing), ``landmarks3d_m`` ``[B, 33, 3]``
    hip-centred metres in the camera frame, ``landmarks_confidence`` ``[B, 33]``
    (all 0 where a view has no 3D landmarks), ``K`` ``[B, 3, 3]``, ``D`` ``[B, n]``
    distortion coefficients of ``distortion_model`` (one model for the batch).
    """

    keypoints_px: torch.Tensor
    confidence: torch.Tensor
    landmarks3d_m: torch.Tensor
    landmarks_confidence: torch.Tensor
    K: torch.Tensor
    D: torch.Tensor | None = None
    distortion_model: str = "none"


def _torso_basis(
    left_hip: torch.Tensor, right_hip: torch.Tensor, shoulders_mid: torch.Tensor, hips_mid: torch.Tensor
) -> torch.Tensor:
    """Orthonormal [left, up, forward] columns ``[..., 3, 3]`` of a torso."""
    return sixd_to_rotmat(torch.cat([left_hip - right_hip, shoulders_mid - hips_mid], dim=-1))


def initial_orientation(rest_kp: torch.Tensor, obs: ViewObservations) -> torch.Tensor:
    """Body→camera rotation ``[B, 3, 3]`` from the rest-pose keypoints ``[B, 33, 3]``.

    With 3D landmarks: weighted Procrustes of the torso keypoints. Without: an
    upright body (image up) facing towards or away from the camera, whichever
    the 2D hips' left/right order says.
    """
    idx = list(TORSO)
    w = obs.landmarks_confidence[:, idx]
    src = rest_kp[:, idx]
    dst = obs.landmarks3d_m[:, idx]
    has_3d = (w > 0).sum(-1) >= 3
    w_safe = torch.where(has_3d[:, None], w, torch.ones_like(w))
    R_3d = similarity_procrustes(src, dst, w_safe, scaling=False).R

    rest_basis = _torso_basis(
        rest_kp[:, L_HIP],
        rest_kp[:, R_HIP],
        0.5 * (rest_kp[:, L_SHOULDER] + rest_kp[:, R_SHOULDER]),
        0.5 * (rest_kp[:, L_HIP] + rest_kp[:, R_HIP]),
    )
    # Facing the camera, the person's left hip is on the image's right.
    facing = (obs.keypoints_px[:, L_HIP, 0] >= obs.keypoints_px[:, R_HIP, 0]).to(rest_kp.dtype) * 2 - 1
    cam_basis = torch.zeros_like(rest_basis)
    cam_basis[:, 0, 0] = facing  # left → ±x
    cam_basis[:, 1, 1] = -1.0  # up → -y (image up)
    cam_basis[:, 2, 2] = -facing  # forward → ∓z
    R_2d = cam_basis @ rest_basis.transpose(-1, -2)
    return torch.where(has_3d[:, None, None], R_3d, R_2d)


def _minimal_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` shortest-arc rotation turning direction ``a`` onto ``b`` (``[..., 3]``)."""
    a = torch.nn.functional.normalize(a, dim=-1)
    b = torch.nn.functional.normalize(b, dim=-1)
    axis = torch.linalg.cross(a, b)
    sin = axis.norm(dim=-1, keepdim=True)
    angle = torch.atan2(sin, (a * b).sum(-1, keepdim=True))
    return axis_angle_to_rotmat(axis * (angle / sin.clamp_min(1e-12)))


def _frame(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Orthonormal columns [u, v ⟂ u, u × v] ``[..., 3, 3]``."""
    return sixd_to_rotmat(torch.cat([u, v], dim=-1))


def initial_limb_pose(
    body_model: BodyModel, rest_kp: torch.Tensor, R0: torch.Tensor, obs: ViewObservations
) -> torch.Tensor:
    """``[B, J, 3, 3]`` body pose with each limb segment pointing along the 3D landmarks.

    Every bone of ``LIMB_SEGMENTS`` the model has is turned, in its posed
    parent's frame (body pose rotations compose as ``W_child = W_parent @ D_child``
    about canonical axes), so that its rest segment lies along the observed one.
    An upper arm or thigh whose limb is bent also turns about its own axis so
    that the bend lies in the plane the elbow or knee flexes in at rest (the
    body's front or back), leaving a plain hinge for the forearm or shank;
    other bones take the shortest arc. Joints not listed, and segments
    without both 3D landmarks, stay at rest.
    """
    B, J = rest_kp.shape[0], body_model.num_body_joints
    eye = torch.eye(3, dtype=rest_kp.dtype, device=rest_kp.device).expand(B, 3, 3)
    pose = eye.clone().unsqueeze(1).repeat(1, J, 1, 1)
    names = list(body_model.body_pose_joint_names)
    rest_basis = _torso_basis(
        rest_kp[:, L_HIP],
        rest_kp[:, R_HIP],
        0.5 * (rest_kp[:, L_SHOULDER] + rest_kp[:, R_SHOULDER]),
        0.5 * (rest_kp[:, L_HIP] + rest_kp[:, R_HIP]),
    )
    forward = rest_basis[..., 2]  # [B, 3], canonical frame
    lm_body = obs.landmarks3d_m @ R0  # R0^T x: camera frame → body frame
    seen = obs.landmarks_confidence > 0

    def observed_dir(row: int) -> torch.Tensor:
        _, _, a, b, _ = LIMB_SEGMENTS[row]
        return torch.nn.functional.normalize(lm_body[:, b] - lm_body[:, a], dim=-1)

    def rest_dir(row: int) -> torch.Tensor:
        _, _, a, b, _ = LIMB_SEGMENTS[row]
        return torch.nn.functional.normalize(rest_kp[:, b] - rest_kp[:, a], dim=-1)

    world: list[torch.Tensor] = []  # posed rotation of each row's bone, body frame
    for row, (anny_name, smpl_name, a, b, parent) in enumerate(LIMB_SEGMENTS):
        W_parent = world[parent] if parent >= 0 else eye
        name = anny_name if anny_name in names else smpl_name if smpl_name in names else None
        if name is None:
            world.append(W_parent)
            continue
        observed = (observed_dir(row)[:, None] @ W_parent)[:, 0]  # W_parent^T d, the parent's frame
        D = _minimal_rotation(rest_dir(row), observed)
        ok = seen[:, a] & seen[:, b]
        if row in HINGES:
            child, sign = HINGES[row]
            c_a, c_b = LIMB_SEGMENTS[child][2:4]
            lower = (observed_dir(child)[:, None] @ W_parent)[:, 0]
            bend = lower - (lower * observed).sum(-1, keepdim=True) * observed
            bent = (bend.norm(dim=-1) > MIN_BEND_SIN) & seen[:, c_a] & seen[:, c_b]
            # rest: the distal segment would swing towards sign * forward, orthogonal to the segment
            D_hinge = _frame(observed, bend) @ _frame(rest_dir(row), sign * forward).transpose(-1, -2)
            # a bend needing more than a quarter turn of twist is rather a
            # hyperextension (or noise): keep the shortest arc then
            plausible = geodesic_angle(D_hinge, D) < 0.5 * math.pi
            D = torch.where((bent & plausible)[:, None, None], D_hinge, D)
        D = torch.where(ok[:, None, None], D, eye)
        pose[:, names.index(name)] = D
        world.append(W_parent @ D)
    return pose


def initial_root_position(
    points_m: torch.Tensor, weights: torch.Tensor, obs: ViewObservations, min_body_size_px: float
) -> torch.Tensor:
    """Camera-frame position ``[B, 3]`` of the points' origin that reprojects them best.

    ``points_m`` ``[B, N, 3]`` are camera-frame offsets from the origin sought;
    each 2D observation gives two equations linear in it (undistorted pixels).
    Falls back to the depth implied by the torso's 2D size where the system is
    degenerate.
    """
    uv = undistorted(obs)
    fx, fy = obs.K[:, 0, 0, None], obs.K[:, 1, 1, None]
    cx, cy = obs.K[:, 0, 2, None], obs.K[:, 1, 2, None]
    X, Y, Z = points_m.unbind(-1)
    du, dv = cx - uv[..., 0], cy - uv[..., 1]
    zeros = torch.zeros_like(du)
    # fx (X + tx) + (cx - u)(Z + tz) = 0 ; fy (Y + ty) + (cy - v)(Z + tz) = 0
    A = torch.cat(
        [torch.stack([fx.expand_as(du), zeros, du], -1), torch.stack([zeros, fy.expand_as(dv), dv], -1)], 1
    )
    b = -torch.cat([fx * X + du * Z, fy * Y + dv * Z], 1)
    w = torch.cat([weights, weights], 1)
    AtA = (A * w[..., None]).transpose(1, 2) @ A + 1e-9 * torch.eye(3, dtype=A.dtype, device=A.device)
    Atb = ((A * w[..., None]).transpose(1, 2) @ b[..., None])[..., 0]
    t = torch.linalg.solve(AtA, Atb)

    # Depth from 2D vs 3D size of the confident points, root from the 2D centroid.
    wsum = weights.sum(-1).clamp_min(1e-9)
    c2d = (uv * weights[..., None]).sum(1) / wsum[:, None]
    c3d = (points_m * weights[..., None]).sum(1) / wsum[:, None]
    s2d = ((((uv - c2d[:, None]) ** 2).sum(-1) * weights).sum(-1) / wsum).sqrt()
    s3d = ((((points_m[..., :2] - c3d[:, None, :2]) ** 2).sum(-1) * weights).sum(-1) / wsum).sqrt()
    depth = (0.5 * (fx + fy)[:, 0] * s3d / s2d.clamp_min(min_body_size_px)).clamp(0.5, 50.0)
    ray = torch.stack(
        [(c2d[:, 0] - cx[:, 0]) / fx[:, 0], (c2d[:, 1] - cy[:, 0]) / fy[:, 0], torch.ones_like(depth)], -1
    )
    t_size = ray * depth[:, None] - c3d * torch.tensor([0.0, 0.0, 1.0], dtype=ray.dtype, device=ray.device)
    ok = (weights > 0).sum(-1) >= 3
    ok = ok & torch.isfinite(t).all(-1) & (t[:, 2] > 0.3) & (t[:, 2] < 100.0)
    return torch.where(ok[:, None], t, t_size)


def undistorted(obs: ViewObservations) -> torch.Tensor:
    """``[B, 33, 2]`` the 2D landmarks in undistorted pixels."""
    return undistort_pixels(obs.keypoints_px, obs.K, obs.D, obs.distortion_model)


def observations(
    persons: Sequence[PersonDetection],
    cameras: Sequence[CameraModel],
    device: torch.device | str = "cpu",
    align_to_ray: bool = True,
    min_confidence: float = 0.5,
) -> ViewObservations:
    """Stack detections and their cameras (one distortion model) into ``ViewObservations``.

    With ``align_to_ray`` the world landmarks are rotated from the detector's
    crop-aligned frame into the camera frame (see ``ray_rotation``).
    """
    kp = np.stack([np.asarray(p.keypoints, np.float64) for p in persons])
    lm = np.zeros((len(persons), NUM_LANDMARKS, 3))
    lm_conf = np.zeros((len(persons), NUM_LANDMARKS))
    for i, p in enumerate(persons):
        if p.world_landmarks_m is not None:
            lm[i] = np.asarray(p.world_landmarks_m, np.float64)
            lm_conf[i] = np.where(np.isfinite(lm[i]).all(-1), 1.0, 0.0)
    lm = np.nan_to_num(lm)
    conf = np.nan_to_num(kp[..., 2]).clip(0.0, 1.0)
    xy = np.where(np.isfinite(kp[..., :2]), kp[..., :2], 0.0)
    conf = np.where(np.isfinite(kp[..., :2]).all(-1), conf, 0.0)
    model = cameras[0].distortion_model
    has_d = model != "none" and all(c.D is not None and len(c.D) for c in cameras)
    n = max((len(c.D) for c in cameras), default=0) if has_d else 0

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=device)

    D = (
        t(np.stack([np.pad(np.asarray(c.D, np.float64), (0, n - len(c.D))) for c in cameras]))
        if has_d
        else None
    )
    obs = ViewObservations(
        keypoints_px=t(xy),
        confidence=t(conf),
        landmarks3d_m=t(lm),
        landmarks_confidence=t(lm_conf),
        K=t(np.stack([np.asarray(c.K, np.float64) for c in cameras])),
        D=D,
        distortion_model=model if has_d else "none",
    )
    if align_to_ray:
        R = ray_rotation(obs, min_confidence)
        obs.landmarks3d_m = obs.landmarks3d_m @ R.transpose(-1, -2)
    return obs


def ray_rotation(obs: ViewObservations, min_confidence: float = 0.5) -> torch.Tensor:
    """``[B, 3, 3]`` rotation taking the optical axis (+z) onto the ray through the person.

    The ray goes through the undistorted 2D hip centre (the landmarks' origin),
    or the centroid of the confident 2D landmarks when a hip is not confident;
    identity for views without confident landmarks.
    """
    uv = undistorted(obs)
    valid = (obs.confidence >= min_confidence).to(uv.dtype)
    centroid = (uv * valid[..., None]).sum(1) / valid.sum(1).clamp_min(1.0)[:, None]
    hips_ok = valid[:, [L_HIP, R_HIP]].prod(-1) > 0
    hip_mid = 0.5 * (uv[:, L_HIP] + uv[:, R_HIP])
    c = torch.where(hips_ok[:, None], hip_mid, centroid)
    K = obs.K
    y = (c[:, 1] - K[:, 1, 2]) / K[:, 1, 1]
    x = (c[:, 0] - K[:, 0, 2] - K[:, 0, 1] * y) / K[:, 0, 0]
    ray = torch.nn.functional.normalize(torch.stack([x, y, torch.ones_like(x)], -1), dim=-1)
    z = torch.zeros_like(ray)
    z[:, 2] = 1.0
    axis = torch.linalg.cross(z, ray)
    sin = axis.norm(dim=-1, keepdim=True)
    angle = torch.atan2(sin, ray[:, 2:3])
    R = axis_angle_to_rotmat(axis * (angle / sin.clamp_min(1e-12)))
    any_valid = valid.sum(1) > 0
    return torch.where(any_valid[:, None, None], R, torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R))
