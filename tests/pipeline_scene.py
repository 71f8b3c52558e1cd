"""A small synthetic 4-camera Foxglove MCAP with 2D keypoint annotations of a known body (for process tests).

A body (rest shape, a little pose, walking along x) in a z-up world, four
calibrated ring cameras, images of plain noise (no person a detector could
find: the keypoints come from the log's annotations, ``--detector log``), and
``blazepose33`` annotations projected from the body. Frame ``NO_PERSON`` has no
annotation in any camera; in frame ``ONE_VIEW`` only one camera sees the body.
With ``people=2`` a second body walks the other way ``SECOND_Y_M`` beside the
first, annotated first in every other camera (which is which must be worked out).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import get_layout
from mvhmr_logs.geometry.projection import look_at
from mvhmr_logs.geometry.rotations import axis_angle_to_rotmat
from mvhmr_logs.ingest.writer import FoxgloveMcapWriter
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.types import CameraModel

WIDTH, HEIGHT, FOCAL = 240, 320, 260.0
T0_NS = 1_700_000_000_000_000_000
FRAME_NS = 33_333_333
FRAMES = 5
NO_PERSON, ONE_VIEW = 2, 4
LAYOUT = "blazepose33"
SECOND_Y_M = -0.9  # where the second person walks (world y, metres)
STEPS = 8  # TTA steps of the test runs: enough to fit the noise-free keypoints, seconds per run


def scene_options(path: Path, out: Path, **overrides) -> ProcessOptions:
    """``process`` options for the scene: keypoints from the log, few steps, CPU, quiet."""
    base = dict(detector="log", steps=STEPS, batch_frames=2, rrd_images="thumb", device="cpu", quiet=True)
    base.update(overrides)
    return ProcessOptions(input=path, out_dir=out, **base)


def ring_cameras(n: int = 4, radius: float = 3.2) -> dict[str, CameraModel]:
    K = np.array([[FOCAL, 0, WIDTH / 2 - 0.5], [0, FOCAL, HEIGHT / 2 - 0.5], [0, 0, 1.0]])
    cams = {}
    for i in range(n):
        a = 0.4 + 2 * np.pi * i / n
        R, t = look_at(np.array([radius * np.cos(a), radius * np.sin(a), 1.3]), np.array([0.0, 0.0, 0.9]))
        name = f"cam{i + 1:02d}"
        cams[name] = CameraModel(
            name,
            WIDTH,
            HEIGHT,
            K,
            D=np.array([-0.02, 0.01, 0.0, 0.0, 0.0]),
            distortion_model="plumb_bob",
            R_world_to_cam=R,
            t_world_to_cam=t,
            frame_id=name,
        )
    return cams


def _rot(aa: np.ndarray) -> torch.Tensor:
    return axis_angle_to_rotmat(torch.as_tensor(aa, dtype=torch.float32))


def body_keypoints(
    body: BodyModel, frame: int, layouts: tuple[str, ...] = (LAYOUT, "coco17"), person: int = 0
) -> dict[str, np.ndarray]:
    """World keypoints (K, 3) of the scene's body ``person`` (0 or 1) at ``frame``, per layout."""
    rng = np.random.default_rng(100 + frame + 1000 * person)
    up = _rot(np.array([np.pi / 2, 0.0, 0.0]))  # body y-up → world z-up
    heading = 0.3 + 0.05 * frame if person == 0 else np.pi - 0.2 - 0.04 * frame
    go = _rot(np.array([0.0, 0.0, heading])) @ up
    bp = torch.stack([_rot(rng.normal(0, 0.08, 3)) for _ in range(body.num_body_joints)])
    shape = torch.zeros(body.shape_dim)
    with torch.no_grad():
        rest = body(go[None], bp[None], shape[None], torch.zeros(1, 3), layouts=layouts, vertex_ids=())
        kp0 = rest.keypoints[layouts[0]][0]
        # feet on the floor, root above (0.03 f, 0)
        start = [0.03 * frame, 0.0, 0.0] if person == 0 else [0.1 - 0.04 * frame, SECOND_Y_M, 0.0]
        transl = torch.tensor(start) - torch.tensor(
            [float(rest.joints[0, 0, 0]), float(rest.joints[0, 0, 1]), float(kp0[:, 2].min())]
        )
        out = body(go[None], bp[None], shape[None], transl[None], layouts=layouts, vertex_ids=())
    return {k: v[0].double().numpy() for k, v in out.keypoints.items()}


def project(camera: CameraModel, X: np.ndarray) -> np.ndarray:
    from mvhmr_logs.export.views import project_into

    return project_into(camera, X, "world")


def write_scene(
    path: Path,
    body: BodyModel,
    seed: int = 0,
    frames: int = FRAMES,
    moved: dict[str, np.ndarray] | None = None,
    people: int = 1,
) -> dict:
    """Write the recording; returns ground truth: cameras and per-frame world coco17 keypoints
    (``coco17``, the first person's; ``people_coco17[p]``, person p's).

    ``moved``: point name → a world offset (m) the "detector" adds to that point in every frame (a
    detector that defines the point differently from the body model)."""
    rng = np.random.default_rng(seed)
    cams = ring_cameras()
    truth = {"cameras": cams, "coco17": {}, "people_coco17": [{} for _ in range(people)]}
    with FoxgloveMcapWriter(path) as writer:
        writer.write_camera_extrinsics(list(cams.values()), T0_NS - 5_000_000)
        writer.write_metadata("dataset", {"name": "mvhmr-logs synthetic test scene"})
        for f in range(frames):
            everyone = [body_keypoints(body, f, person=p) for p in range(people)]
            for p, kps in enumerate(everyone):
                truth["people_coco17"][p][f] = kps["coco17"]
                for name, offset in (moved or {}).items():
                    kps[LAYOUT][get_layout(LAYOUT).index(name)] += offset
            truth["coco17"][f] = everyone[0]["coco17"]
            for i, (name, cam) in enumerate(cams.items()):
                t = T0_NS + f * FRAME_NS + int(rng.integers(-1_000_000, 1_000_000))
                image = rng.integers(60, 120, (HEIGHT, WIDTH, 3), dtype=np.uint8)
                writer.write_calibration(cam, t)
                writer.write_image(name, image, t)
                if f == NO_PERSON or (f == ONE_VIEW and i > 0):
                    continue
                annotated = []
                for kps in everyone:
                    uv = project(cam, kps[LAYOUT]) + rng.normal(0, 0.5, (len(kps[LAYOUT]), 2))
                    annotated.append(np.concatenate([uv, np.full((len(uv), 1), 0.95)], axis=1))
                order = annotated[::-1] if i % 2 else annotated
                writer.write_annotations(name, np.stack(order) if people > 1 else order[0], t, layout=LAYOUT)
    return truth


# What may differ between runs on different numbers of torch threads (summation order): floats, to 1e-5.
COLUMNS_EXACT = (
    "frame_index", "timestamp_ns", "person_id", "views", "body_model", "frame_of_reference", "tta_steps"
)


def assert_same_tracks_up_to_threads(a_dir: Path, b_dir: Path) -> None:
    """The two runs' ``tracks.parquet`` hold the same rows: ids, frames and labels exactly, every float
    within 1e-5 (m, rad: what a different torch thread count changes); ``traces.parquet`` as many rows."""
    import pyarrow.parquet as pq

    a, b = pq.read_table(a_dir / "tracks.parquet"), pq.read_table(b_dir / "tracks.parquet")
    assert a.schema.equals(b.schema, check_metadata=False)
    assert a.num_rows == b.num_rows > 0
    for name in a.schema.names:
        if name in COLUMNS_EXACT:
            assert a.column(name).to_pylist() == b.column(name).to_pylist(), name
        else:
            np.testing.assert_allclose(_flat(a.column(name)), _flat(b.column(name)), atol=1e-5, err_msg=name)
    ta, tb = pq.read_table(a_dir / "traces.parquet"), pq.read_table(b_dir / "traces.parquet")
    assert ta.num_rows == tb.num_rows > 0


def _flat(column) -> np.ndarray:
    import pyarrow.compute as pc

    while hasattr(column.type, "value_type"):
        column = pc.list_flatten(column)
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=float)
