"""SynthPose/VitPose from a local folder: a tiny random model saved with save_pretrained."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers")

from mvhmr_logs.body.sides import flip_permutation  # noqa: E402
from mvhmr_logs.detect import make_detector  # noqa: E402
from mvhmr_logs.detect.base import Detector  # noqa: E402
from mvhmr_logs.detect.synthpose import SYNTHPOSE52_NAMES, SynthPoseDetector  # noqa: E402
from mvhmr_logs.errors import ConfigError, ModelFileError  # noqa: E402
from mvhmr_logs.types import FrameSet, LazyImage, PersonDetection  # noqa: E402

BOX = np.array([100.0, 80.0, 220.0, 400.0])


class FixedBox(Detector):
    """A box source that always reports one person at ``BOX``."""

    name = "fixed"
    layout = "none"

    def _detect_view(self, camera_name, image_rgb, camera, frameset):
        return [PersonDetection(BOX.copy(), np.zeros((0, 3)), "none", 0.7, None, 5)]


def _tiny_synthpose(folder: Path, num_labels: int = 52) -> Path:
    import torch
    from transformers import (
        VitPoseBackboneConfig,
        VitPoseConfig,
        VitPoseForPoseEstimation,
        VitPoseImageProcessor,
    )

    torch.manual_seed(0)
    backbone = VitPoseBackboneConfig(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=2,
                                     out_indices=[2])
    config = VitPoseConfig(backbone_config=backbone, num_labels=num_labels,
                           id2label=dict(enumerate(SYNTHPOSE52_NAMES[:num_labels])))
    VitPoseForPoseEstimation(config).save_pretrained(folder)
    VitPoseImageProcessor().save_pretrained(folder)
    return folder


def _frameset(image: np.ndarray) -> FrameSet:
    return FrameSet(0, 0, {"cam01": LazyImage(lambda: image)}, {}, {"cam01": 0}, 0)


def test_tiny_random_synthpose_loads_and_returns_its_layout(tmp_path: Path) -> None:
    folder = _tiny_synthpose(tmp_path / "synthpose")
    assert (folder / "config.json").is_file() and (folder / "model.safetensors").is_file()
    detector = make_detector("synthpose", weights=folder, box_detector=FixedBox())
    assert isinstance(detector, SynthPoseDetector)
    assert detector.layout == "synthpose52" and detector.keypoint_names == SYNTHPOSE52_NAMES
    image = np.random.default_rng(0).integers(0, 255, (480, 320, 3), dtype=np.uint8)
    det = detector.detect(_frameset(image))
    person = det.subject("cam01")
    assert person.layout == "synthpose52" and person.keypoints.shape == (52, 3)
    assert person.track_id == 5 and person.world_landmarks_m is None
    np.testing.assert_allclose(person.bbox_xyxy, BOX)
    assert np.all((person.keypoints[:, 2] >= 0) & (person.keypoints[:, 2] <= 1))
    # Decoded points land in the crop the model saw: the padded box, aspect 192:256, ×1.25.
    centre = (BOX[:2] + BOX[2:]) / 2
    w, h = (BOX[2:] - BOX[:2]) * 1.2
    h = max(h, w * 256 / 192)
    half = np.array([h * 192 / 256, h]) * 1.25 / 2
    cell = 2 * half / np.array([48, 64])  # sub-pixel refinement may step up to one heatmap cell out
    assert np.all(np.abs(person.keypoints[:, :2] - centre) <= half + cell)
    # left/right pairs of the layout are what swap fixing uses
    assert (flip_permutation(detector.keypoint_names) != np.arange(52)).sum() == 46


def test_heatmap_peak_decodes_to_its_image_position(tmp_path: Path) -> None:
    """A model whose heatmap for keypoint 0 peaks at a known cell maps back to the right pixel."""
    import torch

    folder = _tiny_synthpose(tmp_path / "m")
    detector = SynthPoseDetector(folder, box_detector=FixedBox())
    rows, cols = torch.meshgrid(torch.arange(64.0), torch.arange(48.0), indexing="ij")
    peak = torch.exp(-((cols - 30.4) ** 2 + (rows - 20.0) ** 2) / (2 * 2.0**2))

    class Out:
        heatmaps = peak.expand(1, 52, 64, 48).clone()

    xywh = np.array([[0.0, 0.0, 191.0, 255.0]])  # box → centre (95.5, 127.5), scale (w, h)·1.25/200
    result = detector.processor.post_process_pose_estimation(Out(), boxes=[xywh.tolist()])[0][0]
    x, y = result["keypoints"][0].tolist()
    # heatmap cell (30.4, 20) of 48×64 over the 1.25-padded box: x = cx + (30.4/47 − 0.5)·w', y alike
    assert x == pytest.approx(95.5 + (30.4 / 47 - 0.5) * 191.0 * 1.25, abs=1.5)
    assert y == pytest.approx(127.5 + (20.0 / 63 - 0.5) * 255.0 * 1.25, abs=1.5)


def test_bad_folders_say_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no config.json"):
        SynthPoseDetector(tmp_path, box_detector=FixedBox())
    folder = _tiny_synthpose(tmp_path / "coco", num_labels=17)
    assert SynthPoseDetector(folder, box_detector=FixedBox()).layout == "coco17"
    (folder / "model.safetensors").unlink()
    with pytest.raises(ModelFileError, match="cannot load"):
        SynthPoseDetector(folder, box_detector=FixedBox())
