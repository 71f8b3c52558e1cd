"""run.rrd writer on synthetic frames: loads back with rerun, importer-compatible names, chunked parts."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from mvhmr_logs.export.rrd import (
    BODY_COLOR,
    FITTED_COLOR,
    BodyVisual,
    FrameVisual,
    RrdWriter,
    person_colors,
    rows_per_entity,
    thumbnail,
)
from mvhmr_logs.export.schema import coco17_names
from mvhmr_logs.types import CameraModel

JOINTS = coco17_names()


def _camera(name: str, angle: float) -> CameraModel:
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0], [0, 0, -1], [s, c, 0]], dtype=np.float64)  # looks horizontally, z up world
    return CameraModel(
        name=name,
        width=64,
        height=48,
        K=np.array([[50, 0, 32], [0, 50, 24], [0, 0, 1.0]]),
        R_world_to_cam=R,
        t_world_to_cam=np.array([0, 0, 3.0]),
        frame_id=name,
    )


def _entities_and_timelines(path):
    reader = rr.chunk.RrdReader(path)
    recordings = reader.recordings()
    assert len(recordings) == 1 and recordings[0].recording_id == "test-rec"
    assert len(reader.blueprints()) == 1
    return recordings[0], str(reader.store().schema())


@pytest.mark.parametrize("images", ["none", "thumb", "full"])
def test_rrd_holds_expected_entities(tmp_path, images) -> None:
    cams = {"cam01": _camera("cam01", 0.0), "cam02": _camera("cam02", 1.5)}
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    writer = RrdWriter(
        tmp_path, cameras=cams, joint_names=JOINTS, faces=faces, images=images, recording_id="test-rec"
    )
    writer.write_header()
    rng = np.random.default_rng(0)
    for chunk in range(2):
        writer.begin_chunk(chunk)
        for f in range(chunk * 2, chunk * 2 + 2):
            visual = FrameVisual(
                frame_index=f,
                timestamp_ns=1_700_000_000_000_000_000 + f * 16_666_667,
                images={c: rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for c in cams},
                detected={c: np.c_[rng.uniform(0, 48, (17, 2)), np.ones(17)] for c in cams},
                fitted={c: rng.uniform(0, 48, (17, 2)) for c in cams},
                bodies=[BodyVisual(0, "world", rng.normal(size=(17, 3)), rng.normal(size=(4, 3)))],
            )
            writer.log_frame(visual)
            writer.log_losses(f, visual.timestamp_ns, 0, {"total": np.linspace(2, 1, 5), "kp": np.ones(5)})
        writer.end_chunk()
        assert writer.path.exists()  # valid after every chunk
    writer.finish()
    assert not writer.parts_dir.exists()
    recording, text = _entities_and_timelines(writer.path)
    for needed in (
        "/tf",
        "/cam01/calibration",
        "/cam02/calibration",
        "world/bodies/person_0/mesh",
        "world/bodies/person_0/joints",
        "world/bodies/person_0/skeleton",
        "tta/loss/person_0/frame_000003",
        "tta/loss_final/person_0/total",
        "frame",
        "timestamp",
        "tta_step",
        "Transform3D:child_frame",
        "Pinhole:image_from_camera",
    ):
        assert needed in text, needed
    plane = "thumb" if images == "thumb" else "image"
    assert f"/cam01/{plane}/keypoints/detected" in text
    assert f"/cam01/{plane}/keypoints/fitted" in text
    assert ("EncodedImage:blob" in text) == (images != "none")


def _write_chunks(writer: RrdWriter, chunks: range, rng: np.random.Generator) -> None:
    for chunk in chunks:
        writer.begin_chunk(chunk)
        visual = FrameVisual(
            frame_index=chunk,
            timestamp_ns=1_700_000_000_000_000_000 + chunk * 16_666_667,
            detected={"cam01": np.c_[rng.uniform(0, 48, (17, 2)), np.ones(17)]},
            bodies=[BodyVisual(0, "world", rng.normal(size=(17, 3)))],
        )
        writer.log_frame(visual)
        writer.end_chunk()


def test_run_rrd_is_merged_on_a_geometric_schedule_and_holds_every_chunk(tmp_path, monkeypatch) -> None:
    import mvhmr_logs.export.rrd as rrd_module

    calls: list[int] = []
    merge_files = RrdWriter._merge_files
    monkeypatch.setattr(
        RrdWriter, "_merge_files", lambda self, files: (calls.append(len(files)), merge_files(self, files))
    )
    cams = {"cam01": _camera("cam01", 0.0)}
    writer = RrdWriter(
        tmp_path, cameras=cams, joint_names=JOINTS, faces=None, images="none", recording_id="test-rec"
    )
    writer.write_header()
    _write_chunks(writer, range(40), np.random.default_rng(0))
    # merged after chunks 1-4 (each), then when the new ones reach a quarter of those merged:
    # far fewer merges than chunks, and never all parts at once after the first
    assert len(calls) < 20 and max(calls[1:]) <= 1 + int(rrd_module.MERGE_FRACTION * 40) + 1
    partial = rows_per_entity(writer.path)["/world/bodies/person_0/joints"]
    assert 40 * (1 - rrd_module.MERGE_FRACTION) <= partial < 40  # valid, lagging by under a quarter
    writer.finish(keep_parts=True)
    assert rows_per_entity(writer.path)["/world/bodies/person_0/joints"] == 40
    _entities_and_timelines(writer.path)  # one recording, one blueprint


def test_a_resumed_writer_rebuilds_run_rrd_from_the_parts_without_duplicates(tmp_path, monkeypatch) -> None:
    import mvhmr_logs.export.rrd as rrd_module

    monkeypatch.setattr(rrd_module, "MERGE_BATCH", 3)  # the rebuild takes several merge calls
    cams = {"cam01": _camera("cam01", 0.0)}

    def writer() -> RrdWriter:
        return RrdWriter(
            tmp_path, cameras=cams, joint_names=JOINTS, faces=None, images="none", recording_id="test-rec"
        )

    first = writer()
    first.write_header()
    _write_chunks(first, range(12), np.random.default_rng(0))
    # the crash: chunk 11 was merged, then redone by the resumed run (same index, same data)
    second = writer()
    second.write_header()
    _write_chunks(second, range(11, 14), np.random.default_rng(1))
    second.finish()
    rows = rows_per_entity(second.path)
    assert rows["/world/bodies/person_0/joints"] == 14
    assert rows["/cam01/image/keypoints/detected"] == 14
    _entities_and_timelines(second.path)


def test_one_stream_writes_every_part_and_each_part_holds_its_own_chunk(tmp_path, monkeypatch) -> None:
    # a new rerun stream per chunk kept memory for each (growth without bound over a long run)
    made: list[object] = []
    stream_class = rr.RecordingStream

    def counting(*args, **kwargs):
        made.append(stream_class(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(rr, "RecordingStream", counting)
    cams = {"cam01": _camera("cam01", 0.0)}
    writer = RrdWriter(
        tmp_path, cameras=cams, joint_names=JOINTS, faces=None, images="none", recording_id="test-rec"
    )
    writer.write_header()
    rng = np.random.default_rng(0)
    for chunk in range(3):
        stamp = 1_700_000_000_000_000_000 + chunk * 16_666_667
        writer.begin_chunk(chunk)
        writer.log_frame(FrameVisual(chunk, stamp, bodies=[BodyVisual(0, "world", rng.normal(size=(17, 3)))]))
        writer.log_losses(chunk, stamp, 0, {"kp": np.arange(5.0)})
        writer.end_chunk()
    assert len(made) == 1
    for chunk in range(3):
        part = rows_per_entity(tmp_path / "run.parts" / f"chunk-{chunk:09d}.rrd")
        assert part["/world/bodies/person_0/joints"] == 1
        assert {e for e in part if e.startswith("/tta/loss/")} == {f"/tta/loss/person_0/frame_{chunk:06d}"}
    writer.finish()
    assert rows_per_entity(writer.path)["/world/bodies/person_0/joints"] == 3


def test_thumbnails_keep_the_aspect_and_map_to_themselves() -> None:
    image = np.random.default_rng(0).integers(0, 255, (960, 540, 3), dtype=np.uint8)
    thumb = thumbnail(image)
    assert thumb.shape == (320, 180, 3)
    # the pipeline hands the writer thumbnails already: they must not shrink again
    assert thumbnail(thumb) is thumb
    small = image[:100, :80]
    assert thumbnail(small) is small


def test_people_get_colours_of_their_own_the_first_keeps_the_default() -> None:
    assert person_colors(0) == (BODY_COLOR, FITTED_COLOR)
    meshes = [person_colors(k)[0] for k in range(6)]
    assert len(set(meshes)) == 6  # the first six people all differ
    assert person_colors(7) == person_colors(2)  # then the palette repeats
