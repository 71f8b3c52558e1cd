"""The fixed parts of one TTA run (``TTAProblem``): the masks, the observations each loss reads, and
the evaluation of the per-view and the virtual bodies, shared by the optimiser (``optimise.py``) and
the fused body's placement (``fused.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from mvhmr_logs.backbones.base import Backbone, DecodedBody
from mvhmr_logs.body.base import BodyModel, BodyOutput
from mvhmr_logs.config import TTAConfig
from mvhmr_logs.geometry.projection import projection_matrix
from mvhmr_logs.geometry.rotations import sixd_to_rotmat
from mvhmr_logs.geometry.triangulation import reject_inconsistent_views
from mvhmr_logs.tta.batch import TTABatch
from mvhmr_logs.tta.losses import BodyQuantities, project, view_losses, virtual_losses
from mvhmr_logs.tta.temporal import TemporalLinks, acceleration_term
from mvhmr_logs.tta.translation import rays_from_pixels, robust_combination, solve_translation
from mvhmr_logs.tta.vertices import consistency_vertex_ids


def places_virtual_body(config: TTAConfig, calibrated: bool) -> bool:
    """Whether a run places the virtual body in the world (our L_virtual_2d): calibrated, the term on,
    a virtual view there."""
    return (
        calibrated
        and config.weights.virtual_2d > 0
        and config.use_virtual_view
        and config.init_strategy != "none"
    )


class TTAProblem:
    """The fixed parts of one TTA run: masks, observations, the evaluation of bodies."""

    def __init__(
        self,
        backbone: Backbone,
        body_model: BodyModel,
        batch: TTABatch,
        config: TTAConfig,
        calibrated: bool,
        links: TemporalLinks | None = None,
    ):
        self.backbone, self.body, self.batch, self.config, self.calibrated = (
            backbone,
            body_model,
            batch,
            config,
            calibrated,
        )
        self.mask = batch.view_mask
        self.orient_mask = batch.view_mask & batch.has_extrinsics if calibrated else batch.view_mask
        thr = config.confidence_threshold
        self.groups = [
            (g.layout, g.term, g.uv, ((g.conf > thr) & self.mask[..., None]).to(g.uv.dtype))
            for g in batch.groups
        ]
        if calibrated and config.view_outlier > 0:
            self.groups = self._without_inconsistent_views(self.groups, config.view_outlier)
        self.loss_layouts = [
            layout
            for layout, term, _, _ in self.groups
            if (config.use_keypoints if term == "kp" else config.use_anatomical)
        ]
        self.all_layouts = [layout for layout, _, _, _ in self.groups]
        # Our calibrated L_virtual_2d: the virtual body, placed in the world at ``v_root``, seen by
        # every camera with extrinsics.
        self.virtual_2d = places_virtual_body(config, calibrated)
        has_ext = self.orient_mask[..., None].to(batch.kp_scale.dtype)
        # L_virtual_2d's per-view scales (px), set by scale_world_terms once the subject is placed; the
        # box sides stay where a view has no extrinsics (its weights are zero there).
        self.world_scale = batch.kp_scale
        self.world_groups = [
            (layout, term, uv, w * has_ext)
            for layout, term, uv, w in self.groups
            if layout in self.loss_layouts
        ]
        # The factor on the virtual view's consistency terms per frame [F]: config.virtual_con_triangulated
        # where L_virtual_2d sees the subject in two calibrated cameras or more, else the paper's 1.
        seen = torch.zeros_like(self.mask)
        for _, _, _, w in self.world_groups:
            seen = seen | (w > 0).any(-1)
        # The temporal term (tta/temporal.py) ties the placed virtual bodies: calibrated, with L_virtual_2d.
        self.links = (
            links.to(batch.view_mask.device)
            if links is not None and self.virtual_2d and config.weights.temporal > 0 and links.any
            else None
        )
        triangulated = (seen.sum(1) >= 2) & self.virtual_2d
        self.virtual_tie = torch.where(
            triangulated, torch.full_like(batch.kp_scale[:, 0], config.virtual_con_triangulated), 1.0
        )
        needs_verts = config.use_consistency or config.use_regulariser or config.use_virtual_view
        if not needs_verts:
            self.vertex_ids: torch.Tensor | None | tuple = ()
        elif config.vertex_subset and config.vertex_subset > 0:
            self.vertex_ids = consistency_vertex_ids(body_model, config.vertex_subset).to(
                batch.view_mask.device
            )
        else:
            self.vertex_ids = None

    def _without_inconsistent_views(
        self, groups: list[tuple[str, str, torch.Tensor, torch.Tensor]], max_residual: float
    ) -> list[tuple[str, str, torch.Tensor, torch.Tensor]]:
        """``groups`` with each point's calibrated views that disagree with the others' triangulation
        by more than ``max_residual`` box sides dropped (``reject_inconsistent_views``)."""
        b = self.batch
        P = projection_matrix(b.K_cam, b.R_world_to_cam, b.t_world_to_cam)
        calibrated = self.orient_mask[..., None].to(b.kp_scale.dtype)
        limit = (max_residual * b.kp_scale)[..., None].to(torch.float64)
        out = []
        for layout, term, uv, w in groups:
            kept = reject_inconsistent_views(P, uv, w * calibrated, limit)
            out.append((layout, term, uv, torch.where(calibrated > 0, kept.to(w.dtype), w)))
        return out

    def views(self, state: dict[str, torch.Tensor], layouts: Sequence[str] | None = None) -> BodyQuantities:
        """Decode and pose every view ``[F, V, ...]``: camera-frame keypoints, body-frame vertices."""
        dec = self.backbone.decode(state)
        out = self.body(
            dec.global_orient,
            dec.body_pose,
            dec.shape,
            dec.transl,
            rotation="rotmat",
            layouts=tuple(self.loss_layouts if layouts is None else layouts),
            vertex_ids=self.vertex_ids,
        )
        return self._view_quantities(dec, out)

    def _view_quantities(self, dec: DecodedBody, out: BodyOutput) -> BodyQuantities:
        verts = None
        if out.vertices is not None:
            # R^T (v − root): root-relative, body frame (row-vector form).
            verts = (out.vertices - out.joints[..., :1, :]) @ dec.global_orient
        orient_world = (
            self.batch.R_world_to_cam.transpose(-1, -2) @ dec.global_orient if self.calibrated else None
        )
        return BodyQuantities(
            orient=dec.global_orient,
            orient_world=orient_world,
            pose=dec.body_pose,
            shape=dec.shape,
            verts=verts,
            keypoints=dict(out.keypoints),
            transl=dec.transl,
            root=out.joints[..., 0, :],
        )

    def virtual(
        self,
        orient6: torch.Tensor,
        pose6: torch.Tensor,
        shape: torch.Tensor,
        root: torch.Tensor | None = None,
    ) -> BodyQuantities:
        """The virtual view's body-frame vertices (identity orientation, zero translation) and, for
        L_virtual_2d, its keypoints in the world with the root joint at ``root`` ``[F, 3]`` metres."""
        pose = sixd_to_rotmat(pose6)
        orient = sixd_to_rotmat(orient6)
        with_kp = self.virtual_2d and root is not None
        out = None
        if self._virtual_posed(root):
            F = pose.shape[0]
            eye = torch.eye(3, dtype=pose.dtype, device=pose.device).expand(F, 3, 3)
            out = self.body(
                eye,
                pose,
                shape,
                None,
                rotation="rotmat",
                layouts=tuple(self.loss_layouts) if with_kp else (),
                vertex_ids=self.vertex_ids,
            )
        return self._virtual_quantities(orient, pose, shape, root, out)

    def _virtual_posed(self, root: torch.Tensor | None) -> bool:
        """Whether the virtual body needs posing at all (vertex terms, or L_virtual_2d's keypoints)."""
        return self.vertex_ids != () or (self.virtual_2d and root is not None)

    def _virtual_quantities(
        self,
        orient: torch.Tensor,
        pose: torch.Tensor,
        shape: torch.Tensor,
        root: torch.Tensor | None,
        out: BodyOutput | None,
    ) -> BodyQuantities:
        verts = None
        keypoints: dict[str, torch.Tensor] = {}
        joints = None
        if out is not None:
            root_body = out.joints[:, :1, :]
            if out.vertices is not None:
                verts = out.vertices - root_body
            if self.virtual_2d and root is not None:
                keypoints = {
                    name: (kp - root_body) @ orient.transpose(-1, -2) + root[:, None]
                    for name, kp in out.keypoints.items()
                }
                if self.links is not None:
                    joints = (out.joints - root_body) @ orient.transpose(-1, -2) + root[:, None]
        return BodyQuantities(
            orient=orient,
            orient_world=orient if self.calibrated else None,
            pose=pose,
            shape=shape,
            verts=verts,
            keypoints=keypoints,
            joints=joints,
        )

    def views_and_virtual(
        self,
        state: dict[str, torch.Tensor],
        orient6: torch.Tensor,
        pose6: torch.Tensor,
        shape: torch.Tensor,
        root: torch.Tensor | None,
    ) -> tuple[BodyQuantities, BodyQuantities]:
        """``views(state)`` and ``virtual(orient6, pose6, shape, root)`` from one evaluation of the body
        model over the ``F·V + F`` bodies: a TTA step costs mostly its number of calls, not its size."""
        if not self._virtual_posed(root):
            return self.views(state), self.virtual(orient6, pose6, shape, root)
        dec = self.backbone.decode(state)
        pose, orient = sixd_to_rotmat(pose6), sixd_to_rotmat(orient6)
        F, V = self.batch.num_frames, self.batch.num_views
        eye = torch.eye(3, dtype=pose.dtype, device=pose.device).expand(F, 3, 3)
        n = F * V
        lead = dec.global_orient.shape[:2]
        out = self.body(
            torch.cat([dec.global_orient.reshape(n, 3, 3), eye]),
            torch.cat([dec.body_pose.reshape(n, *dec.body_pose.shape[2:]), pose]),
            torch.cat([dec.shape.reshape(n, -1), shape.to(dec.shape.dtype)]),
            torch.cat([dec.transl.reshape(n, 3), torch.zeros_like(dec.transl.reshape(n, 3)[:F])]),
            rotation="rotmat",
            layouts=tuple(self.loss_layouts),
            vertex_ids=self.vertex_ids,
        )

        def part(x: torch.Tensor | None, views: bool) -> torch.Tensor | None:
            if x is None:
                return None
            return x[:n].reshape(*lead, *x.shape[1:]) if views else x[n:]

        split = [
            BodyOutput(
                joints=part(out.joints, views),
                vertices=part(out.vertices, views),
                keypoints={k: part(v, views) for k, v in out.keypoints.items()},
            )
            for views in (True, False)
        ]
        virtual = self._virtual_quantities(orient, pose, shape, root, split[1])
        return self._view_quantities(dec, split[0]), virtual

    def view_terms(self, q: BodyQuantities, q0: BodyQuantities) -> torch.Tensor:
        groups = [g for g in self.groups if g[0] in self.loss_layouts]
        return view_losses(
            q,
            q0,
            view_mask=self.mask,
            orient_mask=self.orient_mask,
            K=self.batch.K_view,
            groups=groups,
            kp_scale=self.batch.kp_scale,
            config=self.config,
            calibrated=self.calibrated,
        )

    def scale_world_terms(self, root: torch.Tensor) -> None:
        """L_virtual_2d's per-view scales ``[F, V]`` px for a subject whose root is at ``root`` ``[F, 3]``
        (world metres): each camera's pixels per metre at the subject (focal length over depth) times
        the subject's size in metres (the calibrated views' mean box side over their pixels per
        metre). A residual then counts by the distance it means at the body, in fractions of the
        body's size (the per-view 2D terms' crop units, so ``virtual_2d`` and ``kp`` stay comparable),
        whatever each camera's distance and resolution, as in the triangulation
        (``geometry/triangulation.py``): a detector's errors grow with the person's size in the image.

        Why not every camera's pixel alike: a pixel least-squares triangulation predicts held-out
        cameras slightly worse than the metre one, and for the tracks the two are within the
        run-to-run noise (docs/notes/code-figures.md).
        """
        b = self.batch
        depth = (b.R_world_to_cam @ root[:, None, :, None])[..., 0][..., 2] + b.t_world_to_cam[..., 2]
        px_per_m = b.K_cam[..., 0, 0] / depth.clamp_min(0.1)
        ext = self.orient_mask.to(px_per_m.dtype)
        size_m = (b.kp_scale / px_per_m * ext).sum(1, keepdim=True) / ext.sum(1, keepdim=True).clamp_min(1.0)
        self.world_scale = torch.where(self.orient_mask, px_per_m * size_m, self.world_scale)

    def virtual_terms(self, qv: BodyQuantities, q: BodyQuantities) -> torch.Tensor:
        return virtual_losses(
            qv,
            q,
            view_mask=self.mask,
            orient_mask=self.orient_mask,
            config=self.config,
            calibrated=self.calibrated,
            world_groups=self.world_groups,
            cameras=(self.batch.R_world_to_cam, self.batch.t_world_to_cam, self.batch.K_cam),
            kp_scale=self.world_scale,
            tie=self.virtual_tie,
            temporal=self.temporal_term(qv),
        )

    def temporal_term(self, qv: BodyQuantities) -> torch.Tensor | None:
        """The temporal term of the virtual bodies ``qv`` ``[F]`` (tta/temporal.py), or None when off."""
        if self.links is None or qv.joints is None:
            return None
        return acceleration_term(qv.joints, self.links)

    def observations(self, keypoints: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """Every group's observations against one body's points per frame: uv ``[F, V, K, 2]``,
        weight ``[F, V, K]``, points ``[F, K, 3]`` (``keypoints`` layout → ``[F, K_layout, 3]``)."""
        F, V = self.batch.num_frames, self.batch.num_views
        obs = [(uv, w, keypoints[layout]) for layout, _, uv, w in self.groups]
        dev, dt = self.batch.kp_scale.device, self.batch.kp_scale.dtype
        if not obs:
            return (
                torch.zeros(F, V, 0, 2, device=dev, dtype=dt),
                torch.zeros(F, V, 0, device=dev, dtype=dt),
                torch.zeros(F, 0, 3, device=dev, dtype=dt),
            )
        return (
            torch.cat([o[0] for o in obs], dim=2),
            torch.cat([o[1] for o in obs], dim=2),
            torch.cat([o[2] for o in obs], dim=1),
        )

    def world_translation(
        self, points: torch.Tensor, uv: torch.Tensor, w: torch.Tensor, t_prior: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The world translation ``[F, 3]`` that puts ``points`` ``[F, K, 3]`` (world frame, zero
        translation) onto the observations of every camera with extrinsics, and whether it was solved."""
        batch = self.batch
        F, V, Kn = batch.num_frames, batch.num_views, points.shape[1]
        R, tc, Kc = batch.R_world_to_cam, batch.t_world_to_cam, batch.K_cam
        wm = w * self.orient_mask[..., None].to(w.dtype)
        return solve_translation(
            points[:, None].expand(F, V, Kn, 3).reshape(F, V * Kn, 3),
            R[:, :, None].expand(F, V, Kn, 3, 3).reshape(F, V * Kn, 3, 3),
            tc[:, :, None].expand(F, V, Kn, 3).reshape(F, V * Kn, 3),
            rays_from_pixels(uv, Kc).reshape(F, V * Kn, 2),
            wm.reshape(F, V * Kn),
            t_prior,
        )

    def world_roots(self, q: BodyQuantities) -> torch.Tensor:
        """Robust combination ``[F, 3]`` of the views' root joints moved to the world (calibrated)."""
        R, tc = self.batch.R_world_to_cam, self.batch.t_world_to_cam
        roots_world = (R.transpose(-1, -2) @ (q.root - tc)[..., None])[..., 0]
        return robust_combination(roots_world, self.orient_mask)

    def placed_root(
        self, orient6: torch.Tensor, pose6: torch.Tensor, shape: torch.Tensor, q: BodyQuantities
    ) -> torch.Tensor:
        """World position ``[F, 3]`` of the root joint of the virtual body (calibrated) placed by
        ``world_translation``; the starting point of L_virtual_2d's ``root``."""
        orient, pose = sixd_to_rotmat(orient6), sixd_to_rotmat(pose6)
        zero = torch.zeros(orient.shape[0], 3, dtype=shape.dtype, device=shape.device)
        placed = self.body(
            orient, pose, shape, zero, rotation="rotmat", layouts=tuple(self.all_layouts), vertex_ids=()
        )
        uv, w, P = self.observations(dict(placed.keypoints))
        root0 = placed.joints[:, 0]
        transl, _ = self.world_translation(P, uv, w, self.world_roots(q) - root0)
        return root0 + transl

    def reprojection_px(self, keypoints_cam: dict[str, torch.Tensor], K: torch.Tensor) -> torch.Tensor:
        """Mean pixel error ``[F, V]`` over kept observations of every group (NaN where none)."""
        num = torch.zeros_like(self.batch.kp_scale)
        den = torch.zeros_like(self.batch.kp_scale)
        for layout, _, uv, w in self.groups:
            err = torch.linalg.vector_norm(project(keypoints_cam[layout], K) - uv, dim=-1)
            num = num + (err * w).sum(-1)
            den = den + w.sum(-1)
        return torch.where(den > 0, num / den.clamp_min(1.0), torch.full_like(num, float("nan")))
