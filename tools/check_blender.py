"""Blender (``bpy``, Blender as a Python module) imports our BVH and GLB; do its poses equal ours?

    python tools/check_blender.py RUN_DIR [--blender-python PY]

Exports ``RUN_DIR``'s first person to BVH and GLB (``--influences 8``, and the default 4), computes
the truth (the table's skeleton joints; the body model's posed mesh) on three frames, then runs
``PY`` (a Python with ``pip install bpy``; default: this one) on this same file with ``--inside``:
Blender's own BVH and glTF importers read the files headless, and the joint heads / skinned
vertices Blender evaluates are compared with the truth in Blender's axes (Z up: ``x, -z, y`` of
the files' Y up). The truth is the body model posed with the person's median shape (the one
skeleton and mesh the files hold), its root where the row's is; ``bvh_vs_table_joints_mm`` is
Blender's joints against the table's own, which a shape that changes over the rows moves apart.
Prints the figures, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

Y_UP_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def prepare(run_dir: Path, work: Path) -> dict:
    import torch

    from mvhmr_logs.interop import ExportOptions, export_run
    from mvhmr_logs.interop.skeleton import load_body
    from mvhmr_logs.interop.tracks import fill_gaps, load_run, to_y_up, up_axis

    run = load_run(run_dir)
    person = run.people[0].person_id
    options = ExportOptions(person=person)
    bvh = export_run(run_dir, "bvh", work / "run.bvh", options).files[0]
    bvh_frame = export_run(
        run_dir, "bvh", work / "run_frame.bvh", ExportOptions(person=person, bone_lengths="per-frame")
    ).files[0]
    glb8 = export_run(run_dir, "glb", work / "run8.glb", ExportOptions(person=person, influences=8)).files[0]
    glb4 = export_run(run_dir, "glb", work / "run4.glb", options).files[0]
    track = run.people[0]
    filled, _ = fill_gaps(track)
    M = Y_UP_TO_BLENDER @ to_y_up(up_axis(run))
    rows = sorted({0, track.num_frames // 2, track.num_frames - 1})
    body = load_body(run.config, run.body_model, track.shape.shape[1])
    names = ["root", *body.body_pose_joint_names]
    t0 = int(track.timestamp_ns[0])
    median = np.median(track.shape, axis=0, keepdims=True)
    truth = []
    for i in rows:
        # the files hold one skeleton and mesh, of the person's median shape: pose that shape
        with torch.no_grad():
            out = body(
                *(
                    torch.tensor(a, dtype=torch.float32)
                    for a in (
                        track.global_orient[i : i + 1],
                        track.body_pose[i : i + 1],
                        median,
                        track.transl[i : i + 1],
                    )
                ),
                rotation="axis_angle",
            )
        joints = out.joints[0].double().numpy()
        # the root joint where the row's own shape puts it (as the files' root channel does)
        joints += track.joints3d[i, 17] - joints[0]
        truth.append(
            {
                "bvh_frame": int(np.searchsorted(filled.timestamp_ns, track.timestamp_ns[i])),
                "time_s": (int(track.timestamp_ns[i]) - t0) / 1e9,
                "joints": (joints @ M.T).tolist(),
                "table_joints": (track.joints3d[i, 17:] @ M.T).tolist(),
                "vertices": (
                    (
                        out.vertices[0].double().numpy()
                        + track.joints3d[i, 17]
                        - out.joints[0, 0].double().numpy()
                    )
                    @ M.T
                ).tolist(),
            }
        )
    return {
        "bvh": str(bvh),
        "bvh_frame": str(bvh_frame),
        "glb8": str(glb8),
        "glb4": str(glb4),
        "names": names,
        "truth": truth,
        "bvh_frames": filled.num_frames,
    }


def inside(job: dict) -> dict:
    """Run in Blender's Python: import, evaluate, compare."""
    import bpy

    out: dict = {"blender": bpy.app.version_string}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=job["bvh"], update_scene_fps=True, update_scene_duration=True)
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    out["bvh_bones"] = len(arm.data.bones)
    out["bvh_frame_range"] = [round(f) for f in arm.animation_data.action.frame_range]
    errs, table = [], []
    for t in job["truth"]:
        scene.frame_set(scene.frame_start + t["bvh_frame"])
        heads = np.array([list(arm.matrix_world @ arm.pose.bones[n].head) for n in job["names"]])
        errs.append(float(np.linalg.norm(heads - np.array(t["joints"]), axis=-1).max()))
        table.append(float(np.linalg.norm(heads - np.array(t["table_joints"]), axis=-1).max()))
    out["bvh_joint_err_mm"] = [round(e * 1000, 3) for e in errs]
    out["bvh_vs_table_joints_mm"] = [round(e * 1000, 2) for e in table]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=job["bvh_frame"], update_scene_fps=True, update_scene_duration=True)
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    table = []
    for t in job["truth"]:
        scene.frame_set(scene.frame_start + t["bvh_frame"])
        heads = np.array([list(arm.matrix_world @ arm.pose.bones[n].head) for n in job["names"]])
        table.append(float(np.linalg.norm(heads - np.array(t["table_joints"]), axis=-1).max()))
    out["bvh_per_frame_lengths_vs_table_joints_mm"] = [round(e * 1000, 3) for e in table]
    for key in ("glb8", "glb4"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        scene.render.fps = 60
        bpy.ops.import_scene.gltf(filepath=job[key])
        mesh = next(o for o in scene.objects if o.type == "MESH")
        armature = next(o for o in scene.objects if o.type == "ARMATURE")
        out[f"{key}_bones"] = len(armature.data.bones)
        errs, medians = [], []
        for t in job["truth"]:
            frame = t["time_s"] * scene.render.fps
            scene.frame_set(
                int(np.floor(frame)), subframe=float(frame - np.floor(frame))
            )  # keys sit at t * fps
            deps = bpy.context.evaluated_depsgraph_get()
            ev = mesh.evaluated_get(deps)
            verts = np.array([list(ev.matrix_world @ v.co) for v in ev.data.vertices])
            truth = np.array(t["vertices"])
            if len(verts) != len(truth):
                from scipy.spatial import cKDTree

                d = cKDTree(verts).query(truth)[0]
            else:
                d = np.linalg.norm(verts - truth, axis=-1)
            errs.append(float(d.max()))
            medians.append(float(np.median(d)))
        out[f"{key}_vertices"] = len(mesh.data.vertices)
        out[f"{key}_vertex_err_mm_max"] = [round(e * 1000, 3) for e in errs]
        out[f"{key}_vertex_err_mm_median"] = [round(e * 1000, 4) for e in medians]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, nargs="?")
    ap.add_argument("--blender-python", default=sys.executable)
    ap.add_argument("--inside", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inside is not None:
        result = inside(json.loads(args.inside.read_text()))
        print("RESULT " + json.dumps(result))
        return
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        job = prepare(args.run_dir, work)
        (work / "job.json").write_text(json.dumps(job))
        proc = subprocess.run(
            [args.blender_python, __file__, "--inside", str(work / "job.json")],
            capture_output=True,
            text=True,
        )
        line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
        if line is None:
            sys.exit(f"Blender's Python failed (rc {proc.returncode}): {proc.stderr.strip()[-2000:]}")
        result = json.loads(line[len("RESULT ") :])
        result["bvh_frames"] = job["bvh_frames"]
        result["joints"] = len(job["names"])
        for k, v in result.items():
            print(f"{k}: {v}")
        print(json.dumps(result))


if __name__ == "__main__":
    main()
