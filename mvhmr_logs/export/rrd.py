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

import contextlib
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.errors import MvhmrError, OutputError, writing_to
from mvhmr_logs.export.chunked import part_name
from mvhmr_logs.types import CameraModel

APPLICATION_ID = "mvhmr-logs"
IMAGE_MODES = ("none", "thumb", "full")
THUMB_MAX_SIDE = 320

COCO_EDGES = (
    ("left_ankle", "left_knee"),
    ("left_knee", "left_hip"),
    ("right_ankle", "right_knee"),
    ("right_knee", "right_hip"),
    ("left_hip", "right_hip"),
    ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"),
    ("left_shoulder", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("nose", "left_eye"),
    ("nose", "right_eye"),
    ("left_eye", "left_ear"),
    ("right_eye", "right_ear"),
)
DETECTED_COLOR = (255, 200, 0)
FITTED_COLOR = (0, 200, 255)
BODY_COLOR = (120, 180, 255)
# the 3D body of person id k > 0 (mesh, joints, skeleton), k - 1 modulo the list: tells people apart in 3D
OTHER_PEOPLE_COLORS = ((255, 140, 90), (140, 220, 120), (220, 130, 230), (250, 210, 90), (120, 220, 220))


def layout_edges(
    names: Sequence[str], edges: Sequence[tuple[str, str]] = COCO_EDGES
) -> list[tuple[int, int]]:
    """The index pairs of ``edges`` among the points ``names`` (a layout's own order), each name at its
    first position: a list that names a point twice (TTA's ``joints3d``: COCO's ``left_hip`` keypoint,
    then SMPL's ``left_hip`` joint) draws the first one, and no edge points past the layout's end."""
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        index.setdefault(name, i)
    return [(index[a], index[b]) for a, b in edges if a in index and b in index]


def tint(color: tuple[int, int, int], amount: float = 0.5) -> tuple[int, int, int]:
    """``color`` moved ``amount`` towards white (a person's detected keypoints: lighter than the fit)."""
    return tuple(int(round(c + (255 - c) * amount)) for c in color)  # type: ignore[return-value]


def person_colors(person_id: int) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """(mesh colour, joints and skeleton colour) of ``person_id``'s 3D body, RGB 0-255."""
    if person_id == 0:
        return BODY_COLOR, FITTED_COLOR
    color = OTHER_PEOPLE_COLORS[(person_id - 1) % len(OTHER_PEOPLE_COLORS)]
    return color, color


# The per-frame loss plot (log_losses): entity root, the log10 range shown, plot units per decade and
# of the x axis (any number of steps), the gap between people's plots.
CURVE_ROOT = "tta/loss_curve"
CURVE_DECADES = (-4, 2)
CURVE_DECADE_UNITS = 25.0
CURVE_WIDTH = 400.0
CURVE_GAP = 50.0
CURVE_LEGEND_X = 70.0  # the legend's distance right of the plot
CURVE_TICK_X = 16.0  # the decades' labels, inside the plot (the view's bounds do not count text)
CURVE_LEGEND_COLUMNS, CURVE_LEGEND_COLUMN = 2, 170.0  # its columns, and their spacing
TERM_COLORS = (
    (230, 90, 90), (90, 170, 250), (120, 220, 120), (250, 200, 80), (200, 120, 240), (80, 220, 210),
    (250, 140, 60), (160, 160, 250), (240, 120, 180), (170, 210, 90), (110, 140, 200), (220, 180, 140),
)


def _term_color(term: str) -> tuple[int, int, int]:
    """A loss term's colour in the per-frame plot: ``total`` white, the others by the term's name (the
    same in every frame set and run)."""
    if term == "total":
        return (255, 255, 255)
    return TERM_COLORS[sum(map(ord, term)) % len(TERM_COLORS)]


MERGE_FRACTION = 0.25
PEOPLE_PART = "people.rrd"  # run.parts' bodies and loss curves under stitched person ids (write_people)
MERGE_BATCH = 256  # files per `rerun rrd merge` call when rebuilding (bounded command lines)


def frame_name(camera: CameraModel) -> str:
    """The camera's transform-frame name (its ``frame_id``, else its name), as the importer names it."""
    return camera.frame_id or camera.name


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


def thumb_scale(width: int, height: int) -> float:
    """Pixel scale of ``--rrd-images thumb`` for an image of that size: longest side ``THUMB_MAX_SIDE``."""
    return min(1.0, THUMB_MAX_SIDE / max(width, height))


def thumbnail(image: np.ndarray) -> np.ndarray:
    """``image`` (H, W, 3) as ``--rrd-images thumb`` logs it (``thumb_scale``, ``cv2.INTER_AREA``), or
    as is when it is no larger (so a thumbnail maps to itself)."""
    scale = thumb_scale(image.shape[1], image.shape[0])
    if scale >= 1.0:
        return image
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def rows_per_entity(path: Path) -> dict[str, int]:
    """What an .rrd holds over time: the number of temporal rows per entity path (static ones left out)."""
    rows: dict[str, int] = {}
    for line in rr.chunk.RrdReader(path).store().summary().splitlines():
        entity, _, rest = line.partition(" rows=")
        if rest and "static=False" in rest:
            rows[entity] = rows.get(entity, 0) + int(rest.split()[0])
    return rows


def _rerun_executable() -> str:
    here = Path(sys.executable).parent / "rerun"
    found = str(here) if here.exists() else shutil.which("rerun")
    if not found:
        raise MvhmrError("the `rerun` command of rerun-sdk is not on PATH (needed to merge run.rrd)")
    return found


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
        self.path = self.out_dir / "run.rrd"
        self.parts_dir = self.out_dir / "run.parts"
        self.cameras = dict(cameras)
        self.joint_names = list(joint_names)
        self.faces = None if faces is None else np.asarray(faces, dtype=np.uint32)
        self.images = images
        self.recording_id = recording_id
        self.reference_frame = reference_frame
        self.loss_terms = tuple(loss_terms)
        self.merge_while_writing = merge
        self.edges = layout_edges(self.joint_names)  # of joints3d (the 3D skeleton)
        self._stream: rr.RecordingStream | None = None  # see _open
        self._rec: rr.RecordingStream | None = None  # the stream while a chunk's part is open
        self._file: BinaryIO | None = None  # the open part's temporary file (see _open)
        self._sink: rr.BinaryStream | None = None
        # chunk parts in run.rrd; None until this writer has built run.rrd itself (a run.rrd left
        # by an earlier process may lack parts, or hold a chunk it redid)
        self._merged_count: int | None = None
        self._unmerged: list[Path] = []  # parts this writer finished since its last merge
        self._tf_logged = False
        self._faces_logged: set[int] = set()
        self._axes_logged: set[int] = set()
        if merge:  # the stitched people are rewritten whole by the run that finishes (write_people)
            (self.parts_dir / PEOPLE_PART).unlink(missing_ok=True)

    # ---- layout ---------------------------------------------------------------------------------
    def _plane(self, cam: str) -> tuple[str, str, float]:
        """(entity root, frame name, pixel scale) of the 2D plane our overlays for ``cam`` live in."""
        fid = frame_name(self.cameras[cam])
        if self.images == "thumb":
            camera = self.cameras[cam]
            return (
                f"/{cam}/thumb",
                f"{fid}_thumb_plane",
                thumb_scale(camera.width, camera.height),
            )
        return f"/{cam}/image", f"{fid}_image_plane", 1.0

    def _planes(self, cam: str) -> list[tuple[str, str, float]]:
        """Every 2D plane our overlays for ``cam`` go to: the importer's image plane always (so they
        lie over the original footage), and the thumbnail plane too with ``--rrd-images thumb``."""
        fid = frame_name(self.cameras[cam])
        planes = [(f"/{cam}/image", f"{fid}_image_plane", 1.0)]
        if self.images == "thumb":
            planes.append(self._plane(cam))
        return planes

    def blueprint(self) -> rrb.Blueprint:
        """A 3D view of the reference frame, one 2D view per camera, the loss plots."""
        views_2d = [
            rrb.Spatial2DView(
                origin=self._plane(cam)[0],
                name=cam,
                spatial_information=rrb.archetypes.SpatialInformation(target_frame=self._plane(cam)[1]),
            )
            for cam in self.cameras
        ]
        view_3d = rrb.Spatial3DView(
            origin="/",
            name="3D",
            contents=["/**", "- /tta/**"],
            spatial_information=rrb.archetypes.SpatialInformation(
                target_frame=self.reference_frame,
                # the world frames we meet are z-up (MCAP/ROS convention); a camera frame is RDF
                axes=rr.ViewCoordinates.RFU if self.reference_frame == "world" else rr.ViewCoordinates.RDF,
            ),
        )
        # On the default `frame` timeline: the final losses over frames, and the per-step curves of the
        # frame under the cursor (a 2D plot); all frames' per-step curves overlaid on `tta_step`.
        plots = rrb.Horizontal(
            rrb.Spatial2DView(origin=f"/{CURVE_ROOT}", name="TTA loss per step, this frame set (log10)"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/tta/loss_final", name="final TTA loss per frame set"),
                rrb.TimeSeriesView(origin="/tta/loss", name="TTA loss per step, every frame set (tta_step)"),
            ),
            column_shares=[3, 2],
        )
        return rrb.Blueprint(
            rrb.Horizontal(
                view_3d, rrb.Vertical(rrb.Grid(*views_2d), plots, row_shares=[3, 2]), column_shares=[1, 1]
            ),
            rrb.TimePanel(timeline="frame"),
            collapse_panels=True,
        )

    # ---- parts ----------------------------------------------------------------------------------
    def _open(self, part: Path) -> rr.RecordingStream:
        """The writer's one recording stream, now encoding ``part``: into memory (a chunk's JPEG
        images and overlays), written to the part's temporary name by ``_close`` with our own writes,
        so a full disk or a file-size limit is an ``OutputError`` naming the file (Rerun's file sink
        only logs it, and its flush then waits forever; reading the stream in pieces before the
        end gave parts that fail their CRC check). One stream for all parts: rerun-sdk 0.41 keeps
        memory for every stream made (we measured 20-40 % of what was logged to it), which a new
        stream per chunk turned into growth without bound over a long run."""
        with writing_to(self.parts_dir):
            self.parts_dir.mkdir(parents=True, exist_ok=True)
        if self._stream is None:
            self._stream = rr.RecordingStream(
                APPLICATION_ID, recording_id=self.recording_id, send_properties=False
            )
        self._stream.reset_time()
        tmp = part.with_suffix(".rrd.tmp")
        with writing_to(tmp):
            self._file = open(tmp, "wb")  # noqa: SIM115 - closed by _close
        self._sink = self._stream.binary_stream()
        return self._stream

    def _drain(self) -> None:
        """Write what the stream has encoded into the open part."""
        data = self._sink.read(flush=True) if self._sink is not None else None
        if data and self._file is not None:
            with writing_to(self._file.name):
                self._file.write(data)

    def _close(self, rec: rr.RecordingStream, part: Path) -> None:
        tmp = part.with_suffix(".rrd.tmp")
        try:
            self._drain()
            with writing_to(tmp):
                self._file.flush()
                os.fsync(self._file.fileno())
        except OutputError:
            tmp.unlink(missing_ok=True)  # never a part; what was finished before stays valid
            raise
        finally:
            file, self._file, self._sink = self._file, None, None
            rec.disconnect()
            with contextlib.suppress(OSError):  # the error that matters was raised above
                file.close()
        with writing_to(part):
            os.replace(tmp, part)

    def write_header(self) -> None:
        """Static data of the run: pinholes, mesh faces, the blueprint (once per output)."""
        part = self.parts_dir / "header.rrd"
        if part.exists():
            return
        rec = self._open(part)
        rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)
        for cam, camera in self.cameras.items():
            fid = frame_name(camera)
            rec.log(
                f"/{cam}/calibration",
                rr.Pinhole(
                    image_from_camera=camera.K,
                    resolution=[camera.width, camera.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    parent_frame=fid,
                    child_frame=f"{fid}_image_plane",
                    image_plane_distance=0.3,
                ),
                static=True,
            )
            root, plane, scale = self._plane(cam)
            if self.images == "thumb":
                # pixel centres: x' = (x + 0.5) s - 0.5
                shift = 0.5 * scale - 0.5
                K = np.array([[scale, 0, shift], [0, scale, shift], [0, 0, 1]]) @ camera.K
                size = [round(camera.width * scale), round(camera.height * scale)]
                rec.log(
                    f"{root}/calibration",
                    rr.Pinhole(
                        image_from_camera=K,
                        resolution=size,
                        camera_xyz=rr.ViewCoordinates.RDF,
                        parent_frame=fid,
                        child_frame=plane,
                        image_plane_distance=0.3,
                    ),
                    static=True,
                )
            for proot, pplane, _ in self._planes(cam):
                for kind in ("detected", "fitted", "fitted_skeleton"):
                    rec.log(f"{proot}/keypoints/{kind}", rr.CoordinateFrame(pplane), static=True)
            if self.images != "none":
                rec.log(root, rr.CoordinateFrame(plane), static=True)
        self._close(rec, part)

    def begin_chunk(self, first_frame: int) -> None:
        """Start the part of the chunk whose first frame set is ``first_frame``."""
        self._part = self.parts_dir / part_name(first_frame, ".rrd")
        self._rec = self._open(self._part)
        self._faces_logged = set()
        self._axes_logged = set()

    def end_chunk(self) -> None:
        """Finish the chunk's part; merge the new parts into run.rrd when the schedule says so."""
        assert self._rec is not None
        self._close(self._rec, self._part)
        self._rec = None
        self._unmerged.append(self._part)
        due = max(1.0, MERGE_FRACTION * (self._merged_count or 0))
        if self.merge_while_writing and (self._merged_count is None or len(self._unmerged) >= due):
            self.merge()

    def merge(self) -> None:
        """Bring run.rrd up to date with the parts: the new ones merged into it, or, the first time
        in this writer, all of them from scratch."""
        if self._merged_count is None:
            header = self.parts_dir / "header.rrd"
            base = None
            pending = ([header] if header.exists() else []) + sorted(self.parts_dir.glob("chunk-*.rrd"))
            pending += [p for p in (self.parts_dir / PEOPLE_PART,) if p.exists()]
            self._merged_count = 0
        else:
            base, pending = self.path, self._unmerged
        for start in range(0, len(pending), MERGE_BATCH):
            batch = pending[start : start + MERGE_BATCH]
            self._merge_files(([base] if base is not None else []) + batch)
            base = self.path
            self._merged_count += sum(p.name.startswith("chunk-") for p in batch)
        self._unmerged = []

    def _merge_files(self, files: Sequence[Path]) -> None:
        tmp = self.path.with_name("run.rrd.tmp")
        result = subprocess.run(
            [_rerun_executable(), "rrd", "merge", *map(str, files), "-o", str(tmp)],
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode < 0:  # e.g. SIGXFSZ: the merged file passed the file-size limit
            raise MvhmrError(f"cannot write {tmp}: `rerun rrd merge` was killed by signal "
                             f"{signal.Signals(-result.returncode).name}")
        if result.returncode != 0:
            raise MvhmrError(f"rerun rrd merge failed for {self.parts_dir}: {result.stderr.strip()[-300:]}")
        os.replace(tmp, self.path)

    def finish(self, keep_parts: bool = False) -> None:
        self.merge()
        if not keep_parts and self.path.exists():
            shutil.rmtree(self.parts_dir, ignore_errors=True)

    def clear(self) -> None:
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self.path.unlink(missing_ok=True)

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
            root = self._plane(cam)[0]
            image = visual.images.get(cam)
            if self.images != "none" and image is not None:
                self._log_image(root, image)
            for proot, _, pscale in self._planes(cam):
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
        self._rec = self._open(part)
        self._faces_logged = set()
        self._axes_logged = set()
        for frame_index, timestamp_ns, body, losses in people:
            self._set_time(frame_index, timestamp_ns)
            self._log_body(body)
            if losses:
                self.log_losses(frame_index, timestamp_ns, body.person_id, losses)
        self._close(self._rec, part)
        self._rec = None
        self._unmerged.append(part)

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
        """Per-step losses of one frame set (``losses[term]`` (steps,)) on ``tta_step``; finals on ``frame``.

        The loss terms are one entity per frame set so that each frame's curve stays its own line.
        """
        rec = self._rec
        assert rec is not None
        terms = sorted(losses)
        if not terms:
            return
        values = np.stack([np.asarray(losses[t], dtype=np.float64).reshape(-1) for t in terms], axis=1)
        entity = f"tta/loss/person_{person_id}/frame_{frame_index:06d}"
        rec.log(entity, rr.SeriesLines(names=terms), static=True)
        steps = np.arange(values.shape[0])
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn("tta_step", sequence=steps)],
            columns=rr.Scalars.columns(scalars=values),
        )
        self._set_time(frame_index, timestamp_ns)
        for t, v in zip(terms, values[-1], strict=True):
            rec.log(f"tta/loss_final/person_{person_id}/{t}", rr.Scalars(float(v)))
        self._log_loss_curve(frame_index, person_id, terms, values)

    def _log_loss_curve(
        self, frame_index: int, person_id: int, terms: Sequence[str], values: np.ndarray
    ) -> None:
        """This frame set's per-step curves as a 2D plot on the ``frame`` timeline (``CURVE_ROOT``): x the
        step, y log10 of each term (up is larger), clamped to ``CURVE_DECADES``; a term that is 0 at every
        step is left out. So the curves of the frame under the cursor show without switching timelines;
        each person's plot sits below the previous person's, with a legend (term, final value) beside it
        ordered as the curves end."""
        rec = self._rec
        base = f"{CURVE_ROOT}/person_{person_id}"
        lo, hi = CURVE_DECADES
        height = CURVE_DECADE_UNITS * (hi - lo)
        top = person_id * (height + CURVE_GAP)

        def y(v: np.ndarray) -> np.ndarray:
            return top + CURVE_DECADE_UNITS * (hi - np.log10(np.clip(v, 10.0**lo, 10.0**hi)))

        steps = values.shape[0]
        x = CURVE_WIDTH * np.arange(steps) / max(steps - 1, 1)
        shown = [k for k in range(len(terms)) if np.any(values[:, k] > 0)]
        shown.sort(key=lambda k: -values[-1, k])  # the legend from the top, as the curves end
        colors = [_term_color(terms[k]) for k in shown]
        rec.log(
            f"{base}/curves",
            rr.LineStrips2D(
                [np.c_[x, y(values[:, k])] for k in shown],
                labels=[terms[k] for k in shown],
                colors=colors,
                radii=rr.Radius.ui_points(1.5),
                show_labels=False,
            ),
        )
        per_column = max(1, -(-len(shown) // CURVE_LEGEND_COLUMNS))
        rec.log(
            f"{base}/legend",
            rr.Points2D(
                [
                    [
                        CURVE_WIDTH + CURVE_LEGEND_X + CURVE_LEGEND_COLUMN * (i // per_column),
                        top + height * (i % per_column + 0.5) / per_column,
                    ]
                    for i in range(len(shown))
                ],
                labels=[f"{terms[k]} {values[-1, k]:.2g}" for k in shown],
                colors=colors,
                radii=rr.Radius.ui_points(4.0),
                show_labels=True,
            ),
        )
        rec.log(
            f"{base}/title",
            rr.Points2D(
                [[CURVE_WIDTH / 2, top - 0.9 * CURVE_DECADE_UNITS]],
                labels=[f"person {person_id}, frame set {frame_index}"],
                radii=0.0,
                show_labels=True,
            ),
        )
        if person_id not in self._axes_logged:  # the axes once per part, static
            decades = np.arange(lo, hi + 1)
            ticks = y(10.0 ** decades.astype(np.float64))
            rec.log(
                f"{base}/axes",
                rr.LineStrips2D(
                    [[[0.0, y(10.0**hi)], [0.0, y(10.0**lo)], [CURVE_WIDTH, y(10.0**lo)]]]
                    + [[[-4.0, t], [CURVE_WIDTH, t]] for t in ticks],
                    colors=[(200, 200, 200)] + [(90, 90, 90)] * len(ticks),
                    radii=rr.Radius.ui_points(0.5),
                ),
                static=True,
            )
            # an invisible line over the plot to the legend's far side: the view fits its bounds to the
            # geometry, not to the labels' text
            right = CURVE_WIDTH + CURVE_LEGEND_X + CURVE_LEGEND_COLUMN * CURVE_LEGEND_COLUMNS
            edge = top - CURVE_GAP / 2
            rec.log(
                f"{base}/bounds",
                rr.LineStrips2D([[[0.0, edge], [right, edge]]], colors=[(0, 0, 0, 0)]),
                static=True,
            )
            labelled = decades % 2 == hi % 2  # every other decade: the labels keep apart
            rec.log(
                f"{base}/ticks",
                rr.Points2D(
                    np.c_[np.full(int(labelled.sum()), CURVE_TICK_X), ticks[labelled]],
                    labels=[f"1e{d}" for d in decades[labelled]],
                    radii=0.0,
                    show_labels=True,
                ),
                static=True,
            )
            self._axes_logged.add(person_id)
