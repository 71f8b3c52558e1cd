"""Decoding of the BlazePose model outputs (MediaPipe's calculators, in numpy).

Detector: ``TensorsToDetectionsCalculator`` (sigmoid scores clipped at ±100,
boxes and 4 keypoints relative to the anchor centres, scaled by 224) and
``NonMaxSuppressionCalculator`` (weighted, IoU 0.3). Landmark model:
``TensorsToLandmarksCalculator`` (39 × x, y, z, visibility, presence in crop
pixels, sigmoid on the last two) and ``RefineLandmarksFromHeatmapCalculator``
(kernel 7, refine when the window's max confidence ≥ 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


@dataclass(frozen=True)
class RawDetection:
    """One detector hit, normalised to the square detector input.

    ``box_xyxy`` (4,) and ``keypoints`` (4, 2) in [0, 1] of the letterboxed
    input; keypoint 0 is the hip centre, 1 the full-body scale point, 2 the
    shoulder centre, 3 the upper-body scale point.
    """

    score: float
    box_xyxy: np.ndarray
    keypoints: np.ndarray


def decode_detections(
    regressors: np.ndarray, scores_raw: np.ndarray, anchors: np.ndarray, *, input_size: int = 224,
    min_score: float = 0.5, num_keypoints: int = 4,
) -> list[RawDetection]:
    """Detections above ``min_score`` from the raw outputs.

    ``regressors`` (N, 12): x_centre, y_centre, w, h, then 4 keypoints (x, y),
    in input pixels relative to the anchor; ``scores_raw`` (N,) logits;
    ``anchors`` (N, 2) normalised centres.
    """
    scores = sigmoid(np.clip(scores_raw.reshape(-1), -100.0, 100.0))
    keep = np.nonzero(scores >= min_score)[0]
    if keep.size == 0:
        return []
    reg = regressors.reshape(regressors.shape[-2], -1)[keep] / input_size
    centre = anchors[keep]
    xy = reg[:, 0:2] + centre
    half = reg[:, 2:4] / 2.0
    boxes = np.concatenate([xy - half, xy + half], axis=1)
    kps = reg[:, 4:4 + 2 * num_keypoints].reshape(-1, num_keypoints, 2) + centre[:, None, :]
    return [RawDetection(float(scores[i]), boxes[j], kps[j]) for j, i in enumerate(keep)]


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(detections: list[RawDetection], iou_threshold: float = 0.3) -> list[RawDetection]:
    """MediaPipe's weighted non-maximum suppression.

    The best-scoring remaining hit absorbs every hit overlapping it by more
    than ``iou_threshold``; its box and keypoints become the score-weighted
    mean of that group, its score stays its own.
    """
    remaining = sorted(detections, key=lambda d: -d.score)
    out: list[RawDetection] = []
    while remaining:
        boxes = np.stack([d.box_xyxy for d in remaining])
        overlap = _iou(remaining[0].box_xyxy, boxes) > iou_threshold
        overlap[0] = True
        group = [d for d, o in zip(remaining, overlap, strict=True) if o]
        weights = np.array([d.score for d in group])
        weights = weights / weights.sum()
        box = np.tensordot(weights, np.stack([d.box_xyxy for d in group]), axes=1)
        kps = np.tensordot(weights, np.stack([d.keypoints for d in group]), axes=1)
        out.append(RawDetection(remaining[0].score, box, kps))
        remaining = [d for d, o in zip(remaining, overlap, strict=True) if not o]
    return out


@dataclass(frozen=True)
class RawLandmarks:
    """Landmark-model output in crop coordinates.

    ``xy`` (39, 2) crop pixels (as sampled by ``roi.crop``: pixel u at u);
    ``visibility``/``presence`` (39,) in [0, 1]; ``world_m`` (39, 3) metres,
    hip-centred, axes aligned with the crop (x right, y down, z away);
    ``pose_flag`` the model's person-present score in [0, 1].
    """

    xy: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    world_m: np.ndarray
    pose_flag: float


def decode_landmarks(
    landmarks_raw: np.ndarray, pose_flag: float, heatmap: np.ndarray | None, world_raw: np.ndarray,
    *, input_size: int = 256, kernel_size: int = 7, min_refine_confidence: float = 0.5,
) -> RawLandmarks:
    """Decode the landmark model's outputs.

    ``landmarks_raw`` (195,) = 39 × (x, y, z, visibility, presence) in crop
    pixels; ``heatmap`` (64, 64, 39) logits or None (no refinement);
    ``world_raw`` (117,) = 39 × (x, y, z) metres.
    """
    values = landmarks_raw.reshape(-1, 5)
    norm = values[:, :2] / input_size
    if heatmap is not None:
        norm = refine_from_heatmap(norm, heatmap, kernel_size, min_refine_confidence)
    return RawLandmarks(
        xy=norm * input_size,
        visibility=sigmoid(values[:, 3]),
        presence=sigmoid(values[:, 4]),
        world_m=world_raw.reshape(-1, 3).astype(np.float64),
        pose_flag=float(pose_flag),
    )


def refine_from_heatmap(norm_xy: np.ndarray, heatmap: np.ndarray, kernel_size: int,
                        min_confidence: float) -> np.ndarray:
    """Confidence-weighted mean of the heatmap window around each landmark (normalised coords).

    ``norm_xy`` (L, 2) in [0, 1] of the crop; ``heatmap`` (h, w, L) logits.
    """
    hm_h, hm_w, _ = heatmap.shape
    out = norm_xy.copy()
    half = (kernel_size - 1) // 2
    for index, (x, y) in enumerate(norm_xy):
        col, row = int(x * hm_w), int(y * hm_h)
        if not (0 <= col < hm_w and 0 <= row < hm_h):
            continue
        r0, r1 = max(0, row - half), min(hm_h, row + half + 1)
        c0, c1 = max(0, col - half), min(hm_w, col + half + 1)
        conf = sigmoid(heatmap[r0:r1, c0:c1, index].astype(np.float64))
        total = conf.sum()
        if conf.max() >= min_confidence and total > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[index] = ((cols * conf).sum() / total / hm_w, (rows * conf).sum() / total / hm_h)
    return out


def unmirrored(raw: RawLandmarks, input_size: int, twin: np.ndarray) -> RawLandmarks:
    """Landmarks found on a crop mirrored left to right (``crop[:, ::-1]``), put back on the crop.

    Crop pixel u of the mirrored crop shows what pixel ``input_size − 1 − u`` showed (crop pixels
    as sampled by ``roi.crop``), so x → ``input_size − 1 − x``; each landmark takes its
    left/right twin's place (``twin`` (39,): index of each landmark's mirror, itself when
    unpaired); world x (the crop's right) changes sign.
    """
    xy = raw.xy[twin].copy()
    xy[:, 0] = (input_size - 1) - xy[:, 0]
    world = raw.world_m[twin].copy()
    world[:, 0] = -world[:, 0]
    return RawLandmarks(xy, raw.visibility[twin].copy(), raw.presence[twin].copy(), world, raw.pose_flag)


def flip_averaged(raw: RawLandmarks, mirror: RawLandmarks, count: int, agree_px: float) -> RawLandmarks:
    """The flip test: ``raw``'s first ``count`` landmarks averaged with the unmirrored answer
    ``mirror``'s (``unmirrored``) where the two lie within ``agree_px`` crop pixels of each other.

    Where they lie further apart the two passes read the body differently (a side mixed up, a
    limb taken for another), and their mean would sit between two readings: ``raw``'s stays.
    The other landmarks (BlazePose's alignment points, which place the next frame's crop) and
    the pose flag are ``raw``'s.
    """
    agree = np.zeros(len(raw.xy), bool)
    agree[:count] = np.linalg.norm(raw.xy[:count] - mirror.xy[:count], axis=1) <= agree_px

    def mean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        shape = (-1,) + (1,) * (a.ndim - 1)
        return np.where(agree.reshape(shape), 0.5 * (a + b), a)

    return RawLandmarks(
        xy=mean(raw.xy, mirror.xy),
        visibility=mean(raw.visibility, mirror.visibility),
        presence=mean(raw.presence, mirror.presence),
        world_m=mean(raw.world_m, mirror.world_m),
        pose_flag=raw.pose_flag,
    )
