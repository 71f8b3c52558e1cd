"""Camera discovery: image streams by schema, named by topic namespace, matched to calibration and TF."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mvhmr_logs.errors import ConfigError, InputError
from mvhmr_logs.ingest import messages as M
from mvhmr_logs.ingest.calibration import (
    CalibrationError,
    camera_from_calibration,
    check_camera,
    uncalibrated_camera,
)
from mvhmr_logs.ingest.images import decode_compressed, decode_raw, normalize_format
from mvhmr_logs.ingest.naming import (
    CameraStream,
    annotation_namespace,
    calibration_namespace,
    camera_names,
    image_namespace,
    is_depth_topic,
)
from mvhmr_logs.ingest.source import ChannelInfo
from mvhmr_logs.ingest.transforms import TransformTree
from mvhmr_logs.types import CameraModel

if TYPE_CHECKING:
    from mvhmr_logs.ingest.recording import Recording


def _skip(rec: Recording, info: ChannelInfo, reason: str) -> None:
    rec.skipped.append({"topic": info.topic, "schema": info.schema_name, "reason": reason})


def _first_decoded(rec: Recording, info: ChannelInfo) -> tuple[Any, int] | None:
    message = rec.source.first_message(info.topic)
    if message is None:
        return None
    try:
        return rec.source.decoder(info)(message.data), int(message.log_time)
    except Exception as error:  # noqa: BLE001 - protobuf/CDR/ROS 1 decoders raise their own types
        raise InputError(f"{rec.path}: corrupt message or schema on {info.topic} (first message, log time "
                         f"{message.log_time} ns: {type(error).__name__}: {str(error)[:120]})") from None


def discover(rec: Recording) -> None:
    """Fill ``rec`` with its cameras (streams, calibration, extrinsics), annotations and skipped topics."""
    images, calibs, tfs, annotations = _channels_by_kind(rec)
    rec.source.prefetch_first_messages([i.topic for i in images + calibs])
    streams = _image_streams(rec, images)
    if not streams:
        raise InputError(f"{rec.path}: no camera image topics with frames (looked for foxglove."
                         f"CompressedImage/RawImage and sensor_msgs Image/CompressedImage)")
    tree = _read_tf(rec, tfs, {s.frame_id or s.name for s in streams.values()})
    world = _choose_world(rec, tree, streams)
    rec.world_frame = world
    calib_by_ns, calib_by_frame = _calibrations(rec, calibs)

    used_calibs: set[str] = set()
    mismatched: dict[str, str] = {}
    unusable: dict[str, str] = {}  # camera → why its model cannot be used (left out, with a warning)
    for ns, st in streams.items():
        match = calib_by_ns.get(ns) or calib_by_frame.get(st.frame_id)
        cam = _camera(rec, st, match, tree, world, unusable, mismatched)
        if match is not None:
            used_calibs.add(match[0].topic)
        rec.streams[st.name] = st
        rec.cameras[st.name] = cam
    for info in calibs:
        if info.topic not in used_calibs and not any(s["topic"] == info.topic for s in rec.skipped):
            _skip(rec, info, "calibration matches no image stream (by topic namespace or frame_id)")
    names = {image_namespace(s.topic): s.name for s in rec.streams.values()}
    for info in annotations:
        cam = names.get(annotation_namespace(info.topic))
        if cam is None:
            _skip(rec, info, "annotations match no image stream by topic namespace")
        else:
            rec.annotation_topics.setdefault(cam, info.topic)

    rec.all_cameras = sorted(rec.cameras)
    rec.cameras = {c: rec.cameras[c] for c in rec.all_cameras}
    rec.all_models = dict(rec.cameras)
    _select(rec)
    _leave_out_unusable(rec, unusable)
    _check_views(rec)
    for name in rec.cameras:
        if name in mismatched:
            raise InputError(mismatched[name])
    _warn_missing(rec, world, tree)


def _channels_by_kind(rec: Recording) -> tuple[list[ChannelInfo], ...]:
    """``(images, calibrations, tfs, annotations)``: the channels with a schema we read and messages, by
    topic; every other channel is skipped with its reason."""
    src = rec.source
    images: list[ChannelInfo] = []
    calibs: list[ChannelInfo] = []
    tfs: list[ChannelInfo] = []
    annotations: list[ChannelInfo] = []
    for info in sorted(src.channels.values(), key=lambda i: i.topic):
        kind = M.schema_kind(info.schema_name)
        if info.schema is None and kind is None:
            _skip(rec, info, f"no schema (message encoding {info.channel.message_encoding!r})")
            continue
        if kind is None:
            reason = f"schema {info.schema_name!r} is not an image, calibration or TF type"
            if "CompressedVideo" in info.schema_name:
                reason = "video streams (H.264/H.265) are not read; log CompressedImage frames instead"
            _skip(rec, info, reason)
            continue
        try:
            src.decoder(info)
        except Exception as error:  # noqa: BLE001 - any schema parse failure means: skip the topic
            _skip(rec, info, f"cannot decode {info.channel.message_encoding}/{info.schema_name}: {error}")
            continue
        if info.message_count == 0:
            if kind == M.KIND_IMAGE:
                rec.warnings.append(f"{info.topic}: image topic has zero frames; left out")
            _skip(rec, info, "zero messages")
            continue
        {M.KIND_IMAGE: images, M.KIND_CALIBRATION: calibs, M.KIND_TF: tfs,
         M.KIND_ANNOTATIONS: annotations}[kind].append(info)
    return images, calibs, tfs, annotations


_Calibrations = dict[str, tuple[ChannelInfo, M.CalibrationMessage]]


def _calibrations(rec: Recording, calibs: list[ChannelInfo]) -> tuple[_Calibrations, _Calibrations]:
    """Each calibration topic's first message, by topic namespace and by frame id (the first topic wins);
    one that does not decode is skipped."""
    calib_by_ns: _Calibrations = {}
    calib_by_frame: _Calibrations = {}
    for info in calibs:
        first = _first_decoded(rec, info)
        if first is None:
            continue
        try:
            cal = M.read_calibration(first[0])
        except Exception as error:  # noqa: BLE001
            _skip(rec, info, f"calibration does not decode: {error}")
            continue
        calib_by_ns.setdefault(calibration_namespace(info.topic), (info, cal))
        if cal.frame_id:
            calib_by_frame.setdefault(cal.frame_id.lstrip("/"), (info, cal))
    return calib_by_ns, calib_by_frame


def _camera(
    rec: Recording,
    st: CameraStream,
    match: tuple[ChannelInfo, M.CalibrationMessage] | None,
    tree: TransformTree | None,
    world: str,
    unusable: dict[str, str],
    mismatched: dict[str, str],
) -> CameraModel:
    """Stream ``st``'s camera model: its calibration ``match`` (or none: uncalibrated) and its world→camera
    pose from TF. Sets ``st``'s frame, extrinsics source and calibration topic; notes in ``unusable`` a
    model that cannot be used, in ``mismatched`` a calibration whose image size is not the stream's."""
    frame = st.frame_id or (match[1].frame_id.lstrip("/") if match else "") or st.name
    st.frame_id = frame
    R = t = None
    if tree is not None and world:
        found = tree.lookup(world, frame)
        if found is not None:
            R_wc, t_wc = found
            R, t = R_wc.T.copy(), -R_wc.T @ t_wc
            chain = tree.chain(frame)
            st.extrinsics_source = " → ".join(reversed(chain[: chain.index(world) + 1]))
    if match is None:
        cam = uncalibrated_camera(st.name, st.width, st.height, frame)
        if R is not None:
            cam = CameraModel(**{**cam.__dict__, "R_world_to_cam": R, "t_world_to_cam": t})
            try:
                check_camera(cam)
            except CalibrationError as error:
                unusable[st.name] = f"TF: {error}"
        return cam
    info, cal = match
    try:
        cam = camera_from_calibration(st.name, cal, frame, R, t)
    except CalibrationError as error:
        unusable[st.name] = f"{info.topic}: {error}"
        cam = uncalibrated_camera(st.name, st.width, st.height, frame)
    if cam.width == 0 or cam.height == 0:
        cam = CameraModel(**{**cam.__dict__, "width": st.width, "height": st.height})
    elif (cam.width, cam.height) != (st.width, st.height):
        mismatched[st.name] = (
            f"{rec.path}: {st.topic}: images are {st.width}x{st.height} but {info.topic} says "
            f"{cam.width}x{cam.height}; fix the calibration or leave the camera out with --cameras")
    st.calibration_topic = info.topic
    return cam


def _leave_out_unusable(rec: Recording, unusable: dict[str, str]) -> None:
    """Cameras whose calibration or pose holds NaN / infinite values or no positive focal length are
    left out, each with a warning saying why; an error when that leaves no camera."""
    bad = {c: why for c, why in unusable.items() if c in rec.cameras}
    if bad and len(bad) == len(rec.cameras):
        first = next(iter(bad.items()))
        raise InputError(f"{rec.path}: no usable camera: camera {first[0]}: {first[1]}"
                         + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
    for name, why in bad.items():
        rec.warnings.append(f"camera {name} left out: {why}")
        del rec.cameras[name]


def _image_streams(rec: Recording, images: list[ChannelInfo]) -> dict[str, CameraStream]:
    by_ns: dict[str, list[ChannelInfo]] = {}
    for info in images:
        if is_depth_topic(info.topic):
            _skip(rec, info, "depth images are not camera views")
            continue
        by_ns.setdefault(image_namespace(info.topic), []).append(info)
    chosen: dict[str, ChannelInfo] = {}
    for ns, infos in by_ns.items():
        # raw + compressed copies of one camera: read the compressed one (smaller to hold)
        infos.sort(key=lambda i: (i.schema_name not in M.COMPRESSED_IMAGE_SCHEMAS, -(i.message_count or 0),
                                  i.topic))
        chosen[ns] = infos[0]
        for other in infos[1:]:
            _skip(rec, other, f"another image stream of the same camera (using {infos[0].topic})")
    names = camera_names(sorted(chosen))
    streams: dict[str, CameraStream] = {}
    for ns in sorted(chosen):
        info = chosen[ns]
        first = _first_decoded(rec, info)
        if first is None:
            rec.warnings.append(f"{info.topic}: image topic has zero frames; left out")
            _skip(rec, info, "zero messages")
            continue
        try:
            img = M.read_image(info.schema_name, first[0])
            if img.compressed:
                encoding = normalize_format(img.format) or "unknown"
                h, w = decode_compressed(img.data).shape[:2]
            else:
                encoding, w, h = img.format, img.width, img.height
                decode_raw(img.data, w, h, encoding, img.step, img.big_endian)
        except Exception as error:  # noqa: BLE001
            rec.warnings.append(f"{info.topic}: first image does not decode ({error}); camera left out")
            _skip(rec, info, f"images do not decode: {error}")
            continue
        name = names[ns]
        if "/" not in ns and img.frame_id and ns in ("image", "camera"):
            name = img.frame_id.lstrip("/")
        streams[ns] = CameraStream(name=name, topic=info.topic, channel_id=info.channel.id,
                                   schema_name=info.schema_name, compressed=img.compressed, encoding=encoding,
                                   width=int(w), height=int(h), frame_id=img.frame_id.lstrip("/"),
                                   message_count=info.message_count)
    return streams


def _read_tf(rec: Recording, tfs: list[ChannelInfo], camera_frames: set[str]) -> TransformTree | None:
    """TF from all static topics, then the dynamic ones until every camera frame reaches the world
    frame (so opening a long log does not decompress all of it for an unchanging rig)."""
    if not tfs:
        return None
    tree = TransformTree()
    world = rec.options.world_frame
    static = [i for i in tfs if "static" in i.topic]
    dynamic = [i for i in tfs if "static" not in i.topic]

    def resolved() -> bool:
        return all(tree.lookup(world, f) is not None for f in camera_frames)

    for group in (static, dynamic):
        if not group or (group is dynamic and static and resolved()):
            continue
        by_topic = {i.topic: i for i in group}
        for info, message in rec.source.iter_messages(by_topic):
            try:
                for tr in M.read_transforms(info.schema_name, rec.source.decoder(info)(message.data),
                                            int(message.log_time)):
                    tree.add(tr)
            except Exception as error:  # noqa: BLE001
                rec.warnings.append(f"{info.topic}: TF message at log time {message.log_time} ns does not "
                                    f"decode ({error}); skipped")
            if group is dynamic and resolved():
                break
    rec.warnings.extend(tree.conflicts)
    rec.warnings.extend(tree.moving)
    rec.tf_frames = sorted(tree.frames)
    return tree if len(tree) else None


def _choose_world(rec: Recording, tree: TransformTree | None, streams: dict[str, CameraStream]) -> str:
    world = rec.options.world_frame
    if tree is None or world in tree.frames:
        return world
    roots = {tree.chain(s.frame_id)[-1] for s in streams.values() if s.frame_id in tree.frames}
    if len(roots) == 1 and world == "world":
        root = roots.pop()
        rec.warnings.append(f"TF has no frame 'world'; using its root frame {root!r} as the world frame")
        return root
    rec.warnings.append(f"TF has no frame {world!r} (frames: {', '.join(sorted(tree.frames))}); "
                        f"no extrinsics (choose one with --world-frame)")
    return ""


def _warn_missing(rec: Recording, world: str, tree: TransformTree | None) -> None:
    uncal = [c for c, m in rec.cameras.items() if not m.has_intrinsics]
    if len(uncal) == len(rec.cameras):
        rec.warnings.append(f"{rec.path}: no camera calibration found; only the calibration-free "
                            f"mode can run")
    elif uncal:
        rec.warnings.append(f"no calibration for camera(s) {', '.join(uncal)}")
    no_ext = [c for c, m in rec.cameras.items() if not m.has_extrinsics]
    if tree is None:
        rec.warnings.append(f"{rec.path}: no TF (/tf, /tf_static) found: cameras have no extrinsics")
    elif no_ext and world:
        rec.warnings.append(f"no TF path from {', '.join(rec.streams[c].frame_id for c in no_ext)} to "
                            f"{world!r}: those cameras have no extrinsics")


def _select(rec: Recording) -> None:
    wanted = rec.options.cameras
    if wanted is None:
        return
    names = [w.strip() for w in wanted if w.strip()]
    unknown = [n for n in names if n not in rec.cameras]
    if unknown:
        raise ConfigError(f"--cameras: unknown camera(s) {', '.join(unknown)} in {rec.path} "
                          f"(cameras: {', '.join(rec.all_cameras)})")
    rec.cameras = {n: rec.cameras[n] for n in rec.all_cameras if n in names}


def _check_views(rec: Recording) -> None:
    if rec.options.min_views > len(rec.cameras):
        raise ConfigError(f"--min-views {rec.options.min_views} but {rec.path} has only {len(rec.cameras)} "
                          f"selected camera(s) ({', '.join(rec.cameras)}); lower --min-views")
