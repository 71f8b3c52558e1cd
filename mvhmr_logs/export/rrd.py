"""The Rerun recording of a run (``run.rrd``), written chunk by chunk (rerun-sdk 0.41).

Naming follows Rerun's own MCAP importer, so ``rerun mcap convert capture.mcap
--application-id mvhmr-logs --recording-id <ours>`` and our ``run.rrd`` open
together as one recording with our bodies over the original footage:

- ``/tf``: ``Transform3D(parent_frame="world", child_frame=<camera frame_id>)``,
  translation = camera centre in world, quaternion = camera→world rotation
  (exactly what the importer makes of ``foxglove.FrameTransforms``);
- ``/<cam>/calibration``: ``Pinhole(parent_frame=<frame_id>, child_frame=<frame_id>_image_plane)``;
- ``/<cam>/image``: ``EncodedImage`` + ``CoordinateFrame(<frame_id>_image_plane)``;
- timelines: ``timestamp`` (the frame set's time, ns since the epoch, as the importer's) and ``frame``.

Ours on top: ``/<cam>/image/keypoints/detected`` and ``.../fitted`` (2D, in that
image plane, every person's), ``world/bodies/person_<id>/{mesh,joints,skeleton}``
in the named frame of reference (``world``, or the camera frame in
calibration-free runs), ``tta/loss/person_<id>/frame_<n>`` per-step loss curves
on the ``tta_step`` timeline, ``tta/loss_final/person_<id>/<term>`` on ``frame``, and
``tta/loss_curve/person_<id>`` the same per-step curves as a 2D plot on ``frame`` (the frame
under the cursor's, in the default blueprint without switching timelines). Each person's 2D
keypoints and fitted skeleton are drawn in the colour of that person's 3D body.
``--rrd-images thumb`` puts downscaled images (and the 2D overlays, scaled) in
their own plane ``/<cam>/thumb``.

Each chunk is its own ``run.parts/chunk-N.rrd`` (plus ``header.rrd`` with the
cameras and the blueprint). ``run.rrd`` is merged from them with ``rerun rrd
merge`` into a temporary file and renamed, like tracks.parquet, on a geometric
schedule: the chunks finished since the last merge are merged into the current
``run.rrd`` once they number at least ``MERGE_FRACTION`` of the chunks it
already holds. Rebuilding it from every part after every chunk, as a
first version did, costs time quadratic in the run's length (about 200 kB per
frame set with thumbnails: a 10-minute 60 fps recording would spend more time
merging than fitting); this way each byte is merged about ``1 + 1 / MERGE_FRACTION``
times, and a crashed run's ``run.rrd`` is valid but may lack its last chunks,
which the parts still hold: a resumed run rebuilds ``run.rrd`` from all of them
once (in batches of ``MERGE_BATCH`` files), then goes on merging incrementally.

A several-people run tracked in more than one piece (``--workers``) has its later pieces' person ids
stitched on after their chunks were written (track/stitching.py): their chunk parts leave the bodies
and loss curves out, and the run's owner writes them under the run's ids into ``people.rrd``
(``write_people``), rewritten whole by each run that finishes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.errors import MvhmrError
from mvhmr_logs.export.chunked import part_name
from mvhmr_logs.export.rrd_layout import (
    IMAGE_MODES,
    blueprint,
    frame_name,
    log_cameras,
    overlay_plane,
    overlay_planes,
)
from mvhmr_logs.export.rrd_losses import (
    CURVE_DECADE_UNITS,
    CURVE_DECADES,
    CURVE_GAP,
    CURVE_ROOT,
    CURVE_WIDTH,
    log_frame_losses,
    log_step_series,
)
from mvhmr_logs.export.rrd_parts import (
    APPLICATION_ID,
    MERGE_BATCH,
    MERGE_FRACTION,
    PEOPLE_PART,
    RrdParts,
    rows_per_entity,
)
from mvhmr_logs.export.rrd_style import (
    BODY_COLOR,
    COCO_EDGES,
    DETECTED_COLOR,
    FITTED_COLOR,
    OTHER_PEOPLE_COLORS,
    THUMB_MAX_SIDE,
    layout_edges,
    person_colors,
    thumb_scale,
    thumbnail,
    tint,
)
from mvhmr_logs.types import CameraModel

# What export/rrd.py exported before it was split (rrd_style, rrd_layout, rrd_losses, rrd_parts).
__all__ = [
    "APPLICATION_ID",
    "BODY_COLOR",
    "COCO_EDGES",
    "CURVE_DECADES",
    "CURVE_DECADE_UNITS",
    "CURVE_GAP",
    "CURVE_ROOT",
    "CURVE_WIDTH",
    "DETECTED_COLOR",
    "FITTED_COLOR",
    "IMAGE_MODES",
    "MERGE_BATCH",
    "MERGE_FRACTION",
    "OTHER_PEOPLE_COLORS",
    "PEOPLE_PART",
    "THUMB_MAX_SIDE",
    "BodyVisual",
    "FrameVisual",
    "RrdWriter",
    "StitchedPerson",
    "frame_name",
    "layout_edges",
    "person_colors",
    "rows_per_entity",
    "thumb_scale",
    "thumbnail",
    "tint",
]


@dataclass
class BodyVisual:
    """One fused body: ``joints3d`` (N, 3), optional ``vertices`` (V, 3); metres in ``frame_of_reference``."""

    person_id: int
    frame_of_reference: str
    joints3d: np.ndarray
    vertices: np.ndarray | None = None


# write_people: (frame_index, timestamp_ns, the body under its run id, its loss curves or {})
StitchedPerson = tuple[int, int, BodyVisual, Mapping[str, np.ndarray]]


@dataclass
class FrameVisual:
    """What one frame set shows. Keypoint arrays are pixels of the original image.

    ``detected[cam]`` (K, 3) x, y, confidence and ``fitted[cam]`` (N, 2) are one
    person's, or (P, K, 3) and (P, N, 2) those of P people, whose person ids are
    ``detected_ids[cam]`` / ``fitted_ids[cam]`` (default 0 .. P-1; they pick each
    person's colour, as in 3D). ``fitted`` points are in layout ``fitted_layout``
    (its own edges draw the fitted skeleton); ``images[cam]`` HxWx3 uint8 RGB
    (only used when images are logged).
    """

    frame_index: int
    timestamp_ns: int
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    detected: Mapping[str, np.ndarray] = field(default_factory=dict)
    fitted: Mapping[str, np.ndarray] = field(default_factory=dict)
    bodies: Sequence[BodyVisual] = ()
    fitted_layout: str = "coco17"
    detected_ids: Mapping[str, Sequence[int]] = field(default_factory=dict)
    fitted_ids: Mapping[str, Sequence[int]] = field(default_factory=dict)


def _ids(ids: Sequence[int] | None, count: int) -> list[int]:
    """The person ids of ``count`` stacked people (default 0 .. count-1)."""
    if ids is None:
        return list(range(count))
    if len(ids) != count:
        raise MvhmrError(f"run.rrd: {len(ids)} person ids for {count} people's keypoints")
    return [int(i) for i in ids]


class RrdWriter:
    """Writes ``out_dir/run.rrd`` from per-chunk parts.

    ``cameras`` are the cameras of the run; ``joint_names`` name ``joints3d``;
    ``faces`` (F, 3) the body mesh triangles (None: no mesh). ``merge``: False where other
    processes write parts into the same folder (distributed runs): then the parts are only merged
    by ``finish``, in the process that owns the run.
    """

    def __init__(
        self,
        out_dir: Path,
        *,
        cameras: Mapping[str, CameraModel],
        joint_names: Sequence[str],
        faces: np.ndarray | None,
        images: str = "thumb",
        recording_id: str,
        reference_frame: str = "world",
        loss_terms: Sequence[str] = (),
        merge: bool = True,
    ) -> None:
        if images not in IMAGE_MODES:
            raise MvhmrError(f"--rrd-images must be one of {', '.join(IMAGE_MODES)}, not {images!r}")
        self.out_dir = Path(out_dir)
        self.parts = RrdParts(self.out_dir, recording_id, merge)
        self.path, self.parts_dir = self.parts.path, self.parts.parts_dir
        self.cameras = dict(cameras)
        self.joint_names = list(joint_names)
        self.faces = None if faces is None else np.asarray(faces, dtype=np.uint32)
        self.images = images
        self.recording_id = recording_id
        self.reference_frame = reference_frame
        self.loss_terms = tuple(loss_terms)
        self.edges = layout_edges(self.joint_names)  # of joints3d (the 3D skeleton)
        self._rec: rr.RecordingStream | None = None  # the stream while a part is open
        self._tf_logged = False
        self._faces_logged: set[int] = set()
        self._axes_logged: set[int] = set()

    def blueprint(self) -> rrb.Blueprint:
        """A 3D view of the reference frame, one 2D view per camera, the loss plots."""
        return blueprint(self.cameras, self.images, self.reference_frame)

    # ---- parts ----------------------------------------------------------------------------------
    def write_header(self) -> None:
        """Static data of the run: pinholes, mesh faces, the blueprint (once per output)."""
        part = self.parts_dir / "header.rrd"
        if part.exists():
            return
        rec = self.parts.open(part)
        rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)
        log_cameras(rec, self.cameras, self.images)
        self.parts.close(rec, part)

    def begin_chunk(self, first_frame: int) -> None:
        """Start the part of the chunk whose first frame set is ``first_frame``."""
        self._part = self.parts_dir / part_name(first_frame, ".rrd")
        self._rec = self.parts.open(self._part)
        self._faces_logged = set()
        self._axes_logged = set()

    def end_chunk(self) -> None:
        """Finish the chunk's part; merge the new parts into run.rrd when the schedule says so."""
        assert self._rec is not None
        self.parts.close(self._rec, self._part)
        self._rec = None
        self.parts.finished(self._part)
        self.parts.merge_if_due()

    def merge(self) -> None:
        """Bring run.rrd up to date with the parts (``RrdParts.merge``)."""
        self.parts.merge()

    def finish(self, keep_parts: bool = False) -> None:
        """Merge every part into run.rrd; then remove run.parts unless ``keep_parts``."""
        self.parts.finish(keep_parts)

    def clear(self) -> None:
        """Remove run.parts and run.rrd."""
        self.parts.clear()

    # ---- per frame ------------------------------------------------------------------------------
    def _set_time(self, frame_index: int, timestamp_ns: int) -> None:
        assert self._rec is not None
        self._rec.set_time("frame", sequence=frame_index)
        self._rec.set_time("timestamp", timestamp=np.datetime64(int(timestamp_ns), "ns"))

    def _log_transforms(self) -> None:
        """The importer's ``/tf`` rows (world → camera frames), once, at the first frame logged."""
        rec = self._rec
        for camera in self.cameras.values():
            if not camera.has_extrinsics:
                continue
            R_wc = np.asarray(camera.R_world_to_cam, dtype=np.float64).T
            rec.log(
                "/tf",
                rr.Transform3D(
                    translation=camera.center_world_m,
                    quaternion=Rotation.from_matrix(R_wc).as_quat(),
                    parent_frame="world",
                    child_frame=frame_name(camera),
                ),
            )
        self._tf_logged = True

    def log_frame(self, visual: FrameVisual) -> None:
        rec = self._rec
        assert rec is not None, "begin_chunk first"
        self._set_time(visual.frame_index, visual.timestamp_ns)
        if not self._tf_logged:
            self._log_transforms()
        for cam in self.cameras:
            root = overlay_plane(cam, self.cameras[cam], self.images)[0]
            image = visual.images.get(cam)
            if self.images != "none" and image is not None:
                self._log_image(root, image)
            for proot, _, pscale in overlay_planes(cam, self.cameras[cam], self.images):
                self._log_overlays(proot, pscale, visual, cam)
        for body in visual.bodies:
            self._log_body(body)

    def _log_body(self, body: BodyVisual) -> None:
        """One person's joints, skeleton and mesh at the current time (``_set_time``)."""
        rec = self._rec
        base = f"world/bodies/person_{body.person_id}"
        ref = body.frame_of_reference
        frame = rr.CoordinateFrame(frame_name(self.cameras[ref]) if ref in self.cameras else ref)
        joints = np.asarray(body.joints3d, dtype=np.float32)
        body_color, joint_color = person_colors(body.person_id)
        rec.log(f"{base}/joints", rr.Points3D(joints, radii=0.015, colors=joint_color), frame)
        if self.edges:
            rec.log(
                f"{base}/skeleton",
                rr.LineStrips3D([joints[[a, b]] for a, b in self.edges], radii=0.008, colors=joint_color),
                frame,
            )
        if body.vertices is not None and self.faces is not None:
            if body.person_id not in self._faces_logged:  # topology once per part, static
                rec.log(
                    f"{base}/mesh",
                    rr.Mesh3D.from_fields(triangle_indices=self.faces, albedo_factor=body_color),
                    static=True,
                )
                self._faces_logged.add(body.person_id)
            rec.log(
                f"{base}/mesh",
                rr.Mesh3D.from_fields(vertex_positions=np.asarray(body.vertices, np.float32)),
                frame,
            )

    def write_people(self, people: Iterable[StitchedPerson]) -> None:
        """The part of the bodies and loss curves whose person ids were stitched after their chunks
        were written (``PEOPLE_PART``, merged by ``finish``): each ``(frame_index, timestamp_ns,
        BodyVisual, losses)``, ``losses`` as ``log_losses`` takes them."""
        part = self.parts_dir / PEOPLE_PART
        self._rec = self.parts.open(part)
        self._faces_logged = set()
        self._axes_logged = set()
        for frame_index, timestamp_ns, body, losses in people:
            self._set_time(frame_index, timestamp_ns)
            self._log_body(body)
            if losses:
                self.log_losses(frame_index, timestamp_ns, body.person_id, losses)
        self.parts.close(self._rec, part)
        self._rec = None
        self.parts.finished(part)

    def _log_image(self, root: str, image: np.ndarray) -> None:
        if self.images == "thumb":
            image = thumbnail(image)
        quality = 85 if self.images == "full" else 70
        ok, jpeg = cv2.imencode(
            ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if ok:
            self._rec.log(root, rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))

    def _log_overlays(
        self,
        root: str,
        scale: float,
        visual: FrameVisual,
        cam: str,
    ) -> None:
        """``cam``'s detected (x, y, conf) and fitted (x, y) keypoints, original-image pixels scaled by
        ``scale``; one person's ((K, ·)) or several people's ((P, K, ·)), all people in one entity each,
        each person in the colour of their 3D body (detected lighter, fitted with its skeleton).

        Explicit draw orders: with ties the viewer may paint the image over the overlays.
        """
        rec = self._rec
        detected, fitted = visual.detected.get(cam), visual.fitted.get(cam)
        if detected is not None and len(detected):
            people = np.asarray(detected, dtype=np.float64)
            people = people[None] if people.ndim == 2 else people  # (P, K, 3)
            ids = _ids(visual.detected_ids.get(cam), len(people))
            colors = [
                (*tint(person_colors(pid)[1]), int(55 + 200 * float(np.clip(c, 0, 1))))
                for pid, person in zip(ids, people, strict=True)
                for c in np.nan_to_num(person[:, 2])
            ]
            rec.log(
                f"{root}/keypoints/detected",
                rr.Points2D(
                    (people[..., :2].reshape(-1, 2) + 0.5) * scale - 0.5,
                    radii=rr.Radius.ui_points(2.5),
                    colors=colors,
                    draw_order=41.0,
                ),
            )
        else:
            rec.log(f"{root}/keypoints/detected", rr.Clear(recursive=False))
        if fitted is not None and len(fitted):
            people = np.asarray(fitted, dtype=np.float64)
            people = (people[None] if people.ndim == 2 else people)[..., :2]
            names = self._layout_names(visual.fitted_layout)
            if people.shape[1] != len(names):
                raise MvhmrError(
                    f"frame {visual.frame_index} camera {cam!r}: {people.shape[1]} fitted points, but "
                    f"layout {visual.fitted_layout!r} has {len(names)}"
                )
            edges = layout_edges(names)
            ids = _ids(visual.fitted_ids.get(cam), len(people))
            pts = (people + 0.5) * scale - 0.5  # (P, N, 2)
            rec.log(
                f"{root}/keypoints/fitted",
                rr.Points2D(
                    pts.reshape(-1, 2),
                    radii=rr.Radius.ui_points(3.0),
                    colors=[person_colors(pid)[1] for pid in ids for _ in range(pts.shape[1])],
                    draw_order=42.0,
                ),
            )
            if edges:
                rec.log(
                    f"{root}/keypoints/fitted_skeleton",
                    rr.LineStrips2D(
                        [person[[a, b]] for person in pts for a, b in edges],
                        colors=[person_colors(pid)[1] for pid in ids for _ in edges],
                        radii=rr.Radius.ui_points(1.5),
                        draw_order=40.0,
                    ),
                )
        else:
            rec.log(f"{root}/keypoints/fitted", rr.Clear(recursive=False))
            rec.log(f"{root}/keypoints/fitted_skeleton", rr.Clear(recursive=False))

    def _layout_names(self, layout: str) -> tuple[str, ...]:
        try:
            return get_layout(layout).names
        except KeyError as error:
            raise MvhmrError(f"run.rrd: fitted keypoints in unknown layout {layout!r}") from error
    def log_losses(
        self, frame_index: int, timestamp_ns: int, person_id: int, losses: Mapping[str, np.ndarray]
    ) -> None:
        """Per-step losses of one frame set (``losses[term]`` (steps,)) on ``tta_step``; finals and the
        per-step plot on ``frame`` (``rrd_losses``)."""
        rec = self._rec
        assert rec is not None
        terms = sorted(losses)
        if not terms:
            return
        values = np.stack([np.asarray(losses[t], dtype=np.float64).reshape(-1) for t in terms], axis=1)
        log_step_series(rec, frame_index, person_id, terms, values)
        self._set_time(frame_index, timestamp_ns)
        log_frame_losses(rec, frame_index, person_id, terms, values, self._axes_logged)
