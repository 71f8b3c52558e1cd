"""The corpus's rendered recordings (eval/corpus.py): sideways cameras, lens distortion, every encoding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mvhmr_logs.eval.corpus import (
    CORPUS,
    ENCODINGS,
    _turned,
    _with_lens,
    read_truth,
    scene_by_name,
    write_scene,
)
from mvhmr_logs.geometry.projection import project_points
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.types import CameraModel


def _camera() -> CameraModel:
    K = np.array([[820.0, 0.0, 261.3], [0.0, 835.0, 488.9], [0.0, 0.0, 1.0]])
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # looking along world +x
    return CameraModel("cam", 540, 960, K, R_world_to_cam=R, t_world_to_cam=np.array([0.1, 1.2, 3.0]))


def _pixels(camera: CameraModel, world: np.ndarray) -> np.ndarray:
    X = world @ camera.R_world_to_cam.T + camera.t_world_to_cam
    D = torch.as_tensor(camera.D) if len(camera.D) else None
    return project_points(torch.as_tensor(X), torch.as_tensor(camera.K), D, camera.distortion_model).numpy()


@pytest.mark.parametrize("k", [1, -1])
def test_a_turned_camera_sees_each_point_where_the_turned_image_shows_it(k: int) -> None:
    camera = _with_lens(_camera(), (-0.2, 0.05, 0.0, 0.0, 0.0))
    turned = _turned(camera, k)
    assert (turned.width, turned.height) == (camera.height, camera.width)
    rng = np.random.default_rng(0)
    world = np.array([4.0, 0.0, 1.0]) + rng.uniform(-0.8, 0.8, size=(20, 3))
    u, v = _pixels(camera, world).T
    # np.rot90(image, k): k = 1 puts pixel (u, v) at (v, W - 1 - u); k = -1 at (H - 1 - v, u)
    expected = np.stack([v, camera.width - 1 - u] if k == 1 else [camera.height - 1 - v, u], axis=-1)
    np.testing.assert_allclose(_pixels(turned, world), expected, atol=1e-6)
    R = turned.R_world_to_cam
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0


def test_scenes_are_named_once_and_cover_every_encoding() -> None:
    names = [s.name for s in CORPUS]
    assert len(set(names)) == len(names)
    assert {s.encoding for s in CORPUS} == set(ENCODINGS)
    assert scene_by_name("seated_desk").desk
    with pytest.raises(KeyError):
        scene_by_name("no such scene")


@pytest.mark.parametrize("name", ["sideways_cameras", "two_crossing", "seated_desk"])
def test_a_scene_reads_back_as_a_recording_with_its_truth(name: str, anny_body, tmp_path) -> None:
    scene = dataclasses.replace(scene_by_name(name), frames=2)
    path = write_scene(scene, tmp_path, anny_body)
    rec = open_recording(path, IngestOptions())
    sets = list(rec.iter_framesets())
    truth = read_truth(path)
    assert len(sets) == 2 and len(rec.cameras) == scene.cameras
    assert truth is not None and len(truth["frames"]) == 2 and len(truth["other_people"]) == scene.people - 1
    for camera_name, camera in rec.cameras.items():
        written = truth["cameras"][camera_name]
        np.testing.assert_allclose(camera.K, written["K"])
        np.testing.assert_allclose(camera.R_world_to_cam, written["R_world_to_cam"], atol=1e-9)
        image = sets[0].images[camera_name].decode()
        assert image.shape == (camera.height, camera.width, 3)
    if scene.quarter_turns:
        sizes = [(c.width, c.height) for _, c in sorted(rec.cameras.items())]
        assert [w > h for w, h in sizes] == [bool(k) for k in scene.quarter_turns]
    # the truth's joints project into every camera's image
    joints = np.asarray(truth["frames"][0]["joints3d"])
    for camera in rec.cameras.values():
        uv = _pixels(camera, joints)
        assert ((uv >= 0) & (uv < [camera.width, camera.height])).all()
