"""Per-frame inputs (cameras, detections, per-view estimates) → one ``TTABatch`` of tensors.

Layout: ``F`` frames × ``V`` view slots. The slots are the union of the camera
names over the batch, in ``view_names`` order; a camera that missed a frame, or
had no detection or estimate in it, is a masked slot (``view_mask`` False)
whose tensors hold a copy of a present view of the same frame, so every decode
stays finite while the masks keep it out of every loss.

Keypoints are undistorted on the host once, here, into the pixel frame of the
camera's own ``K`` (undistorted pixels, centre of the top-left pixel at 0, 0),
so the per-step losses project with a plain pinhole.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import InputError
from mvhmr_logs.geometry.projection import camera_tensors, undistort_pixels
from mvhmr_logs.types import CameraModel, Detections, ViewEstimate

ANATOMICAL_PREFIX = "anatomical"

# One frame's input: its cameras, its detections, the per-view estimates of the subject.
FrameInput = tuple[Mapping[str, CameraModel], Detections, Sequence[ViewEstimate]]


@dataclass
class KeypointGroup:
    """Observed 2D points of one body-model layout.

    ``layout`` is a layout the body model has a regressor for; ``term`` is
    ``"kp"`` (joint keypoints, weighted by λ_kp) or ``"ana"`` (anatomical
    surface landmarks, λ_ana). ``uv`` ``[F, V, K, 2]`` undistorted pixels of
    the view's camera; ``conf`` ``[F, V, K]`` in [0, 1], 0 where unobserved or
    the view is missing.
    """

    layout: str
    term: str
    uv: torch.Tensor
    conf: torch.Tensor


@dataclass
class TTABatch:
    """Everything TTA needs for ``F`` frames and ``V`` view slots, as tensors on one device.

    - ``frame_indices`` ``[F]`` int64 (the frame sets' indices), ``view_names`` the V slots.
    - ``view_mask`` ``[F, V]`` bool: the slot has an estimate and a detection.
    - ``K_cam`` ``[F, V, 3, 3]`` the camera intrinsics (pixels), ``K_view`` ``[F, V, 3, 3]`` the
      projection each estimate implies (``ViewEstimate.K``), used for the per-view 2D loss.
    - ``R_world_to_cam`` ``[F, V, 3, 3]``, ``t_world_to_cam`` ``[F, V, 3]`` metres; identity/zero
      where ``has_extrinsics`` ``[F, V]`` is False.
    - ``image_size`` ``[F, V, 2]`` (width, height) px; ``kp_scale`` ``[F, V]`` px, the subject's
      bounding-box side (max of width, height), which normalises 2D residuals (crop units).
    - ``state`` the backbones' per-view states stacked ``[F, V, ...]``.
    - ``groups`` the observed keypoints, one ``KeypointGroup`` per body-model layout.
    """

    frame_indices: torch.Tensor
    view_names: tuple[str, ...]
    view_mask: torch.Tensor
    K_cam: torch.Tensor
    K_view: torch.Tensor
    R_world_to_cam: torch.Tensor
    t_world_to_cam: torch.Tensor
    has_extrinsics: torch.Tensor
    image_size: torch.Tensor
    kp_scale: torch.Tensor
    state: dict[str, torch.Tensor]
    groups: list[KeypointGroup] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.view_mask.shape[0])

    @property
    def num_views(self) -> int:
        return int(self.view_mask.shape[1])

    def map_tensors(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> TTABatch:
        """A copy with ``fn`` applied to every tensor (fields, state entries, keypoint groups)."""
        changes: dict[str, object] = {
            f.name: fn(getattr(self, f.name))
            for f in fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        changes["state"] = {k: fn(v) for k, v in self.state.items()}
        changes["groups"] = [replace(g, uv=fn(g.uv), conf=fn(g.conf)) for g in self.groups]
        return replace(self, **changes)

    def to(self, device: torch.device | str) -> TTABatch:
        """A copy with every tensor on ``device``."""
        return self.map_tensors(lambda x: x.to(device))

    def select(self, frames: Sequence[int] | slice) -> TTABatch:
        """The sub-batch of the given frame positions (same view slots)."""
        idx = torch.arange(self.num_frames)[frames] if isinstance(frames, slice) else torch.as_tensor(frames)
        idx = idx.to(self.view_mask.device)
        return self.map_tensors(lambda x: x.index_select(0, idx))

    def drop_views(self, names: Sequence[str]) -> TTABatch:
        """The same batch with the named view slots masked out (the "views used" ablation)."""
        keep = torch.tensor([n not in set(names) for n in self.view_names], device=self.view_mask.device)
        out = self.select(slice(None))
        out.view_mask = self.view_mask & keep
        for g in out.groups:
            g.conf = g.conf * keep[None, :, None].to(g.conf.dtype)
        return out


def _split_layout(layout: str, body_model: BodyModel) -> list[tuple[str, int, int]]:
    """``(body layout, start, stop)`` slices of a detection layout the body model can regress.

    A detection layout joined from others (``COMPOSITE_LAYOUTS``: ``synthpose52`` is ``coco17`` then
    ``anatomical35``) is split into its parts when the body model has them all, so that each part is
    its own group (keypoints under λ_kp, anatomical landmarks under λ_ana). Otherwise it is a
    body-model layout itself, or several joined with ``+`` (e.g. ``openpose25+19+anatomical35``),
    split at the longest known prefix, repeatedly.
    """
    from mvhmr_logs.body.keypoints import COMPOSITE_LAYOUTS, get_layout  # noqa: PLC0415 (body is below tta)

    known = set(body_model.layouts())
    parts = COMPOSITE_LAYOUTS.get(layout, ())
    if parts and all(part in known for part in parts):
        out, start = [], 0
        for part in parts:
            size = len(get_layout(part).names)
            out.append((part, start, start + size))
            start += size
        return out
    if layout in known:
        return [(layout, 0, -1)]

    parts = layout.split("+")
    out: list[tuple[str, int, int]] = []
    start, i = 0, 0
    while i < len(parts):
        for j in range(len(parts), i, -1):
            name = "+".join(parts[i:j])
            if name in known:
                size = len(get_layout(name).names)
                out.append((name, start, start + size))
                start += size
                i = j
                break
        else:
            raise InputError(
                f"keypoint layout {layout!r}: {body_model.name} has no regressor for {parts[i]!r} "
                f"(known: {', '.join(sorted(known))})"
            )
    return out


def undistort_observations(uv: np.ndarray, camera: CameraModel) -> np.ndarray:
    """``(K, 2)`` distorted pixels → undistorted pixels of the same ``K`` (the camera's model)."""
    cam = camera_tensors(camera, dtype=torch.float64)
    out = undistort_pixels(torch.as_tensor(uv, dtype=torch.float64), cam["K"], cam["D"], str(cam["model"]))
    return out.numpy()


# One view of one frame as build_batch collects it: its camera, the estimate, the detection's
# (layout, (K, 3) undistorted x, y, confidence) or None, and its box (x0, y0, x1, y1) px or None.
_View = tuple[CameraModel, ViewEstimate, tuple[str, np.ndarray] | None, np.ndarray | None]


def build_batch(
    frames: Sequence[FrameInput],
    body_model: BodyModel,
    view_names: Sequence[str] | None = None,
    person_id: int = 0,
    device: torch.device | str = "cpu",
) -> TTABatch:
    """Stack per-frame inputs into a ``TTABatch``.

    ``frames``: per frame ``(cameras, detections, estimates)``; the estimates of
    ``person_id`` are used, with that person's detection in each camera
    (``Detections.per_camera[cam][person_id]``). ``view_names`` fixes the slot
    order (default: sorted union of the cameras that have an estimate).
    Raises ``InputError`` when a frame has no usable view or states disagree in shape.
    """
    if not frames:
        raise InputError("TTA batch: no frames given")
    layouts: dict[str, list[tuple[str, int, int]]] = {}
    per_frame = [_frame_views(frame, body_model, person_id, layouts) for frame in frames]
    names = tuple(view_names) if view_names is not None else tuple(sorted({n for v in per_frame for n in v}))
    slots = _Slots(len(frames), names, layouts)
    for f, views in enumerate(per_frame):
        slots.fill_frame(f, views, frames[f][1].frame_index)
    frame_indices = torch.tensor([int(fr[1].frame_index) for fr in frames], dtype=torch.int64)
    return slots.batch(frame_indices).to(device)


def _frame_views(
    frame: FrameInput, body_model: BodyModel, person_id: int, layouts: dict[str, list[tuple[str, int, int]]]
) -> dict[str, _View]:
    """The views of one frame that have an estimate of ``person_id``, by camera name; adds each new
    detection layout's split (``_split_layout``) to ``layouts``."""
    cameras, detections, estimates = frame
    views: dict[str, _View] = {}
    for est in estimates:
        if est.person_id != person_id:
            continue
        cam = cameras.get(est.camera)
        if cam is None:
            raise InputError(f"frame {detections.frame_index}: estimate for unknown camera {est.camera!r}")
        persons = detections.per_camera.get(est.camera, ())
        det = persons[person_id] if len(persons) > person_id else None
        kps = bbox = None
        if det is not None:
            if det.layout not in layouts:
                layouts[det.layout] = _split_layout(det.layout, body_model)
            uv = undistort_observations(np.asarray(det.keypoints)[:, :2], cam)
            kps = (det.layout, np.concatenate([uv, np.asarray(det.keypoints)[:, 2:3]], axis=1))
            bbox = np.asarray(det.bbox_xyxy, dtype=np.float64)
        views[est.camera] = (cam, est, kps, bbox)
    if not views:
        raise InputError(f"frame {detections.frame_index}: no view has an estimate of person {person_id}")
    return views


class _Slots:
    """The batch's tensors ``[F, V, ...]`` being filled one frame at a time (``fill_frame``)."""

    def __init__(self, F: int, names: tuple[str, ...], layouts: dict[str, list[tuple[str, int, int]]]):
        V = len(names)
        self.F, self.names, self.layouts = F, names, layouts
        self.view_mask = torch.zeros(F, V, dtype=torch.bool)
        self.K_cam = torch.eye(3).repeat(F, V, 1, 1)
        self.K_view = torch.eye(3).repeat(F, V, 1, 1)
        self.R = torch.eye(3).repeat(F, V, 1, 1)
        self.t = torch.zeros(F, V, 3)
        self.has_ext = torch.zeros(F, V, dtype=torch.bool)
        self.image_size = torch.ones(F, V, 2)
        self.kp_scale = torch.ones(F, V)
        self.group_sizes: dict[str, int] = {}
        self.uv: dict[str, torch.Tensor] = {}
        self.conf: dict[str, torch.Tensor] = {}
        self.states: dict[str, list[list[torch.Tensor]]] = {}

    def fill_frame(self, f: int, views: Mapping[str, _View], frame_index: int) -> None:
        """Frame ``f``'s slots: a missing view's state is a copy of the first present view's."""
        present = [n for n in self.names if n in views]
        if not present:
            raise InputError(f"frame {frame_index}: none of the views {self.names} is present")
        for v, name in enumerate(self.names):
            cam, est, kps, bbox = views[name if name in views else present[0]]
            state = {
                k: torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
                for k, x in est.state.items()
            }
            for k, x in state.items():
                self.states.setdefault(k, [[] for _ in range(self.F)])[f].append(x.detach().to(torch.float32))
            if name not in views:
                continue
            self._fill_view(f, v, cam, est, bbox)
            if kps is not None:
                self._fill_keypoints(f, v, kps, f"frame {frame_index} camera {name!r}")

    def _fill_view(
        self, f: int, v: int, cam: CameraModel, est: ViewEstimate, bbox: np.ndarray | None
    ) -> None:
        self.view_mask[f, v] = True
        self.K_cam[f, v] = torch.as_tensor(cam.K, dtype=torch.float32)
        self.K_view[f, v] = torch.as_tensor(est.K, dtype=torch.float32)
        if cam.has_extrinsics:
            self.R[f, v] = torch.as_tensor(cam.R_world_to_cam, dtype=torch.float32)
            self.t[f, v] = torch.as_tensor(cam.t_world_to_cam, dtype=torch.float32).reshape(3)
            self.has_ext[f, v] = True
        self.image_size[f, v] = torch.tensor([float(cam.width), float(cam.height)])
        if bbox is not None:
            self.kp_scale[f, v] = float(max(bbox[2] - bbox[0], bbox[3] - bbox[1], 1.0))

    def _fill_keypoints(self, f: int, v: int, kps: tuple[str, np.ndarray], where: str) -> None:
        """One view's keypoints split into the body model's layouts (``_split_layout``)."""
        det_layout, arr = kps
        for body_layout, a, b in self.layouts[det_layout]:
            part = arr[a:] if b < 0 else arr[a:b]
            if body_layout not in self.uv:
                self.group_sizes[body_layout] = part.shape[0]
                self.uv[body_layout] = torch.zeros(self.F, len(self.names), part.shape[0], 2)
                self.conf[body_layout] = torch.zeros(self.F, len(self.names), part.shape[0])
            if part.shape[0] != self.group_sizes[body_layout]:
                raise InputError(
                    f"{where}: layout {body_layout!r} has "
                    f"{part.shape[0]} keypoints, expected {self.group_sizes[body_layout]}"
                )
            self.uv[body_layout][f, v] = torch.as_tensor(part[:, :2], dtype=torch.float32)
            self.conf[body_layout][f, v] = torch.as_tensor(np.nan_to_num(part[:, 2]), dtype=torch.float32)

    def batch(self, frame_indices: torch.Tensor) -> TTABatch:
        """The filled slots as a ``TTABatch`` (states stacked ``[F, V, ...]``, one group per layout)."""
        stacked: dict[str, torch.Tensor] = {}
        for k, rows in self.states.items():
            try:
                stacked[k] = torch.stack([torch.stack(r) for r in rows])
            except RuntimeError as exc:
                raise InputError(
                    f"TTA batch: backbone state {k!r} differs in shape across views/frames"
                ) from exc
        groups = [
            KeypointGroup(
                layout=name,
                term="ana" if name.startswith(ANATOMICAL_PREFIX) else "kp",
                uv=self.uv[name],
                conf=self.conf[name],
            )
            for name in self.uv
        ]
        return TTABatch(
            frame_indices=frame_indices,
            view_names=self.names,
            view_mask=self.view_mask,
            K_cam=self.K_cam,
            K_view=self.K_view,
            R_world_to_cam=self.R,
            t_world_to_cam=self.t,
            has_extrinsics=self.has_ext,
            image_size=self.image_size,
            kp_scale=self.kp_scale,
            state=stacked,
            groups=groups,
        )
