"""``process`` with landmark self-calibration: a detector that marks the left ear 6 cm above the body
model's ear point is learnt from a sample of the run, saved, reused on resume, and the tracks follow it."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from pipeline_scene import LAYOUT, NO_PERSON, ONE_VIEW, project, write_scene

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.pipeline import LANDMARKS_FILE, SimulatedCrash, process
from mvhmr_logs.settings import ProcessOptions

pytestmark = pytest.mark.slow

FRAMES = 12
EAR_OFFSET_M = np.array([0.0, 0.0, 0.06])  # world z is up


@pytest.fixture(scope="module")
def moved_scene(tmp_path_factory):
    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("moved") / "moved.mcap"
    truth = write_scene(path, load_body_model("anny"), frames=FRAMES, moved={"left_ear": EAR_OFFSET_M})
    return path, truth


def _options(path, out, fail_after_chunks=None, **tta) -> ProcessOptions:
    return ProcessOptions(
        input=path,
        out_dir=out,
        detector="log",
        steps=8,
        batch_frames=4,
        rrd_images="none",
        device="cpu",
        quiet=True,
        tta={"landmark_frames": FRAMES, **tta},
        fail_after_chunks=fail_after_chunks,
    )


def _errors_px(out, truth) -> np.ndarray:
    """Per tracked row, camera and COCO point: distance (px) to the annotation (the moved one for the ear)."""
    table = pq.read_table(out / "tracks.parquet").to_pylist()
    ear = get_layout("coco17").index("left_ear")
    errors = []
    for row in table:
        annotated = truth["coco17"][row["frame_index"]].copy()
        annotated[ear] += EAR_OFFSET_M
        tracked = np.asarray(row["joints3d"][: len(annotated)])
        for cam in truth["cameras"].values():
            errors.append(np.linalg.norm(project(cam, tracked) - project(cam, annotated), axis=-1))
    return np.asarray(errors)


def test_calibrated_landmarks_are_learnt_saved_reused_and_followed(moved_scene, tmp_path) -> None:
    path, truth = moved_scene
    out = tmp_path / "calibrated"
    with pytest.raises(SimulatedCrash):
        process(_options(path, out, fail_after_chunks=1))
    saved = out / LANDMARKS_FILE
    assert saved.is_file()  # written before the first chunk
    resumed = process(_options(path, out))
    assert resumed.resumed_after_frame is not None
    info = resumed.run["landmark_calibration"]
    assert info["source"] == str(saved)
    usable = FRAMES - len({NO_PERSON, ONE_VIEW})
    assert info["frames"] == usable
    shifts = info["shift_mm"]
    assert "left_ear" in shifts and set(shifts) <= set(get_layout(LAYOUT).names)
    # the ear moved most; the rest also move by the first fit's consistent misses (up to ~3 cm here)
    assert max(shifts, key=shifts.get) == "left_ear" and shifts["left_ear"] > 30.0, shifts

    plain = tmp_path / "plain"
    process(_options(path, plain, landmark_calibration=False))
    assert pq.read_table(plain / "tracks.parquet").num_rows == pq.read_table(out / "tracks.parquet").num_rows
    calibrated, plain = _errors_px(out, truth), _errors_px(plain, truth)
    ear = get_layout("coco17").index("left_ear")
    assert np.median(calibrated[:, ear]) < 0.5 * np.median(plain[:, ear])  # ~1.3 px against ~3.1
    assert np.median(calibrated) <= np.median(plain)


def test_an_unknown_point_scope_is_a_config_error(moved_scene, tmp_path) -> None:
    with pytest.raises(ConfigError, match="landmark_points"):
        process(_options(moved_scene[0], tmp_path, landmark_points="legs"))
