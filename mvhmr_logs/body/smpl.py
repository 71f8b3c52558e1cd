"""SMPL (neutral, 10 betas) through ``smplx`` from a model file the user supplies.

The licensed model is never shipped: pass ``smpl_model_path`` (the CLI's
``--smpl-model``), a ``.pkl`` (the official ``basicModel_neutral_lbs_10_207_0_v1.0.0.pkl``
or smplx's ``SMPL_NEUTRAL.pkl``) or ``.npz`` file, or a folder holding one.
Official pickles hold chumpy arrays; they are read without chumpy (its
classes are unpickled into a stand-in and their array taken), so numpy 2
works. A model file is untrusted: it is unpickled through the project's
allow-list (``safe_pickle``: numpy arrays, plain values, chumpy and scipy
sparse stand-ins), and any other global it names is refused by name.
The arrays go to ``smplx.SMPLLayer`` (``data_struct=``), whose buffers
and ``smplx.lbs`` functions do the maths; the forward restricts the shape and
pose blend shapes and the skinning to the vertices a call needs.

Frame and conventions are smplx's: canonical frame y up, x = the body's left,
z forward; ``global_orient`` rotates about the pelvis joint, then ``transl``
is added. ``joints`` are the 24 LBS joints (pelvis first).

Keypoint layouts: ``coco17``, ``coco17+feet``, ``blazepose33`` (approximate where SMPL has no
vertex id for the landmark: eye corners = the eye vertex, hand points = halfway from the wrist
joint to the fingertip vertex, mouth corners = 3/4 nose vertex + 1/4 neck joint, foot index = big
toe), ``openpose25+19`` (HMR2.0's
44: smplx's 45 joints reordered by ``smpl_to_openpose`` then the 19 rows of
``SMPL_to_J19.pkl`` when that file sits next to the model or is given; without
it the 19 are approximated by the nearest SMPL joints/vertices, see
:data:`J19_FALLBACK`), and ``anatomical35`` (vertex ids from the MoSh++ SMPL
marker set where it has the marker; the paper's own SynthPose table is defined
on SMPL-X and is not available here; ``T6``, ``L2``, ``T11`` interpolate between
spine markers). reference/backbones.md §6 gives the joint and vertex facts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel, BodyOutput, BodySpec
from mvhmr_logs.body.keypoints import LAYOUTS, KeypointRegressor, get_layout
from mvhmr_logs.errors import ModelFileError
from mvhmr_logs.geometry.rotations import to_rotmat
from mvhmr_logs.geometry.sampling import farthest_point_sampling
from mvhmr_logs.safe_pickle import load_pickle, plain_globals

SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)
NUM_VERTICES = 6890
GET_SMPL = ("get SMPL_NEUTRAL.pkl (or basicModel_neutral_lbs_10_207_0_v1.0.0.pkl / .npz) from "
            "https://smpl.is.tue.mpg.de (free registration) and pass its path with --smpl-model")
_REQUIRED = {
    "v_template": (NUM_VERTICES, 3),
    "shapedirs": (NUM_VERTICES, 3, None),
    "posedirs": (NUM_VERTICES, 3, 207),
    "J_regressor": (24, NUM_VERTICES),
    "weights": (NUM_VERTICES, 24),
    "kintree_table": (2, 24),
    "f": (None, 3),
}
# smplx's VertexJointSelector ids (smplh dict), reference/backbones.md §6
SMPL_VERTEX_IDS = {
    "nose": 332, "reye": 6260, "leye": 2800, "rear": 4071, "lear": 583,
    "LBigToe": 3216, "LSmallToe": 3226, "LHeel": 3387, "RBigToe": 6617, "RSmallToe": 6624, "RHeel": 6787,
}
# MoSh++ SMPL marker vertices (the canonical marker layout shared by AMASS/SOMA tools)
MOSH_SMPL_MARKERS = {
    "C7": 3470, "CLAV": 3171, "STRN": 3506, "T10": 3016, "MBWT": 3022, "LFWT": 857, "RFWT": 4343,
    "LBWT": 3122, "RBWT": 6544, "LSHO": 1861, "RSHO": 5322, "LELB": 1666, "LELBIN": 1725, "RELB": 5135,
    "RELBIN": 5194, "LIWR": 2112, "LOWR": 2108, "RIWR": 5573, "ROWR": 5568, "LKNE": 1053, "LKNI": 1058,
    "RKNE": 4538, "RKNI": 4544, "LANK": 3327, "RANK": 6728, "LHEEI": 3432, "RHEEI": 6832, "LHEE": 3387,
    "RHEE": 6786, "LMT5": 3346, "RMT5": 6747, "LTOE": 3233, "RTOE": 6633, "ARIEL": 411,
}
# SynthPose marker -> MoSh++ marker(s) (equal weights when several)
ANATOMICAL_FROM_MOSH = {
    "sternum": ("STRN",), "rshoulder": ("RSHO",), "lshoulder": ("LSHO",),
    "r_lelbow": ("RELB",), "l_lelbow": ("LELB",), "r_melbow": ("RELBIN",), "l_melbow": ("LELBIN",),
    "r_lwrist": ("RIWR",), "l_lwrist": ("LIWR",), "r_mwrist": ("ROWR",), "l_mwrist": ("LOWR",),
    "r_ASIS": ("RFWT",), "l_ASIS": ("LFWT",), "r_PSIS": ("RBWT",), "l_PSIS": ("LBWT",),
    "r_knee": ("RKNE",), "l_knee": ("LKNE",), "r_mknee": ("RKNI",), "l_mknee": ("LKNI",),
    "r_ankle": ("RANK",), "l_ankle": ("LANK",), "r_mankle": ("RHEEI",), "l_mankle": ("LHEEI",),
    "r_5meta": ("RMT5",), "l_5meta": ("LMT5",), "r_toe": ("RTOE",), "l_toe": ("LTOE",),
    "l_calc": ("LHEE",), "r_calc": ("RHEE",), "C7": ("C7",), "T6": ("C7", "T10"),
    "T11": ("T10", "T10", "T10", "MBWT"), "L2": ("T10", "MBWT"),
}
ANATOMICAL_FROM_VERTEX = {"r_big_toe": SMPL_VERTEX_IDS["RBigToe"], "l_big_toe": SMPL_VERTEX_IDS["LBigToe"]}
# smplx fingertip vertex ids (smplh dict), reference/backbones.md §6
SMPL_FINGERTIPS = {"l": {"thumb": 2746, "index": 2319, "pinky": 2673},
                   "r": {"thumb": 6191, "index": 5782, "pinky": 6133}}
SMPL_TO_OPENPOSE = (24, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7,
                    25, 26, 27, 28, 29, 30, 31, 32, 33, 34)
_EXTRA_JOINT_VERTICES = ("nose", "reye", "leye", "rear", "lear", "LBigToe", "LSmallToe", "LHeel",
                         "RBigToe", "RSmallToe", "RHeel")
# Nearest equivalents of SMPL_to_J19's 19 rows when the file is absent: ("j", joint), ("v", vertex), or
# ("jaw",): halfway between the nose vertex and the neck joint (SMPL has no chin joint)
J19_FALLBACK = (
    ("j", 8), ("j", 5), ("j", 2), ("j", 1), ("j", 4), ("j", 7), ("j", 21), ("j", 19), ("j", 17), ("j", 16),
    ("j", 18), ("j", 20), ("j", 12), ("v", MOSH_SMPL_MARKERS["ARIEL"]), ("j", 0), ("j", 12), ("j", 6),
    ("jaw",), ("j", 15),
)


class _ChumpyStandIn:
    """What a chumpy object unpickles into without chumpy: its state, whose ``x`` is the array."""

    def __init__(self, *args, **kwargs) -> None:
        self.state: dict = {}

    def __setstate__(self, state) -> None:
        self.state = state if isinstance(state, dict) else {"x": state}


class _SparseStandIn:
    """What a scipy sparse matrix unpickles into: its state; ``toarray`` rebuilds the matrix from
    its ``data``/``indices``/``indptr`` arrays (no method of the pickled class runs)."""

    format = "csc"

    def __init__(self, *args, **kwargs) -> None:
        self.state: dict = {}

    def __setstate__(self, state) -> None:
        self.state = state if isinstance(state, dict) else {}

    def toarray(self) -> np.ndarray:
        import scipy.sparse

        s = self.state
        shape = s.get("_shape", s.get("shape"))
        try:
            parts = (np.asarray(s["data"]), np.asarray(s["indices"]), np.asarray(s["indptr"]))
            build = scipy.sparse.csr_matrix if self.format == "csr" else scipy.sparse.csc_matrix
            return build(parts, shape=tuple(int(n) for n in shape)).toarray()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"a {self.format} sparse matrix whose arrays do not fit ({exc})") from None


class _CsrStandIn(_SparseStandIn):
    format = "csr"


def _smpl_globals() -> dict[str, object]:
    """What an SMPL pickle may name: numpy arrays, plain values, chumpy and scipy sparse (as stand-ins)."""
    allowed: dict[str, object] = {**plain_globals(), "chumpy.*": _ChumpyStandIn}
    for module in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.csr", "scipy.sparse._csr"):
        fmt = module.rsplit(".", 1)[1].lstrip("_")
        allowed[f"{module}.{fmt}_matrix"] = _CsrStandIn if fmt == "csr" else _SparseStandIn
    return allowed


def _to_array(value, key: str, path: Path) -> np.ndarray:
    if isinstance(value, _ChumpyStandIn):
        if "x" not in value.state:
            raise ModelFileError(f"{path}: {key!r} is a chumpy expression this loader cannot evaluate; "
                                 "convert the file to plain numpy arrays (.npz)")
        value = value.state["x"]
    if hasattr(value, "toarray"):  # scipy sparse J_regressor
        value = value.toarray()
    return np.asarray(value)


def resolve_smpl_path(smpl_model_path: str | Path | None) -> Path:
    """The model file for ``smpl_model_path`` (a file, or a folder holding a neutral SMPL file)."""
    if smpl_model_path is None or str(smpl_model_path) == "":
        raise ModelFileError(f"the SMPL body model needs a model file: {GET_SMPL}")
    path = Path(smpl_model_path).expanduser()
    if path.is_dir():
        for name in ("SMPL_NEUTRAL.pkl", "SMPL_NEUTRAL.npz", "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl",
                     "basicmodel_neutral_lbs_10_207_0_v1.1.0.pkl", "smpl/SMPL_NEUTRAL.pkl"):
            if (path / name).is_file():
                return path / name
        raise ModelFileError(f"{path}: no SMPL_NEUTRAL.pkl/.npz in this folder; {GET_SMPL}")
    if not path.is_file():
        raise ModelFileError(f"{path}: SMPL model file not found; {GET_SMPL}")
    return path


def load_smpl_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check an SMPL model file (``.pkl`` without chumpy, or ``.npz``) → plain numpy arrays."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files}
        else:
            raw = load_pickle(path, "SMPL model file", _smpl_globals())
    except ModelFileError:
        raise
    except Exception as exc:  # any unreadable content is the file's fault, named in one line
        raise ModelFileError(f"{path}: not a readable SMPL model file ({type(exc).__name__}: {exc}); "
                             f"{GET_SMPL}") from exc
    if not isinstance(raw, dict):
        raise ModelFileError(f"{path}: not an SMPL model file (holds a {type(raw).__name__}, not a dict)")
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise ModelFileError(f"{path}: not an SMPL model file, missing {', '.join(missing)}; {GET_SMPL}")
    data = {}
    for key, want in _REQUIRED.items():
        arr = _to_array(raw[key], key, path)
        ok = arr.ndim == len(want) and all(w is None or w == s for w, s in zip(want, arr.shape, strict=True))
        if not ok or not np.issubdtype(arr.dtype, np.number):
            shape = "x".join("*" if w is None else str(w) for w in want)
            raise ModelFileError(f"{path}: SMPL {key!r} has shape {arr.shape} ({arr.dtype}), "
                                 f"expected {shape}")
        if not np.isfinite(arr).all():
            raise ModelFileError(f"{path}: SMPL {key!r} holds NaN or infinite values")
        data[key] = arr
    if data["shapedirs"].shape[2] < 10:
        n = data["shapedirs"].shape[2]
        raise ModelFileError(f"{path}: SMPL shapedirs has {n} betas, need at least 10")
    if data["f"].min() < 0 or data["f"].max() >= NUM_VERTICES:
        raise ModelFileError(f"{path}: SMPL faces index vertices outside 0..{NUM_VERTICES - 1}")
    return data


def _load_j19(path: Path | None) -> np.ndarray | None:
    if path is None or not path.is_file():
        return None
    try:
        arr = _to_array(load_pickle(path, "SMPL_to_J19 regressor", _smpl_globals()), "J19", path)
    except ModelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unreadable content is the file's fault
        raise ModelFileError(f"{path}: not a readable SMPL_to_J19 regressor "
                             f"({type(exc).__name__}: {exc})") from None
    if arr.shape != (19, NUM_VERTICES):
        raise ModelFileError(f"{path}: SMPL_to_J19 has shape {arr.shape}, expected 19x{NUM_VERTICES}")
    return arr


class SMPLBody(BodyModel):
    """SMPL neutral, ``J = 23`` body joints, ``S = 10`` betas, from a user-supplied file."""

    name = "smpl"
    num_body_joints = 23
    shape_dim = 10
    num_vertices = NUM_VERTICES
    body_pose_joint_names = SMPL_JOINT_NAMES[1:]
    shape_names = tuple(f"beta{i}" for i in range(10))

    def __init__(
        self, smpl_model_path: str | Path | None, j19_regressor_path: str | Path | None = None
    ) -> None:
        super().__init__()
        import smplx
        from smplx.utils import Struct

        path = resolve_smpl_path(smpl_model_path)
        data = load_smpl_arrays(path)
        layer = smplx.SMPLLayer(model_path=str(path), data_struct=Struct(**data), num_betas=10)
        self.model_path = path
        f32 = torch.float32
        self.register_buffer("v_template", layer.v_template.to(f32), persistent=False)
        self.register_buffer("shapedirs", layer.shapedirs[:, :, :10].to(f32), persistent=False)
        self.register_buffer("posedirs", layer.posedirs.to(f32), persistent=False)  # [207, V*3]
        self.register_buffer("J_regressor", layer.J_regressor.to(f32), persistent=False)
        self.register_buffer("lbs_weights", layer.lbs_weights.to(f32), persistent=False)
        self.register_buffer("parents", layer.parents.long(), persistent=False)
        self.register_buffer("_faces", layer.faces_tensor.long(), persistent=False)
        self.register_buffer("J_template", self.J_regressor @ self.v_template, persistent=False)
        self.register_buffer("J_shapedirs", torch.einsum("jv,vdk->jdk", self.J_regressor, self.shapedirs),
                             persistent=False)
        j19_path = Path(j19_regressor_path) if j19_regressor_path else path.parent / "SMPL_to_J19.pkl"
        self.has_j19 = (j19 := _load_j19(j19_path)) is not None
        self._regressors = _smpl_regressors(j19)
        self._consistency = _fps(self.v_template, self.J_template[0], 256)
        self._plans: dict = {}
        self._on_device: dict = {}

    def consistency_vertex_ids(self) -> torch.Tensor:
        """256 vertices by farthest-point sampling on the template, seeded nearest the pelvis joint."""
        return self._consistency.to(self.v_template.device)

    def forward(
        self,
        global_orient: torch.Tensor,
        body_pose: torch.Tensor,
        shape: torch.Tensor,
        transl: torch.Tensor | None = None,
        *,
        rotation: str = "rotmat",
        layouts: Sequence[str] = (),
        vertex_ids: Sequence[int] | torch.Tensor | None = None,
    ) -> BodyOutput:
        """See ``BodyModel.forward``: ``body_pose`` ``[..., 23, ...]``, ``shape`` ``[..., 10]`` betas."""
        from smplx.lbs import batch_rigid_transform

        dev = self.v_template.device
        R_g = to_rotmat(global_orient.to(dev), rotation)
        R_b = to_rotmat(body_pose.to(dev), rotation)
        if R_b.shape[-3] != 23:
            raise ValueError(f"smpl body_pose needs 23 joints, got shape {tuple(body_pose.shape)}")
        if shape.shape[-1] != 10:
            raise ValueError(f"smpl shape needs 10 betas, got shape {tuple(shape.shape)}")
        batch = torch.broadcast_shapes(R_g.shape[:-2], R_b.shape[:-3], shape.shape[:-1],
                                       () if transl is None else transl.shape[:-1])
        B = int(torch.Size(batch).numel())
        R = torch.cat([R_g.expand(*batch, 3, 3).reshape(B, 1, 3, 3),
                       R_b.expand(*batch, 23, 3, 3).reshape(B, 23, 3, 3)], dim=1)
        betas = shape.to(dev).expand(*batch, 10).reshape(B, 10)
        J_rest = self.J_template + torch.einsum("bk,jdk->bjd", betas, self.J_shapedirs)
        joints, A = batch_rigid_transform(R, J_rest, self.parents, dtype=R.dtype)
        if transl is not None:
            t = transl.to(dev).expand(*batch, 3).reshape(B, 1, 3)
            joints = joints + t
        plan = self._plan(tuple(layouts), vertex_ids)
        posed = joints[:, :0]
        if plan["n"] > 0:
            n = plan["n"]
            eye = torch.eye(3, dtype=R.dtype, device=dev)
            pose_feature = (R[:, 1:] - eye).reshape(B, 207)
            # shape and pose blend shapes in one GEMM over the needed rows
            offsets = torch.cat([betas, pose_feature], dim=1) @ plan["blend"]
            v = plan["template"] + offsets.view(B, n, 3)
            # one GEMM blends the 3x4 joint transforms per vertex (a 3-column GEMM for the translation
            # alone is pathologically slow on CPU), then tiny batched 3x3 products apply them
            T = (plan["weights"] @ A[:, :, :3, :].reshape(B, 24, 12)).view(B, n, 3, 4)
            posed = (T[..., :3].reshape(-1, 3, 3) @ v.reshape(-1, 3, 1)).view(B, n, 3) + T[..., 3]
            if transl is not None:
                posed = posed + t
        keypoints = {
            name: self.regressor(name).apply(posed, joints, plan["local"][name]).reshape(*batch, -1, 3)
            for name in layouts
        }
        verts = None
        if plan["out"] is not None:
            verts = (posed if isinstance(plan["out"], str) else posed[:, plan["out"]]).reshape(*batch, -1, 3)
        return BodyOutput(joints=joints.reshape(*batch, 24, 3), vertices=verts, keypoints=keypoints)

    def _plan(self, layouts: tuple[str, ...], vertex_ids) -> dict:
        key_ids = None if vertex_ids is None else torch.as_tensor(vertex_ids, dtype=torch.long).cpu()
        key = (layouts, None if key_ids is None else key_ids.numpy().tobytes(), str(self.v_template.device))
        if key in self._plans:
            return self._plans[key]
        dev = self.v_template.device
        if key_ids is None:
            need = torch.arange(NUM_VERTICES, device=dev)
        else:
            parts = [self.support_vertex_ids(layouts)] if layouts else []
            need = torch.unique(torch.cat(parts + [key_ids.to(dev)]))
        local = torch.full((NUM_VERTICES,), -1, dtype=torch.long, device=dev)
        local[need] = torch.arange(need.numel(), device=dev)
        cols = (need[:, None] * 3 + torch.arange(3, device=dev)).flatten()
        plan = {
            "n": int(need.numel()),
            "template": self.v_template[need],
            "blend": torch.cat([self.shapedirs[need].permute(2, 0, 1).reshape(10, -1),
                                self.posedirs[:, cols]]),
            "weights": self.lbs_weights[need],
            "local": {n: local[self.regressor(n).vertex_ids] for n in layouts},
            "out": _ALL if key_ids is None else (local[key_ids.to(dev)] if key_ids.numel() else None),
        }
        if len(self._plans) > 32:
            self._plans.clear()
        self._plans[key] = plan
        return plan


_ALL = "all"  # plan marker: return every vertex


def _smpl_regressors(j19: np.ndarray | None) -> dict[str, KeypointRegressor]:
    J = 24
    V = SMPL_VERTEX_IDS

    def jnt(i: int):
        return [], [], {i: 1.0}

    def vtx(*ids: int):
        return list(ids), [1.0 / len(ids)] * len(ids), {}

    coco_src = {
        "nose": vtx(V["nose"]), "left_eye": vtx(V["leye"]), "right_eye": vtx(V["reye"]),
        "left_ear": vtx(V["lear"]), "right_ear": vtx(V["rear"]),
        "left_shoulder": jnt(16), "right_shoulder": jnt(17), "left_elbow": jnt(18), "right_elbow": jnt(19),
        "left_wrist": jnt(20), "right_wrist": jnt(21), "left_hip": jnt(1), "right_hip": jnt(2),
        "left_knee": jnt(4), "right_knee": jnt(5), "left_ankle": jnt(7), "right_ankle": jnt(8),
        "left_big_toe": vtx(V["LBigToe"]), "left_small_toe": vtx(V["LSmallToe"]),
        "left_heel": vtx(V["LHeel"]),
        "right_big_toe": vtx(V["RBigToe"]), "right_small_toe": vtx(V["RSmallToe"]),
        "right_heel": vtx(V["RHeel"]),
    }
    # smplx's 45 joints: 24 LBS joints then the vertex joints in _EXTRA_JOINT_VERTICES order
    joints45 = [jnt(i) for i in range(24)] + [vtx(V[n]) for n in _EXTRA_JOINT_VERTICES]
    op25 = [joints45[i] for i in SMPL_TO_OPENPOSE]
    if j19 is not None:
        j19_terms = []
        for row in j19:
            ids = np.nonzero(row)[0]
            j19_terms.append((ids.tolist(), (row[ids] / row[ids].sum()).tolist(), {}))
    else:
        jaw = ([V["nose"]], [0.5], {12: 0.5})
        j19_terms = [jnt(f[1]) if f[0] == "j" else vtx(f[1]) if f[0] == "v" else jaw for f in J19_FALLBACK]
    ana = {}
    for name, markers in ANATOMICAL_FROM_MOSH.items():
        ana[name] = vtx(*[MOSH_SMPL_MARKERS[m] for m in markers])
    for name, vid in ANATOMICAL_FROM_VERTEX.items():
        ana[name] = vtx(vid)
    terms = {"coco17": [coco_src[n] for n in get_layout("coco17").names],
             "coco17+feet": [coco_src[n] for n in get_layout("coco17+feet").names],
             "openpose25+19": op25 + j19_terms,
             "anatomical35": [ana[n] for n in get_layout("anatomical35").names]}
    terms["synthpose52"] = terms["coco17"] + terms["anatomical35"]
    blaze = dict(coco_src)
    for side, wrist, tips in (("left", 20, SMPL_FINGERTIPS["l"]), ("right", 21, SMPL_FINGERTIPS["r"])):
        eye = coco_src[f"{side}_eye"]
        blaze[f"{side}_eye_inner"] = blaze[f"{side}_eye_outer"] = eye
        for finger in ("pinky", "index", "thumb"):  # knuckles: halfway from the wrist joint to the tip
            blaze[f"{side}_{finger}"] = ([tips[finger]], [0.5], {wrist: 0.5})
        blaze[f"{side}_foot_index"] = coco_src[f"{side}_big_toe"]
        blaze[f"mouth_{side}"] = ([V["nose"]], [0.75], {12: 0.25})
    terms["blazepose33"] = [blaze[n] for n in get_layout("blazepose33").names]
    assert set(terms) <= set(LAYOUTS)
    return {name: KeypointRegressor.from_terms(name, t, J) for name, t in terms.items()}


def build(spec: BodySpec) -> SMPLBody:
    """SMPL from ``spec.smpl_model_path`` on ``spec.device`` (``ModelFileError`` naming what to get)."""
    return SMPLBody(spec.smpl_model_path).to(spec.device)


def _fps(verts: torch.Tensor, seed_point: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` vertex ids (sorted) by farthest-point sampling, seeded at the vertex nearest ``seed_point``."""
    pts = verts.double()
    first = int(torch.argmin(torch.linalg.norm(pts - seed_point.double(), dim=-1)))
    return torch.sort(farthest_point_sampling(pts, n, start=first)).values
