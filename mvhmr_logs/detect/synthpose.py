"""SynthPose (the paper's detector): a VitPose top-down model from a local transformers folder.

Person boxes come from a box detector (default: the embedded BlazePose, its
landmark-extent boxes); each box is cropped to 256×192 by the VitPose image
processor (COCO xywh box, ×1.25 padding, affine warp), the model returns
(K, 64, 48) heatmaps, and the processor's post-processing decodes them
(argmax, DARK sub-pixel refinement, mapping back to image pixels); the
keypoint score is the heatmap maximum. The folder is read with
``local_files_only`` (config.json, model.safetensors, optionally
preprocessor_config.json); nothing is downloaded.

SynthPose predicts 52 points: the 17 COCO keypoints and 35 anatomical
markers (layout ``synthpose52`` of ``mvhmr_logs.body.keypoints``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.detect.base import Detector, DetectorSpec
from mvhmr_logs.errors import ConfigError, ModelFileError
from mvhmr_logs.types import CameraModel, FrameSet, PersonDetection

# Keypoint names as the body room's layouts spell them (HF id2label spells COCO ones "L_Eye", ...).
SYNTHPOSE52_NAMES = tuple(get_layout("synthpose52").names)
COCO17_NAMES = tuple(get_layout("coco17").names)


def layout_for(num_keypoints: int) -> tuple[str, tuple[str, ...]]:
    """Layout name and keypoint names of a VitPose model with ``num_keypoints`` outputs."""
    if num_keypoints == 52:
        return "synthpose52", SYNTHPOSE52_NAMES
    if num_keypoints == 17:
        return "coco17", COCO17_NAMES
    raise ModelFileError(f"VitPose model predicts {num_keypoints} keypoints; expected 52 (SynthPose) "
                         "or 17 (COCO)")


class SynthPoseDetector(Detector):
    """VitPose/SynthPose keypoints on the persons found by ``box_detector``.

    ``weights`` is the local model folder. ``box_detector`` (any Detector)
    supplies the boxes; by default the embedded BlazePose (``models_dir``).
    """

    name = "synthpose"

    def __init__(self, weights: str | Path, max_people: int = 1, *, models_dir: str | Path | None = None,
                 box_detector: Detector | None = None, device: str = "cpu", box_padding: float = 0.1) -> None:
        super().__init__(max_people=max_people)
        from transformers import VitPoseForPoseEstimation, VitPoseImageProcessor

        folder = Path(weights).expanduser()
        if not (folder / "config.json").is_file():
            raise ConfigError(f"{folder}: not a VitPose model folder (no config.json); give "
                              "--detector-weights the folder saved with save_pretrained")
        try:
            model = VitPoseForPoseEstimation.from_pretrained(folder, local_files_only=True)
            self.model = model.to(device).eval()
        except (OSError, ValueError) as error:
            raise ModelFileError(f"{folder}: cannot load the VitPose model ({error})") from None
        if (folder / "preprocessor_config.json").is_file():
            self.processor = VitPoseImageProcessor.from_pretrained(folder, local_files_only=True)
        else:
            self.processor = VitPoseImageProcessor()
        if getattr(self.model.config.backbone_config, "num_experts", 1) > 1:
            raise ModelFileError(f"{folder}: mixture-of-experts VitPose (num_experts > 1) needs a dataset "
                                 "index; SynthPose checkpoints have one expert")
        self.layout, self.keypoint_names = layout_for(int(self.model.config.num_labels))
        self.device = device
        self.box_padding = box_padding
        if box_detector is None:
            from mvhmr_logs.detect.blazepose import BlazePoseDetector

            box_detector = BlazePoseDetector(models_dir, max_people=max_people)
        self.box_detector = box_detector

    def reset(self) -> None:
        self.box_detector.reset()

    def state(self) -> dict[str, Any] | None:
        return self.box_detector.state()

    def restore(self, state: Mapping[str, Any] | None) -> None:
        self.box_detector.restore(state)

    def _detect_view(
        self, camera_name: str, image_rgb: np.ndarray, camera: CameraModel | None, frameset: FrameSet
    ) -> list[PersonDetection]:
        persons = self.box_detector.persons_in_view(camera_name, image_rgb, camera, frameset)
        persons = persons[: self.max_people]
        if not persons:
            return []
        boxes = np.stack([_padded_xywh(p.bbox_xyxy, self.box_padding, image_rgb.shape) for p in persons])
        keypoints = self.keypoints_in_boxes(image_rgb, boxes)
        return [PersonDetection(bbox_xyxy=p.bbox_xyxy.copy(), keypoints=k, layout=self.layout, score=p.score,
                                track_id=p.track_id) for p, k in zip(persons, keypoints, strict=True)]

    @torch.inference_mode()
    def keypoints_in_boxes(self, image_rgb: np.ndarray, boxes_xywh: np.ndarray) -> list[np.ndarray]:
        """(K, 3) keypoints (x, y pixels, heatmap score) for each COCO xywh box (N, 4) of ``image_rgb``."""
        inputs = self.processor(images=image_rgb, boxes=[boxes_xywh.tolist()], return_tensors="pt")
        outputs = self.model(pixel_values=inputs["pixel_values"].to(self.device))
        results: Any = self.processor.post_process_pose_estimation(outputs, boxes=[boxes_xywh.tolist()])
        out = []
        for result in results[0]:
            xy = result["keypoints"].numpy().astype(np.float64)
            score = np.clip(result["scores"].numpy().astype(np.float64).reshape(-1), 0.0, 1.0)
            out.append(np.concatenate([xy, score[:, None]], axis=1))
        return out


def build(spec: DetectorSpec) -> SynthPoseDetector:
    """SynthPose from ``spec.weights`` (a local VitPose folder); boxes from BlazePose (``spec.models_dir``)
    unless ``spec.options`` names a ``box_detector``."""
    spec.refuse_flip_test("synthpose")
    if spec.weights is None:
        raise ConfigError("--detector synthpose needs --detector-weights DIR (a local VitPose folder)")
    return SynthPoseDetector(spec.weights, max_people=spec.max_people, models_dir=spec.models_dir,
                             **spec.options)


def _padded_xywh(box_xyxy: np.ndarray, pad: float, shape: tuple[int, ...]) -> np.ndarray:
    """COCO (x, y, w, h) of ``box_xyxy`` grown by ``pad`` of its size on each side, inside the image."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    dx, dy = pad * (x1 - x0), pad * (y1 - y0)
    x0, y0 = max(0.0, x0 - dx), max(0.0, y0 - dy)
    x1, y1 = min(shape[1] - 1.0, x1 + dx), min(shape[0] - 1.0, y1 + dy)
    return np.array([x0, y0, max(x1 - x0, 1.0), max(y1 - y0, 1.0)])
