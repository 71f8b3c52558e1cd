"""Pairing people across cameras before any camera pose is known (track/association.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mvhmr_logs.eval.rigs import make_rig
from mvhmr_logs.track.association import associate_people

FRAMES, POINTS = 24, 17


def _people(rng: np.random.Generator, mirrored: bool) -> np.ndarray:
    """[2, F, K, 3] world points of two person-sized clouds (z up) walking about, metres. With
    ``mirrored`` the second is the first turned half a turn about a vertical axis beside it (plus
    4 cm of its own, another build): each nearly explains the other in a camera facing another across
    them. (Closer still, at 1 cm, the swap fits as well as the truth and nothing tells them apart.)"""
    body = rng.normal(0.0, [0.15, 0.1, 0.45], size=(POINTS, 3)) + [0.0, 0.0, 1.0]
    first = []
    for f in range(FRAMES):
        a = 0.1 * f
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        first.append(body @ Rz.T + [0.5 + 0.4 * np.sin(0.2 * f), 0.3 * np.cos(0.15 * f), 0.0])
    first = np.stack(first)
    if mirrored:
        second = first * [-1.0, -1.0, 1.0] + rng.normal(0.0, 0.04, (POINTS, 3))
    else:
        other = rng.normal(0.0, [0.15, 0.1, 0.4], size=(POINTS, 3)) + [0.0, 0.0, 0.9]
        second = np.stack([other + [-0.6 - 0.03 * f, -0.4 + 0.02 * f, 0.0] for f in range(FRAMES)])
    return np.stack([first, second])


@pytest.mark.parametrize("mirrored", [False, True])
def test_every_slot_holds_one_person_in_every_camera(mirrored: bool) -> None:
    rng = np.random.default_rng(3)
    world = _people(rng, mirrored)
    cameras = make_rig(rng, 4, "h36m", world.reshape(-1, 3))
    people, truth = {}, {}  # camera → per frame [P, K, 3]; and which true person each row is
    for name, cam in cameras.items():
        people[name], truth[name] = [], []
        for f in range(FRAMES):
            order = rng.permutation(2)
            if name == "cam02" and f % 6 == 0:
                order = order[:1]  # one person hidden from this camera now and then
            rows = []
            for p in order:
                X = world[p, f] @ cam.R_world_to_cam.T + cam.t_world_to_cam
                uv = (
                    (X[:, :2] / X[:, 2:3]) @ cam.K[:2, :2].T
                    + cam.K[:2, 2]
                    + rng.normal(0.0, 1.0, (POINTS, 2))
                )
                rows.append(np.concatenate([uv, np.ones((POINTS, 1))], 1))
            people[name].append(np.stack(rows))
            truth[name].append(order)
    uncalibrated = {
        n: dataclasses.replace(c, R_world_to_cam=None, t_world_to_cam=None) for n, c in cameras.items()
    }
    reference, slots = associate_people(uncalibrated, people)
    assert len(slots) == sum(len(p) for p in people[reference])
    paired = 0
    for slot in slots:
        who = {truth[c][slot.frame][i] for c, i in slot.persons.items()}
        assert len(who) == 1, (slot.frame, slot.persons)
        paired += len(slot.persons) - 1
    # every camera pairs every person it sees with the reference's
    seen = sum(
        min(len(people[c][f]), len(people[reference][f]))
        for c in cameras
        if c != reference
        for f in range(FRAMES)
    )
    assert paired == seen
