"""Detectors, backbones and body models are looked up by name in one registry dict each: a module
registered under a new name is buildable by that name, with the spec the caller gave."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from mvhmr_logs.backbones.factory import BACKBONES, make_backbone
from mvhmr_logs.backbones.spec import BackboneSpec
from mvhmr_logs.body import BODY_MODELS, load_body_model
from mvhmr_logs.body.base import BodySpec
from mvhmr_logs.detect import DETECTORS, make_detector
from mvhmr_logs.detect.base import Detector, DetectorSpec
from mvhmr_logs.errors import ConfigError
from mvhmr_logs.types import PersonDetection


class _Fake(Detector):
    name, layout = "fake", "coco17"

    def __init__(self, spec: DetectorSpec) -> None:
        super().__init__(max_people=spec.max_people)
        self.spec = spec

    def _detect_view(self, camera_name, image_rgb, camera, frameset):
        box = np.array([1.0, 2.0, 3.0, 4.0])
        return [PersonDetection(bbox_xyxy=box, keypoints=np.zeros((17, 3)), layout=self.layout, score=0.9)]


def _register(monkeypatch: pytest.MonkeyPatch, registry: dict[str, str], name: str, build) -> None:
    module = types.ModuleType(f"fake_{name}_module")
    module.build = build  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(registry, name, module.__name__)


def test_a_registered_detector_is_built_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    _register(monkeypatch, DETECTORS, "fake", _Fake)
    detector = make_detector("fake", max_people=2, weights="w", answer=42)
    assert isinstance(detector, _Fake) and detector.max_people == 2
    assert detector.spec == DetectorSpec(max_people=2, weights="w", options={"answer": 42})
    boxes = detector.persons_in_view("cam", np.zeros((4, 4, 3), np.uint8), None, None)
    assert boxes[0].score == 0.9
    known = "choose one of blazepose, synthpose, log, fake"
    with pytest.raises(ConfigError, match=f"unknown detector 'nope'; {known}"):
        make_detector("nope")


def test_detector_spec_checks_once_for_every_detector() -> None:
    with pytest.raises(ConfigError, match="--max-people must be at least 1, got 0"):
        DetectorSpec(max_people=0)
    for name in ("synthpose", "log"):
        refused = f"--flip-test is for BlazePose's landmarks, not --detector {name}$"
        with pytest.raises(ConfigError, match=refused):
            make_detector(name, flip_test=True, weights="unused", recording="unused")


def test_a_registered_backbone_is_built_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[BackboneSpec] = []
    _register(monkeypatch, BACKBONES, "fake-fit", lambda spec: built.append(spec) or "the backbone")
    assert make_backbone("fake-fit", None, checkpoint="c.ckpt", fp16=True) == "the backbone"
    assert built == [BackboneSpec(checkpoint="c.ckpt", fp16=True)]
    with pytest.raises(TypeError):
        make_backbone("fake-fit", None, no_such_setting=1)
    known = "choose one of blazepose-fit, hmr2, camerahmr, tokenhmr, fake-fit"
    with pytest.raises(ConfigError, match=f"unknown backbone 'x'; {known}"):
        make_backbone("x", None)


def test_a_registered_body_model_is_built_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    _register(monkeypatch, BODY_MODELS, "mannequin", lambda spec: ("mannequin", spec))
    assert load_body_model("mannequin", proportions=True) == ("mannequin", BodySpec(proportions=True))
    with pytest.raises(ConfigError, match="unknown body model 'smplx'; choose one of anny, smpl, mannequin"):
        load_body_model("smplx")
