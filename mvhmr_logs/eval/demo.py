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

With ``people`` > 1 more bodies (each its own seed: shape, clothes, heading) walk beside
the first, ``PEOPLE_SPACING_M`` apart along world y, all in every image; the truth's
``frames`` stay the first person's, and ``other_people`` holds the others' frames, in order.
With ``crossing`` the second person instead walks across the first one's path, 2 m along
world y, ``CROSSING_BEYOND_M`` further along x, so each hides the other in some views.

The renders are the same every run, so the demo's figures are too (measured ones: docs/results.md).

``score_tracks`` compares a ``tracks.parquet`` with that ground truth (root-aligned
MPJPE and PA-MPJPE over the evaluation joints of ``benchmark.eval_joint_indices``);
``score_people`` does so for every person, each row scored against the true person
nearest it, and counts the rows whose person id is not their true person's usual one.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Iterator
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
PEOPLE_SPACING_M = 1.2  # how far beside each other the demo's people walk (world y)
CROSSING_BEYOND_M = 0.6  # ``crossing``: how far beyond the first person's path the second one crosses (x)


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
    people: int = 1,
    crossing: bool = False,
) -> DemoRecording:
    """Render the demo scene into the MCAP ``path`` (see the module docstring for its layout)."""
    from mvhmr_logs.ingest.writer import FoxgloveMcapWriter

    t_start = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    motions = [demo_motion(body, num_frames, seed + k) for k in range(people)]
    for k, motion in enumerate(motions[1:], start=1):
        for i, params in enumerate(motion):
            if crossing and k == 1:  # from y = +1 m to -1 m, in place of the gait's own path
                y = 1.0 - 2.0 * i / max(num_frames - 1, 1)
                params["transl"] = np.array([CROSSING_BEYOND_M, y, params["transl"][2]])
            else:
                params["transl"] = params["transl"] + np.array([0.0, k * PEOPLE_SPACING_M, 0.0])
    posed = [[pose_body(body, p) for p in motion] for motion in motions]
    all_verts = np.concatenate([v[:: max(1, len(v) // 1500)] for person in posed for _, v, _ in person])
    cameras = make_rig(rng, 4, "pose2sim", all_verts, margin_px=25.0)
    colors = people_colors(body, motions, rng)
    faces = body.faces.cpu().numpy()
    floor = floor_mesh(center_xy=(0.0, 0.0), size_m=40.0, tiles=80)
    truth = truth_header(body, cameras, len(motions) - 1)
    renderers: dict[tuple[int, int], Renderer] = {}
    with FoxgloveMcapWriter(path) as writer:
        writer.write_camera_extrinsics(list(cameras.values()), T0_NS - 5_000_000)
        for i in range(num_frames):
            t_ns = T0_NS + round(i * 1e9 / fps)
            meshes = [floor] + [
                Mesh(person[i][1].astype(np.float32), faces, person_colors)
                for person, person_colors in zip(posed, colors, strict=True)
            ]
            for name, cam in cameras.items():
                size = (cam.width, cam.height)
                if size not in renderers:
                    renderers[size] = Renderer(*size)
                image = renderers[size].render(cam, meshes)
                writer.write_calibration(cam, t_ns)
                writer.write_image(name, image, t_ns, fmt="jpeg", quality=jpeg_quality)
            for k, (motion, person) in enumerate(zip(motions, posed, strict=True)):
                frame = truth_frame(i, t_ns, motion[i], person[i][0])
                (truth["frames"] if k == 0 else truth["other_people"][k - 1]).append(frame)
        writer.write_attachment(
            GROUND_TRUTH_ATTACHMENT, json.dumps(truth).encode(), "application/json", T0_NS
        )
        writer.write_metadata(
            "demo",
            {
                "generator": "mvhmr-logs demo",
                "seed": str(seed),
                "frames": str(num_frames),
                "people": str(people),
                "crossing": str(crossing).lower(),
                "fps": str(fps),
                "body_model": body.name,
                "ground_truth": f"attachment {GROUND_TRUTH_ATTACHMENT}",
            },
        )
    for r in renderers.values():
        r.release()
    return DemoRecording(path, cameras, truth, time.perf_counter() - t_start)


def truth_header(body: BodyModel, cameras: dict[str, CameraModel], others: int) -> dict:
    """The ground truth's frame-independent part (the module docstring's layout), with empty ``frames``
    and ``others`` empty lists in ``other_people``; a camera's ``D`` only where it has distortion."""

    def camera(c: CameraModel) -> dict:
        out = {
            "R_world_to_cam": c.R_world_to_cam.tolist(),
            "t_world_to_cam": c.t_world_to_cam.tolist(),
            "K": c.K.tolist(),
            "width": c.width,
            "height": c.height,
        }
        if len(c.D):
            out["D"] = np.asarray(c.D).tolist()
        return out

    return {
        "body_model": body.name,
        "frame_of_reference": "world",
        "joint_names": ["root", *body.body_pose_joint_names],
        "shape_names": list(getattr(body, "shape_names", ())),
        "cameras": {n: camera(c) for n, c in cameras.items()},
        "frames": [],
        "other_people": [[] for _ in range(others)],
    }


def people_colors(body: BodyModel, motions: list[list[dict]], rng: np.random.Generator) -> list[np.ndarray]:
    """Each person's skin, hair and clothes as vertex colours (``appearance.py``), drawn from ``rng``
    in order, on their own rest shape (the first frame's)."""
    frames = body_frames(body)
    rest = {k: v.numpy() for k, v in body.zero_params().items()}
    colors = []
    for motion in motions:
        rest_j, rest_v, _ = pose_body(body, {**rest, "shape": motion[0]["shape"]})
        colors.append(body_vertex_colors(body, frames, rest_v, rest_j, rng))
    return colors


def truth_frame(index: int, t_ns: int, params: dict[str, np.ndarray], joints: np.ndarray) -> dict:
    return {
        "frame_index": index,
        "timestamp_ns": t_ns,
        "global_orient": params["global_orient"].tolist(),
        "body_pose": params["body_pose"].tolist(),
        "shape": np.asarray(params["shape"]).tolist(),
        "transl": np.asarray(params["transl"]).tolist(),
        "joints3d": joints.tolist(),
    }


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

    by_frame = {f["frame_index"]: f for f in truth["frames"]}
    mp, pa = [], []
    for row in pq.read_table(tracks_path).to_pylist():
        if row["person_id"] != 0 or row["frame_index"] not in by_frame:
            continue
        pred, gt = _skeletons(row, by_frame[row["frame_index"]], truth, body)
        m, p = _errors_mm(pred, gt, body)
        mp.append(m)
        pa.append(p)
    if not mp:
        raise InputError(f"{tracks_path}: no subject rows to score")
    return {"frames": len(mp), "mpjpe_mm": float(np.mean(mp)), "pa_mpjpe_mm": float(np.mean(pa))}


def score_people(tracks_path: str | Path, truth: dict, body: BodyModel) -> dict:
    """Every true person's MPJPE and PA-MPJPE (mm, as ``score_tracks``) over the rows nearest them
    (mean joint distance, in the row's frame), the person ids those rows carry, and ``id_switches``:
    rows whose id is not the one their true person carries most often."""
    import pyarrow.parquet as pq

    people = [truth["frames"], *truth.get("other_people", [])]
    errors: list[list[tuple[float, float]]] = [[] for _ in people]
    ids: list[Counter] = [Counter() for _ in people]
    for k, row, pred, gt in matched_rows(pq.read_table(tracks_path).to_pylist(), truth, body):
        errors[k].append(_errors_mm(pred, gt, body))
        ids[k][row["person_id"]] += 1
    out = []
    for k, (person_errors, person_ids) in enumerate(zip(errors, ids, strict=True)):
        mp, pa = (np.mean([e[i] for e in person_errors]) if person_errors else np.nan for i in (0, 1))
        out.append(
            {
                "person": k,
                "frames": len(person_errors),
                "mpjpe_mm": float(mp),
                "pa_mpjpe_mm": float(pa),
                "person_ids": dict(sorted(person_ids.items())),
            }
        )
    switches = sum(sum(c.values()) - max(c.values()) for c in ids if c)
    return {"people": out, "id_switches": int(switches)}


def matched_rows(
    rows: list[dict], truth: dict, body: BodyModel
) -> Iterator[tuple[int, dict, np.ndarray, np.ndarray]]:
    """Each track row with the true person nearest it in its frame set (mean joint distance):
    ``(person, row, predicted skeleton, true skeleton)``, both in the row's frame (m); rows of frame
    sets no true person is in are left out."""
    people = [truth["frames"], *truth.get("other_people", [])]
    by_frame = [{f["frame_index"]: f for f in frames} for frames in people]
    for row in rows:
        candidates = [(k, f[row["frame_index"]]) for k, f in enumerate(by_frame) if row["frame_index"] in f]
        if not candidates:
            continue
        pairs = [(k, *_skeletons(row, frame, truth, body)) for k, frame in candidates]
        k, pred, gt = min(pairs, key=lambda kpg: float(np.linalg.norm(kpg[1] - kpg[2], axis=1).mean()))
        yield k, row, pred, gt


def _skeletons(row: dict, truth_frame: dict, truth: dict, body: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """A track row's skeleton (the root, then the posed joints) and the true one, both in the row's frame
    of reference (m)."""
    J1 = body.num_body_joints + 1
    pred = np.asarray(row["joints3d"], np.float64)[-J1:]
    gt = np.asarray(truth_frame["joints3d"])
    ref = row["frame_of_reference"]
    if ref != "world":
        cam = truth["cameras"][ref]
        gt = gt @ np.asarray(cam["R_world_to_cam"]).T + np.asarray(cam["t_world_to_cam"])
    return pred, gt


def _errors_mm(pred: np.ndarray, gt: np.ndarray, body: BodyModel) -> tuple[float, float]:
    from mvhmr_logs.eval.benchmark import body_errors_mm

    m, p, _ = body_errors_mm(pred, gt, None, None, body)
    return float(m), float(p)
