"""blazepose-fit on synthetic views made from the body model with known parameters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mvhmr_logs.backbones.blazepose_fit import LAYOUT, BlazePoseFitBackbone, FitSettings
from mvhmr_logs.backbones.blazepose_start import LIMB_SEGMENTS, initial_limb_pose, observations, ray_rotation
from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.geometry.projection import project_points
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat
from mvhmr_logs.types import CameraModel, Detections, FrameSet, PersonDetection

K = np.array([[800.0, 0.0, 270.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]])
D = np.array([-0.05, 0.13, 0.0005, 0.0005, 0.0])
# Bounds the fit must meet on noise-free synthetic views (the fit's regularisers
# and the unobservable twists keep it from an exact recovery).
MAX_JOINT_ERR_MM = 20.0
MAX_REPROJ_PX = 3.0


def _camera(name: str) -> CameraModel:
    return CameraModel(name=name, width=540, height=960, K=K, D=D, distortion_model="plumb_bob")


def _truth(body: BodyModel, seed: int) -> dict[str, torch.Tensor]:
    """A plausible posed person 3-4 m in front of the camera, off-centre, random yaw."""
    g = torch.Generator().manual_seed(seed)
    J = body.num_body_joints
    up_to_cam = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # facing the camera, upright
    rest = body(*body.zero_params(1).values(), layouts=[LAYOUT], vertex_ids=()).keypoints[LAYOUT][0]
    # the model's own up/left axes, so "upright" holds whatever its canonical frame is
    left = rest[11] - rest[12]
    up = 0.5 * (rest[11] + rest[12]) - 0.5 * (rest[23] + rest[24])
    from mvhmr_logs.geometry.rotations import sixd_to_rotmat

    body_basis = sixd_to_rotmat(torch.cat([left, up]))
    yaw = axis_angle_to_rotmat(torch.tensor([0.0, 1.0, 0.0]) * (torch.rand(1, generator=g) - 0.5) * 2.0)
    go = yaw @ up_to_cam @ body_basis.T
    pose = axis_angle_to_rotmat(0.12 * torch.randn(J, 3, generator=g))
    shape = 0.4 * (torch.rand(body.shape_dim, generator=g) - 0.5)  # adults: phenotypes within ±0.2
    transl = torch.tensor([0.3, 0.1, 3.0]) + torch.rand(3, generator=g) * torch.tensor([0.3, 0.2, 1.0])
    return {"global_orient": go, "body_pose": pose, "shape": shape, "transl": transl}


def _keypoints(body: BodyModel, p: dict[str, torch.Tensor]) -> torch.Tensor:
    with torch.no_grad():
        out = body(
            p["global_orient"][None],
            p["body_pose"][None],
            p["shape"][None],
            p["transl"][None],
            layouts=[LAYOUT],
            vertex_ids=(),
        )
    return out.keypoints[LAYOUT][0]


def _detection(body: BodyModel, p: dict[str, torch.Tensor], cam: CameraModel) -> PersonDetection:
    """What an ideal BlazePose would report: distorted 2D pixels, and hip-centred 3D in its crop frame."""
    X = _keypoints(body, p)
    uv = project_points(
        X, torch.as_tensor(K, dtype=torch.float32), torch.as_tensor(D, dtype=torch.float32), "plumb_bob"
    )
    kp = np.concatenate([uv.numpy(), np.ones((33, 1))], axis=1).astype(np.float64)
    rel = X - 0.5 * (X[23] + X[24])
    draft = PersonDetection(
        bbox_xyxy=np.zeros(4), keypoints=kp, layout=LAYOUT, world_landmarks_m=np.zeros((33, 3))
    )
    R_ray = ray_rotation(observations([draft], [cam], align_to_ray=False))[0]
    world = (rel @ R_ray).numpy().astype(np.float64)  # camera frame → crop frame (R_ray^T x)
    return PersonDetection(bbox_xyxy=np.zeros(4), keypoints=kp, layout=LAYOUT, world_landmarks_m=world)


def _scene(body: BodyModel, frame: int, seeds: list[int]) -> tuple[FrameSet, Detections, dict]:
    names = [f"cam{i}" for i in range(len(seeds))]
    cams = {n: _camera(n) for n in names}
    truth = {n: _truth(body, s) for n, s in zip(names, seeds, strict=True)}
    dets = {n: (_detection(body, truth[n], cams[n]),) for n in names}
    fs = FrameSet(frame, frame, {}, cams, {n: frame for n in names}, 0)
    return fs, Detections(frame, dets), truth


def _errors(backbone: BlazePoseFitBackbone, est, truth, det: PersonDetection) -> tuple[float, float]:
    """Mean 3D keypoint error (mm, camera frame, absolute) and mean reprojection error (px)."""
    X = _keypoints(
        backbone.body_model,
        {
            k: torch.as_tensor(getattr(est, k), dtype=torch.float32)
            for k in ("global_orient", "body_pose", "shape", "transl")
        },
    )
    X_true = _keypoints(backbone.body_model, truth)
    rel = (X - 0.5 * (X[23] + X[24])) - (X_true - 0.5 * (X_true[23] + X_true[24]))
    uv = project_points(
        X, torch.as_tensor(K, dtype=torch.float32), torch.as_tensor(D, dtype=torch.float32), "plumb_bob"
    ).numpy()
    ok = det.keypoints[:, 2] > 0
    reproj = np.linalg.norm(uv[ok] - det.keypoints[ok, :2], axis=-1).mean()
    return 1e3 * float(rel.norm(dim=-1).mean()), float(reproj)


@pytest.fixture(scope="module")
def backbone(anny_body: BodyModel) -> BlazePoseFitBackbone:
    return BlazePoseFitBackbone(anny_body)


def test_is_an_explicit_params_backbone(backbone: BlazePoseFitBackbone) -> None:
    assert isinstance(backbone, ExplicitParamsBackbone)
    assert backbone.name == "blazepose-fit" and backbone.components == ("params",)
    with pytest.raises(ConfigError, match="blazepose-fit cannot optimise component 'learned_token'"):
        BlazePoseFitBackbone(backbone.body_model, component="learned_token")


def test_fit_recovers_known_bodies(backbone: BlazePoseFitBackbone) -> None:
    fs, det, truth = _scene(backbone.body_model, 0, [11, 12, 13])
    estimates = backbone.estimate(fs, det)
    assert [e.camera for e in estimates] == list(truth)
    for est in estimates:
        joint_mm, reproj_px = _errors(backbone, est, truth[est.camera], det.subject(est.camera))
        assert joint_mm < MAX_JOINT_ERR_MM, (est.camera, joint_mm)
        assert reproj_px < MAX_REPROJ_PX, (est.camera, reproj_px)
        # depth is recovered too (absolute translation of the hip centre)
        assert abs(est.transl[2] - float(truth[est.camera]["transl"][2])) < 0.1
        # the monocular prior travels along, in the camera frame, hip-centred
        assert est.landmarks_layout == LAYOUT and est.landmarks3d_m.shape == (33, 3)
        X_true = _keypoints(backbone.body_model, truth[est.camera]).numpy()
        np.testing.assert_allclose(est.landmarks3d_m, X_true - 0.5 * (X_true[23] + X_true[24]), atol=1e-4)
        # the state decodes to the reported parameters
        d = backbone.decode(est.state)
        np.testing.assert_allclose(d.global_orient.numpy(), est.global_orient, atol=1e-5)
        np.testing.assert_allclose(d.transl.numpy(), est.transl, atol=1e-6)


def test_batch_of_frames_equals_frames_one_by_one(backbone: BlazePoseFitBackbone) -> None:
    scenes = [_scene(backbone.body_model, f, [20 + 2 * f, 21 + 2 * f]) for f in range(2)]
    batched = backbone.estimate_batch([s[0] for s in scenes], [s[1] for s in scenes])
    for (fs, det, _), together in zip(scenes, batched, strict=True):
        alone = backbone.estimate(fs, det)
        assert [e.camera for e in alone] == [e.camera for e in together]
        for a, b in zip(alone, together, strict=True):
            for key in ("global_orient", "body_pose", "shape", "transl"):
                np.testing.assert_allclose(getattr(a, key), getattr(b, key), atol=1e-4, err_msg=key)


def test_missing_keypoints_and_missing_world_landmarks(backbone: BlazePoseFitBackbone) -> None:
    fs, det, truth = _scene(backbone.body_model, 0, [31, 32])
    a, b = det.subject("cam0"), det.subject("cam1")
    kp = a.keypoints.copy()
    lost = [13, 15, 17, 19, 21, 25, 27]  # left arm and left leg below the hip not detected
    kp[lost, 2] = 0.0
    kp[lost, :2] = np.nan
    a = PersonDetection(a.bbox_xyxy, kp, LAYOUT, world_landmarks_m=a.world_landmarks_m)
    b = PersonDetection(b.bbox_xyxy, b.keypoints, LAYOUT, world_landmarks_m=None)  # a 2D-only detector
    estimates = backbone.estimate(fs, Detections(0, {"cam0": (a,), "cam1": (b,)}))
    for est, d in zip(estimates, (a, b), strict=True):
        assert all(
            np.isfinite(getattr(est, k)).all() for k in ("global_orient", "body_pose", "shape", "transl")
        )
        joint_mm, reproj_px = _errors(backbone, est, truth[est.camera], d)
        assert reproj_px < MAX_REPROJ_PX, (est.camera, reproj_px)
    assert estimates[1].landmarks3d_m is None
    # with the 3D landmarks the unseen left limbs still follow the prior
    joint_mm, _ = _errors(backbone, estimates[0], truth["cam0"], det.subject("cam0"))
    assert joint_mm < MAX_JOINT_ERR_MM


def test_refuses_other_layouts_and_cameras_without_intrinsics(backbone: BlazePoseFitBackbone) -> None:
    fs, det, _ = _scene(backbone.body_model, 0, [41])
    coco = PersonDetection(np.zeros(4), np.zeros((17, 3)), "coco17")
    with pytest.raises(InputError, match="frame 0 camera 'cam0'.*blazepose33"):
        backbone.estimate(fs, Detections(0, {"cam0": (coco,)}))
    no_k = FrameSet(0, 0, {}, {"cam0": CameraModel("cam0", 540, 960, np.zeros((3, 3)))}, {}, 0)
    with pytest.raises(InputError, match="intrinsics"):
        backbone.estimate(no_k, det)


def test_fit_settings_are_a_knob(anny_body: BodyModel) -> None:
    fs, det, truth = _scene(anny_body, 0, [51])
    few = BlazePoseFitBackbone(anny_body, settings=FitSettings(steps=0)).estimate(fs, det)[0]
    many = BlazePoseFitBackbone(anny_body).estimate(fs, det)[0]
    # the initialisation alone is in the right place; the optimisation improves on it
    init_mm, init_px = _errors(BlazePoseFitBackbone(anny_body), few, truth["cam0"], det.subject("cam0"))
    fit_mm, fit_px = _errors(BlazePoseFitBackbone(anny_body), many, truth["cam0"], det.subject("cam0"))
    assert abs(few.transl[2] - float(truth["cam0"]["transl"][2])) < 0.3
    assert fit_px < init_px and fit_mm < init_mm


def test_limb_initialisation_points_every_limb_along_the_landmarks(anny_body: BodyModel) -> None:
    fs, det, truth = _scene(anny_body, 0, [61, 62])
    cams = [fs.cameras[c] for c in truth]
    obs = observations([det.subject(c) for c in truth], cams)
    z = anny_body.zero_params(len(cams))
    rest = anny_body(*z.values(), layouts=[LAYOUT], vertex_ids=()).keypoints[LAYOUT]
    R0 = torch.stack([truth[c]["global_orient"] for c in truth])
    pose = initial_limb_pose(anny_body, rest, R0, obs)
    X = anny_body(R0, pose, z["shape"], layouts=[LAYOUT], vertex_ids=()).keypoints[LAYOUT]
    for _, _, a, b, _ in LIMB_SEGMENTS:
        got = torch.nn.functional.normalize(X[:, b] - X[:, a], dim=-1)
        want = torch.nn.functional.normalize(obs.landmarks3d_m[:, b] - obs.landmarks3d_m[:, a], dim=-1)
        # the landmarks at the ends of a segment are skin points, not the pivots: a few degrees remain
        assert ((got * want).sum(-1) > 0.995).all(), (a, b, (got * want).sum(-1))


def test_a_view_without_confident_keypoints_gets_no_estimate(backbone: BlazePoseFitBackbone) -> None:
    fs, det, _ = _scene(backbone.body_model, 0, [71, 72])
    blank = det.subject("cam1")
    kp = blank.keypoints.copy()
    kp[:, 2] = 0.0
    blank = PersonDetection(blank.bbox_xyxy, kp, LAYOUT, world_landmarks_m=blank.world_landmarks_m)
    estimates = backbone.estimate(fs, Detections(0, {"cam0": det.per_camera["cam0"], "cam1": (blank,)}))
    assert [e.camera for e in estimates] == ["cam0"]


def test_a_view_fit_leaves_the_subject_proportions_alone(anny_proportions_body: BodyModel) -> None:
    """Anny's local changes are not for one view to tell: a fit moves the phenotypes only."""
    body = anny_proportions_body
    assert body.monocular_shape_dim == 6 < body.shape_dim
    fs, det, _ = _scene(body, 0, [51, 52])
    fits = BlazePoseFitBackbone(body, settings=FitSettings(steps=5)).estimate(fs, det)
    assert len(fits) == 2
    for fit in fits:
        assert fit.shape.shape == (14,) and np.all(fit.shape[6:] == 0)
        assert np.abs(fit.shape[:6]).max() > 1e-4
