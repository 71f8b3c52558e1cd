"""A bad frame costs a frame: one undecodable JPEG drops that view of that frame set, the run goes on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pipeline_scene import NO_PERSON, scene_options, write_scene

import mvhmr_logs.ingest.writer as writer_module
from mvhmr_logs.errors import InputError
from mvhmr_logs.ingest.bad_frames import decode_warnings, drop_undecodable_views, reason
from mvhmr_logs.types import FrameSet, LazyImage

BAD_FRAME, BAD_CAMERA = 1, "cam02"


def _image(ok: bool) -> LazyImage:
    def decode() -> np.ndarray:
        if not ok:
            raise InputError("x.mcap: /cam/image: image at log time 5 ns: OpenCV could not decode")
        return np.zeros((2, 2, 3), np.uint8)

    return LazyImage(decode)


def test_drop_undecodable_views_keeps_the_rest() -> None:
    fs = FrameSet(frame_index=3, timestamp_ns=10, images={"a": _image(True), "b": _image(False)},
                  cameras={}, stamps_ns={"a": 9, "b": 11}, skew_ns=2)
    skipped: list[str] = []
    out = drop_undecodable_views(fs, skipped.append)
    assert list(out.images) == ["a"] and out.stamps_ns == {"a": 9} and skipped == [reason("b")]
    good = FrameSet(3, 10, {"a": _image(True)}, {}, {"a": 9}, 0)
    assert drop_undecodable_views(good, skipped.append) is good
    assert decode_warnings({reason("b"): 2, "no person detected": 1}) == [
        "camera b: 2 image(s) did not decode; those views were left out of their frame sets "
        "(the rest of each frame set was used)"]


@pytest.mark.slow
def test_one_truncated_jpeg_costs_one_view(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.pipeline import process

    calls = {"n": 0}
    real = writer_module.encode_compressed
    cams_per_frame = 4
    target = BAD_FRAME * cams_per_frame + int(BAD_CAMERA[-2:]) - 1

    def encode(rgb, fmt="jpeg", quality=90):  # the target image: its JPEG cut in half
        data = real(rgb, fmt, quality)
        calls["n"] += 1
        return data[: len(data) // 2] if calls["n"] - 1 == target else data

    monkeypatch.setattr(writer_module, "encode_compressed", encode)
    path = tmp_path / "scene.mcap"
    write_scene(path, load_body_model("anny"), frames=3)
    monkeypatch.setattr(writer_module, "encode_compressed", real)
    result = process(scene_options(path, tmp_path / "out", steps=2))
    info = json.loads((tmp_path / "out" / "run.json").read_text())
    assert info["status"] == "complete"
    assert info["framesets"]["skipped_by_reason"].get(reason(BAD_CAMERA)) == 1
    assert any(BAD_CAMERA in w and "did not decode" in w for w in info["warnings"])
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "out" / "tracks.parquet").to_pydict()
    assert NO_PERSON == 2
    row = table["frame_index"].index(BAD_FRAME)  # the frame set with the bad view was still fitted
    assert BAD_CAMERA not in table["views"][row] and len(table["views"][row]) == 3
    assert result.run["rows"] == len(table["frame_index"]) == 2  # frame set 2 has nobody (NO_PERSON)
