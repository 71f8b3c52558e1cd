"""Anny behind the BodyModel interface: template at zero, equality with anny's own forward, subset
evaluation, gradients, layout plausibility."""

from __future__ import annotations

import pytest
import roma
import torch

from mvhmr_logs.body.anny import ANNY_POSED_BONES, ANNY_PROPORTIONS, ANNY_SHAPE_NAMES
from mvhmr_logs.body.keypoints import LAYOUTS, get_layout
from mvhmr_logs.geometry.rotations import rotmat_to_sixd


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(0)


def _random_params(body, B: int, gen: torch.Generator, scale: float = 0.4) -> dict[str, torch.Tensor]:
    return {
        "global_orient": roma.rotvec_to_rotmat(torch.randn(B, 3, generator=gen)),
        "body_pose": roma.rotvec_to_rotmat(scale * torch.randn(B, body.num_body_joints, 3, generator=gen)),
        "shape": 0.3 * torch.randn(B, body.shape_dim, generator=gen),
        "transl": torch.randn(B, 3, generator=gen),
    }


def test_interface_attributes(anny_body) -> None:
    assert anny_body.name == "anny"
    assert anny_body.body_pose_joint_names == ANNY_POSED_BONES and anny_body.num_body_joints == 25
    assert anny_body.shape_names == ANNY_SHAPE_NAMES and anny_body.shape_dim == 6
    assert set(anny_body.layouts()) == set(LAYOUTS)
    f = anny_body.faces
    assert f.dtype == torch.int64 and f.shape[1] == 3 and int(f.max()) < anny_body.num_vertices


def test_zero_pose_mean_shape_is_the_template(anny_body) -> None:
    out = anny_body(**anny_body.zero_params(1))
    coeffs = anny_body._blend_coeffs(torch.zeros(1, 6))
    tmpl = anny_body.template + torch.einsum("bc,cvd->bvd", coeffs, anny_body.blendshapes)[0]
    heads = anny_body.heads_template + torch.einsum("bc,cgd->bgd", coeffs, anny_body.heads_blend)[0]
    expected = (tmpl - heads[0]) @ anny_body.C.T
    assert (out.vertices[0] - expected).abs().max() < 1e-5
    assert out.joints[0, 0].abs().max() < 1e-6  # root joint at the origin
    # canonical frame: y up, the body's left at +x, facing +z
    kp = anny_body(**anny_body.zero_params(1), layouts=["coco17"], vertex_ids=()).keypoints["coco17"][0]
    names = get_layout("coco17").names
    assert kp[names.index("nose"), 1] > kp[names.index("left_hip"), 1] > kp[names.index("left_ankle"), 1]
    assert kp[names.index("left_shoulder"), 0] > 0 > kp[names.index("right_shoulder"), 0]
    assert kp[names.index("nose"), 2] > kp[names.index("left_ear"), 2]
    height = out.vertices[0, :, 1].max() - out.vertices[0, :, 1].min()
    assert 1.5 < float(height) < 1.95


def _anny_native_vertices(body, body_pose: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
    """Anny's own forward of the same bodies (rest-orientation reference, its local changes from
    ``shape`` past the phenotypes), in our canonical frame."""
    from mvhmr_logs.body.anny import _load_anny_source

    src = _load_anny_source(body.local_changes).to(torch.float32)
    src.reference_bone_orientations = None  # rest-orientation reference: zero pose == rest, as ours
    C = body.C
    deltas = torch.eye(4).repeat(body_pose.shape[0], src.bone_count, 1, 1)
    for j, bone in enumerate(ANNY_POSED_BONES):
        deltas[:, src.bone_labels.index(bone), :3, :3] = C.T @ body_pose[:, j] @ C
    local = {name: shape[:, 6 + i] for i, name in enumerate(body.local_changes)}
    native = src(
        pose_parameters=deltas, phenotype_kwargs=body.phenotype(shape), local_changes_kwargs=local or None
    )
    # anny's root transform also undoes the root's per-shape rest orientation R0; ours does not
    R0 = native["rest_bone_poses"][:, 0, :3, :3]
    return (native["vertices"] @ R0.transpose(-1, -2)) @ C.T


def test_matches_anny_native_forward(anny_body, gen: torch.Generator) -> None:
    p = _random_params(anny_body, 3, gen)
    ours = anny_body(torch.eye(3).expand(3, 3, 3), p["body_pose"], p["shape"])
    native = _anny_native_vertices(anny_body, p["body_pose"], p["shape"])
    assert (native - ours.vertices).abs().max() < 1e-5


def test_proportions_match_anny_native_forward_with_local_changes(anny_proportions_body, gen) -> None:
    body = anny_proportions_body
    assert body.shape_names == ANNY_SHAPE_NAMES + ANNY_PROPORTIONS and body.shape_dim == 14
    assert body.monocular_shape_dim == 6
    p = _random_params(body, 3, gen)
    p["shape"][:, 6:] = torch.linspace(-0.8, 0.8, 3 * 8).reshape(3, 8)  # both signs: incr and decr targets
    ours = body(torch.eye(3).expand(3, 3, 3), p["body_pose"], p["shape"])
    native = _anny_native_vertices(body, p["body_pose"], p["shape"])
    assert (native - ours.vertices).abs().max() < 1e-5


def test_proportions_change_the_bones_they_name(anny_body, anny_proportions_body) -> None:
    body = anny_proportions_body
    names = ("root",) + ANNY_POSED_BONES

    def length_cm(shape: torch.Tensor, a: str, b: str) -> float:
        z = body.zero_params(1)
        joints = body(z["global_orient"], z["body_pose"], shape[None], vertex_ids=()).joints[0]
        return 100 * float((joints[names.index(a)] - joints[names.index(b)]).norm())

    zero = torch.zeros(14)
    z6 = anny_body.zero_params(1)
    plain = anny_body(z6["global_orient"], z6["body_pose"], torch.zeros(1, 6), vertex_ids=()).joints[0]
    same = body(z6["global_orient"], z6["body_pose"], zero[None], vertex_ids=()).joints[0]
    assert (same - plain).abs().max() < 1e-6  # no local change: the plain body
    arm = ("upperarm01.L", "lowerarm01.L")
    longer = zero.clone()
    longer[body.shape_names.index("measure-upperarm-length-incr")] = 1.0
    shorter = -longer
    assert length_cm(longer, *arm) > length_cm(zero, *arm) + 3 > length_cm(shorter, *arm) + 5
    # the forearm and the legs are not what that one names
    for bones in (("lowerarm01.L", "wrist.L"), ("upperleg01.R", "lowerleg01.R")):
        assert abs(length_cm(longer, *bones) - length_cm(zero, *bones)) < 0.5


def test_global_orient_transl_and_rotation_formats(anny_body, gen: torch.Generator) -> None:
    p = _random_params(anny_body, 2, gen)
    ids = anny_body.consistency_vertex_ids()
    base = anny_body(torch.eye(3).expand(2, 3, 3), p["body_pose"], p["shape"], vertex_ids=ids)
    moved = anny_body(**p, vertex_ids=ids)
    expect = base.vertices @ p["global_orient"].transpose(-1, -2) + p["transl"][:, None]
    assert (moved.vertices - expect).abs().max() < 1e-5
    as6d = anny_body(rotmat_to_sixd(p["global_orient"]), rotmat_to_sixd(p["body_pose"]), p["shape"],
                     p["transl"], rotation="6d", vertex_ids=ids)
    aa = anny_body(roma.rotmat_to_rotvec(p["global_orient"]), roma.rotmat_to_rotvec(p["body_pose"]),
                   p["shape"], p["transl"], rotation="axis_angle", vertex_ids=ids)
    assert (as6d.vertices - moved.vertices).abs().max() < 1e-5
    assert (aa.vertices - moved.vertices).abs().max() < 1e-4
    # leading batch dims [2, 3]
    p2 = {k: v.unsqueeze(1).expand(2, 3, *v.shape[1:]) for k, v in p.items()}
    out = anny_body(**p2, layouts=["coco17"], vertex_ids=ids)
    assert out.vertices.shape == (2, 3, ids.numel(), 3) and out.keypoints["coco17"].shape == (2, 3, 17, 3)
    assert out.joints.shape == (2, 3, 26, 3)


def test_subset_forward_equals_full_forward(anny_body, gen: torch.Generator) -> None:
    p = _random_params(anny_body, 4, gen)
    layouts = ["blazepose33", "anatomical35", "openpose25+19"]
    full = anny_body(**p, layouts=layouts)
    ids = anny_body.consistency_vertex_ids()
    sub = anny_body(**p, layouts=layouts, vertex_ids=ids)
    assert (sub.vertices - full.vertices[:, ids]).abs().max() < 1e-6
    for name in layouts:
        assert (sub.keypoints[name] - full.keypoints[name]).abs().max() < 1e-6
    only_kp = anny_body(**p, layouts=["coco17"], vertex_ids=())
    assert only_kp.vertices is None
    ref = anny_body(**p, layouts=["coco17"]).keypoints["coco17"]
    assert (only_kp.keypoints["coco17"] - ref).abs().max() < 1e-6
    support = anny_body.support_vertex_ids(["blazepose33"])
    assert 0 < support.numel() < anny_body.num_vertices // 8
    assert 100 <= ids.numel() <= 1000 and torch.unique(ids).numel() == ids.numel()


def test_gradients_flow_to_every_input(anny_body, gen: torch.Generator) -> None:
    p = {k: v.clone().requires_grad_() for k, v in _random_params(anny_body, 2, gen).items()}
    out = anny_body(**p, layouts=["blazepose33"], vertex_ids=anny_body.consistency_vertex_ids())
    (out.vertices.square().sum() + out.keypoints["blazepose33"].square().sum()).backward()
    for name, t in p.items():
        assert t.grad is not None and torch.isfinite(t.grad).all(), name
        assert t.grad.abs().sum() > 0, name
    # every posed bone moves something
    assert (p["body_pose"].grad.flatten(2).abs().sum(-1) > 0).all()


def _dist_to_mesh(points: torch.Tensor, verts: torch.Tensor) -> torch.Tensor:
    return torch.cdist(points, verts, compute_mode="donot_use_mm_for_euclid_dist").min(dim=-1).values


def test_keypoints_lie_where_they_should(anny_body, gen: torch.Generator) -> None:
    p = _random_params(anny_body, 2, gen, scale=0.3)
    out = anny_body(**p, layouts=list(LAYOUTS))
    v = out.vertices
    j = {n: out.joints[:, i] for i, n in enumerate(("root",) + ANNY_POSED_BONES)}
    bp = dict(zip(get_layout("blazepose33").names, out.keypoints["blazepose33"].unbind(1), strict=True))
    for side, b in (("left", "L"), ("right", "R")):
        assert (bp[f"{side}_wrist"] - j[f"wrist.{b}"]).norm(dim=-1).max() < 0.06
        assert (bp[f"{side}_ankle"] - j[f"foot.{b}"]).norm(dim=-1).max() < 0.06
        for hand in ("pinky", "index", "thumb"):
            assert (bp[f"{side}_{hand}"] - j[f"wrist.{b}"]).norm(dim=-1).max() < 0.14
        assert (bp[f"{side}_foot_index"] - j[f"foot.{b}"]).norm(dim=-1).max() < 0.3
        assert (bp[f"{side}_heel"] - j[f"foot.{b}"]).norm(dim=-1).max() < 0.12
    # surface markers sit on the skin; joint centres lie inside, within a limb radius of it
    ana = out.keypoints["anatomical35"]
    assert _dist_to_mesh(ana, v).max() < 1e-5
    for name in ("coco17+feet", "blazepose33"):
        assert _dist_to_mesh(out.keypoints[name], v).max() < 0.12, name  # hip joints sit ~9 cm deep


def test_coco_truncation_is_sub_millimetre(anny_body) -> None:
    from anny.paths import get_anny_root_dir

    full = torch.load(get_anny_root_dir() / "data" / "keypoints" / "coco.pth", weights_only=True)
    names = get_layout("coco17+feet").names
    W = torch.stack([full[n][anny_body.base_mesh_vertex_indices] for n in names]).float()
    W = W / W.sum(1, keepdim=True)
    out = anny_body(**anny_body.zero_params(1), layouts=["coco17+feet"])
    ref = W @ out.vertices[0]
    assert (ref - out.keypoints["coco17+feet"][0]).norm(dim=-1).max() < 1e-3


def test_blend_coefficients_match_anny(anny_body, gen: torch.Generator) -> None:
    from anny.models.phenotype import phenotype_blendshape_weights

    shape = 0.4 * torch.randn(5, 6, generator=gen)
    shape[0] = torch.tensor([0.6, 0.5, -0.7, 0.0, 0.2, -0.6])  # some values beyond the range (clamped)
    anchors = {k.removeprefix("anchor_"): v for k, v in anny_body.named_buffers() if k.startswith("anchor_")}
    ref = phenotype_blendshape_weights(anny_body.phenotype(shape), anny_body.phenotype_labels, anchors,
                                       anny_body.pheno_mask, extrapolate=False) @ anny_body.pheno_proj
    assert (anny_body._blend_coeffs(shape) - ref).abs().max() < 1e-5


def test_pickle_round_trip_keeps_cached_plans_working(anny_body, gen: torch.Generator) -> None:
    import pickle

    p = _random_params(anny_body, 1, gen)
    ref = anny_body(**p, layouts=["coco17"])  # fills the all-vertices plan cache
    clone = pickle.loads(pickle.dumps(anny_body))
    out = clone(**p, layouts=["coco17"])
    assert out.vertices.shape == ref.vertices.shape and torch.allclose(out.vertices, ref.vertices)


def test_standing_height_follows_the_height_phenotype(anny_body) -> None:
    shape = torch.zeros(3, anny_body.shape_dim)
    column = ANNY_SHAPE_NAMES.index("height")
    shape[1, column], shape[2, column] = -0.5, 0.5
    heights = anny_body.standing_height(shape)
    # the rest pose stands along the body's y axis: its skin's y extent, up to the nose's lean forward
    p = anny_body.zero_params(1)
    rest = anny_body(p["global_orient"], p["body_pose"], shape[:1], p["transl"]).vertices[0]
    extent = rest[:, 1].max() - rest[:, 1].min()
    assert abs(float(heights[0]) - float(extent)) < 0.005
    assert 1.5 < float(heights[0]) < 2.0
    assert float(heights[1]) < float(heights[0]) < float(heights[2])
    torch.testing.assert_close(anny_body.standing_height(shape[2:]), heights[2:])
