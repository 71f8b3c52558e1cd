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
from dataclasses import dataclass

import numpy as np
import torch

from mvhmr_logs.backbones.blazepose_start import (
    L_HIP,
    NUM_LANDMARKS,
    R_HIP,
    ViewObservations,
    initial_limb_pose,
    initial_orientation,
    initial_root_position,
    observations,
)
from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.backbones.spec import BackboneSpec
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.geometry.procrustes import similarity_procrustes
from mvhmr_logs.geometry.projection import project_points
from mvhmr_logs.geometry.rotations import rotmat_to_sixd, sixd_to_rotmat
from mvhmr_logs.types import CameraModel, Detections, FrameSet, PersonDetection, ViewEstimate

LAYOUT = "blazepose33"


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
















def _body_size_px(obs: ViewObservations, settings: FitSettings) -> torch.Tensor:
    """``[B]`` extent of the confident 2D landmarks (the 2D residuals' scale)."""
    valid = obs.confidence >= settings.min_confidence
    big = torch.finfo(obs.keypoints_px.dtype).max
    lo = torch.where(valid[..., None], obs.keypoints_px, torch.full_like(obs.keypoints_px, big)).amin(1)
    hi = torch.where(valid[..., None], obs.keypoints_px, torch.full_like(obs.keypoints_px, -big)).amax(1)
    extent = (hi - lo).amax(-1)
    extent = torch.where(valid.sum(-1) >= 2, extent, torch.zeros_like(extent))
    return extent.clamp_min(settings.min_body_size_px)


def _starting_point(
    body_model: BodyModel, obs: ViewObservations, w2d: torch.Tensor, settings: FitSettings
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
    """Steps 1 and 3 of the fit: ``(zero params, rest keypoints [B, 33, 3], R0 [B, 3, 3],
    transl0 [B, 3] metres)``, camera frame."""
    B = obs.K.shape[0]
    w3d = obs.landmarks_confidence
    hip_w = w3d[:, [L_HIP, R_HIP]].sum(-1)
    with torch.no_grad():
        z = body_model.zero_params(B, device=obs.K.device)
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
        root0 = initial_root_position(offsets, w2d, obs, settings.min_body_size_px)
        transl0 = root0 - hip_model
    return z, rest, R0, transl0


@dataclass
class _Objective:
    """The fit's per-view loss ``[B]``, with what stays fixed over its steps."""

    body_model: BodyModel
    obs: ViewObservations
    settings: FitSettings
    w2d: torch.Tensor  # [B, 33] 2D weights (confidence, 0 below the threshold)
    sigma_px: torch.Tensor  # [B] robust 2D scale
    rest6d: torch.Tensor  # [B, J, 6] the rest pose

    def __call__(
        self, go: torch.Tensor, bp: torch.Tensor, shape: torch.Tensor, transl: torch.Tensor, wide: float
    ) -> torch.Tensor:
        settings, obs, w3d = self.settings, self.obs, self.obs.landmarks_confidence
        kp = self.body_model(
            sixd_to_rotmat(go), sixd_to_rotmat(bp), shape, transl, layouts=[LAYOUT], vertex_ids=()
        ).keypoints[LAYOUT]
        uv = project_points(kp, obs.K, obs.D, obs.distortion_model)
        r2 = ((uv - obs.keypoints_px) ** 2).sum(-1)
        l2d = (self.w2d * _cauchy(r2, wide * self.sigma_px[:, None])).sum(-1) / self.sigma_px**2
        rel = kp - 0.5 * (kp[:, L_HIP] + kp[:, R_HIP])[:, None]
        r3 = ((rel - obs.landmarks3d_m) ** 2).sum(-1)
        l3d = (w3d * _cauchy(r3, wide * settings.sigma_3d_m)).sum(-1) / settings.sigma_3d_m**2
        if settings.rotation_free_3d > 0:
            R = similarity_procrustes(rel, obs.landmarks3d_m, w3d + 1e-6, scaling=False).R
            r3f = ((rel @ R.transpose(-1, -2) - obs.landmarks3d_m) ** 2).sum(-1)
            l3f = (w3d * _cauchy(r3f, wide * settings.sigma_3d_m)).sum(-1) / settings.sigma_3d_m**2
            l3d = (1 - settings.rotation_free_3d) * l3d + settings.rotation_free_3d * l3f
        lpose = ((bp - self.rest6d) ** 2).sum((-1, -2))
        lshape = (shape**2).sum(-1)
        return (
            settings.weight_2d * l2d
            + settings.weight_3d * l3d
            + settings.weight_pose * lpose
            + settings.weight_shape * lshape
        )


def fit_views(body_model: BodyModel, obs: ViewObservations, settings: FitSettings | None = None) -> FitResult:
    """Fit the body model to ``B`` views' BlazePose observations (see module docstring)."""
    settings = settings or FitSettings()
    B = obs.K.shape[0]
    J = body_model.num_body_joints
    eye = torch.eye(3, dtype=obs.K.dtype, device=obs.K.device)
    w2d = torch.where(
        obs.confidence >= settings.min_confidence, obs.confidence, torch.zeros_like(obs.confidence)
    )
    z, rest, R0, transl0 = _starting_point(body_model, obs, w2d, settings)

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
    objective = _Objective(body_model, obs, settings, w2d, sigma_px, rest6d)

    def loss_per_view(step: int) -> torch.Tensor:
        # Coarse to fine: the robust scales start wide so far-off limbs still
        # pull (a saturated Cauchy has no gradient), and narrow to their
        # settings over the first half of the steps. Normalised by the final
        # scale, so the quadratic core keeps its weight against the priors.
        wide = 1.0 + (settings.robust_anneal - 1.0) * max(0.0, 1.0 - step / (0.5 * steps))
        return objective(go, bp, torch.cat([shape_fit, shape_held], dim=-1), transl, wide)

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
