"""SynthPose's 52 points in TTA as the paper uses them: 17 COCO keypoints under λ_kp, 35 anatomical
landmarks under λ_ana, each part with its own switch (use_keypoints / use_anatomical)."""

from __future__ import annotations

import numpy as np
import pytest

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.body.keypoints import COMPOSITE_LAYOUTS, LAYOUTS
from mvhmr_logs.config import LossWeights, tta_defaults
from mvhmr_logs.eval.tta_scenes import make_scene
from mvhmr_logs.tta import build_batch, run_tta


@pytest.fixture(scope="module")
def scene(anny_body):
    return make_scene(anny_body, frames=2, views=3, seed=3, layouts=("synthpose52",))


def test_composite_layouts_are_their_parts_end_to_end() -> None:
    for name, parts in COMPOSITE_LAYOUTS.items():
        assert LAYOUTS[name] == sum((LAYOUTS[p] for p in parts), ())


def test_synthpose52_is_two_groups_keypoints_and_landmarks(anny_body, scene) -> None:
    assert scene.layout == "synthpose52"
    batch = build_batch(scene.frames, anny_body)
    assert [(g.layout, g.term, g.uv.shape[2]) for g in batch.groups] == [
        ("coco17", "kp", 17),
        ("anatomical35", "ana", 35),
    ]
    kp, ana = batch.groups
    cam = batch.view_names[0]
    det = scene.frames[0][1].per_camera[cam][0].keypoints  # (52, 3) distorted = undistorted here
    np.testing.assert_allclose(kp.uv[0, 0].numpy(), det[:17, :2], atol=1e-3)
    np.testing.assert_allclose(ana.uv[0, 0].numpy(), det[17:, :2], atol=1e-3)
    np.testing.assert_allclose(ana.conf[0, 0].numpy(), det[17:, 2], atol=1e-6)


def _step0(anny_body, scene, **overrides) -> dict[str, float]:
    """The 2D terms at step 0 (one step: the traces' first row is the starting point's loss)."""
    config = tta_defaults("camerahmr").with_overrides(component="params", steps=1, **overrides)
    batch = build_batch(scene.frames, anny_body)
    result = run_tta(ExplicitParamsBackbone(anny_body), anny_body, batch, config, mode="calibrated")
    names = list(result.term_names)
    return {t: float(result.traces[:, 0, names.index(t)].sum()) for t in ("kp", "ana")}


def test_each_part_has_its_own_weight_and_switch(anny_body, scene) -> None:
    both = _step0(anny_body, scene)
    assert both["kp"] > 0 and both["ana"] > 0  # the landmarks were kept under "kp" once, "ana" stayed 0
    w = tta_defaults("camerahmr").weights
    heavier = _step0(anny_body, scene, weights=LossWeights(**{**w.__dict__, "ana": 3 * w.ana}))
    assert heavier["kp"] == pytest.approx(both["kp"], rel=1e-6)
    assert heavier["ana"] == pytest.approx(3 * both["ana"], rel=1e-5)
    kp_only = _step0(anny_body, scene, use_anatomical=False)
    assert kp_only == {"kp": pytest.approx(both["kp"], rel=1e-6), "ana": 0.0}
    ana_only = _step0(anny_body, scene, use_keypoints=False)
    assert ana_only == {"kp": 0.0, "ana": pytest.approx(both["ana"], rel=1e-6)}
