"""run.rrd writer on synthetic frames: loads back with rerun, importer-compatible names, chunked parts."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from mvhmr_logs.errors import MvhmrError
from mvhmr_logs.export.rrd import (
    BODY_COLOR,
    CURVE_DECADE_UNITS,
    CURVE_ROOT,
    CURVE_WIDTH,
    FITTED_COLOR,
    BodyVisual,
    FrameVisual,
    RrdWriter,
    person_colors,
    rows_per_entity,
    thumbnail,
    tint,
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
    import mvhmr_logs.export.rrd_parts as rrd_module

    calls: list[int] = []
    merge_files = rrd_module.RrdParts._merge_files
    monkeypatch.setattr(
        rrd_module.RrdParts,
        "_merge_files",
        lambda self, files: (calls.append(len(files)), merge_files(self, files)),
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
    import mvhmr_logs.export.rrd_parts as rrd_module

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


def _rows(path, entity: str, component: str | None = None) -> list[dict]:
    """Every row logged to ``entity`` (temporal and static) that holds ``component`` (any when None)."""
    out = []
    for chunk in rr.chunk.RrdReader(path).store().stream().to_chunks():
        if chunk.entity_path == entity:
            out += [r for r in chunk.to_record_batch().to_pylist() if component is None or component in r]
    return out


def _views(item) -> list:
    """The views of a blueprint container tree."""
    if hasattr(item, "origin"):
        return [item]
    return [v for child in item.contents for v in _views(child)]


def _rgba(color: tuple[int, ...], alpha: int = 255) -> int:
    r, g, b = color[:3]
    return (r << 24) | (g << 16) | (b << 8) | (color[3] if len(color) > 3 else alpha)


def test_each_layout_draws_its_own_edges_and_each_person_their_colour(tmp_path) -> None:
    """SMPL's joints3d names COCO's points first, then its own joints (``left_hip`` twice): the fitted
    skeleton over the 17 COCO points must use COCO's edges at COCO's positions (it drew past the 17th
    point once), and each person's 2D points take the colour of their 3D body."""
    from mvhmr_logs.body.smpl import SMPL_JOINT_NAMES

    joint_names = [*JOINTS, "pelvis", *SMPL_JOINT_NAMES[1:]]  # what pipeline._joint_names gives for SMPL
    assert joint_names.index("left_hip") < 17 < len(joint_names) - 1 - joint_names[::-1].index("left_hip")
    cams = {"cam01": _camera("cam01", 0.0)}
    writer = RrdWriter(
        tmp_path, cameras=cams, joint_names=joint_names, faces=None, images="none", recording_id="test-rec"
    )
    assert all(a < 17 and b < 17 for a, b in writer.edges) and len(writer.edges) == 16
    writer.write_header()
    writer.begin_chunk(0)
    rng = np.random.default_rng(1)
    det = np.concatenate([rng.uniform(0, 48, (2, 33, 2)), np.full((2, 33, 1), 0.5)], axis=2)
    fitted = rng.uniform(0, 48, (2, 17, 2))
    writer.log_frame(
        FrameVisual(
            frame_index=0,
            timestamp_ns=1_700_000_000_000_000_000,
            detected={"cam01": det},  # BlazePose's 33 points: detected points carry no edges
            fitted={"cam01": fitted},
            detected_ids={"cam01": [3, 0]},
            fitted_ids={"cam01": [0, 3]},
            bodies=[BodyVisual(p, "world", rng.normal(size=(len(joint_names), 3))) for p in (0, 3)],
        )
    )
    with pytest.raises(MvhmrError, match="17 fitted points, but layout 'blazepose33' has 33"):
        writer.log_frame(FrameVisual(1, 1_700_000_000_100_000_000, fitted={"cam01": fitted[0]},
                                     fitted_layout="blazepose33"))
    writer.end_chunk()
    writer.finish()
    (row,) = _rows(writer.path, "/cam01/image/keypoints/fitted_skeleton", "LineStrips2D:strips")
    strips = np.asarray(row["LineStrips2D:strips"])
    assert strips.shape == (2 * 16, 2, 2)
    np.testing.assert_allclose(strips[0], fitted[0][list(writer.edges[0])])
    assert row["LineStrips2D:colors"] == [_rgba(person_colors(0)[1])] * 16 + [_rgba(person_colors(3)[1])] * 16
    (row,) = _rows(writer.path, "/cam01/image/keypoints/detected", "Points2D:colors")
    alpha = int(55 + 200 * 0.5)
    assert row["Points2D:colors"] == (
        [_rgba(tint(person_colors(3)[1]), alpha)] * 33 + [_rgba(tint(person_colors(0)[1]), alpha)] * 33
    )
    (row,) = _rows(writer.path, "/cam01/image/keypoints/fitted", "Points2D:colors")
    assert row["Points2D:colors"][17:] == [_rgba(person_colors(3)[1])] * 17
    (row,) = _rows(writer.path, "/world/bodies/person_3/skeleton", "LineStrips3D:strips")
    assert len(row["LineStrips3D:strips"]) == 16


def test_per_step_losses_plot_on_the_frame_timeline(tmp_path) -> None:
    """The frame under the cursor's loss curves: a 2D plot logged at that frame (x the step, y up with
    log10 of the loss), shown by the default blueprint next to the time series."""
    cams = {"cam01": _camera("cam01", 0.0)}
    writer = RrdWriter(
        tmp_path, cameras=cams, joint_names=JOINTS, faces=None, images="none", recording_id="test-rec"
    )
    writer.write_header()
    writer.begin_chunk(0)
    losses = {"total": np.array([10.0, 1.0, 0.1]), "kp": np.array([1e-2, 1e-3, 1e-4]), "ana": np.zeros(3)}
    for f in (0, 1):
        writer.log_losses(f, 1_700_000_000_000_000_000 + f, 1, {k: v * (f + 1) for k, v in losses.items()})
    writer.end_chunk()
    writer.finish()
    rows = _rows(writer.path, f"/{CURVE_ROOT}/person_1/curves")
    assert [r["frame"] for r in rows] == [0, 1]
    first = rows[0]
    assert first["LineStrips2D:labels"] == ["total", "kp"]  # largest last value first; the zero term left out
    total, kp = (np.asarray(s) for s in first["LineStrips2D:strips"])
    np.testing.assert_allclose(total[:, 0], [0.0, CURVE_WIDTH / 2, CURVE_WIDTH])
    # one decade per CURVE_DECADE_UNITS, larger losses higher up (smaller y)
    np.testing.assert_allclose(np.diff(total[:, 1]), [CURVE_DECADE_UNITS] * 2, rtol=1e-5)
    assert np.all(kp[:, 1] > total[:, 1])
    assert all("frame" not in r for r in _rows(writer.path, f"/{CURVE_ROOT}/person_1/axes"))  # static
    (legend,) = _rows(writer.path, f"/{CURVE_ROOT}/person_1/legend", "Points2D:labels")[:1]
    assert legend["Points2D:labels"] == ["total 0.1", "kp 0.0001"]
    views = _views(writer.blueprint().root_container)
    (plot,) = [v for v in views if str(v.origin) == f"/{CURVE_ROOT}"]
    assert type(plot).__name__ == "Spatial2DView"
