"""The one body-model interface every body model implements (Anny, SMPL).

Frames and units: the model's canonical body frame, metres; ``transl`` moves
the posed body in the output frame. Rotations may be given as rotation
matrices ``[..., 3, 3]``, 6D ``[..., 6]`` (Zhou et al., first two columns) or
axis-angle ``[..., 3]``; say which with ``rotation=``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from mvhmr_logs.body.keypoints import COCO17, KeypointRegressor

ROTATION_FORMATS = ("rotmat", "6d", "axis_angle")


@dataclass
class BodyOutput:
    """What a forward pass returns, batched over the inputs' leading dims ``[...]``.

    ``joints`` ``[..., J+1, 3]`` the skeleton joints (root first, then the posed
    joints in ``body_pose_joint_names`` order); ``vertices`` ``[..., V', 3]``
    (all vertices, or only ``vertex_ids`` when given, in that order; None when
    ``vertex_ids=()``); ``keypoints`` maps each requested layout name to
    ``[..., K, 3]``. All metres, in the output frame.
    """

    joints: torch.Tensor
    vertices: torch.Tensor | None
    keypoints: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass(frozen=True)
class BodySpec:
    """What a body model is built from (each body module exposes ``build(spec)``).

    ``smpl_model_path``: SMPL's model file (``.pkl``/``.npz``, or a folder holding
    ``SMPL_NEUTRAL.pkl``/``.npz``); ``proportions``: Anny's shape also holds the limb and back
    proportions; ``device``: where the model's tensors live.
    """

    smpl_model_path: str | Path | None = None
    device: str | torch.device = "cpu"
    proportions: bool = False


class BodyModel(torch.nn.Module, ABC):
    """A differentiable parametric body: (global_orient, body_pose, shape, transl) → mesh.

    Implementations set the class/instance attributes below; everything runs
    float32 on whatever device the module was moved to.
    """

    name: str
    num_body_joints: int  # J: posed joints, excluding the root
    shape_dim: int  # S
    num_vertices: int  # V
    body_pose_joint_names: tuple[str, ...]
    shape_names: tuple[str, ...]

    # Set by implementations: a ``_faces`` buffer ([F, 3] int64), ``_regressors`` (layout → regressor)
    # an empty ``_on_device`` dict (regressors moved to the model's device, filled on first use) and a
    # ``_plans`` dict (whatever the forward caches per layouts and vertex ids).
    _faces: torch.Tensor
    _regressors: dict[str, KeypointRegressor]
    _on_device: dict[tuple[str, str], KeypointRegressor]
    _plans: dict

    @property
    def faces(self) -> torch.Tensor:
        """``[F, 3]`` int64 triangle vertex indices."""
        return self._faces

    def layouts(self) -> tuple[str, ...]:
        """Names of the keypoint layouts this model has regressors for."""
        return tuple(self._regressors)

    def regressor(self, layout: str) -> KeypointRegressor:
        """The keypoint regressor of ``layout``, on the model's device (moved once, then cached)."""
        if layout not in self._regressors:
            raise KeyError(f"{self.name} has no regressor for layout {layout!r}; has {self.layouts()}")
        key = (layout, str(self._faces.device))
        if key not in self._on_device:
            self._on_device[key] = self._regressors[layout].to(self._faces.device)
        return self._on_device[key]

    def replace_regressors(self, regressors: dict[str, KeypointRegressor]) -> None:
        """Redefine the given layouts' points (e.g. self-calibrated landmarks) for this instance."""
        unknown = set(regressors) - set(self._regressors)
        if unknown:
            raise KeyError(f"{self.name} has no layout(s) {sorted(unknown)}")
        # new dicts, not cleared ones: a shallow copy of the model keeps the originals intact
        self._regressors = {**self._regressors, **regressors}
        self._on_device = {}
        self._plans = {}

    def skin_vertex_mask(self) -> torch.Tensor:
        """``[V]`` bool: the vertices on the body's surface (a model with helper geometry overrides this)."""
        return torch.ones(self.num_vertices, dtype=torch.bool, device=self._faces.device)

    def support_vertex_ids(self, layouts: Sequence[str]) -> torch.Tensor:
        """Sorted vertex ids the given layouts' regressors read (int64, on the model's device)."""
        ids = [self.regressor(n).used_vertex_ids() for n in layouts]
        if not ids:
            return torch.zeros(0, dtype=torch.long, device=self._faces.device)
        return torch.unique(torch.cat(ids))

    def standing_height(self, shape: torch.Tensor) -> torch.Tensor:
        """Standing height ``[B]`` (metres) of the bodies with shapes ``shape`` ``[B, S]``: the extent
        of the rest pose's skin along its up axis, from the mid-ankle to the nose (COCO points)."""
        params = self.zero_params(shape.shape[0], device=shape.device)
        out = self.forward(
            params["global_orient"], params["body_pose"], shape, params["transl"], layouts=("coco17",)
        )
        names = ("nose", "left_ankle", "right_ankle")
        nose, left, right = (out.keypoints["coco17"][:, COCO17.index(n)] for n in names)
        up = nose - (left + right) / 2
        up = up / torch.linalg.vector_norm(up, dim=-1, keepdim=True)
        along = (out.vertices[:, self.skin_vertex_mask()] * up[:, None]).sum(-1)
        return along.amax(1) - along.amin(1)

    @abstractmethod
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
        """Pose the body.

        ``global_orient`` ``[..., 3, 3]`` / ``[..., 6]`` / ``[..., 3]``,
        ``body_pose`` ``[..., J, (3, 3)|6|3]``, ``shape`` ``[..., S]``,
        ``transl`` ``[..., 3]`` metres. Only the vertices that the requested
        layouts and ``vertex_ids`` need are evaluated when the model can do so.
        """

    @property
    def monocular_shape_dim(self) -> int:
        """How many leading ``shape`` values one view's fit estimates; the rest (a subject's
        proportions, Anny's local changes) stay at zero there and only a multi-view fit moves them."""
        return self.shape_dim

    def zero_params(self, *batch: int, device: torch.device | str | None = None) -> dict[str, torch.Tensor]:
        """Rest pose and mean shape as rotation matrices, for ``batch`` leading dims."""
        eye = torch.eye(3, device=device)
        return {
            "global_orient": eye.expand(*batch, 3, 3).clone(),
            "body_pose": eye.expand(*batch, self.num_body_joints, 3, 3).clone(),
            "shape": torch.zeros(*batch, self.shape_dim, device=device),
            "transl": torch.zeros(*batch, 3, device=device),
        }
