"""2D keypoint detectors behind one interface (``Detector``), chosen by name from ``DETECTORS``.

- ``blazepose``: the embedded BlazePose GHUM full on LiteRT (layout ``blazepose33``);
- ``synthpose``: SynthPose/VitPose from a local transformers checkpoint (layout ``synthpose52``);
- ``log``: keypoints already stored in the recording (layout from the log).

Each name maps to a module exposing ``build(spec: DetectorSpec) -> Detector``, imported only when
that detector is built; a new detector is one new module and one line here.
Subject selection across views and time, and left/right swap fixing, are in
``mvhmr_logs.track.selection``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mvhmr_logs import registry
from mvhmr_logs.detect.base import Detector, DetectorSpec

DETECTORS: dict[str, str] = {
    "blazepose": "mvhmr_logs.detect.blazepose",
    "synthpose": "mvhmr_logs.detect.synthpose",
    "log": "mvhmr_logs.detect.log",
}


def build_detector(name: str, spec: DetectorSpec) -> Detector:
    """The detector called ``name`` (a key of ``DETECTORS``) built from ``spec``."""
    return registry.build(DETECTORS, "detector", name, spec)


def make_detector(
    name: str = "blazepose",
    models_dir: str | Path | None = None,
    weights: str | Path | None = None,
    max_people: int = 1,
    recording: Any = None,
    flip_test: bool = False,
    **options: Any,
) -> Detector:
    """The detector called ``name``, its ``DetectorSpec`` from these arguments (see there); extra
    ``options`` go to the detector class."""
    spec = DetectorSpec(max_people, models_dir, weights, recording, flip_test, options)
    return build_detector(name, spec)


__all__ = ["DETECTORS", "Detector", "DetectorSpec", "build_detector", "make_detector"]
