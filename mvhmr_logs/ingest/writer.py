"""Write multi-camera recordings as Foxglove-protobuf MCAP (the layout the reader expects).

Layout (see ``schemas/mcap_input.md``): per camera ``/<name>/image``
(``foxglove.CompressedImage`` or ``foxglove.RawImage``), ``/<name>/calibration``
(``foxglove.CameraCalibration``), ``/<name>/annotations`` (``foxglove.ImageAnnotations``),
all with ``frame_id = <name>``; extrinsics on ``/tf`` (``foxglove.FrameTransforms``)
as ``world → <name>`` transforms that map camera coordinates to world
coordinates (the inverse of ``CameraModel``'s world→camera R, t).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType
from mcap_protobuf.writer import Writer

from mvhmr_logs.ingest.images import encode_compressed, encode_raw, normalize_format
from mvhmr_logs.ingest.transforms import matrix_to_quat_xyzw
from mvhmr_logs.types import CameraModel

# A transform given to write_tf: (parent, child, rotation, translation) where rotation is a
# (3, 3) child→parent matrix or an (x, y, z, w) quaternion and translation (3,) metres.
TransformSpec = tuple[str, str, Any, Any]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _stamp(t_ns: int) -> Timestamp:
    t_ns = int(t_ns)
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def camera_to_world_transform(camera: CameraModel, world_frame: str = "world") -> TransformSpec:
    """The ``world → camera`` tf edge (maps camera to world) of a camera with extrinsics."""
    if not camera.has_extrinsics:
        raise ValueError(f"camera {camera.name!r} has no extrinsics")
    R = np.asarray(camera.R_world_to_cam, dtype=np.float64)
    t = np.asarray(camera.t_world_to_cam, dtype=np.float64).reshape(3)
    return (world_frame, camera.frame_id or camera.name, R.T, -R.T @ t)


class FoxgloveMcapWriter:
    """Context manager writing Foxglove protobuf messages into one MCAP file.

    Every ``write_*`` takes the message stamp ``t_ns`` (integer ns); it is
    also the MCAP log and publish time unless ``log_time_ns`` is given.
    """

    def __init__(self, path: str | Path, chunk_size: int = 1 << 20, compression: str = "zstd",
                 world_frame: str = "world") -> None:
        self.path = Path(path)
        self.world_frame = world_frame
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = self._open_writer(chunk_size, _COMPRESSION[compression])
        self._closed = False

    def _open_writer(self, chunk_size: int, compression: CompressionType) -> Any:
        """The MCAP writer on ``self._file``: protobuf messages here (json_writer.py: JSON)."""
        return Writer(self._file, chunk_size=chunk_size, compression=compression)

    # -- lifecycle -------------------------------------------------------------------------
    def close(self) -> None:
        """Write the summary section and footer, then close the file."""
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    def __enter__(self) -> FoxgloveMcapWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def write_message(self, topic: str, message: Any, t_ns: int, log_time_ns: int | None = None) -> None:
        """Write any protobuf message (log time defaults to ``t_ns``)."""
        log = int(t_ns if log_time_ns is None else log_time_ns)
        self._writer.write_message(topic, message, log_time=log, publish_time=log)

    # -- transforms and calibration --------------------------------------------------------
    def write_tf(self, transforms: Sequence[TransformSpec], t_ns: int, topic: str = "/tf",
                 log_time_ns: int | None = None) -> None:
        """One ``foxglove.FrameTransforms`` with each (parent, child, R or quat xyzw, translation).

        The rotation maps child to parent coordinates: ``p_parent = R @ p_child + translation``.
        """
        msg = FrameTransforms()
        for parent, child, rotation, translation in transforms:
            rot = np.asarray(rotation, dtype=np.float64)
            q = matrix_to_quat_xyzw(rot) if rot.shape == (3, 3) else rot.reshape(4)
            tr = np.asarray(translation, dtype=np.float64).reshape(3)
            ft = FrameTransform(timestamp=_stamp(t_ns), parent_frame_id=parent, child_frame_id=child)
            ft.translation.x, ft.translation.y, ft.translation.z = (float(v) for v in tr)
            ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = (float(v) for v in q)
            msg.transforms.append(ft)
        self.write_message(topic, msg, t_ns, log_time_ns)

    def write_camera_extrinsics(self, cameras: Sequence[CameraModel], t_ns: int, topic: str = "/tf") -> None:
        """All cameras' ``world → camera`` edges in one ``/tf`` message."""
        self.write_tf([camera_to_world_transform(c, self.world_frame) for c in cameras if c.has_extrinsics],
                      t_ns, topic=topic)

    def write_calibration(self, camera: CameraModel, t_ns: int, topic: str | None = None,
                          log_time_ns: int | None = None) -> None:
        """``foxglove.CameraCalibration`` on ``/<name>/calibration`` (R = I, P = [K | 0])."""
        K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
        P = np.hstack([K, np.zeros((3, 1))])
        model = camera.distortion_model if camera.distortion_model != "none" else ""
        msg = CameraCalibration(
            timestamp=_stamp(t_ns), frame_id=camera.frame_id or camera.name, width=int(camera.width),
            height=int(camera.height), distortion_model=model,
            D=[float(v) for v in np.asarray(camera.D, dtype=np.float64).ravel()],
            K=[float(v) for v in K.ravel()], R=[float(v) for v in np.eye(3).ravel()],
            P=[float(v) for v in P.ravel()])
        self.write_message(topic or f"/{camera.name}/calibration", msg, t_ns, log_time_ns)

    # -- images ----------------------------------------------------------------------------
    def write_image(self, camera_name: str, rgb_uint8: np.ndarray, t_ns: int, fmt: str = "jpeg",
                    quality: int = 90, topic: str | None = None, frame_id: str | None = None,
                    log_time_ns: int | None = None) -> None:
        """(H, W, 3) uint8 RGB → ``foxglove.CompressedImage`` (jpeg/png) on ``/<name>/image``."""
        fmt = normalize_format(fmt)
        msg = CompressedImage(timestamp=_stamp(t_ns), frame_id=frame_id or camera_name,
                              data=encode_compressed(rgb_uint8, fmt, quality), format=fmt)
        self.write_message(topic or f"/{camera_name}/image", msg, t_ns, log_time_ns)

    def write_raw_image(self, camera_name: str, rgb_uint8: np.ndarray, t_ns: int, encoding: str = "rgb8",
                        topic: str | None = None, frame_id: str | None = None,
                        log_time_ns: int | None = None) -> None:
        """(H, W, 3) uint8 RGB converted to ``encoding`` → ``foxglove.RawImage`` on ``/<name>/image``."""
        data, step = encode_raw(rgb_uint8, encoding)
        h, w = rgb_uint8.shape[:2]
        msg = RawImage(timestamp=_stamp(t_ns), frame_id=frame_id or camera_name, width=w, height=h,
                       encoding=encoding, step=step, data=data)
        self.write_message(topic or f"/{camera_name}/image", msg, t_ns, log_time_ns)

    def write_annotations(self, camera_name: str, points_xy_conf: np.ndarray, t_ns: int, layout: str = "",
                          topic: str | None = None, log_time_ns: int | None = None) -> None:
        """2D keypoints as ``foxglove.ImageAnnotations`` on ``/<name>/annotations``.

        ``points_xy_conf`` is (K, 3) for one person or (P, K, 3) for several
        (x, y in pixels of the original image, confidence in [0, 1]). Each person
        is one POINTS annotation; its metadata carries ``person`` (index),
        ``layout`` and ``confidence`` (comma-separated, one per point).
        """
        pts = np.asarray(points_xy_conf, dtype=np.float64)
        if pts.ndim == 2:
            pts = pts[None]
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise ValueError(f"points_xy_conf must be (K, 3) or (P, K, 3), got {pts.shape}")
        msg = ImageAnnotations()
        for person, kp in enumerate(pts):
            ann = PointsAnnotation(timestamp=_stamp(t_ns), type=PointsAnnotation.Type.POINTS, thickness=4.0,
                                   outline_color=Color(r=0.1, g=0.9, b=0.2, a=1.0))
            for x, y, _ in kp:
                p = ann.points.add()
                p.x, p.y = float(x), float(y)
            ann.metadata.extend([
                KeyValuePair(key="person", value=str(person)),
                KeyValuePair(key="layout", value=layout),
                KeyValuePair(key="confidence", value=",".join(repr(float(c)) for c in kp[:, 2])),
            ])
            msg.points.append(ann)
        self.write_message(topic or f"/{camera_name}/annotations", msg, t_ns, log_time_ns)

    # -- records ---------------------------------------------------------------------------
    def write_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (string → string)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                         t_ns: int = 0) -> None:
        """An MCAP attachment (e.g. a keypoint layout description)."""
        self._writer.add_attachment(create_time=int(t_ns), log_time=int(t_ns), name=name,
                                    media_type=media_type, data=bytes(data))
