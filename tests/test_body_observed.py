"""Which joints a row's detections saw (body/observed.py): legs hidden, a view's NaNs, nothing seen."""

from __future__ import annotations

import numpy as np

from mvhmr_logs.body.keypoints import COCO17, get_layout
from mvhmr_logs.body.observed import ObservedJoints

LAYOUT = "blazepose33"
LEG_POINTS = ("knee", "ankle", "heel", "foot_index")


def _keypoints(hidden: tuple[str, ...] = ()) -> np.ndarray:
    names = get_layout(LAYOUT).names
    kp = np.zeros((len(names), 3))
    kp[:, :2] = 100.0
    kp[:, 2] = [0.0 if any(h in n for h in hidden) else 0.9 for n in names]
    return kp


def _skeleton_names(body) -> list[str]:
    return ["root", *body.body_pose_joint_names]


def test_everything_seen_marks_every_joint(anny_body) -> None:
    observer = ObservedJoints(anny_body, LAYOUT)
    mask = observer.mask([_keypoints()], 0.5)
    assert mask.shape == (17 + anny_body.num_body_joints + 1,)
    assert mask.all()


def test_hidden_legs_leave_the_leg_joints_unobserved(anny_body) -> None:
    observer = ObservedJoints(anny_body, LAYOUT)
    mask = observer.mask([_keypoints(hidden=LEG_POINTS), _keypoints(hidden=LEG_POINTS)], 0.5)
    coco = dict(zip(COCO17, mask[:17], strict=True))
    assert not any(coco[f"{s}_{p}"] for s in ("left", "right") for p in ("knee", "ankle"))
    assert all(coco[n] for n in ("nose", "left_shoulder", "right_wrist", "left_hip"))
    skeleton = dict(zip(_skeleton_names(anny_body), mask[17:], strict=True))
    for side in "LR":  # Anny's knee and ankle joints
        assert not skeleton[f"lowerleg01.{side}"] and not skeleton[f"foot.{side}"]
        assert skeleton[f"wrist.{side}"] and skeleton[f"upperarm01.{side}"]
    assert skeleton["head"] and skeleton["spine03"]


def test_one_view_seeing_a_point_is_enough_and_nan_is_unseen(anny_body) -> None:
    observer = ObservedJoints(anny_body, LAYOUT)
    legs_hidden = _keypoints(hidden=LEG_POINTS)
    all_nan = np.full_like(legs_hidden, np.nan)
    assert observer.mask([legs_hidden, _keypoints()], 0.5).all()
    assert not observer.mask([all_nan], 0.5).any()
    assert not observer.mask([], 0.5).any()
