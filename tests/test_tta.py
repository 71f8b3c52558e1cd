"""TTA on small synthetic scenes with ground truth (eval/tta_scenes.py): accuracy, exactness, masks, modes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.config import tta_defaults
from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.eval.tta_scenes import gt_joints_in_output_frame, make_scene, mpjpe_mm, pa_mpjpe_mm
from mvhmr_logs.tta import TERM_NAMES, build_batch, run_tta
from mvhmr_logs.types import CameraModel, Detections

MODES = ("calibrated", "calibration-free")


@pytest.fixture(scope="module")
def scene(anny_body):
    return make_scene(anny_body, frames=3, views=4, seed=0)


@pytest.fixture(scope="module")
def backbone(anny_body):
    return ExplicitParamsBackbone(anny_body)


@pytest.fixture(scope="module")
def config():
    return tta_defaults("blazepose-fit")


def _errors(result, scene):
    n = scene.gt_joints_world.shape[1]
    gt = gt_joints_in_output_frame(scene, result.frame_of_reference)
    pred = result.joints3d[:, -n:]
    return mpjpe_mm(pred, gt), pa_mpjpe_mm(pred, gt)


@pytest.mark.parametrize("mode", MODES)
def test_tta_lowers_mpjpe_and_pa_mpjpe(anny_body, scene, backbone, config, mode):
    batch = build_batch(scene.frames, anny_body)
    init = run_tta(backbone, anny_body, batch, config.with_overrides(steps=0), mode=mode)
    result = run_tta(backbone, anny_body, batch, config, mode=mode)
    mp0, pa0 = _errors(init, scene)
    mp, pa = _errors(result, scene)
    assert mp < 0.8 * mp0, (mp0, mp)
    assert pa < 0.85 * pa0, (pa0, pa)
    # The adapted per-view bodies fit their images better than the initial predictions.
    assert np.nanmean(result.views_reprojection_error_px) < np.nanmean(result.init_reprojection_error_px)
    assert result.traces.shape == (3, config.steps, len(TERM_NAMES))
    assert np.isfinite(result.loss_final).all()
    if mode == "calibrated":
        assert result.frame_of_reference == ["world"] * 3
        assert result.translation_solved.all()
        root_err = np.linalg.norm(
            result.joints3d[:, -scene.gt_joints_world.shape[1]] - scene.gt_joints_world[:, 0], axis=-1
        )
        assert root_err.max() < 0.05, root_err
    else:
        assert result.frame_of_reference == ["cam0"] * 3


@pytest.mark.parametrize("mode", MODES)
def test_batch_equals_per_frame(anny_body, scene, backbone, config, mode):
    cfg = config.with_overrides(steps=25, warmup_steps=5)
    batch = build_batch(scene.frames, anny_body)
    together = run_tta(backbone, anny_body, batch, cfg, mode=mode)
    for f in range(batch.num_frames):
        alone = run_tta(backbone, anny_body, batch.select([f]), cfg, mode=mode)
        # Frames never couple (a coupling moves the fused body by millimetres); what is left is
        # float32 rounding: the body model's backward (BLAS GEMMs over the batch rows) is not
        # bitwise batch-size invariant (~1 ulp at step 0, how much depends on the CPU's kernels),
        # and Adam's normalised steps amplify it where a gradient is near zero. Measured on two
        # CPUs: up to 2e-5 m and 1e-4 in rotation entries after 25 steps; the bounds are 10x / 5x.
        np.testing.assert_allclose(alone.joints3d[0], together.joints3d[f], atol=2e-4)
        np.testing.assert_allclose(alone.vertices[0], together.vertices[f], atol=2e-4)
        np.testing.assert_allclose(alone.transl[0], together.transl[f], atol=2e-4)
        np.testing.assert_allclose(alone.body_pose[0], together.body_pose[f], atol=5e-4)
        np.testing.assert_allclose(alone.views_body_pose[0], together.views_body_pose[f], atol=5e-4)
        np.testing.assert_allclose(alone.traces[0], together.traces[f], rtol=2e-3, atol=1e-5)


def _without_camera(frame, camera: str):
    cams, det, estimates = frame
    per_camera = {k: v for k, v in det.per_camera.items() if k != camera}
    return cams, Detections(det.frame_index, per_camera), [e for e in estimates if e.camera != camera]


def test_missing_view_is_masked_and_equals_a_batch_without_it(anny_body, scene, backbone, config):
    cfg = config.with_overrides(steps=20, warmup_steps=5)
    frames = [scene.frames[0], _without_camera(scene.frames[1], "cam2")]
    batch = build_batch(frames, anny_body)
    assert batch.view_names == ("cam0", "cam1", "cam2", "cam3")
    assert batch.view_mask.tolist() == [[True] * 4, [True, True, False, True]]
    result = run_tta(backbone, anny_body, batch, cfg, mode="calibrated")
    assert np.isnan(result.reprojection_error_px[1, 2]) and np.isfinite(result.reprojection_error_px[0]).all()
    assert result.views_used(1) == ("cam0", "cam1", "cam3")
    # The masked slot changes nothing: same as a batch that never had that camera.
    alone = build_batch([frames[1]], anny_body)
    assert alone.view_names == ("cam0", "cam1", "cam3")
    ref = run_tta(backbone, anny_body, alone, cfg, mode="calibrated")
    np.testing.assert_allclose(ref.joints3d[0], result.joints3d[1], atol=1e-5)


def test_missing_keypoints_are_ignored(anny_body, scene, backbone, config):
    cfg = config.with_overrides(steps=15, warmup_steps=5)
    cams, det, estimates = scene.frames[0]
    dets = dict(det.per_camera)
    p = dets["cam1"][0]
    kps = p.keypoints.copy()
    kps[:10, :2] = 1e6  # garbage positions with confidence 0 (unobserved)
    kps[:10, 2] = 0.0
    dets["cam1"] = (dataclasses.replace(p, keypoints=kps),)
    batch = build_batch([(cams, Detections(det.frame_index, dets), estimates)], anny_body)
    result = run_tta(backbone, anny_body, batch, cfg, mode="calibrated")
    assert np.isfinite(result.joints3d).all() and np.isfinite(result.traces).all()
    # Moving the unobserved points changes nothing.
    kps2 = kps.copy()
    kps2[:10, :2] = -3.0
    dets["cam1"] = (dataclasses.replace(p, keypoints=kps2),)
    batch2 = build_batch([(cams, Detections(det.frame_index, dets), estimates)], anny_body)
    result2 = run_tta(backbone, anny_body, batch2, cfg, mode="calibrated")
    np.testing.assert_array_equal(result.joints3d, result2.joints3d)


def test_calibration_free_ignores_extrinsics(anny_body, scene, backbone, config):
    cfg = config.with_overrides(steps=20, warmup_steps=5)
    rng = np.random.default_rng(3)
    garbage = {}
    for name, cam in scene.cameras.items():
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        garbage[name] = dataclasses.replace(cam, R_world_to_cam=Q, t_world_to_cam=rng.normal(0, 10, 3))
    none = {
        name: dataclasses.replace(cam, R_world_to_cam=None, t_world_to_cam=None)
        for name, cam in scene.cameras.items()
    }
    outs = []
    for cams in (scene.cameras, garbage, none):
        frames = [(cams, det, est) for _, det, est in scene.frames]
        outs.append(
            run_tta(backbone, anny_body, build_batch(frames, anny_body), cfg, mode="calibration-free")
        )
    for other in outs[1:]:
        np.testing.assert_array_equal(outs[0].joints3d, other.joints3d)
        np.testing.assert_array_equal(outs[0].traces, other.traces)
        assert other.frame_of_reference == outs[0].frame_of_reference


def test_calibrated_needs_extrinsics(anny_body, scene, backbone, config):
    none = {
        name: dataclasses.replace(cam, R_world_to_cam=None, t_world_to_cam=None)
        for name, cam in scene.cameras.items()
    }
    frames = [(none, det, est) for _, det, est in scene.frames[:1]]
    with pytest.raises(InputError, match="frame 0"):
        run_tta(backbone, anny_body, build_batch(frames, anny_body), config.with_overrides(steps=2))


def test_star_and_full_graphs_agree(anny_body, scene, backbone, config):
    batch = build_batch(scene.frames, anny_body)
    cfg = config.with_overrides(steps=120)
    full = run_tta(backbone, anny_body, batch, cfg.with_overrides(graph="full"), mode="calibrated")
    star = run_tta(backbone, anny_body, batch, cfg.with_overrides(graph="star"), mode="calibrated")
    mf, pf = _errors(full, scene)
    ms, ps = _errors(star, scene)
    init = _errors(run_tta(backbone, anny_body, batch, config.with_overrides(steps=0)), scene)
    assert ms < init[0] and mf < init[0]
    assert abs(ms - mf) < 0.25 * init[0] and abs(ps - pf) < 0.25 * init[1], (mf, ms, pf, ps, init)


def test_unknown_settings_are_config_errors(anny_body, scene, backbone, config):
    batch = build_batch(scene.frames[:1], anny_body)
    with pytest.raises(ConfigError):
        run_tta(backbone, anny_body, batch, config.with_overrides(graph="ring"))
    with pytest.raises(ConfigError):
        run_tta(backbone, anny_body, batch, config, mode="uncalibrated")
    with pytest.raises(ConfigError):
        run_tta(backbone, anny_body, batch, config.with_overrides(views=("nope",)))


def test_views_ablation_and_no_virtual_view(anny_body, scene, backbone, config):
    cfg = config.with_overrides(steps=10, warmup_steps=2)
    batch = build_batch(scene.frames[:1], anny_body)
    two = run_tta(backbone, anny_body, batch, cfg.with_overrides(views=("cam0", "cam2")))
    assert two.views_used(0) == ("cam0", "cam2")
    plain = run_tta(backbone, anny_body, batch, cfg.with_overrides(init_strategy="none"))
    assert np.isfinite(plain.joints3d).all()
    assert (plain.traces[..., TERM_NAMES.index("virtual_pose")] == 0).all()


def test_result_is_self_consistent(anny_body, scene, backbone, config):
    batch = build_batch(scene.frames[:1], anny_body)
    r = run_tta(backbone, anny_body, batch, config.with_overrides(steps=5, warmup_steps=1))
    with torch.no_grad():
        out = anny_body(
            torch.as_tensor(r.global_orient),
            torch.as_tensor(r.body_pose),
            torch.as_tensor(r.shape),
            torch.as_tensor(r.transl),
            layouts=("coco17",),
        )
    np.testing.assert_allclose(out.vertices.numpy(), r.vertices, atol=1e-5)
    np.testing.assert_allclose(out.keypoints["coco17"].numpy(), r.joints3d[:, :17], atol=1e-5)
    assert len(r.joint_names) == r.joints3d.shape[1] and r.joint_names[:1] == ("nose",)
    assert r.vertices.shape[1] == anny_body.num_vertices and r.faces.shape[1] == 3
    assert isinstance(scene.cameras["cam0"], CameraModel)


def test_first_step_is_scaled_by_the_warmup(anny_body, scene, backbone, config):
    """Adam's first update is ≈ lr per element; with warm-up it is lr / warmup_steps."""
    batch = build_batch(scene.frames[:1], anny_body)
    t0 = np.stack([np.asarray(e.transl) for e in scene.frames[0][2]])
    for warmup in (1, 20):
        r = run_tta(backbone, anny_body, batch, config.with_overrides(steps=1, warmup_steps=warmup))
        step = np.abs(r.views_transl[0] - t0).max()
        assert config.lr / warmup * 0.9 < step <= config.lr / warmup * 1.001, (warmup, step)


def test_the_fused_body_follows_the_cameras_where_two_see_it(anny_body, scene, backbone, config):
    """virtual_con_triangulated = 0 (ours; the default 1 is the paper's): where two calibrated cameras
    or more see the subject, the fused body is fitted to their 2D alone (the per-view bodies, however
    they are fitted, change nothing); a frame that one camera sees keeps the paper's tie to its body."""
    assert config.virtual_con_triangulated == 1.0
    lone = scene.frames[1]
    for camera in ("cam1", "cam2", "cam3"):
        lone = _without_camera(lone, camera)
    batch = build_batch([scene.frames[0], lone], anny_body)
    cfg = config.with_overrides(steps=20, warmup_steps=5, virtual_con_triangulated=0.0)
    held = cfg.with_overrides(weights=dataclasses.replace(cfg.weights, reg_pose=100 * cfg.weights.reg_pose))
    a = run_tta(backbone, anny_body, batch, cfg)
    b = run_tta(backbone, anny_body, batch, held)  # the per-view bodies held to their start
    col = TERM_NAMES.index("virtual_pose")
    assert (a.traces[0, :, col] == 0).all() and (a.traces[1, :, col] > 0).all()
    np.testing.assert_allclose(a.joints3d[0], b.joints3d[0], atol=1e-6)
    assert np.abs(a.joints3d[1] - b.joints3d[1]).max() > 1e-4
    tied = run_tta(backbone, anny_body, batch, cfg.with_overrides(virtual_con_triangulated=1.0))
    assert (tied.traces[0, :, col] > 0).all()


def _camera_at_double_resolution(frame, camera: str):
    """The frame with ``camera`` at twice the resolution: same lens and pose, every pixel doubled."""
    cameras, detections, estimates = frame
    S = np.diag([2.0, 2.0, 1.0])
    cam = cameras[camera]
    sharp = dataclasses.replace(cam, width=2 * cam.width, height=2 * cam.height, K=S @ cam.K)
    cams = {**cameras, camera: sharp}
    persons = tuple(
        dataclasses.replace(p, bbox_xyxy=2.0 * p.bbox_xyxy, keypoints=p.keypoints * np.array([2.0, 2.0, 1.0]))
        for p in detections.per_camera[camera]
    )
    dets = Detections(detections.frame_index, {**detections.per_camera, camera: persons})
    ests = [dataclasses.replace(e, K=S @ e.K) if e.camera == camera else e for e in estimates]
    return cams, dets, ests


def test_a_camera_counts_by_distance_at_the_body_not_by_its_pixels(anny_body, scene, backbone, config):
    """A camera with twice the pixels (same lens and place) sees the same errors at the body: the calibrated
    fit, L_virtual_2d included, comes out the same; were every camera's pixel counted alike, it would lean
    towards that camera."""
    cfg = config.with_overrides(steps=40)
    base = run_tta(backbone, anny_body, build_batch(scene.frames, anny_body), cfg)
    doubled = [_camera_at_double_resolution(f, "cam1") for f in scene.frames]
    moved = run_tta(backbone, anny_body, build_batch(doubled, anny_body), cfg)
    diff_mm = 1000.0 * np.abs(moved.joints3d - base.joints3d).max()
    assert diff_mm < 0.05  # 19 mm with every pixel alike and a Huber threshold in pixels


def test_virtual_2d_fits_the_fused_body_to_every_calibrated_camera(anny_body, scene, backbone, config):
    """Our calibrated L_virtual_2d: the fused body reprojects closer to the detections, and its
    joints are no less accurate, than with the paper's virtual view alone; calibration-free ignores it."""
    batch = build_batch(scene.frames, anny_body)
    cfg = config.with_overrides(steps=80)
    paper = run_tta(
        backbone,
        anny_body,
        batch,
        cfg.with_overrides(weights=dataclasses.replace(cfg.weights, virtual_2d=0.0)),
    )
    ours = run_tta(
        backbone,
        anny_body,
        batch,
        cfg.with_overrides(weights=dataclasses.replace(cfg.weights, virtual_2d=100.0)),
    )
    col = TERM_NAMES.index("virtual_2d")
    assert (paper.traces[..., col] == 0).all() and (ours.traces[..., col] > 0).all()
    assert ours.traces[:, -1, col].mean() < ours.traces[:, 0, col].mean()
    assert np.nanmean(ours.reprojection_error_px) < 0.9 * np.nanmean(paper.reprojection_error_px)
    assert _errors(ours, scene)[0] < _errors(paper, scene)[0] + 2.0
    free = run_tta(
        backbone,
        anny_body,
        batch.select([0]),
        cfg.with_overrides(steps=5, weights=dataclasses.replace(cfg.weights, virtual_2d=100.0)),
        mode="calibration-free",
    )
    assert (free.traces[..., col] == 0).all()


def _with_points(
    frame, points: list[int], camera: str | None = None, shift_px: float = 0.0, conf: float = 0.97
):
    """The frame with the detections of ``points`` given confidence ``conf`` in every camera (``camera``
    only, when named) and moved ``shift_px`` to the right (a limb mislabelled, e.g. onto another person)."""
    cameras, detections, estimates = frame
    per_camera = dict(detections.per_camera)
    for name in [camera] if camera else list(per_camera):
        persons = []
        for p in per_camera[name]:
            kp = p.keypoints.copy()
            kp[points, 0] += shift_px
            kp[points, 2] = conf
            persons.append(dataclasses.replace(p, keypoints=kp))
        per_camera[name] = tuple(persons)
    return cameras, Detections(detections.frame_index, per_camera), estimates


def test_view_outlier_drops_a_view_that_disagrees_with_the_others(anny_body, scene, backbone, config):
    """One camera sees an arm 150 px away from where the other three put it: with ``view_outlier`` the
    fit is the fit without that camera's arm; without it, the fused body bends towards the wrong arm."""
    assert config.view_outlier == 0.0
    names = get_layout("coco17").names  # the scene's layout starts with coco17
    arm = [i for i, n in enumerate(names) if n in ("right_elbow", "right_wrist")]
    seen = [_with_points(f, arm) for f in scene.frames]
    moved = build_batch([_with_points(f, arm, "cam1", 150.0) for f in seen], anny_body)
    unseen = build_batch([_with_points(f, arm, "cam1", 150.0, conf=0.0) for f in seen], anny_body)
    cfg = config.with_overrides(steps=40, warmup_steps=5)
    checked = run_tta(backbone, anny_body, moved, cfg.with_overrides(view_outlier=0.1))
    without = run_tta(backbone, anny_body, unseen, cfg)
    np.testing.assert_allclose(checked.joints3d, without.joints3d, atol=1e-5)
    plain = run_tta(backbone, anny_body, moved, cfg)
    assert 1000 * np.abs(plain.joints3d[:, arm] - without.joints3d[:, arm]).max() > 5.0  # mm (8.4 here)
    with pytest.raises(ConfigError, match="view_outlier"):
        run_tta(backbone, anny_body, moved, cfg.with_overrides(view_outlier=-1.0))
    # Nothing to reject: the check changes nothing.
    clean = build_batch(seen, anny_body)
    np.testing.assert_array_equal(
        run_tta(backbone, anny_body, clean, cfg.with_overrides(view_outlier=0.1)).joints3d,
        run_tta(backbone, anny_body, clean, cfg).joints3d,
    )
