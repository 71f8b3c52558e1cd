"""glTF 2.0 binary (``.glb``): every person's body mesh skinned to its skeleton, animated, one scene.

Per person: a node tree of the body model's skeleton (``skeleton.py``; rest translations from that
person's median fitted shape, rest rotations identity, so each inverse bind matrix is a translation),
the mesh of that shape in its rest pose with the model's own skin weights (at most
``max_influences`` per vertex: the largest, renormalised to sum 1; 4 is ``JOINTS_0``/``WEIGHTS_0``
alone, what every viewer reads, 8 adds ``JOINTS_1``/``WEIGHTS_1``), a colour per person, and one
animation (the root's translation and every joint's rotation, LINEAR, at the rows' times in
seconds from the run's first row; a gap in a track is a longer step between two keyframes).
Axes: glTF's Y up, metres (``tracks.to_y_up``). SMPL bodies lose their pose-corrective blend shapes
(no glTF skin carries them). Written with pygltflib.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvhmr_logs.interop.skeleton import Skeleton, posed, rotation_matrices
from mvhmr_logs.interop.tracks import PersonTrack

# one colour per person (RGB 0..1), the order Rerun's and Foxglove's exports use too
PERSON_COLOURS = (
    (0.90, 0.35, 0.25),
    (0.25, 0.55, 0.90),
    (0.30, 0.75, 0.35),
    (0.90, 0.70, 0.20),
    (0.65, 0.40, 0.85),
    (0.20, 0.75, 0.75),
    (0.85, 0.45, 0.65),
    (0.55, 0.55, 0.55),
)


def person_colour(k: int) -> tuple[float, float, float]:
    return PERSON_COLOURS[k % len(PERSON_COLOURS)]


def limit_influences(weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest skin weights per vertex, renormalised: joints ``[V, k]`` and weights ``[V, k]``
    (zero weights point at joint 0)."""
    idx = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, idx, 1)
    w = w / w.sum(1, keepdims=True)
    idx = np.where(w > 0, idx, 0)
    return idx.astype(np.uint16), w.astype(np.float32)


class _Blob:
    """The GLB's one binary buffer, built view by view (4-byte aligned)."""

    def __init__(self, gltf) -> None:
        self.gltf, self.data = gltf, bytearray()

    def add(
        self, array: np.ndarray, component: int, kind: str, target: int | None = None, minmax: bool = False
    ) -> int:
        import pygltflib as g

        raw = np.ascontiguousarray(array).tobytes()
        while len(self.data) % 4:
            self.data.append(0)
        view = g.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(raw), target=target)
        self.data += raw
        self.gltf.bufferViews.append(view)
        flat = np.asarray(array).reshape(len(array), -1)
        acc = g.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=len(array), type=kind
        )
        if minmax:
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def write_glb(
    path: Path,
    people: list[tuple[PersonTrack, Skeleton, tuple[str, ...]]],
    body,
    A: np.ndarray,
    t0_ns: int,
    max_influences: int = 4,
) -> Path:
    """Write every person (``(track, skeleton of its median shape, joint names)``) into one GLB scene;
    ``A`` the frame of reference → Y-up rotation, ``t0_ns`` the time of the animation's zero."""
    import pygltflib as g

    if max_influences not in (4, 8):
        raise ValueError("max_influences must be 4 or 8 (one or two glTF JOINTS/WEIGHTS sets)")
    gltf = g.GLTF2(asset=g.Asset(generator="mvhmr-logs export", version="2.0"))
    gltf.scenes, gltf.scene = [g.Scene(nodes=[])], 0
    blob = _Blob(gltf)
    for k, (track, skel, names) in enumerate(people):
        base = _add_skeleton(blob, track.person_id, skel, names)
        _add_mesh(blob, track.person_id, skel, max_influences, person_colour(k))
        gltf.scenes[0].nodes += [base, len(gltf.nodes) - 1]
        _add_animation(blob, track, body, A, t0_ns, base, len(names))
    gltf.buffers = [g.Buffer(byteLength=len(blob.data))]
    gltf.set_binary_blob(bytes(blob.data))
    gltf.save_binary(str(path))
    return path


def _add_skeleton(blob: _Blob, pid: int, skel: Skeleton, names: tuple[str, ...]) -> int:
    """Person ``pid``'s joint nodes (rest translations) and skin; returns its root node's index."""
    import pygltflib as g

    gltf = blob.gltf
    base = len(gltf.nodes)
    off = skel.offsets()
    for j, name in enumerate(names):
        gltf.nodes.append(
            g.Node(
                name=f"person{pid}_{name}",
                translation=off[j].tolist(),
                children=[base + c for c in skel.children(j)],
            )
        )
    ibm = np.tile(np.eye(4, dtype=np.float32), (len(names), 1, 1))
    ibm[:, :3, 3] = -skel.rest_joints
    ibm_acc = blob.add(ibm.transpose(0, 2, 1).reshape(-1, 16), g.FLOAT, "MAT4")  # column-major
    gltf.skins.append(
        g.Skin(
            name=f"person{pid}",
            joints=list(range(base, base + len(names))),
            skeleton=base,
            inverseBindMatrices=ibm_acc,
        )
    )
    return base


def _add_mesh(
    blob: _Blob, pid: int, skel: Skeleton, max_influences: int, colour: tuple[float, float, float]
) -> None:
    """Person ``pid``'s rest mesh, skinned to the last skin added, its material, and the node holding it."""
    import pygltflib as g

    gltf = blob.gltf
    f32, u16, u32 = g.FLOAT, g.UNSIGNED_SHORT, g.UNSIGNED_INT
    joints_idx, weights = limit_influences(skel.skin_weights, max_influences)
    attrs = g.Attributes(
        POSITION=blob.add(
            skel.rest_vertices.astype(np.float32), f32, "VEC3", g.ARRAY_BUFFER, minmax=True
        ),
        JOINTS_0=blob.add(joints_idx[:, :4], u16, "VEC4", g.ARRAY_BUFFER),
        WEIGHTS_0=blob.add(weights[:, :4], f32, "VEC4", g.ARRAY_BUFFER),
    )
    if max_influences == 8:
        attrs.JOINTS_1 = blob.add(joints_idx[:, 4:], u16, "VEC4", g.ARRAY_BUFFER)
        attrs.WEIGHTS_1 = blob.add(weights[:, 4:], f32, "VEC4", g.ARRAY_BUFFER)
    faces = blob.add(skel.faces.astype(np.uint32).reshape(-1), u32, "SCALAR", g.ELEMENT_ARRAY_BUFFER)
    r, gr, b = colour
    gltf.materials.append(
        g.Material(
            name=f"person{pid}",
            doubleSided=True,
            pbrMetallicRoughness=g.PbrMetallicRoughness(
                baseColorFactor=[r, gr, b, 1.0], metallicFactor=0.0, roughnessFactor=0.8
            ),
        )
    )
    gltf.meshes.append(
        g.Mesh(
            name=f"person{pid}",
            primitives=[g.Primitive(attributes=attrs, indices=faces, material=len(gltf.materials) - 1)],
        )
    )
    gltf.nodes.append(
        g.Node(name=f"person{pid}_body", mesh=len(gltf.meshes) - 1, skin=len(gltf.skins) - 1)
    )


def _add_animation(
    blob: _Blob, track: PersonTrack, body, A: np.ndarray, t0_ns: int, base: int, num_joints: int
) -> None:
    """The track's animation: the root's translation (its joint's position, Y up) and every joint's
    local rotation, LINEAR, at the rows' times in seconds from ``t0_ns``; joint nodes from ``base``."""
    import pygltflib as g

    f32 = g.FLOAT
    local = rotation_matrices(track.global_orient, track.body_pose)
    local[:, 0] = A @ local[:, 0]
    jpos, _ = posed(body, track.global_orient, track.body_pose, track.shape, track.transl, vertices=False)
    times = ((track.timestamp_ns - t0_ns) / 1e9).astype(np.float32)
    t_acc = blob.add(times, f32, "SCALAR", minmax=True)
    samplers = [
        g.AnimationSampler(
            input=t_acc,
            output=blob.add((jpos[:, 0] @ A.T).astype(np.float32), f32, "VEC3"),
            interpolation="LINEAR",
        )
    ]
    channels = [
        g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=base, path="translation"))
    ]
    quats = (
        Rotation.from_matrix(local.reshape(-1, 3, 3)).as_quat().reshape(track.num_frames, -1, 4)
    )  # xyzw
    for i in range(1, len(quats)):  # one hemisphere from key to key, so LINEAR takes the short way
        flip = (quats[i] * quats[i - 1]).sum(-1) < 0
        quats[i, flip] *= -1
    for j in range(num_joints):
        samplers.append(
            g.AnimationSampler(
                input=t_acc,
                output=blob.add(quats[:, j].astype(np.float32), f32, "VEC4"),
                interpolation="LINEAR",
            )
        )
        channels.append(
            g.AnimationChannel(
                sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=base + j, path="rotation")
            )
        )
    blob.gltf.animations.append(g.Animation(name=f"person{track.person_id}", samplers=samplers,
                                            channels=channels))
