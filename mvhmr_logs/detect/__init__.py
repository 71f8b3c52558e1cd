"""2D keypoint detectors behind one interface (``Detector``), chosen by ``make_detector``.

- ``blazepose``: the embedded BlazePose GHUM full on LiteRT (layout ``blazepose33``);
- ``synthpose``: SynthPose/VitPose from a local transformers checkpoint (layout ``synthpose52``);
- ``log``: keypoints already stored in the recording (layout from the log).

Subject selection across views and time, and left/right swap fixing, are in
``mvhmr_logs.track.selection``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mvhmr_logs.detect.base import Detector
from mvhmr_logs.errors import ConfigError

DETECTORS = ("blazepose", "synthpose", "log")


def make_detector(
    name: str = "blazepose",
    models_dir: str | Path | None = None,
    weights: str | Path | None = None,
    max_people: int = 1,
    recording: Any = None,
    flip_test: bool = False,
    **options: Any,
) -> Detector:
    """The detector called ``name``.

    ``models_dir`` holds pre-provisioned BlazePose files (else the user
    cache, fetched on first use); ``weights`` is SynthPose's checkpoint folder;
    ``recording`` is the MCAP path (or an opened recording) the ``log``
    detector reads keypoints from; ``flip_test`` is BlazePose's (``BlazePoseDetector``). Extra
    ``options`` go to the detector class.
    """
    if max_people < 1:
        raise ConfigError(f"--max-people must be at least 1, got {max_people}")
    if flip_test and name != "blazepose":
        raise ConfigError(f"--flip-test is for BlazePose's landmarks, not --detector {name}")
    if name == "blazepose":
        from mvhmr_logs.detect.blazepose import BlazePoseDetector

        return BlazePoseDetector(models_dir, max_people=max_people, flip_test=flip_test, **options)
    if name == "synthpose":
        if weights is None:
            raise ConfigError("--detector synthpose needs --detector-weights DIR (a local VitPose folder)")
        from mvhmr_logs.detect.synthpose import SynthPoseDetector

        return SynthPoseDetector(weights, max_people=max_people, models_dir=models_dir, **options)
    if name == "log":
        if recording is None:
            raise ConfigError("--detector log needs the recording to read keypoints from")
        from mvhmr_logs.detect.log import LogDetector

        return LogDetector(recording, max_people=max_people, **options)
    raise ConfigError(f"unknown detector {name!r}; choose one of {', '.join(DETECTORS)}")


__all__ = ["DETECTORS", "Detector", "make_detector"]
