"""``process --mode self-calibrated``: the cameras' poses recovered from the person, saved, reused on
resume, and the tracks in the reference camera's frame where they reproject onto the annotations."""

from __future__ import annotations

import json
import logging

import numpy as np
import pyarrow.parquet as pq
import pytest
from pipeline_scene import NO_PERSON, ONE_VIEW, project, scene_options, write_scene

from mvhmr_logs.calib.rig import Rig, poses_in_frame_of
from mvhmr_logs.pipeline import RIG_FILE, SimulatedCrash, process

pytestmark = pytest.mark.slow

FRAMES = 10


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("selfcal") / "scene.mcap"
    return path, write_scene(path, load_body_model("anny"), frames=FRAMES)


@pytest.fixture(scope="module")
def whole(scene, tmp_path_factory):
    """An uninterrupted self-calibrated run of the scene: (its folder, what process returned)."""
    out = tmp_path_factory.mktemp("selfcal_whole") / "run"
    return out, process(scene_options(scene[0], out, mode="self-calibrated", batch_frames=4))


def test_self_calibrated_run_recovers_the_rig_and_tracks_in_its_reference_frame(scene, whole) -> None:
    _, truth = scene
    out, result = whole
    rig = Rig.load(out / RIG_FILE)
    cameras = truth["cameras"]
    for name, (R_true, t_true) in poses_in_frame_of(cameras, rig.reference).items():
        angle = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ rig.rotations[name]) - 1) / 2, -1, 1)))
        assert angle < 1.0, name
        centre, centre_true = (
            -R.T @ t for R, t in ((rig.rotations[name], rig.translations[name]), (R_true, t_true))
        )
        # metric through the fitted body's build: within 10 % of the camera's distance from the reference
        assert np.linalg.norm(centre - centre_true) <= 0.1 * np.linalg.norm(centre_true) + 1e-6, name
    info = json.loads((out / "run.json").read_text())
    assert info["mode"] == "self-calibrated" and info["rig"]["reference"] == rig.reference
    rows = pq.read_table(out / "tracks.parquet").to_pylist()
    assert {r["frame_of_reference"] for r in rows} == {rig.reference}
    assert sorted(r["frame_index"] for r in rows) == [
        f for f in range(FRAMES) if f not in (NO_PERSON, ONE_VIEW)
    ]
    # the reference camera's frame → the true world: the tracks reproject onto the annotations there
    R0, t0 = cameras[rig.reference].R_world_to_cam, cameras[rig.reference].t_world_to_cam
    errors = []
    for row in rows:
        world = (np.asarray(row["joints3d"][:17]) - t0) @ R0
        for cam in cameras.values():
            errors.append(
                np.linalg.norm(
                    project(cam, world) - project(cam, truth["coco17"][row["frame_index"]]), axis=1
                )
            )
    assert np.median(errors) < 6.0
    assert result.run["rows"] == len(rows)


def test_self_calibrated_run_resumes_on_its_saved_rig(scene, whole, tmp_path, caplog) -> None:
    path, _ = scene
    parts = tmp_path / "parts"
    with pytest.raises(SimulatedCrash):
        process(scene_options(path, parts, mode="self-calibrated", batch_frames=4, fail_after_chunks=1))
    saved = (parts / RIG_FILE).read_text()
    with caplog.at_level(logging.INFO, logger="mvhmr_logs"):
        process(scene_options(path, parts, mode="self-calibrated", batch_frames=4))
    assert (parts / RIG_FILE).read_text() == saved
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("self-calibration: the camera poses in") for m in messages)
    assert "self-calibration: the camera poses in" in (parts / "run.log").read_text()
    a = pq.read_table(whole[0] / "tracks.parquet").to_pandas()
    b = pq.read_table(parts / "tracks.parquet").to_pandas()
    assert a.drop(columns=["joints3d"]).astype(str).equals(b.drop(columns=["joints3d"]).astype(str))
    np.testing.assert_allclose(
        np.stack(a.joints3d.map(np.stack)), np.stack(b.joints3d.map(np.stack)), atol=1e-6
    )


def test_subject_height_sets_the_rigs_scale(scene, anny_body, tmp_path) -> None:
    """Told a height 15 % above the scene body's, the rig comes out 15 % larger than the truth."""
    import torch

    path, truth = scene
    height = 1.15 * float(anny_body.standing_height(torch.zeros(1, anny_body.shape_dim))[0])
    out = tmp_path / "run"
    process(scene_options(path, out, mode="self-calibrated", batch_frames=FRAMES, subject_height_m=height))
    rig = Rig.load(out / RIG_FILE)
    for name, (R_true, t_true) in poses_in_frame_of(truth["cameras"], rig.reference).items():
        if name == rig.reference:
            continue
        centre = -rig.rotations[name].T @ rig.translations[name]
        assert np.linalg.norm(centre) / np.linalg.norm(-R_true.T @ t_true) == pytest.approx(1.15, rel=0.03)
