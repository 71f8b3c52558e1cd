"""TTA over time (tta/sequence.py, tta/temporal.py): warm starts from converged neighbours, the carry
across a chunk boundary, and the temporal term, on a seeded moving person with ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mvhmr_logs.backbones.params import ExplicitParamsBackbone
from mvhmr_logs.config import tta_defaults
from mvhmr_logs.eval.tta_scenes import make_motion_scene
from mvhmr_logs.tta import build_batch, run_tta
from mvhmr_logs.tta.anchors import observed_2d, place_anchors
from mvhmr_logs.tta.output import combine_frames
from mvhmr_logs.tta.sequence import fit_sequence
from mvhmr_logs.tta.temporal import REFERENCE_INTERVAL_S, SCALE_M, acceleration_term, link_frames
from mvhmr_logs.tta.warm import carry_from_json, carry_to_json

FRAMES = 12
COLD_STEPS = 80


@pytest.fixture(scope="module")
def scene(anny_body):
    return make_motion_scene(anny_body, frames=FRAMES, views=4, seed=3, fps=30.0)


@pytest.fixture(scope="module")
def backbone(anny_body):
    return ExplicitParamsBackbone(anny_body)


@pytest.fixture(scope="module")
def config():
    base = tta_defaults("blazepose-fit")
    # the temporal term off unless a test turns it on: warm starts alone first
    weights = dataclasses.replace(base.weights, temporal=0.0)
    return base.with_overrides(steps=COLD_STEPS, warmup_steps=10, landmark_calibration=False, weights=weights)


def _fit(anny_body, backbone, scene, config, frames=slice(None), before=None):
    frame_list = scene.frames[frames]
    batch = build_batch(frame_list, anny_body)
    stamps = scene.timestamps_ns[frames]
    return fit_sequence(
        backbone, anny_body, batch, config, persons=[0] * len(frame_list), timestamps_ns=stamps, before=before
    )


def _mpjpe_mm(result, scene, frames=slice(None)) -> float:
    gt = scene.gt_joints_world[frames]
    pred = result.joints3d[:, -gt.shape[1] :]
    return float(np.linalg.norm(pred - gt, axis=-1).mean() * 1000)


def _accel_error_mm(result, scene) -> float:
    gt = scene.gt_joints_world
    pred = result.joints3d[:, -gt.shape[1] :]
    second = lambda x: x[2:] - 2 * x[1:-1] + x[:-2]  # noqa: E731
    return float(np.linalg.norm(second(pred) - second(gt), axis=-1).mean() * 1000)


def test_without_warm_steps_or_the_temporal_term_it_is_the_paper_frame_by_frame(
    anny_body, backbone, scene, config
):
    cold = config.with_overrides(steps=10, warm_steps=0)
    result, carry = _fit(anny_body, backbone, scene, cold, slice(0, 4))
    alone = run_tta(backbone, anny_body, build_batch(scene.frames[:4], anny_body), cold)
    np.testing.assert_array_equal(result.joints3d, alone.joints3d)
    assert carry[0].frame_index == 3


def test_anchors_every_k_frames_after_a_gap_and_from_the_carried_fit(anny_body, scene, config):
    """Slow motion: an anchor every ``warm_every`` frames, at a gap and at the end; from a carried fit
    the first frame set is warm. Fast motion (each frame set's 2D far from the straight-line blend of
    its neighbours'): every frame set an anchor."""
    batch = build_batch(scene.frames[:10] + scene.frames[:3], anny_body)
    stamps = [round(i * 1e9 / 30) for i in range(10)] + [round(5e9 + i * 1e9 / 30) for i in range(3)]
    frames = np.concatenate([batch.frame_indices.numpy()[:10], np.arange(20, 23)])
    persons = [0] * 13
    slow = config.with_overrides(warm_every=4, warm_motion=1.0)
    seen = observed_2d(batch)
    assert place_anchors(persons, frames, np.asarray(stamps), {}, slow, seen) == [0, 4, 8, 9, 10, 12]
    (before,) = carry_from_json(
        {"0": {"frame_index": -2, "timestamp_ns": -round(2e9 / 30), "views": {}, "virtual": {}, "joints": []}}
    ).values()
    assert place_anchors(persons, frames, np.asarray(stamps), {0: before}, slow, seen) == [2, 6, 9, 10, 12]
    fast = config.with_overrides(warm_every=4, warm_motion=1e-4)
    assert place_anchors(persons, frames, np.asarray(stamps), {}, fast, seen) == list(range(13))


def test_warm_frames_reach_the_cold_fit_in_a_quarter_of_the_steps(anny_body, backbone, scene, config):
    cold, _ = _fit(anny_body, backbone, scene, config.with_overrides(warm_steps=0))
    short, _ = _fit(anny_body, backbone, scene, config.with_overrides(steps=COLD_STEPS // 4, warm_steps=0))
    warm, _ = _fit(
        anny_body, backbone, scene, config.with_overrides(warm_steps=COLD_STEPS // 4, warm_every=6)
    )
    assert list(warm.frame_steps) == [
        COLD_STEPS if f in (0, 6, 11) else COLD_STEPS // 4 for f in range(FRAMES)
    ]
    e_cold, e_short, e_warm = (_mpjpe_mm(r, scene) for r in (cold, short, warm))
    assert e_warm <= e_cold + 1.0, (e_warm, e_cold)
    assert e_warm < e_short - 3.0, (e_warm, e_short)


def test_a_chunk_starts_warm_from_the_chunk_before_as_recorded(anny_body, backbone, scene, config):
    """The carried fit survives its JSON record bit for bit, the next chunk's first frame set starts
    warm from it, and two chunks land within 10 mm of the one-chunk fit (where the cut falls moves
    the anchors, and 20 warm steps do not forget where they started)."""
    warm = config.with_overrides(warm_steps=COLD_STEPS // 4, warm_every=6)
    whole, _ = _fit(anny_body, backbone, scene, warm)
    first, carry = _fit(anny_body, backbone, scene, warm, slice(0, 5))
    recorded = carry_from_json(carry_to_json(carry))
    second, _ = _fit(anny_body, backbone, scene, warm, slice(5, None), before=recorded)
    again, _ = _fit(anny_body, backbone, scene, warm, slice(5, None), before=carry)
    np.testing.assert_array_equal(second.joints3d, again.joints3d)
    assert second.frame_steps[0] == COLD_STEPS // 4  # warm from frame 4, the chunk before's last
    joined = np.concatenate([first.joints3d, second.joints3d])
    assert float(np.median(np.linalg.norm(joined - whole.joints3d, axis=-1))) * 1000 < 10.0


def test_the_temporal_term_steadies_the_bodies_without_costing_accuracy(anny_body, backbone, scene, config):
    free, _ = _fit(anny_body, backbone, scene, config.with_overrides(warm_steps=0))
    weights = dataclasses.replace(config.weights, temporal=100.0)
    tied, _ = _fit(anny_body, backbone, scene, config.with_overrides(warm_steps=0, weights=weights))
    assert _accel_error_mm(tied, scene) < 0.7 * _accel_error_mm(free, scene)
    assert _mpjpe_mm(tied, scene) <= _mpjpe_mm(free, scene) + 1.0


def test_tied_chunks_follow_the_sequence_solved_at_once(anny_body, backbone, scene, config):
    """Two chunks, the second tied to the first's last frame set, against the whole sequence tied in
    one batch (the reference): the same bodies within 10 mm (median joint)."""
    weights = dataclasses.replace(config.weights, temporal=100.0)
    tied = config.with_overrides(warm_steps=COLD_STEPS // 4, warm_every=6, weights=weights)
    whole, _ = _fit(anny_body, backbone, scene, tied)
    first, carry = _fit(anny_body, backbone, scene, tied, slice(0, 6))
    second, _ = _fit(anny_body, backbone, scene, tied, slice(6, None), before=carry)
    joined = np.concatenate([first.joints3d, second.joints3d])
    assert float(np.median(np.linalg.norm(joined - whole.joints3d, axis=-1))) * 1000 < 10.0
    # the anchors ran the cold steps and then the tied ones
    assert whole.frame_steps[0] == COLD_STEPS + COLD_STEPS // 4 and whole.frame_steps[1] == COLD_STEPS // 4
    assert np.isfinite(whole.traces_of(0)).all() and np.isnan(whole.traces[1, COLD_STEPS // 4 :]).all()


def test_links_stop_at_gaps_and_reach_back_to_the_fit_before():
    stamps = [0, 33_000_000, 66_000_000, 2_000_000_000]
    before = {0: (-33_000_000, np.zeros((3, 3)))}
    links = link_frames([0, 0, 0, 0], [0, 1, 2, 3], stamps, 0.5, before)
    assert links.prev.tolist() == [4, 0, 1, -1] and links.next.tolist() == [1, 2, -1, -1]
    # a body moving at constant velocity costs nothing; one jolted frame does
    x = torch.linspace(0, 1, 4)[:, None, None].expand(4, 3, 3).clone()
    steady = link_frames([0, 0, 0, 0], [0, 1, 2, 3], [0, 10**8, 2 * 10**8, 3 * 10**8], 0.5)
    assert float(acceleration_term(x, steady).max()) < 1e-4
    x[2] += 0.05
    jolt = 0.05 * 3**0.5 / 0.1**2 * REFERENCE_INTERVAL_S**2  # m/s² × Δt_ref², each of the three joints
    assert float(acceleration_term(x, steady)[1]) == pytest.approx(jolt**2 / SCALE_M, rel=1e-4)


def test_combined_results_keep_each_frames_steps_and_pad_the_traces(anny_body, backbone, scene, config):
    batch = build_batch(scene.frames[:3], anny_body)
    a = run_tta(backbone, anny_body, batch.select([0, 2]), config.with_overrides(steps=6))
    b = run_tta(backbone, anny_body, batch.select([1]), config.with_overrides(steps=3))
    both = combine_frames([(a, [0, 2]), (b, [1])], 3)
    assert list(both.frame_steps) == [6, 3, 6] and both.traces.shape[1] == 6
    np.testing.assert_array_equal(both.joints3d[1], b.joints3d[0])
    assert both.traces_of(1).shape == (3, len(both.term_names)) and np.isfinite(both.traces_of(1)).all()
