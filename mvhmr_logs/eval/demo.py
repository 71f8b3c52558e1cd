"""The ``mvhmr-logs demo`` recording: a rendered, walking body seen by 4 cameras, with its ground truth.

``write_demo_recording`` poses the body model through one gait cycle while it
walks ~0.5 m (``poses.py`` DOFs; archetype-style swings of hips, knees,
shoulders and elbows), renders it with ``render.py`` (Lambert-shaded skin,
hair, shirt, trousers, shoes on a tiled floor) into 4 cameras placed like the
shared real recording (540x960 portrait, fx ≈ 840 px, 1.7–2.1 m high, 2.7–4.5 m
away) and writes a Foxglove-protobuf MCAP with ``FoxgloveMcapWriter``:

- ``/camNN/image`` (``foxglove.CompressedImage``, JPEG q90) and ``/camNN/calibration``
  (``foxglove.CameraCalibration``, no distortion) per frame, ``/tf`` once before the first frame;
- the ground truth as the MCAP **attachment** ``ground_truth.json`` (``application/json``):
  ``body_model``, ``frame_of_reference`` ("world", z up, floor z = 0), ``joint_names``
  (root first, then ``body_pose_joint_names``), the true cameras (world→camera ``R``, ``t``)
  and per frame ``frame_index``, ``timestamp_ns``, ``global_orient`` (3x3), ``body_pose``
  (J x 3 x 3), ``shape``, ``transl`` (m) and ``joints3d`` (J+1 x 3, m);
- an MCAP metadata record ``demo`` saying what made the file and where the truth is.

Measured (``mvhmr-logs demo``, 12 frames, seed 0, blazepose-fit + TTA, calibrated): MPJPE
54.2 mm, PA-MPJPE 21.7 mm; 7.5 min wall on 2 cores shared with other jobs (load ~11),
2 min 24 s of CPU; rendering and writing the recording took 14 s of it.

``score_tracks`` compares a ``tracks.parquet`` with that ground truth (root-aligned
MPJPE and PA-MPJPE over the evaluation joints of ``benchmark.eval_joint_indices``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.errors import InputError
from mvhmr_logs.eval.appearance import body_vertex_colors
from mvhmr_logs.eval.poses import body_pose_from_dofs
from mvhmr_logs.eval.render import Mesh, Renderer, floor_mesh
from mvhmr_logs.eval.rigs import make_rig
from mvhmr_logs.eval.synthetic import body_frames, pose_body
from mvhmr_logs.types import CameraModel

GROUND_TRUTH_ATTACHMENT = "ground_truth.json"
T0_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class DemoRecording:
    """What ``write_demo_recording`` wrote: the file, its cameras, the truth, how long it took."""

    path: Path
    cameras: dict[str, CameraModel]
    ground_truth: dict
    seconds: float


def _gait_dofs(phase: float) -> dict[str, dict[str, float]]:
    s = np.sin(phase)
    return {
        "left_hip": {"flex": 22.0 * s},
        "right_hip": {"flex": -22.0 * s},
        "left_knee": {"flex": 12.0 + 30.0 * max(0.0, -s)},
        "right_knee": {"flex": 12.0 + 30.0 * max(0.0, s)},
        "left_ankle": {"flex": 5.0 * s},
        "right_ankle": {"flex": -5.0 * s},
        "left_shoulder": {"flex": -20.0 * s, "abd": -30.0},
        "right_shoulder": {"flex": 20.0 * s, "abd": -30.0},
        "left_elbow": {"flex": 25.0 + 10.0 * max(0.0, s)},
        "right_elbow": {"flex": 25.0 + 10.0 * max(0.0, -s)},
        "spine_high": {"twist": 6.0 * s},
        "neck": {"flex": 5.0},
    }


def demo_motion(body: BodyModel, num_frames: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """World-frame parameters of one gait cycle over ``num_frames`` frames, walking along +x."""
    frames = body_frames(body)
    rng = np.random.default_rng(seed)
    from mvhmr_logs.eval.poses import sample_shape

    shape = sample_shape(rng, body)
    yaw = np.deg2rad(rng.uniform(-25.0, 25.0))
    forward_w = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up_w = np.array([0.0, 0.0, 1.0])
    go = np.stack([np.cross(up_w, forward_w), up_w, forward_w], axis=1) @ frames.body_axes.T
    out = []
    floor = None
    for i in range(num_frames):
        pose = body_pose_from_dofs(body, frames, _gait_dofs(2.0 * np.pi * i / num_frames))
        params = {"global_orient": go, "body_pose": pose, "shape": shape, "transl": np.zeros(3)}
        if floor is None:
            _, verts, _ = pose_body(body, params)
            floor = verts[:, 2].min()
        params["transl"] = forward_w * (-0.25 + 0.5 * i / max(num_frames - 1, 1)) - np.array(
            [0.0, 0.0, floor]
        )
        out.append(params)
    return out


def write_demo_recording(
    path: str | Path,
    body: BodyModel,
    num_frames: int = 16,
    fps: float = 15.0,
    seed: int = 0,
    jpeg_quality: int = 90,
) -> DemoRecording:
    """Render the demo scene into the MCAP ``path`` (see the module docstring for its layout)."""
    from mvhmr_logs.ingest.writer import FoxgloveMcapWriter

    t_start = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    motion = demo_motion(body, num_frames, seed)
    posed = [pose_body(body, p) for p in motion]
    all_verts = np.concatenate([v[:: max(1, len(v) // 1500)] for _, v, _ in posed])
    cameras = make_rig(rng, 4, "pose2sim", all_verts, margin_px=25.0)
    frames = body_frames(body)
    rest = body.zero_params()
    rest_params = {k: v.numpy() for k, v in rest.items()}
    rest_params["shape"] = motion[0]["shape"]
    rest_j, rest_v, _ = pose_body(body, rest_params)
    colors = body_vertex_colors(body, frames, rest_v, rest_j, rng)
    faces = body.faces.cpu().numpy()
    floor = floor_mesh(center_xy=(0.0, 0.0), size_m=40.0, tiles=80)
    names = ("root", *body.body_pose_joint_names)
    truth = {
        "body_model": body.name,
        "frame_of_reference": "world",
        "joint_names": list(names),
        "shape_names": list(getattr(body, "shape_names", ())),
        "cameras": {
            n: {
                "R_world_to_cam": c.R_world_to_cam.tolist(),
                "t_world_to_cam": c.t_world_to_cam.tolist(),
                "K": c.K.tolist(),
                "width": c.width,
                "height": c.height,
            }
            for n, c in cameras.items()
        },
        "frames": [],
    }
    renderers: dict[tuple[int, int], Renderer] = {}
    with FoxgloveMcapWriter(path) as writer:
        writer.write_camera_extrinsics(list(cameras.values()), T0_NS - 5_000_000)
        for i, (params, (joints, verts, _)) in enumerate(zip(motion, posed, strict=True)):
            t_ns = T0_NS + round(i * 1e9 / fps)
            mesh = Mesh(verts.astype(np.float32), faces, colors)
            for name, cam in cameras.items():
                size = (cam.width, cam.height)
                if size not in renderers:
                    renderers[size] = Renderer(*size)
                image = renderers[size].render(cam, [floor, mesh])
                writer.write_calibration(cam, t_ns)
                writer.write_image(name, image, t_ns, fmt="jpeg", quality=jpeg_quality)
            truth["frames"].append(
                {
                    "frame_index": i,
                    "timestamp_ns": t_ns,
                    "global_orient": params["global_orient"].tolist(),
                    "body_pose": params["body_pose"].tolist(),
                    "shape": np.asarray(params["shape"]).tolist(),
                    "transl": np.asarray(params["transl"]).tolist(),
                    "joints3d": joints.tolist(),
                }
            )
        writer.write_attachment(
            GROUND_TRUTH_ATTACHMENT, json.dumps(truth).encode(), "application/json", T0_NS
        )
        writer.write_metadata(
            "demo",
            {
                "generator": "mvhmr-logs demo",
                "seed": str(seed),
                "frames": str(num_frames),
                "fps": str(fps),
                "body_model": body.name,
                "ground_truth": f"attachment {GROUND_TRUTH_ATTACHMENT}",
            },
        )
    for r in renderers.values():
        r.release()
    return DemoRecording(path, cameras, truth, time.perf_counter() - t_start)


def read_ground_truth(path: str | Path) -> dict:
    """The ``ground_truth.json`` attachment of a demo recording."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for attachment in make_reader(f).iter_attachments():
            if attachment.name == GROUND_TRUTH_ATTACHMENT:
                return json.loads(bytes(attachment.data))
    raise InputError(f"{path}: no {GROUND_TRUTH_ATTACHMENT} attachment (not a demo recording?)")


def score_tracks(tracks_path: str | Path, truth: dict, body: BodyModel) -> dict[str, float]:
    """Root-aligned MPJPE and PA-MPJPE (mm) of the subject's rows in ``tracks_path`` against ``truth``."""
    import pyarrow.parquet as pq

    from mvhmr_logs.eval.benchmark import body_errors_mm

    table = pq.read_table(tracks_path).to_pylist()
    by_frame = {f["frame_index"]: f for f in truth["frames"]}
    J1 = body.num_body_joints + 1
    mp, pa = [], []
    for row in table:
        if row["person_id"] != 0 or row["frame_index"] not in by_frame:
            continue
        pred = np.asarray(row["joints3d"], np.float64)[-J1:]  # the skeleton: the root, then posed joints
        gt = np.asarray(by_frame[row["frame_index"]]["joints3d"])
        ref = row["frame_of_reference"]
        if ref != "world":
            cam = truth["cameras"][ref]
            gt = gt @ np.asarray(cam["R_world_to_cam"]).T + np.asarray(cam["t_world_to_cam"])
        m, p, _ = body_errors_mm(pred, gt, None, None, body)
        mp.append(m)
        pa.append(p)
    if not mp:
        raise InputError(f"{tracks_path}: no subject rows to score")
    return {"frames": len(mp), "mpjpe_mm": float(np.mean(mp)), "pa_mpjpe_mm": float(np.mean(pa))}
