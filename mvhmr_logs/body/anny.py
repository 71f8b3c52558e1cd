"""The embedded Anny body model (``anny`` on PyPI, Apache-2.0) behind the BodyModel interface.

**Frame.** Anny's own frame is Blender's (z up, the body faces -y, metres).
Outputs here are in the SMPL-like canonical body frame (x = the body's left,
y up, z forward), root joint at the origin before ``global_orient``/``transl``:
``x_out = global_orient @ x_canonical + transl``.

**Posed bones** (:data:`ANNY_POSED_BONES`, ``J = 25``): the spine
(spine05..spine01), neck01..neck03 and head, and per side clavicle,
shoulder01, upperarm01, lowerarm01, wrist, upperleg01, lowerleg01, foot.
Everything else is held at its rest pose relative to its nearest posed
ancestor: fingers and metacarpals, toes, eyes, the hip bones (pelvis.L/R)
and the twist bones upperarm02/lowerarm02/upperleg02/lowerleg02 (a forearm
twist is expressed at lowerarm01). ``body_pose[..., j]`` is the rotation of
bone ``j`` about its rest head *in canonical-frame axes* (Anny's "local-ref"
parameterisation, rotated into the canonical frame), so zero pose is Anny's
rest pose (arms in an A-pose) for every shape.

**Shape** (:data:`ANNY_SHAPE_NAMES`, ``S = 6``): Anny's default phenotype
parameters ``gender, age, muscle, weight, height, proportions`` as offsets
from :data:`ANNY_REFERENCE_PHENOTYPE` (all 0.5 but age 2/3, Anny's "young"
adult anchor), so ``shape = 0`` is a gender-neutral young adult of average
build. Phenotypes are clamped to Anny's range [0, 1] (age: [-1/3, 1]), so
``shape`` beyond it has no effect and zero gradient. Race and breast stay at
Anny's defaults.

**Local changes** (optional, ``AnnyBody(local_changes=...)``): Anny's own
MakeHuman "local change" blend shapes, appended to ``shape`` after the six
phenotypes, each a value in about [-1, 1] (0 = none; positive blends the
"incr" target, negative the "decr" one, as anny does). :data:`ANNY_PROPORTIONS`
are the ones that change bone lengths: upper/lower arm and leg, shoulder and
hip width, neck and back length. They give a person's limb proportions, which
the six phenotypes tie together (``load_body_model("anny", proportions=True)``).
``process`` does not fit them: fitted from detector keypoints they take up
the detector's keypoint offsets as limb lengths (docs/notes/anny-proportions.md).

**Speed.** The forward evaluates only the vertices the requested layouts and
``vertex_ids`` need: the phenotype blend shapes and the skinning weights are
restricted to those rows. Because unposed bones follow their posed ancestor
rigidly, skinning runs over ``J + 1`` merged bone groups instead of Anny's
104 bones, and the skeleton needs only the rest heads of those groups (no
per-shape bone orientations). The output transform (``global_orient``,
``transl``) is folded into the groups' ``3x4`` transforms; the vertex work
runs in a vertex-minor ``[B, 3, V']`` layout as one GEMM blending the group
transforms, one elementwise pass applying them to the homogeneous rest
points, and one dense ``[V', K]`` GEMM for all layouts' vertex terms, so the
backward has no scatter or per-vertex ``3x3`` products. The per-request
index data is built once and cached. The result equals Anny's own forward
(checked in tests/test_body_anny.py).

**Cache.** Anny builds its model data on first use (about a minute) into
``$ANNY_CACHE_DIR`` (default ``~/.cache/anny``, anny's own setting; a
persistent directory), and loads it from there in well under a second after.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from mvhmr_logs.body.anny_layouts import build_anny_regressors, consistency_ids
from mvhmr_logs.body.base import BodyModel, BodyOutput, BodySpec
from mvhmr_logs.body.keypoints import KeypointRegressor
from mvhmr_logs.geometry.rotations import to_rotmat

ANNY_POSED_BONES: tuple[str, ...] = (
    "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head",
    "clavicle.L", "shoulder01.L", "upperarm01.L", "lowerarm01.L", "wrist.L",
    "clavicle.R", "shoulder01.R", "upperarm01.R", "lowerarm01.R", "wrist.R",
    "upperleg01.L", "lowerleg01.L", "foot.L",
    "upperleg01.R", "lowerleg01.R", "foot.R",
)
ANNY_SHAPE_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
ANNY_REFERENCE_PHENOTYPE: tuple[float, ...] = (0.5, 2.0 / 3.0, 0.5, 0.5, 0.5, 0.5)
# anny local changes that move bone heads (lengths of the limbs and back, widths of shoulders and hips)
ANNY_PROPORTIONS: tuple[str, ...] = (
    "measure-upperarm-length-incr", "measure-lowerarm-length-incr",
    "measure-upperleg-height-incr", "measure-lowerleg-height-incr",
    "measure-shoulder-dist-incr", "hip-scale-horiz-incr",
    "measure-neck-height-incr", "measure-napetowaist-dist-incr",
)
# canonical = C @ anny: x stays (the body's left), y = anny z (up), z = -anny y (forward)
ANNY_TO_CANONICAL = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))
# MakeHuman base-mesh vertices 0..13379 are the skin ("body" group); higher ones are helpers (eyes, tongue)
_SKIN_BASE_VERTEX_END = 13380


def _load_anny_source(local_changes: Sequence[str] = ()):  # -> anny.Anny
    import anny

    return anny.Anny(rig="anny", topology="anny", skinning_method="lbs",
                     local_changes=list(local_changes) if local_changes else "none")


class AnnyBody(BodyModel):
    """Anny with ``J = 25`` posed bones and ``S = 6`` phenotype shape parameters, then any local changes
    (see the module doc)."""

    name = "anny"

    def __init__(self, source=None, local_changes: Sequence[str] = ()) -> None:
        """``source``: an ``anny.Anny`` instance to wrap (default: built/loaded from anny's cache, with
        ``local_changes``); ``local_changes``: anny local-change labels to append to ``shape``, in this
        order (they must be among ``source``'s)."""
        super().__init__()
        src = source if source is not None else _load_anny_source(local_changes)
        labels = list(src.bone_labels)
        src_local = _checked_local_changes(src, labels, local_changes)
        self.local_changes = tuple(local_changes)
        self.body_pose_joint_names = ANNY_POSED_BONES
        self.shape_names = ANNY_SHAPE_NAMES + self.local_changes
        self.num_body_joints = len(ANNY_POSED_BONES)
        self.shape_dim = len(self.shape_names)
        self.num_vertices = int(src.template_vertices.shape[0])
        self.phenotype_labels = list(src.phenotype_labels)

        group_bones, group_of, self.group_parent = _bone_groups(labels, list(src.bone_parents))
        self._levels = _levels(self.group_parent)
        order = [0] + [g for lv in self._levels for g in lv]
        self._level_order = order[1:]
        self._plans: dict = {}
        self._on_device: dict = {}
        self._register_mesh(src, labels, group_bones, group_of, src_local)
        self._register_phenotypes(src)
        faces = src.get_triangular_faces() if src.faces.shape[-1] != 3 else src.faces
        self.register_buffer("_faces", faces.long(), persistent=False)
        base_idx = src.base_mesh_vertex_indices.long()
        self.register_buffer("skin_mask", base_idx < _SKIN_BASE_VERTEX_END, persistent=False)
        self.base_mesh_vertex_indices = base_idx

        # Layout regressors, defined on the rest mesh of the reference shape in the canonical frame.
        with torch.no_grad():
            rest = self._rest_canonical(src)
        self._regressors: dict[str, KeypointRegressor] = build_anny_regressors(
            rest_vertices=rest["vertices"],
            rest_joints=rest["joints"],
            joint_names=("root",) + ANNY_POSED_BONES,
            all_bone_heads={lab: rest["all_heads"][i] for i, lab in enumerate(labels)},
            skin_mask=self.skin_mask,
            base_mesh_vertex_indices=base_idx,
        )
        self._consistency_ids = consistency_ids(rest["vertices"], self.skin_mask)

    def _register_mesh(self, src, labels: list[str], group_bones: list[int], group_of: dict[int, int],
                       src_local: list[str]) -> None:
        """The canonical-frame rotation, skinning weights per bone group, template and blend shapes
        (the phenotype rows, then (incr, decr) per local change of ours, in our order)."""
        f32 = torch.float32
        C = torch.tensor(ANNY_TO_CANONICAL, dtype=torch.float64)
        self.register_buffer("C", C.to(f32), persistent=False)
        V = self.num_vertices
        vbi = src.vertex_bone_indices.long()
        vbw = src.vertex_bone_weights.to(torch.float64)
        gmap = torch.tensor([group_of[b] for b in range(len(labels))], dtype=torch.long)
        dense = torch.zeros(V, len(group_bones), dtype=torch.float64).scatter_add_(1, gmap[vbi], vbw)
        self.register_buffer("skin_weights", dense.to(f32), persistent=False)  # [V, G]
        self.register_buffer("template", src.template_vertices.to(f32), persistent=False)  # [V, 3] anny frame
        n_pheno = src.blendshapes.shape[0] - 2 * len(src_local)
        rows = list(range(n_pheno)) + [n_pheno + 2 * src_local.index(lab) + k
                                       for lab in self.local_changes for k in (0, 1)]
        rows_t = torch.tensor(rows, dtype=torch.long)
        self._num_pheno_coeffs = n_pheno
        self.register_buffer("blendshapes", src.blendshapes[rows_t].to(f32), persistent=False)  # [Cb, V, 3]
        gb = torch.tensor(group_bones, dtype=torch.long)
        self.register_buffer("heads_template", src.template_bone_heads[gb].to(f32), persistent=False)
        heads_blend = src.bone_heads_blendshapes[rows_t][:, gb]
        self.register_buffer("heads_blend", heads_blend.to(f32), persistent=False)

    def _register_phenotypes(self, src) -> None:
        """What maps the six phenotype values to blend-shape coefficients (anny's mask, anchors and
        projection)."""
        from anny.models.phenotype import make_phenotype_anchors

        f32 = torch.float32
        self.register_buffer("pheno_mask", src.stacked_phenotype_blend_shapes_mask.to(f32), persistent=False)
        mask = src.stacked_phenotype_blend_shapes_mask > 0.5
        width = int(mask.sum(1).max())
        factor_index = torch.full((mask.shape[0], width), mask.shape[1], dtype=torch.long)
        for k, row in enumerate(mask):
            cols = torch.nonzero(row).flatten()
            factor_index[k, : cols.numel()] = cols
        self.register_buffer("pheno_factor_index", factor_index, persistent=False)
        proj = src.phenotype_blendshape_projection
        self.register_buffer("pheno_proj", None if proj is None else proj.to(f32), persistent=False)
        for k, v in make_phenotype_anchors(f32).items():
            self.register_buffer(f"anchor_{k}", v, persistent=False)
        self.register_buffer("reference_phenotype", torch.tensor(ANNY_REFERENCE_PHENOTYPE, dtype=f32),
                             persistent=False)

    # ------------------------------------------------------------------ interface
    def skin_vertex_mask(self) -> torch.Tensor:
        """``[V]`` bool: the skin, without the helper geometry (eyes, teeth, tongue)."""
        return self.skin_mask

    @property
    def monocular_shape_dim(self) -> int:
        """The six phenotypes; the local changes are a subject's, for a multi-view fit (the TTA) to move."""
        return len(ANNY_SHAPE_NAMES)

    def consistency_vertex_ids(self) -> torch.Tensor:
        """A fixed set of 256 skin vertices spread evenly over the body (farthest-point sampling on the
        reference-shape rest mesh, seeded at the vertex nearest the root), for vertex-consistency losses."""
        return self._consistency_ids.to(self.template.device)

    def phenotype(self, shape: torch.Tensor) -> torch.Tensor:
        """Anny phenotype values ``[..., 6]`` (``ANNY_SHAPE_NAMES`` order) for ``shape``."""
        return shape[..., : len(ANNY_SHAPE_NAMES)] + self.reference_phenotype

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
        """See ``BodyModel.forward``: ``global_orient`` ``[..., 3, 3]|[..., 6]|[..., 3]``,
        ``body_pose`` ``[..., 25, ...]``, ``shape`` ``[..., 6]``."""
        dev = self.template.device
        R_g = to_rotmat(global_orient.to(dev), rotation)
        D = to_rotmat(body_pose.to(dev), rotation)
        J = self.num_body_joints
        if D.shape[-3] != J:
            raise ValueError(f"anny body_pose needs {J} joints, got shape {tuple(body_pose.shape)}")
        if shape.shape[-1] != self.shape_dim:
            raise ValueError(f"anny shape needs {self.shape_dim} values, got shape {tuple(shape.shape)}")
        batch = torch.broadcast_shapes(R_g.shape[:-2], D.shape[:-3], shape.shape[:-1],
                                       () if transl is None else transl.shape[:-1])
        B = int(torch.Size(batch).numel())
        R_g = R_g.expand(*batch, 3, 3).reshape(B, 3, 3)
        D = D.expand(*batch, J, 3, 3).reshape(B, J, 3, 3)
        shape = shape.to(dev).expand(*batch, self.shape_dim).reshape(B, self.shape_dim)

        coeffs = self._blend_coeffs(shape)  # [B, Cb]
        heads = self.heads_template + (coeffs @ self.heads_blend.flatten(1)).view(B, -1, 3)  # [B, G, 3]
        C = self.C
        # body_pose rotates about canonical axes; Anny's skeleton lives in its own frame
        D_anny = C.transpose(0, 1) @ D @ C
        rot, trn = self._chain(heads, D_anny)  # [B, G, 3, 3], [B, G, 3]: anny rest -> anny posed
        # fold the output transform into the per-group transforms: [G, 3, 4] per body, anny rest -> output
        M = (R_g @ C).unsqueeze(1)  # anny frame -> output frame
        rot = _mm(M, rot)
        trn = _apply(M, trn)
        if transl is not None:
            trn = trn + transl.to(dev).expand(*batch, 3).reshape(B, 1, 3)
        joints_out = _apply(rot, heads) + trn  # posed heads, output frame

        plan = self._plan(tuple(layouts), vertex_ids)
        verts_out = None
        keypoints: dict[str, torch.Tensor] = {}
        if plan["template"] is not None:
            n = plan["template"].shape[-1]
            # vertex-minor layout [B, 3, n] throughout: every step below is one GEMM or a contiguous
            # elementwise pass (no per-vertex 3x3 bmm, no gather/scatter in the backward)
            rest_v = plan["template"] + (coeffs @ plan["blend"]).view(B, 3, n)
            T = torch.cat([rot, trn.unsqueeze(-1)], dim=-1)  # [B, G, 3, 4]
            # A[b, (i, j), v] = sum_g w[v, g] T[b, g, i, j]: one GEMM with the skinning weights
            A = (T.permute(0, 2, 3, 1).reshape(B * 12, -1) @ plan["weights_t"]).view(B, 3, 4, n)
            # homogeneous rest points: no slicing of A, so its backward needs no zero-filled buffers
            rest_h = torch.cat([rest_v, rest_v.new_ones(B, 1, n)], dim=1)  # [B, 4, n]
            posed = (A * rest_h.unsqueeze(1)).sum(2)  # [B, 3, n], output frame
            if layouts:
                # all layouts' vertex terms as one dense [sum K, n] regressor over the subset
                kv = (posed.reshape(B * 3, n) @ plan["regress_t"]).view(B, 3, -1).transpose(1, 2)
                for name, kv_l in zip(layouts, kv.split(plan["regress_sizes"], dim=1), strict=True):
                    jw = self.regressor(name).joint_weights.to(joints_out.dtype)
                    kp = kv_l + torch.einsum("kj,bjd->bkd", jw, joints_out)
                    keypoints[name] = kp.reshape(*batch, -1, 3)
            sel = plan["out"]
            if sel is not None:
                picked = posed[:, :, sel] if isinstance(sel, torch.Tensor) else posed[:, :, : int(sel)]
                verts_out = picked.transpose(1, 2).reshape(*batch, -1, 3).contiguous()
        else:
            for name in layouts:  # no vertex has weight: joint terms only
                jw = self.regressor(name).joint_weights.to(joints_out.dtype)
                keypoints[name] = torch.einsum("kj,bjd->bkd", jw, joints_out).reshape(*batch, -1, 3)
        return BodyOutput(joints=joints_out.reshape(*batch, -1, 3), vertices=verts_out, keypoints=keypoints)

    # ------------------------------------------------------------------ internals
    def _blend_coeffs(self, shape: torch.Tensor) -> torch.Tensor:
        """Blend-shape coefficients ``[B, Cb]``: anny's ``phenotype_blendshape_weights`` (then its compact
        projection), with each weight's product taken over the few variations it involves only."""
        from anny.models.model_data import PHENOTYPE_VARIATIONS
        from anny.utils.interpolation import linear_interpolation_coefficients

        phen = self.phenotype(shape)
        B = phen.shape[0]
        per_variation = {}
        for feature, variations in PHENOTYPE_VARIATIONS.items():
            if feature == "race":
                continue
            if feature in self.phenotype_labels:
                value = phen[:, self.phenotype_labels.index(feature)]
            else:
                value = phen.new_full((B,), 0.5)
            coeffs = linear_interpolation_coefficients(value, getattr(self, f"anchor_{feature}"),
                                                       extrapolate=False)
            per_variation.update({v: coeffs[:, i] for i, v in enumerate(variations)})
        third = phen.new_full((B,), 1.0 / 3.0)  # race values default to 0.5 each: weights 1/3
        per_variation.update({v: third for v in PHENOTYPE_VARIATIONS["race"]})
        phens = torch.stack([per_variation[v] for vs in PHENOTYPE_VARIATIONS.values() for v in vs], dim=1)
        phens = torch.cat([phens, phens.new_ones(B, 1)], dim=1)  # last column: the product's padding
        # explicit products: prod()'s backward (zero-safe cumprods) costs more than the forward; rows
        # gathered from [28, B] (index_select on dim 0) keep the backward an index_add of contiguous rows
        idx = self.pheno_factor_index
        factors = phens.T.contiguous().index_select(0, idx.T.reshape(-1)).view(idx.shape[1], idx.shape[0], B)
        w = factors[0]
        for f in factors[1:]:
            w = w * f
        w = w.T  # [B, K]
        w = w if self.pheno_proj is None else w @ self.pheno_proj
        if not self.local_changes:
            return w
        # anny's split of a local change into its incr/decr targets (relu each way)
        local = shape[:, len(ANNY_SHAPE_NAMES):]
        split = torch.stack([local.clamp(min=0), (-local).clamp(min=0)], dim=-1).reshape(B, -1)
        return torch.cat([w, split], dim=1)

    def _chain(self, heads: torch.Tensor, D: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Skinning transforms ``T_g = T_parent ∘ rot(D_g about h_g)``, ``T_root = [I | -h_root]``,
        one batched product per tree level (``[B, G, 3, 3]``, ``[B, G, 3]``)."""
        B, G = heads.shape[:2]
        eye = torch.eye(3, dtype=heads.dtype, device=heads.device)
        rot: list[torch.Tensor | None] = [eye.expand(B, 3, 3)] + [None] * (G - 1)
        trn: list[torch.Tensor | None] = [-heads[:, 0]] + [None] * (G - 1)
        # one gather into level order; per-level gathers would each cost a full-size zero fill in backward
        order = torch.as_tensor(self._level_order, device=heads.device)
        sizes = [len(lv) for lv in self._levels]
        D_levels = D[:, order - 1].split(sizes, dim=1)
        h_levels = heads[:, order].split(sizes, dim=1)
        for level, Dg, h in zip(self._levels, D_levels, h_levels, strict=True):
            Rp = torch.stack([rot[self.group_parent[g]] for g in level], 1)
            tp = torch.stack([trn[self.group_parent[g]] for g in level], 1)
            Rg = _mm(Rp, Dg)
            tg = _apply(Rp, h - _apply(Dg, h)) + tp
            for g, Rk, tk in zip(level, Rg.unbind(1), tg.unbind(1), strict=True):
                rot[g], trn[g] = Rk, tk
        return torch.stack(rot, 1), torch.stack(trn, 1)

    def _plan(self, layouts: tuple[str, ...], vertex_ids) -> dict:
        """The vertices to evaluate for these layouts and ids, with their rows of the model data (cached)."""
        # the same ids tensor (unmodified) maps straight to its plan: no device-to-host copy per forward
        fast = None
        if isinstance(vertex_ids, torch.Tensor) and not vertex_ids.is_inference():
            fast = (layouts, id(vertex_ids), vertex_ids._version, str(self.template.device))
            hit = self._plans.get(fast)
            if hit is not None and hit[0] is vertex_ids:
                return hit[1]
        key_ids = None if vertex_ids is None else torch.as_tensor(vertex_ids, dtype=torch.long).cpu()
        key = (layouts, None if key_ids is None else key_ids.numpy().tobytes(), str(self.template.device))
        plan = self._plans.get(key)
        if len(self._plans) > 64:
            self._plans.clear()
        if plan is None:
            plan = self._build_plan(layouts, key_ids)
        self._plans[key] = plan
        if fast is not None:
            self._plans[fast] = (vertex_ids, plan)  # holding the tensor keeps its id from being reused
        return plan

    def _build_plan(self, layouts: tuple[str, ...], key_ids: torch.Tensor | None) -> dict:
        dev = self.template.device
        n_out: int | torch.Tensor | None
        if key_ids is None:
            need = torch.arange(self.num_vertices, device=dev)
            n_out = self.num_vertices
        else:
            support = self.support_vertex_ids(layouts) if layouts else torch.zeros(0, dtype=torch.long,
                                                                                     device=dev)
            kid = key_ids.to(dev)
            if torch.unique(kid).numel() == kid.numel():
                # requested vertices first, in request order: the output is a slice, not a gather
                need = torch.cat([kid, support[~torch.isin(support, kid)]])
                n_out = kid.numel() if kid.numel() else None
            else:
                need = torch.unique(torch.cat([support, kid]))
                n_out = None
        local = torch.full((self.num_vertices,), -1, dtype=torch.long, device=dev)
        local[need] = torch.arange(need.numel(), device=dev)
        if key_ids is not None and n_out is None and key_ids.numel():
            n_out = local[key_ids.to(dev)]
        has = need.numel() > 0
        regs = [self.regressor(nm) for nm in layouts]
        reg_t = None
        if has and regs:
            rows = []
            for reg in regs:  # dense [K, n] from the sparse [K, M] terms (padding has weight 0)
                W = torch.zeros(reg.vertex_ids.shape[0], need.numel(), device=dev)
                k = torch.arange(reg.vertex_ids.shape[0], device=dev)[:, None].expand_as(reg.vertex_ids)
                W.index_put_((k.reshape(-1), local[reg.vertex_ids].clamp(min=0).reshape(-1)),
                             reg.vertex_weights.to(W.dtype).reshape(-1), accumulate=True)
                rows.append(W)
            reg_t = torch.cat(rows).T.contiguous()  # [n, sum K]
        plan = {
            "template": self.template[need].T.contiguous() if has else None,  # [3, n]
            "blend": self.blendshapes[:, need].transpose(1, 2).reshape(self.blendshapes.shape[0], -1)
            if has else None,  # [Cb, 3 n]
            "weights_t": self.skin_weights[need].T.contiguous() if has else None,  # [G, n]
            "regress_t": reg_t,
            "regress_sizes": [r.vertex_ids.shape[0] for r in regs],
            "out": n_out,
        }
        return plan

    def _rest_canonical(self, src) -> dict[str, torch.Tensor]:
        """Reference-shape rest mesh, group joints and all Anny bone heads, canonical frame, root at 0."""
        zero = torch.zeros(1, self.shape_dim)
        coeffs = self._blend_coeffs(zero)
        verts = self.template + torch.einsum("bc,cvd->bvd", coeffs, self.blendshapes)[0]
        heads = (self.heads_template + torch.einsum("bc,cgd->bgd", coeffs, self.heads_blend))[0]
        root = heads[0]
        n = self._num_pheno_coeffs  # zero shape: the local changes' coefficients are 0
        all_heads = src.template_bone_heads.float() + torch.einsum(
            "c,cgd->gd", coeffs[0, :n], src.bone_heads_blendshapes[:n].float())
        C = self.C
        return {
            "vertices": (verts - root) @ C.T,
            "joints": (heads - root) @ C.T,
            "all_heads": (all_heads - root) @ C.T,
        }


def build(spec: BodySpec) -> AnnyBody:
    """The embedded Anny on ``spec.device``; with ``spec.proportions``, ``ANNY_PROPORTIONS`` in its shape."""
    return AnnyBody(local_changes=ANNY_PROPORTIONS if spec.proportions else ()).to(spec.device)


def _checked_local_changes(src, labels: list[str], local_changes: Sequence[str]) -> list[str]:
    """``src``'s local-change labels, after checking it is the rig and phenotypes ``AnnyBody`` expects
    and has every one of ``local_changes``."""
    missing = [b for b in ANNY_POSED_BONES if b not in labels]
    if missing:
        raise RuntimeError(f"anny rig lacks bones {missing}; anny {getattr(src, 'config', '')}")
    if list(src.phenotype_labels) != list(ANNY_SHAPE_NAMES):
        raise RuntimeError(f"anny phenotypes {src.phenotype_labels} != {ANNY_SHAPE_NAMES}")
    src_local = list(getattr(src, "local_change_labels", []))
    unknown = [lab for lab in local_changes if lab not in src_local]
    if unknown:
        raise ValueError(f"anny source lacks local changes {unknown}; it has {len(src_local)}")
    if any(lab in ("african", "asian", "caucasian") for lab in src.phenotype_labels):
        raise RuntimeError("AnnyBody expects anny's default phenotypes (race held at its default)")
    return src_local


def _bone_groups(labels: list[str], parents: list[int]) -> tuple[list[int], dict[int, int], list[int]]:
    """Bone groups: the root, then the posed bones (body_pose order); every bone skins with its group.
    ``(group's bone index, group of each bone, parent group of each group (-1 for the root))``."""
    group_bones = [0] + [labels.index(b) for b in ANNY_POSED_BONES]
    group_of = {}
    for b in range(len(labels)):
        a = b
        while a not in group_bones:
            a = parents[a]
        group_of[b] = group_bones.index(a)
    group_parent = []
    for g, b in enumerate(group_bones):
        if g == 0:
            group_parent.append(-1)
            continue
        group_parent.append(group_of[parents[b]])
    return group_bones, group_of, group_parent


def _apply(R: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R @ v`` for ``[..., 3, 3]`` and ``[..., 3]`` (broadcast sums beat bmm on tiny matrices)."""
    return (R * v.unsqueeze(-2)).sum(-1)


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)


def _levels(parent: list[int]) -> list[list[int]]:
    depth = [0] * len(parent)
    for g in range(1, len(parent)):
        depth[g] = depth[parent[g]] + 1  # parents precede children
    return [[g for g in range(len(parent)) if depth[g] == d] for d in range(1, max(depth) + 1)]
