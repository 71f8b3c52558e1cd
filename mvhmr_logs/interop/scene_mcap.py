"""A Foxglove-viewable ``.mcap``: the bodies as 3D scene entities over the recording's cameras.

Topics (protobuf, ``foxglove-schemas-protobuf``; log and publish time = the rows' ``timestamp_ns``):

- ``/mvhmr/bodies`` ``foxglove.SceneUpdate``, one per frame set: per person an entity
  ``person<ID>`` holding the posed mesh as a ``TriangleListPrimitive`` (the body model's vertices
  and faces) and the skeleton as a ``LinePrimitive`` (``LINE_LIST``, one segment per bone), in that
  person's colour (``gltf.PERSON_COLOURS``); a person absent from a frame set is deleted there;
- ``/mvhmr/camera_tf`` ``foxglove.FrameTransforms``, once at the first row: each camera's pose
  (parent = the tracks' frame of reference, child = the camera's ``frame_id``), from the
  recording's calibration (world→camera ``R, t``: the child's origin is ``-R^T t``, rotation ``R^T``).

Positions are the tracks' own frame of reference (``world``), no axis change: Foxglove draws the
bodies where the cameras see them. With ``with_input`` every message of the input recording is
copied in as it is (schemas, channels and message bytes unchanged; images, calibration, ``/tf``;
its metadata records and attachments too),
so the file is still a recording ``mvhmr-logs inspect`` reads, with the bodies over the footage.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvhmr_logs.errors import InputError
from mvhmr_logs.interop.gltf import person_colour
from mvhmr_logs.interop.skeleton import posed
from mvhmr_logs.interop.tracks import PersonTrack

BODIES_TOPIC = "/mvhmr/bodies"
CAMERAS_TOPIC = "/mvhmr/camera_tf"


def _time(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=int(ns // 1_000_000_000), nanos=int(ns % 1_000_000_000))


def _points(xyz: np.ndarray) -> list:
    from foxglove_schemas_protobuf.Point3_pb2 import Point3

    return [Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in xyz]


def camera_transforms(cameras: dict, parent: str, stamp_ns: int):
    """``foxglove.FrameTransforms`` of the cameras with extrinsics (``CameraModel`` values)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    out = FrameTransforms()
    for name, cam in sorted(cameras.items()):
        if cam.R_world_to_cam is None:
            continue
        R = np.asarray(cam.R_world_to_cam, dtype=np.float64)
        t = np.asarray(cam.t_world_to_cam, dtype=np.float64)
        centre = -R.T @ t
        x, y, z, w = Rotation.from_matrix(R.T).as_quat()
        out.transforms.append(
            FrameTransform(
                timestamp=_time(stamp_ns),
                parent_frame_id=parent,
                child_frame_id=cam.frame_id or name,
                translation=Vector3(x=centre[0], y=centre[1], z=centre[2]),
                rotation=Quaternion(x=x, y=y, z=z, w=w),
            )
        )
    return out


def scene_updates(
    people: list[PersonTrack], body, bones: list[tuple[int, int]]
) -> Iterator[tuple[int, bytes]]:
    """``(timestamp_ns, serialised foxglove.SceneUpdate)`` per frame set, in time order."""
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive

    faces = body.faces.cpu().numpy().astype(np.int64).reshape(-1).tolist()
    stamps = sorted({int(t) for p in people for t in p.timestamp_ns})
    rows = {p.person_id: {int(t): i for i, t in enumerate(p.timestamp_ns)} for p in people}
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for p in people:
        joints, verts = posed(body, p.global_orient, p.body_pose, p.shape, p.transl)
        cache[p.person_id] = (joints, verts.astype(np.float32))
    for stamp in stamps:
        update = SceneUpdate()
        for k, p in enumerate(people):
            i = rows[p.person_id].get(stamp)
            eid = f"person{p.person_id}"
            if i is None:
                update.deletions.append(
                    SceneEntityDeletion(timestamp=_time(stamp), id=eid, type=SceneEntityDeletion.MATCHING_ID)
                )
                continue
            r, g, b = person_colour(k)
            joints, verts = cache[p.person_id]
            mesh = TriangleListPrimitive(
                points=_points(verts[i]), color=Color(r=r, g=g, b=b, a=0.85), indices=faces
            )
            mesh.pose.orientation.w = 1.0
            seg = np.asarray([joints[i][a] for pair in bones for a in pair])
            line = LinePrimitive(
                type=LinePrimitive.LINE_LIST,
                thickness=4.0,
                scale_invariant=True,
                points=_points(seg),
                color=Color(r=r * 0.6, g=g * 0.6, b=b * 0.6, a=1.0),
            )
            line.pose.orientation.w = 1.0
            update.entities.append(
                SceneEntity(
                    timestamp=_time(stamp),
                    frame_id=p.frame_of_reference,
                    id=eid,
                    triangles=[mesh],
                    lines=[line],
                )
            )
        yield stamp, update.SerializeToString()


def _input_messages(path: Path) -> Iterator[tuple[int, int, object, object, bytes, int]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            yield message.log_time, 1, schema, channel, message.data, message.publish_time


def write_scene_mcap(
    path: Path,
    people: list[PersonTrack],
    body,
    bones: list[tuple[int, int]],
    cameras: dict,
    input_path: Path | None = None,
) -> dict[str, int]:
    """Write the scene (and with ``input_path``, that recording's messages) to ``path``; returns the
    messages written per topic."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.well_known import MessageEncoding
    from mcap.writer import CompressionType, Writer
    from mcap_protobuf.schema import register_schema

    if input_path is not None and not Path(input_path).is_file():
        raise InputError(f"{input_path}: the run's input recording is not there (needed by --with-input)")
    counts: dict[str, int] = {}
    with open(path, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="", library="mvhmr-logs export")
        scene_channel = writer.register_channel(
            BODIES_TOPIC, MessageEncoding.Protobuf, register_schema(writer, SceneUpdate)
        )
        first = min(int(p.timestamp_ns[0]) for p in people)
        ours: list[tuple[int, int, object, object, bytes, int]] = []
        tf = camera_transforms(cameras, people[0].frame_of_reference, first)
        if tf.transforms:
            tf_channel = writer.register_channel(
                CAMERAS_TOPIC, MessageEncoding.Protobuf, register_schema(writer, FrameTransforms)
            )
            ours.append((first, 0, None, tf_channel, tf.SerializeToString(), first))
        ours += [(t, 0, None, scene_channel, data, t) for t, data in scene_updates(people, body, bones)]
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        stream = _input_messages(Path(input_path)) if input_path is not None else iter(())
        for log_time, src, schema, channel, data, publish in heapq.merge(
            ours, stream, key=lambda m: (m[0], m[1])
        ):
            if src == 0:  # one of ours: channel is already our id
                writer.add_message(channel, log_time=log_time, data=data, publish_time=publish)
                topic = BODIES_TOPIC if channel == scene_channel else CAMERAS_TOPIC
            else:
                if channel.id not in channels:
                    sid = 0
                    if schema is not None:
                        if schema.id not in schemas:
                            schemas[schema.id] = writer.register_schema(
                                schema.name, schema.encoding, schema.data
                            )
                        sid = schemas[schema.id]
                    channels[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                    )
                writer.add_message(channels[channel.id], log_time=log_time, data=data, publish_time=publish)
                topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
        if input_path is not None:
            _copy_records(Path(input_path), writer)
        writer.finish()
    return counts


def _copy_records(path: Path, writer) -> None:
    """The input's metadata records and attachments, as they are."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        for att in reader.iter_attachments():
            writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
