"""The exporters (``mvhmr-logs export``), each file read back with another reader than ours."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from interop_tracks import T0_NS, write_tracks
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from mvhmr_logs.cli import app
from mvhmr_logs.errors import MvhmrError
from mvhmr_logs.eval.trc import pose2sim_to_world, read_trc
from mvhmr_logs.interop import ExportOptions, export_formats, export_run
from mvhmr_logs.interop.tracks import to_y_up, to_z_up

COCO = 17  # joints3d: the coco17 keypoints, then the skeleton joints (root first)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, anny_body) -> Path:
    """Two people; person 0 misses frames 4-6 (a gap), person 1 starts at frame 4."""
    folder = tmp_path_factory.mktemp("run")
    write_tracks(folder, anny_body, frames=12, people=2, gap=(4, 7))
    return folder


def _world_joints(run_dir: Path, person: int) -> tuple[np.ndarray, np.ndarray]:
    t = pq.read_table(run_dir / "tracks.parquet").to_pydict()
    rows = [i for i, p in enumerate(t["person_id"]) if p == person]
    return np.asarray([t["frame_index"][i] for i in rows]), np.asarray([t["joints3d"][i] for i in rows])


def test_axes_are_rotations_and_z_up_is_pose2sims() -> None:
    for up in ("+x", "-x", "+y", "-y", "+z", "-z"):
        for A in (to_y_up(up), to_z_up(up)):
            assert np.allclose(A @ A.T, np.eye(3)) and np.isclose(np.linalg.det(A), 1.0)
        k = "xyz".index(up[1])
        assert np.allclose(to_y_up(up)[1], (1 if up[0] == "+" else -1) * np.eye(3)[k])
    p = np.array([1.0, 2.0, 3.0])
    assert np.allclose(pose2sim_to_world(to_y_up("+z") @ p), p)  # the .trc reads as Pose2Sim's does


def test_trc_markers_read_back(run_dir: Path) -> None:
    (result,) = export_formats(run_dir, ["trc"])
    assert [f.name for f in result.files] == ["tracks_person0.trc", "tracks_person1.trc"]
    assert any("3 interpolated" in n for n in result.notes) and any("+z" in n for n in result.notes)
    trc = read_trc(result.files[0])
    assert trc.rate_hz == pytest.approx(60.0, rel=1e-4)
    assert len(trc.names) == 17 + 26 and trc.names[:2] == ("nose", "left_eye")
    assert len(trc.times_s) == 12 and np.allclose(np.diff(trc.times_s), 1 / 60, atol=1e-5)  # the gap filled
    frames, joints = _world_joints(run_dir, 0)
    kept = np.searchsorted(np.arange(12), frames)
    assert np.abs(pose2sim_to_world(trc.positions_m[kept]) - joints).max() < 2e-6
    filled = pose2sim_to_world(trc.positions_m[5])  # midway through the gap: between its ends
    assert np.abs(filled - (joints[3] + joints[4]) / 2).max() < 0.05


def test_c3d_markers_read_back(run_dir: Path) -> None:
    import ezc3d

    (result,) = export_formats(run_dir, ["c3d"], options=ExportOptions(person=1))
    assert [f.name for f in result.files] == ["tracks.c3d"]
    c3d = ezc3d.c3d(str(result.files[0]))
    assert c3d["parameters"]["POINT"]["RATE"]["value"][0] == pytest.approx(60.0, rel=1e-4)
    assert c3d["parameters"]["POINT"]["UNITS"]["value"] == ["m"]
    assert c3d["parameters"]["POINT"]["LABELS"]["value"][COCO] == "root"
    pts = c3d["data"]["points"][:3].transpose(2, 1, 0)  # [frames, markers, 3]
    _, joints = _world_joints(run_dir, 1)
    assert pts.shape == joints.shape
    assert np.abs(pts - joints @ to_y_up("+z").T).max() < 1e-5


def _parse_bvh(text: str):
    """An independent BVH reader: joints (name, parent, offset, channels) and the motion table."""
    tokens = text.split()
    joints, stack, i = [], [], 0
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            joints.append({"name": tokens[i + 1], "parent": stack[-1] if stack else -1, "channels": []})
            i += 2
        elif tok == "End":
            depth = 0
            while True:  # skip "Site { OFFSET x y z }"
                i += 1
                depth += tokens[i] == "{"
                if tokens[i] == "}":
                    break
            i += 1
        elif tok == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            joints[-1]["offset"] = np.array([float(v) for v in tokens[i + 1 : i + 4]])
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            joints[-1]["channels"] = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            i += 1
    frames = int(tokens[i + 2])
    frame_time = float(tokens[i + 5])
    values = np.array([float(v) for v in tokens[i + 6 :]]).reshape(frames, -1)
    return joints, frame_time, values


def _bvh_positions(joints, values: np.ndarray) -> np.ndarray:
    """World joint positions [frames, joints, 3] by forward kinematics over the channels."""
    out = np.zeros((values.shape[0], len(joints), 3))
    for f, row in enumerate(values):
        col, world = 0, []
        for j, jt in enumerate(joints):
            R, pos = np.eye(3), jt["offset"].copy()
            if any(ch.endswith("position") for ch in jt["channels"]):
                pos = np.zeros(3)  # position channels are the joint's translation (Blender's reading)
            for ch in jt["channels"]:
                v = row[col]
                col += 1
                if ch.endswith("position"):
                    pos = pos + v * np.eye(3)["XYZ".index(ch[0])]
                else:
                    R = R @ Rotation.from_euler(ch[0].lower(), v, degrees=True).as_matrix()
            if jt["parent"] < 0:
                world.append((R, pos))
            else:
                Rp, pp = world[jt["parent"]]
                world.append((Rp @ R, pp + Rp @ pos))
            out[f, j] = world[-1][1]
    return out


def test_bvh_forward_kinematics_gives_the_joints(run_dir: Path, anny_body) -> None:
    (result,) = export_formats(run_dir, ["bvh"])
    joints, frame_time, values = _parse_bvh(result.files[0].read_text())
    assert frame_time == pytest.approx(1 / 60, rel=1e-4)
    assert len(joints) == 1 + anny_body.num_body_joints and values.shape[0] == 12  # 9 rows + 3 filled
    assert joints[0]["name"] == "root" and joints[1]["name"] == "spine05"
    frames, world = _world_joints(run_dir, 0)
    A = to_y_up("+z")
    skeleton = world[:, COCO:] @ A.T  # the table's skeleton joints in the file's Y-up axes
    # the file's joints are in depth-first order; the table's in the model's: match them by name
    names = ["root", *anny_body.body_pose_joint_names]
    order = [names.index(jt["name"]) for jt in joints]
    fk = _bvh_positions(joints, values)
    for row in (0, 3, 8):  # three frames of the table (before and after the gap)
        err = np.linalg.norm(fk[frames[row], :] - skeleton[row, order], axis=-1)
        assert err.max() < 1e-3, (row, err.max())


def test_bvh_per_frame_bone_lengths_follow_a_changing_shape(tmp_path: Path, anny_body) -> None:
    run = tmp_path / "run"
    write_tracks(run, anny_body, frames=6, shape_noise=0.15)
    _, world = _world_joints(run, 0)
    skeleton = world[:, COCO:] @ to_y_up("+z").T
    names = ["root", *anny_body.body_pose_joint_names]
    errors = {}
    for lengths in ("median", "per-frame"):
        path = export_run(run, "bvh", tmp_path / f"{lengths}.bvh", ExportOptions(bone_lengths=lengths)).files[
            0
        ]
        joints, _, values = _parse_bvh(path.read_text())
        order = [names.index(jt["name"]) for jt in joints]
        errors[lengths] = np.linalg.norm(_bvh_positions(joints, values) - skeleton[:, order], axis=-1).max()
    assert errors["per-frame"] < 1e-3 < errors["median"]


def _glb_posed(path: Path, animation: int, key: int, skin: int) -> np.ndarray:
    """Our own skinning of one skin's mesh at one keyframe, from the file's data alone."""
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def arr(i: int, dtype, width: int) -> np.ndarray:
        acc = g.accessors[i]
        view = g.bufferViews[acc.bufferView]
        data = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=view.byteOffset)
        return data.reshape(acc.count, width)

    sk = g.skins[skin]
    anim = g.animations[animation]
    trs = {n: [np.array(g.nodes[n].translation or [0, 0, 0], float), np.eye(3)] for n in sk.joints}
    for ch in anim.channels:
        s = anim.samplers[ch.sampler]
        out = arr(s.output, np.float32, 3 if ch.target.path == "translation" else 4)[key].astype(float)
        if ch.target.path == "translation":
            trs[ch.target.node][0] = out
        else:
            trs[ch.target.node][1] = Rotation.from_quat(out).as_matrix()
    world: dict[int, np.ndarray] = {}

    def resolve(n: int, parent: np.ndarray) -> None:
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = trs[n][1], trs[n][0]
        world[n] = parent @ M
        for c in g.nodes[n].children or []:
            resolve(c, world[n])

    resolve(sk.joints[0], np.eye(4))
    ibm = arr(sk.inverseBindMatrices, np.float32, 16).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world[n] @ ibm[k] for k, n in enumerate(sk.joints)])
    mesh = next(m for node in g.nodes if node.skin == skin for m in [g.meshes[node.mesh]])
    at = mesh.primitives[0].attributes
    pos = arr(at.POSITION, np.float32, 3).astype(float)
    homog = np.c_[pos, np.ones(len(pos))]
    out = np.zeros((len(pos), 3))
    for jn, wn in (
        (at.JOINTS_0, at.WEIGHTS_0),
        (getattr(at, "JOINTS_1", None), getattr(at, "WEIGHTS_1", None)),
    ):
        if jn is None:
            continue
        J, W = arr(jn, np.uint16, 4), arr(wn, np.float32, 4).astype(float)
        for c in range(4):
            out += W[:, c : c + 1] * np.einsum("vab,vb->va", mats[J[:, c]], homog)[:, :3]
    return out


def _model_vertices(anny_body, run_dir: Path, person: int, row: int) -> np.ndarray:
    t = pq.read_table(run_dir / "tracks.parquet").to_pydict()
    rows = [i for i, p in enumerate(t["person_id"]) if p == person]
    i = rows[row]
    f32 = {
        k: torch.tensor([t[k][i]], dtype=torch.float32)
        for k in ("global_orient", "body_pose", "shape", "transl")
    }
    out = anny_body(
        f32["global_orient"],
        f32["body_pose"].view(1, -1, 3),
        f32["shape"],
        f32["transl"],
        rotation="axis_angle",
    )
    return out.vertices[0].double().numpy() @ to_y_up("+z").T


def test_glb_skinned_mesh_poses_like_the_body_model(run_dir: Path, anny_body, tmp_path: Path) -> None:
    import pygltflib

    exact = export_run(run_dir, "glb", tmp_path / "eight.glb", ExportOptions(influences=8)).files[0]
    four = export_run(run_dir, "glb", tmp_path / "four.glb").files[0]
    g = pygltflib.GLTF2().load(str(four))
    assert len(g.animations) == 2 and len(g.skins) == 2 and len(g.scenes) == 1
    assert len(g.skins[0].joints) == 1 + anny_body.num_body_joints
    colours = {tuple(m.pbrMetallicRoughness.baseColorFactor) for m in g.materials}
    assert len(colours) == 2
    for person, key in ((0, 0), (0, 7), (1, 5)):
        truth = _model_vertices(anny_body, run_dir, person, key)
        err8 = np.linalg.norm(_glb_posed(exact, person, key, person) - truth, axis=-1)
        assert err8.max() < 1e-3, err8.max()
        err4 = np.linalg.norm(_glb_posed(four, person, key, person) - truth, axis=-1)
        # the 4 largest influences alone move a few percent of the vertices by millimetres
        assert np.median(err4) < 1e-4 and (err4 < 1e-3).mean() > 0.9 and err4.max() < 0.03


def test_amass_npz_with_smplx_gives_our_joints(tmp_path: Path) -> None:
    import smplx

    from mvhmr_logs.body import load_body_model
    from mvhmr_logs.eval.fake_smpl import write_fake_smpl

    model = write_fake_smpl(tmp_path / "smpl" / "SMPL_NEUTRAL.pkl")
    body = load_body_model("smpl", smpl_model_path=model)
    run = tmp_path / "run"
    write_tracks(run, body, frames=8, config={"body_model": "smpl", "smpl_model": str(model)})
    (result,) = export_formats(run, ["amass"])
    npz = np.load(result.files[0])
    assert npz["poses"].shape == (8, 72) and npz["trans"].shape == (8, 3) and npz["betas"].shape == (10,)
    assert str(npz["gender"]) == "neutral" and float(npz["mocap_framerate"]) == pytest.approx(60.0, rel=1e-4)
    layer = smplx.SMPL(model_path=str(model))
    f64 = {k: torch.as_tensor(npz[k], dtype=torch.float32) for k in ("poses", "trans", "betas")}
    out = layer(
        betas=f64["betas"].expand(8, -1),
        global_orient=f64["poses"][:, :3],
        body_pose=f64["poses"][:, 3:],
        transl=f64["trans"],
    )
    _, world = _world_joints(run, 0)
    ours = world[:, COCO:] @ to_z_up("+z").T
    assert np.abs(out.joints[:, :24].detach().numpy() - ours).max() < 1e-3
    # the SMPL skeleton in the other rigs: BVH joints by forward kinematics, a GLB with 24 joints
    bvh, glb = export_formats(run, ["bvh", "glb"])
    joints, _, values = _parse_bvh(bvh.files[0].read_text())
    assert len(joints) == 24
    names = ["root", *body.body_pose_joint_names]
    order = [names.index(jt["name"]) for jt in joints]
    skeleton = world[:, COCO:] @ to_y_up("+z").T
    assert np.abs(_bvh_positions(joints, values) - skeleton[:, order]).max() < 1e-3
    import pygltflib

    assert len(pygltflib.GLTF2().load(str(glb.files[0])).skins[0].joints) == 24


def test_amass_npz_of_an_anny_run(run_dir: Path) -> None:
    (result,) = export_formats(run_dir, ["amass"], options=ExportOptions(person=1))
    npz = np.load(result.files[0])
    assert str(npz["body_model"]) == "anny" and npz["poses"].shape == (8, 3 + 25 * 3)
    assert npz["betas"].shape == (6,) and tuple(npz["shape_names"][:2]) == ("gender", "age")
    _, world = _world_joints(run_dir, 1)
    assert np.abs(npz["trans"] - world[:, COCO]).max() < 1e-5  # Anny's root joint is its transl


def _scene_messages(path: Path):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if channel.topic == "/mvhmr/bodies":
                assert schema.name == "foxglove.SceneUpdate"
                update = SceneUpdate()
                update.ParseFromString(message.data)
                out.append((message.log_time, update))
    return out


def test_mcap_scene_reads_back(run_dir: Path, anny_body) -> None:
    (result,) = export_formats(run_dir, ["mcap"])
    updates = _scene_messages(result.files[0])
    assert len(updates) == 12 and updates[0][0] == T0_NS  # one per frame set, at the rows' stamps
    counts = [len(u.entities) for _, u in updates]
    assert counts == [1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2]  # person 0's gap (4-6), person 1 from frame 4
    assert [len(u.deletions) for _, u in updates][4:7] == [1, 1, 1]
    entity = next(e for e in updates[8][1].entities if e.id == "person0")
    verts = np.array([[p.x, p.y, p.z] for p in entity.triangles[0].points])
    truth = _model_vertices(anny_body, run_dir, 0, 5) @ to_y_up("+z")  # world axes: no change of axes
    assert np.abs(verts - truth).max() < 1e-5
    assert len(entity.triangles[0].indices) == anny_body.faces.numel()
    assert len(entity.lines[0].points) == 2 * anny_body.num_body_joints
    colours = {(e.triangles[0].color.r, e.triangles[0].color.b) for e in updates[8][1].entities}
    assert len(colours) == 2


def test_mcap_with_input_is_still_the_recording(tmp_path: Path, anny_body) -> None:
    from pipeline_scene import write_scene

    from mvhmr_logs.ingest import open_recording

    recording = tmp_path / "scene.mcap"
    write_scene(recording, anny_body, frames=3)
    run = tmp_path / "run"
    write_tracks(run, anny_body, frames=3)
    table = pq.read_table(run / "tracks.parquet")
    meta = dict(table.schema.metadata)
    meta[b"source"] = json.dumps({"path": str(recording)}).encode()
    pq.write_table(table.replace_schema_metadata(meta), run / "tracks.parquet")
    out = export_run(run, "mcap", tmp_path / "with.mcap", ExportOptions(with_input=True)).files[0]
    before, after = open_recording(recording).summary(), open_recording(out).summary()
    for key in ("cameras", "sync", "tf_frames", "metadata", "duration_s"):
        assert after[key] == before[key], key
    from mcap.reader import make_reader

    def raw(path: Path) -> dict:
        with open(path, "rb") as fh:
            return {(c.topic, m.log_time): m.data for _, c, m in make_reader(fh).iter_messages()}

    original, copied = raw(recording), raw(out)
    assert all(copied[k] == v for k, v in original.items())  # every message's bytes unchanged
    assert any(t == "/mvhmr/camera_tf" for t, _ in copied)


def test_cli_export_and_one_line_errors(run_dir: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    done = runner.invoke(
        app, ["export", str(run_dir), "--to", "bvh", "--person", "1", "-o", str(tmp_path / "a.bvh")]
    )
    assert done.exit_code == 0, done.output
    assert (tmp_path / "a.bvh").read_text().startswith("HIERARCHY")
    empty = tmp_path / "empty"
    empty.mkdir()
    from mvhmr_logs.export.schema import tracks_schema

    pq.write_table(tracks_schema().empty_table(), empty / "tracks.parquet")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    pq.write_table(pa.table({"a": [1, 2]}), foreign / "tracks.parquet")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "tracks.parquet").write_bytes(b"not parquet at all")
    for folder, says in (
        (empty, "no rows"),
        (foreign, "not a tracks.parquet"),
        (broken, "not a readable Parquet"),
        (tmp_path / "missing", "no such tracks file"),
    ):
        res = runner.invoke(app, ["export", str(folder), "--to", "trc"])
        assert isinstance(res.exception, MvhmrError) and says in str(res.exception), (folder, res.output)
        assert "\n" not in str(res.exception)
    for args, says in ((["--to", "fbx"], "choose one of"), (["--to", "trc", "--person", "7"], "no person 7")):
        res = runner.invoke(app, ["export", str(run_dir), *args])
        assert isinstance(res.exception, MvhmrError) and says in str(res.exception), res.output
    # the console entry point: one line on stderr, exit status 2
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "from mvhmr_logs.cli import main; main()",
            "export",
            str(foreign),
            "--to",
            "glb",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "foreign" in proc.stderr


def test_smoothed_exports_the_smoothed_tracks(tmp_path: Path, anny_body) -> None:
    from mvhmr_logs.errors import InputError
    from mvhmr_logs.export.smoothing import smooth_tracks_file

    run = tmp_path / "run"
    write_tracks(run, anny_body, frames=40)
    with pytest.raises(InputError, match="mvhmr-logs smooth"):
        export_run(run, "trc", options=ExportOptions(smoothed=True))
    smoothed, _ = smooth_tracks_file(run / "tracks.parquet", cutoff_hz=3.0)
    (result,) = export_formats(run, ["trc"], tmp_path / "out", ExportOptions(smoothed=True))
    assert result.files[0].name == "tracks.smoothed.trc"
    joints = np.asarray(pq.read_table(smoothed).column("joints3d").to_pylist())
    assert np.abs(pose2sim_to_world(read_trc(result.files[0]).positions_m) - joints).max() < 2e-6


def test_opensim_scales_and_runs_ik(tmp_path: Path, anny_body) -> None:
    pytest.importorskip("opensim", reason="OpenSim is the optional extra [opensim]")
    from mvhmr_logs.interop.opensim import setup_folder

    try:
        setup_folder()
    except Exception as error:  # noqa: BLE001 - the reason goes to the skip
        pytest.skip(str(error))
    run = tmp_path / "run"
    write_tracks(run, anny_body, frames=10)
    (result,) = export_formats(run, ["opensim"])
    names = {f.name for f in result.files}
    assert {"markers.trc", "scaled.osim", "ik.mot", "ik_marker_errors.sto"} <= names
    from mvhmr_logs.interop.opensim import read_storage

    cols, rows = read_storage(run / "opensim" / "ik.mot")
    assert rows.shape[0] == 10 and "knee_angle_r" in cols
    rms = float(re.search(r"RMS error ([\d.]+) mm mean", " ".join(result.notes)).group(1))
    assert rms < 40.0  # the body model's joints are not the model's markers, but they are close


@pytest.mark.slow
def test_an_interrupted_and_a_resumed_run_export(tmp_path: Path, anny_body) -> None:
    """A real ``process`` run (the small synthetic scene, keypoints from the log) killed after one chunk,
    then resumed: both states of its folder export, the interrupted one with the rows it has."""
    from pipeline_scene import scene_options, write_scene

    from mvhmr_logs.pipeline import SimulatedCrash, process

    recording = tmp_path / "scene.mcap"
    write_scene(recording, anny_body)
    out = tmp_path / "run"
    quick = {"rrd_images": "none", "tta": {"landmark_calibration": False}}  # five frame sets teach nothing
    with pytest.raises(SimulatedCrash):
        process(scene_options(recording, out, fail_after_chunks=1, **quick))
    (partial,) = export_formats(out, ["bvh"], tmp_path / "partial")
    assert "Frames: 2" in partial.files[0].read_text()
    process(scene_options(recording, out, **quick))
    results = export_formats(out, ["trc", "bvh", "amass", "glb", "mcap"], tmp_path / "full")
    frames = pq.read_table(out / "tracks.parquet").num_rows
    assert len(read_trc(results[0].files[0]).times_s) >= frames
    assert len(_scene_messages(results[4].files[0])) == frames
    assert any("/mvhmr/camera_tf 1" in n for n in results[4].notes)  # the scene's cameras, from its recording
