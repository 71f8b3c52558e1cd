"""The embedded default backbone: a per-view fit of the body model to BlazePose.

Per view and person, the body model is fitted to BlazePose's two outputs,
the 33 2D landmarks (pixels of the distorted image, projected through the
camera's ``K`` and distortion) and its 33 metric 3D "world" landmarks (the
monocular 3D prior: hip-centred, axes aligned with the camera's), giving the
camera-frame global orientation, body pose, shape and translation. The result
is an explicit-parameters state (``ExplicitParamsBackbone``), so TTA optimises
the body parameters; the 3D landmarks travel along in ``landmarks3d_m``.

The fit, all views of all frames in one batched optimisation (every view is an
independent problem, so a batch gives the same answer as views one by one):

1. initial global orientation: weighted Procrustes (rotation only) of the
   model's rest-pose torso keypoints (hips, shoulders) onto the 3D landmarks;
2. initial limbs: upper arms, forearms, thighs, shanks and feet turned along
   the 3D landmark segments (elbows and knees as hinges where bent);
3. initial translation: the hip centre's camera-frame position that best
   reprojects the 3D landmarks onto the 2D ones (linear least squares; the
   depth follows from the 2D size of the body against its 3D size);
4. Adam on (6D orientation, 6D joint rotations, shape, translation) minimising
   robust (Cauchy) 2D reprojection and root-relative 3D landmark residuals,
   weighted by BlazePose's visibility, plus a pose regulariser pulling joint
   rotations to the rest pose and a shape regulariser pulling to the mean.
   Only the shape values one view can tell (``monocular_shape_dim``: Anny's
   phenotypes) move; a subject's proportions (Anny's local changes) stay at 0.
   The robust scales start wide and narrow over the first half (so limbs
   that start far off are not ignored). Only the keypoint support vertices
   are evaluated.

Without world landmarks (a 2D-only detector) the fit starts upright, facing
towards or away from the camera as the 2D hips say, and uses the 2D term only.
BlazePose's world landmarks look along the ray through the person (it sees a
crop centred on them), so they are turned onto that ray first: on the shared
recording this brings them closer to the four-view triangulation in every
view (tools/eval_blazepose_fit.py reports the angles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.backbones.spec import BackboneSpec
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.geometry.projection import project_points, undistort_pixels
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat, geodesic_angle, rotmat_to_sixd, sixd_to_rotmat
from mvhmr_logs.types import CameraModel, Detections, FrameSet, PersonDetection, ViewEstimate

LAYOUT = "blazepose33"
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


@dataclass(frozen=True)
class FitSettings:
    """Weights and schedule of the per-view fit (residual scales in their units)."""

    steps: int = 60
    lr_rotation: float = 0.05
    lr_shape: float = 0.05
    lr_transl_m: float = 0.01
    lr_final_fraction: float = 1.0  # cosine decay of every learning rate to this fraction
    min_confidence: float = 0.5  # 2D landmarks below this visibility get no weight
    weight_2d: float = 1.0
    weight_3d: float = 0.3
    # share of the 3D term compared after the best rotation (so only the
    # articulated shape of the prior binds, the orientation comes from 2D)
    rotation_free_3d: float = 0.0
    sigma_2d: float = 0.03  # robust scale of 2D residuals, fraction of the 2D body size
    sigma_3d_m: float = 0.05  # robust scale of 3D residuals, metres
    robust_anneal: float = 4.0  # the robust scales start this many times wider (1 = fixed)
    weight_pose: float = 0.5  # per joint, on the squared 6D distance to the rest rotation
    weight_shape: float = 0.05  # on the squared shape coefficients
    min_body_size_px: float = 20.0
    min_keypoints: int = 4  # confident 2D landmarks a person needs to be fitted at all
    # BlazePose predicts from a crop centred on the person, so its 3D frame looks
    # along the ray through the person, not the optical axis; rotate it onto that ray.
    align_landmarks_to_ray: bool = True
    init_limbs: bool = True  # start the limbs along the 3D landmarks (else at the rest pose)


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


@dataclass
class FitResult:
    """Fitted parameters, camera frame: ``global_orient`` ``[B, 3, 3]``, ``body_pose``
    ``[B, J, 3, 3]``, ``shape`` ``[B, S]``, ``transl`` ``[B, 3]`` metres; ``loss`` ``[B]``."""

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    shape: torch.Tensor
    transl: torch.Tensor
    loss: torch.Tensor


def _cauchy(r2: torch.Tensor, sigma: torch.Tensor | float) -> torch.Tensor:
    """Robust cost of squared residuals ``r2``: quadratic below ``sigma``, logarithmic above."""
    s2 = sigma * sigma
    return s2 * torch.log1p(r2 / s2)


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
    points_m: torch.Tensor, weights: torch.Tensor, obs: ViewObservations, settings: FitSettings
) -> torch.Tensor:
    """Camera-frame position ``[B, 3]`` of the points' origin that reprojects them best.

    ``points_m`` ``[B, N, 3]`` are camera-frame offsets from the origin sought;
    each 2D observation gives two equations linear in it (undistorted pixels).
    Falls back to the depth implied by the torso's 2D size where the system is
    degenerate.
    """
    uv = _undistorted(obs)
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
    depth = (0.5 * (fx + fy)[:, 0] * s3d / s2d.clamp_min(settings.min_body_size_px)).clamp(0.5, 50.0)
    ray = torch.stack(
        [(c2d[:, 0] - cx[:, 0]) / fx[:, 0], (c2d[:, 1] - cy[:, 0]) / fy[:, 0], torch.ones_like(depth)], -1
    )
    t_size = ray * depth[:, None] - c3d * torch.tensor([0.0, 0.0, 1.0], dtype=ray.dtype, device=ray.device)
    ok = (weights > 0).sum(-1) >= 3
    ok = ok & torch.isfinite(t).all(-1) & (t[:, 2] > 0.3) & (t[:, 2] < 100.0)
    return torch.where(ok[:, None], t, t_size)


def _undistorted(obs: ViewObservations) -> torch.Tensor:
    return undistort_pixels(obs.keypoints_px, obs.K, obs.D, obs.distortion_model)


def _body_size_px(obs: ViewObservations, settings: FitSettings) -> torch.Tensor:
    """``[B]`` extent of the confident 2D landmarks (the 2D residuals' scale)."""
    valid = obs.confidence >= settings.min_confidence
    big = torch.finfo(obs.keypoints_px.dtype).max
    lo = torch.where(valid[..., None], obs.keypoints_px, torch.full_like(obs.keypoints_px, big)).amin(1)
    hi = torch.where(valid[..., None], obs.keypoints_px, torch.full_like(obs.keypoints_px, -big)).amax(1)
    extent = (hi - lo).amax(-1)
    extent = torch.where(valid.sum(-1) >= 2, extent, torch.zeros_like(extent))
    return extent.clamp_min(settings.min_body_size_px)


def fit_views(body_model: BodyModel, obs: ViewObservations, settings: FitSettings | None = None) -> FitResult:
    """Fit the body model to ``B`` views' BlazePose observations (see module docstring)."""
    settings = settings or FitSettings()
    B = obs.K.shape[0]
    dev, dt = obs.K.device, obs.K.dtype
    J = body_model.num_body_joints
    eye = torch.eye(3, dtype=dt, device=dev)

    w2d = torch.where(
        obs.confidence >= settings.min_confidence, obs.confidence, torch.zeros_like(obs.confidence)
    )
    w3d = obs.landmarks_confidence
    hip_w = w3d[:, [L_HIP, R_HIP]].sum(-1)

    with torch.no_grad():
        z = body_model.zero_params(B, device=dev)
        rest = body_model(
            z["global_orient"], z["body_pose"], z["shape"], z["transl"], layouts=[LAYOUT], vertex_ids=()
        ).keypoints[LAYOUT]
        R0 = initial_orientation(rest, obs)
        posed = body_model(
            R0, z["body_pose"], z["shape"], z["transl"], layouts=[LAYOUT], vertex_ids=()
        ).keypoints[LAYOUT]
        hip_model = 0.5 * (posed[:, L_HIP] + posed[:, R_HIP])
        has_3d = (hip_w > 0) & ((w3d > 0).sum(-1) >= 3)
        offsets = torch.where(has_3d[:, None, None], obs.landmarks3d_m, posed - hip_model[:, None])
        root0 = initial_root_position(offsets, w2d, obs, settings)
        transl0 = root0 - hip_model

    go = rotmat_to_sixd(R0).clone().requires_grad_(True)
    rest6d = rotmat_to_sixd(eye).expand(B, J, 6)
    if settings.init_limbs:
        bp = rotmat_to_sixd(initial_limb_pose(body_model, rest, R0, obs)).requires_grad_(True)
    else:
        bp = rest6d.clone().requires_grad_(True)
    # one view fits the leading shape values only; the rest (a subject's proportions) stay at zero
    m = body_model.monocular_shape_dim
    shape_fit = z["shape"][:, :m].clone().requires_grad_(True)
    shape_held = z["shape"][:, m:]
    transl = transl0.clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [
            {"params": [go, bp], "lr": settings.lr_rotation},
            {"params": [shape_fit], "lr": settings.lr_shape},
            {"params": [transl], "lr": settings.lr_transl_m},
        ]
    )
    steps = max(settings.steps, 1)
    frac = settings.lr_final_fraction
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: frac + (1 - frac) * 0.5 * (1 + math.cos(math.pi * min(i, steps) / steps))
    )
    sigma_px = settings.sigma_2d * _body_size_px(obs, settings)  # [B]

    def loss_per_view(step: int) -> torch.Tensor:
        # Coarse to fine: the robust scales start wide so far-off limbs still
        # pull (a saturated Cauchy has no gradient), and narrow to their
        # settings over the first half of the steps. Normalised by the final
        # scale, so the quadratic core keeps its weight against the priors.
        wide = 1.0 + (settings.robust_anneal - 1.0) * max(0.0, 1.0 - step / (0.5 * steps))
        shape = torch.cat([shape_fit, shape_held], dim=-1)
        kp = body_model(
            sixd_to_rotmat(go), sixd_to_rotmat(bp), shape, transl, layouts=[LAYOUT], vertex_ids=()
        ).keypoints[LAYOUT]
        uv = project_points(kp, obs.K, obs.D, obs.distortion_model)
        r2 = ((uv - obs.keypoints_px) ** 2).sum(-1)
        l2d = (w2d * _cauchy(r2, wide * sigma_px[:, None])).sum(-1) / sigma_px**2
        rel = kp - 0.5 * (kp[:, L_HIP] + kp[:, R_HIP])[:, None]
        r3 = ((rel - obs.landmarks3d_m) ** 2).sum(-1)
        l3d = (w3d * _cauchy(r3, wide * settings.sigma_3d_m)).sum(-1) / settings.sigma_3d_m**2
        if settings.rotation_free_3d > 0:
            R = similarity_procrustes(rel, obs.landmarks3d_m, w3d + 1e-6, scaling=False).R
            r3f = ((rel @ R.transpose(-1, -2) - obs.landmarks3d_m) ** 2).sum(-1)
            l3f = (w3d * _cauchy(r3f, wide * settings.sigma_3d_m)).sum(-1) / settings.sigma_3d_m**2
            l3d = (1 - settings.rotation_free_3d) * l3d + settings.rotation_free_3d * l3f
        lpose = ((bp - rest6d) ** 2).sum((-1, -2))
        lshape = (shape**2).sum(-1)
        return (
            settings.weight_2d * l2d
            + settings.weight_3d * l3d
            + settings.weight_pose * lpose
            + settings.weight_shape * lshape
        )

    for step in range(settings.steps):
        opt.zero_grad(set_to_none=True)
        # Views are independent problems: the sum's gradient w.r.t. one view's
        # variables is that view's own gradient, and Adam is element-wise.
        loss_per_view(step).sum().backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        final = loss_per_view(settings.steps)
    return FitResult(
        global_orient=sixd_to_rotmat(go.detach()),
        body_pose=sixd_to_rotmat(bp.detach()),
        shape=torch.cat([shape_fit.detach(), shape_held], dim=-1),
        transl=transl.detach(),
        loss=final,
    )


class BlazePoseFitBackbone(ExplicitParamsBackbone):
    """``blazepose-fit``: the body model fitted per view to BlazePose's 2D and 3D landmarks.

    Needs detections in layout ``blazepose33``; ``world_landmarks_m`` are used
    when present (2D-only fit otherwise). Cameras need intrinsics.
    """

    name = "blazepose-fit"
    components = ("params",)

    def __init__(
        self,
        body_model: BodyModel,
        component: str | None = None,
        device: str = "cpu",
        settings: FitSettings | None = None,
    ) -> None:
        super().__init__(body_model, component)
        if LAYOUT not in body_model.layouts():
            raise InputError(f"body model {body_model.name!r} has no {LAYOUT} keypoint regressor")
        self.device = torch.device(device)
        self.settings = settings or FitSettings()
        self.last_fit: FitResult | None = None

    def estimate(self, frameset: FrameSet, detections: Detections) -> list[ViewEstimate]:
        return self.estimate_batch([frameset], [detections])[0]

    def estimate_batch(
        self, framesets: list[FrameSet], detections: list[Detections]
    ) -> list[list[ViewEstimate]]:
        """All views and persons of all frame sets fitted in one batched optimisation.

        A person with fewer than ``settings.min_keypoints`` confident 2D
        landmarks gets no estimate (its view drops out of that frame set).
        """
        items: list[tuple[int, str, int, PersonDetection, CameraModel]] = []
        for i, (fs, det) in enumerate(zip(framesets, detections, strict=True)):
            for camera, persons in det.per_camera.items():
                cam = fs.cameras.get(camera)
                for person_id, person in enumerate(persons):
                    _check_view(fs.frame_index, camera, person, cam)
                    conf = np.nan_to_num(np.asarray(person.keypoints, np.float64)[:, 2])
                    if int((conf >= self.settings.min_confidence).sum()) < self.settings.min_keypoints:
                        continue  # too little of the body seen to place it
                    items.append((i, camera, person_id, person, cam))
        out: list[list[ViewEstimate]] = [[] for _ in framesets]
        if not items:
            return out
        fitted: dict[int, tuple[dict[str, np.ndarray], np.ndarray | None]] = {}
        self.last_fit = None
        for model in sorted({cam.distortion_model for *_, cam in items}):
            group = [k for k, it in enumerate(items) if it[4].distortion_model == model]
            obs = observations(
                [items[k][3] for k in group],
                [items[k][4] for k in group],
                self.device,
                self.settings.align_landmarks_to_ray,
                self.settings.min_confidence,
            )
            result = fit_views(self.body_model, obs, self.settings)
            self.last_fit = result
            lm = obs.landmarks3d_m.double().cpu().numpy()
            for j, k in enumerate(group):
                has_lm = items[k][3].world_landmarks_m is not None
                fitted[k] = (_params_at(result, j), lm[j] if has_lm else None)
        for k, (i, camera, person_id, _, cam) in enumerate(items):
            params, lm_cam = fitted[k]
            out[i].append(
                self.view_estimate(
                    camera, person_id, params, cam.K, lm_cam, LAYOUT if lm_cam is not None else ""
                )
            )
        return out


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
    uv = _undistorted(obs)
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


def build(spec: BackboneSpec) -> BlazePoseFitBackbone:
    """The per-view fit of ``spec.body_model`` to BlazePose's landmarks (no files)."""
    if spec.body_model is None:
        raise ConfigError("blazepose-fit needs a body model")
    return BlazePoseFitBackbone(spec.body_model, component=spec.component, device=str(spec.device))


def _check_view(frame_index: int, camera: str, person: PersonDetection, cam: CameraModel | None) -> None:
    where = f"frame {frame_index} camera {camera!r}"
    if cam is None or not cam.has_intrinsics:
        raise InputError(f"{where}: blazepose-fit needs the camera's intrinsics")
    if person.layout != LAYOUT or np.shape(person.keypoints) != (NUM_LANDMARKS, 3):
        raise InputError(
            f"{where}: blazepose-fit needs {LAYOUT} keypoints (33, 3), got layout "
            f"{person.layout!r} shape {np.shape(person.keypoints)}"
        )
    if person.world_landmarks_m is not None and np.shape(person.world_landmarks_m) != (NUM_LANDMARKS, 3):
        raise InputError(
            f"{where}: world landmarks must be (33, 3), got {np.shape(person.world_landmarks_m)}"
        )


def _params_at(result: FitResult, j: int) -> dict[str, np.ndarray]:
    return {
        k: getattr(result, k)[j].cpu().numpy().astype(np.float64)
        for k in ("global_orient", "body_pose", "shape", "transl")
    }
