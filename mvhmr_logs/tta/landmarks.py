"""Landmark self-calibration: redefine the body model's keypoints where this run's detector puts them.

Why: a detector's landmark is not exactly the point the body model's regressor
defines by that name. On the shared 4-camera recording the triangulated
BlazePose ears sit 4–6 cm in front of and 2–3 cm inside Anny's COCO ear points,
the shoulders 1–2.5 cm higher and further back, the hips 1–3 cm lower. A fit to
such keypoints bends the body to meet the offsets, and the tracks' keypoints
disagree with the detections in a camera the fit never saw.

How (calibrated runs, cameras with extrinsics): a first fit of a sample of the
run's frame sets gives the fused mesh and skeleton per frame (world frame,
metres); every point of the detector's layout is triangulated by DLT from the
detections of the cameras the fit used. Each point is then re-solved as an
affine combination (weights sum to one) of its original vertices,
``NEIGHBOURS`` skin vertices spread over the rest mesh within ``RADIUS_M`` of
it and its ``JOINTS`` nearest skeleton joints, by least squares over the frames
with a ridge pull ``ridge`` (m², per frame) towards the original weights; a
second pass drops the frames whose residual exceeds ``OUTLIER_FACTOR`` times
the median. A point keeps its definition when it is seen in fewer than
``MIN_FRAMES`` frames, or when a definition solved on half the frames does not
meet the other half's targets at least ``MIN_GAIN`` closer than the old one
(two-fold cross-validation: an offset that is the fit's noise does not carry
over). Every layout naming a point gets the same new definition, so the
output's COCO points follow it; the skeleton joints (the body's pose, and
MPJPE) are never redefined.

Why so few anchors: the new point is, in effect, an offset in the frame of the
body part it sits on, a handful of degrees of freedom that a few dozen frames
pin down. With 48 vertices per point (tried) the solve also absorbs each frame's
fit error; on the shared recording both reach the same held-out-camera figures.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.body.keypoints import KeypointRegressor, get_layout
from mvhmr_logs.errors import writing_to
from mvhmr_logs.geometry.sampling import farthest_point_sampling
from mvhmr_logs.geometry.triangulation import triangulate_keypoints
from mvhmr_logs.types import CameraModel, Detections

NEIGHBOURS = 6
RADIUS_M = 0.06
JOINTS = 2
MIN_FRAMES = 8
OUTLIER_FACTOR = 3.0
MIN_GAIN = 0.1

FACE_POINTS = frozenset(
    {
        "nose",
        "left_eye_inner",
        "left_eye",
        "left_eye_outer",
        "right_eye_inner",
        "right_eye",
        "right_eye_outer",
        "left_ear",
        "right_ear",
        "mouth_left",
        "mouth_right",
    }
)
HIP_POINTS = frozenset({"left_hip", "right_hip"})
# Which of a layout's points may be redefined (TTAConfig.landmark_points). New hip points move the pelvis
# against the legs, and with it every root-relative joint, so the default leaves them (the demo's figures
# per scope: docs/notes/blazepose-fit-tta.md).
POINT_SCOPES = ("face", "all-but-hips", "all")


def scope_points(scope: str, layout: str) -> frozenset[str] | None:
    """The names of ``layout`` that ``scope`` (one of ``POINT_SCOPES``) lets be redefined; None: all."""
    names = frozenset(get_layout(layout).names)
    if scope == "face":
        return names & FACE_POINTS
    if scope == "all-but-hips":
        return names - HIP_POINTS
    if scope == "all":
        return None
    raise ValueError(f"unknown landmark point scope {scope!r}; choose one of {', '.join(POINT_SCOPES)}")


# (vertex ids, vertex weights, {skeleton joint index: weight}), as KeypointRegressor.from_terms takes
Term = tuple[list[int], list[float], dict[int, float]]


@dataclass(frozen=True)
class LandmarkCalibration:
    """New definitions of named points, and what they rest on.

    ``terms`` point name → its new regressor term (only the points redefined); ``frames`` the
    frame sets fitted; ``shift_mm`` point name → median distance (mm) between the old and the
    new point over those frames.
    """

    terms: Mapping[str, Term]
    frames: int
    shift_mm: Mapping[str, float]

    def summary(self) -> dict[str, Any]:
        """What run.json reports: the frames fitted and each redefined point's shift (mm)."""
        return {"frames": self.frames, "shift_mm": {k: round(v, 1) for k, v in self.shift_mm.items()}}

    def to_json(self) -> dict[str, Any]:
        return {
            **self.summary(),
            "terms": {
                k: [list(t[0]), list(t[1]), {str(j): a for j, a in t[2].items()}]
                for k, t in self.terms.items()
            },
        }

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> LandmarkCalibration:
        terms = {
            k: ([int(i) for i in t[0]], [float(w) for w in t[1]], {int(j): float(a) for j, a in t[2].items()})
            for k, t in data["terms"].items()
        }
        return LandmarkCalibration(terms, int(data["frames"]), dict(data["shift_mm"]))

    def save(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        with writing_to(tmp):
            tmp.write_text(json.dumps(self.to_json()))
            tmp.replace(path)

    @staticmethod
    def load(path: Path) -> LandmarkCalibration:
        return LandmarkCalibration.from_json(json.loads(path.read_text()))


def triangulated_targets(
    detections: Sequence[Detections],
    cameras: Mapping[str, CameraModel],
    views: Sequence[str],
    layout: str,
    min_confidence: float,
) -> np.ndarray:
    """``[F, K, 3]`` world points (metres, NaN where unseen) of the subject's ``layout`` points, per frame,
    triangulated from the cameras ``views`` (those with extrinsics)."""
    k = len(get_layout(layout))
    out = np.full((len(detections), k, 3), np.nan)
    for f, det in enumerate(detections):
        kps = {}
        for c in views:
            person = det.subject(c) if c in det.per_camera else None
            if person is not None and person.layout == layout and cameras[c].has_extrinsics:
                kps[c] = np.asarray(person.keypoints)
        if len(kps) >= 2:
            out[f] = triangulate_keypoints(cameras, kps, min_confidence)
    return out


def calibrate_landmarks(
    body_model: BodyModel,
    vertices: np.ndarray,
    joints: np.ndarray,
    targets: np.ndarray,
    layout: str,
    ridge: float,
    points: Collection[str] | None = None,
) -> LandmarkCalibration | None:
    """New definitions of ``layout``'s points from fitted bodies and where the cameras put the points.

    ``vertices`` ``[F, V, 3]`` (the full mesh), ``joints`` ``[F, J+1, 3]`` (the skeleton, root
    first) and ``targets`` ``[F, K, 3]`` (the triangulated detections, NaN where unseen), all
    metres in one frame per frame (the world). ``points``: the names that may be redefined (None:
    all of the layout's). None when no point is redefined.
    """
    reg = body_model.regressor(layout).to("cpu")
    rest_v, rest_j, skin = _rest(body_model)
    V = torch.as_tensor(vertices, dtype=torch.float64)
    J = torch.as_tensor(joints, dtype=torch.float64)
    X = torch.as_tensor(targets, dtype=torch.float64)
    # a frame whose fit failed (non-finite) teaches nothing
    fitted = torch.isfinite(V).all(dim=(1, 2)) & torch.isfinite(J).all(dim=(1, 2))
    terms: dict[str, Term] = {}
    shifts: dict[str, float] = {}
    for k, name in enumerate(get_layout(layout).names):
        ok = torch.isfinite(X[:, k]).all(-1) & fitted
        if int(ok.sum()) < MIN_FRAMES or (points is not None and name not in points):
            continue
        vids, jids, w0 = _support(reg, k, rest_v, rest_j, skin)
        A = torch.cat([V[ok][:, vids], J[ok][:, jids]], dim=1).transpose(1, 2)  # [N, 3, n]
        if not _predicts_better(A, X[ok, k], w0, ridge):
            continue
        w = _solve(A, X[ok, k], w0, ridge)
        shifts[name] = float(torch.linalg.norm(A @ (w - w0), dim=-1).median()) * 1000.0
        nv = len(vids)
        terms[name] = (
            vids.tolist(),
            w[:nv].tolist(),
            {int(j): float(a) for j, a in zip(jids, w[nv:], strict=True)},
        )
    if not terms:
        return None
    return LandmarkCalibration(terms, int(len(X)), shifts)


def apply_landmarks(body_model: BodyModel, calibration: LandmarkCalibration) -> None:
    """Give every layout of ``body_model`` that names a calibrated point its new definition."""
    new = {}
    for layout in body_model.layouts():
        names = get_layout(layout).names
        if not set(names) & set(calibration.terms):
            continue
        reg = body_model.regressor(layout).to("cpu")
        terms = [calibration.terms.get(n) or _term(reg, k) for k, n in enumerate(names)]
        new[layout] = KeypointRegressor.from_terms(layout, terms, reg.joint_weights.shape[1])
    body_model.replace_regressors(new)


def _term(reg: KeypointRegressor, k: int) -> Term:
    used = reg.vertex_weights[k] != 0
    joints = {j: float(a) for j, a in enumerate(reg.joint_weights[k].tolist()) if a != 0}
    return reg.vertex_ids[k][used].tolist(), reg.vertex_weights[k][used].tolist(), joints


def _rest(body_model: BodyModel) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rest mesh, rest skeleton (reference shape, canonical frame, float64, CPU) and the skin mask."""
    z = body_model.zero_params(1, device=body_model.faces.device)
    with torch.no_grad():
        out = body_model(z["global_orient"], z["body_pose"], z["shape"], z["transl"], vertex_ids=None)
    return out.vertices[0].double().cpu(), out.joints[0].double().cpu(), body_model.skin_vertex_mask().cpu()


def _support(
    reg: KeypointRegressor, k: int, rest_v: torch.Tensor, rest_j: torch.Tensor, skin: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Point ``k``'s candidate vertices and joints, and its original weights over them ``[n]`` (CPU)."""
    ids0, w0v, joints0 = _term(reg, k)
    ids0_t = torch.as_tensor(ids0, dtype=torch.long)
    w0v_t = torch.as_tensor(w0v, dtype=torch.float64)
    jw0 = torch.zeros(rest_j.shape[0], dtype=torch.float64)
    for j, a in joints0.items():
        jw0[j] = a
    p0 = (rest_v[ids0_t] * w0v_t[:, None]).sum(0) + (jw0[:, None] * rest_j).sum(0)
    d = torch.linalg.norm(rest_v - p0, dim=-1).masked_fill(~skin, float("inf"))
    vids = torch.unique(torch.cat([ids0_t, _spread(rest_v, d)]))
    dj = torch.linalg.norm(rest_j - p0, dim=-1)
    jids = torch.unique(
        torch.cat(
            [
                torch.topk(dj, JOINTS, largest=False).indices,
                torch.as_tensor(sorted(joints0), dtype=torch.long),
            ]
        )
    )
    pos = {int(v): i for i, v in enumerate(vids)}
    w0 = torch.zeros(len(vids) + len(jids), dtype=torch.float64)
    for v, a in zip(ids0, w0v, strict=True):
        w0[pos[v]] += a
    for i, j in enumerate(jids.tolist()):
        w0[len(vids) + i] = jw0[j]
    return vids, jids, w0


def _spread(rest_v: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """``NEIGHBOURS`` skin vertices spread evenly (farthest-point sampling, from the nearest) over those
    within ``RADIUS_M`` of the point (distances ``d``, inf off the skin), or its nearest ones."""
    near = torch.nonzero(d <= RADIUS_M).flatten()
    if len(near) <= NEIGHBOURS:
        return torch.topk(d, NEIGHBOURS, largest=False).indices
    return near[farthest_point_sampling(rest_v[near], NEIGHBOURS, start=int(torch.argmin(d[near])))]


def _predicts_better(A: torch.Tensor, b: torch.Tensor, w0: torch.Tensor, ridge: float) -> bool:
    """Two-fold cross-validation (even / odd frames): does a definition solved on one half meet the
    other half's targets (median distance) at least ``1 - MIN_GAIN`` times closer than the old one?"""
    even = torch.arange(len(b)) % 2 == 0
    new, old = [], []
    for fit, test in ((even, ~even), (~even, even)):
        w = _solve(A[fit], b[fit], w0, ridge)
        new.append(torch.linalg.norm(A[test] @ w - b[test], dim=-1))
        old.append(torch.linalg.norm(A[test] @ w0 - b[test], dim=-1))
    return float(torch.cat(new).median()) <= (1.0 - MIN_GAIN) * float(torch.cat(old).median())


def _solve(A: torch.Tensor, b: torch.Tensor, w0: torch.Tensor, ridge: float) -> torch.Tensor:
    """``argmin_w sum_f |A_f w - b_f|² + ridge N |w - w0|²`` subject to ``sum(w) = 1``; ``A`` ``[N, 3, n]``,
    ``b`` ``[N, 3]``; refitted once without the frames whose residual exceeds ``OUTLIER_FACTOR`` x median.

    Frames with a non-finite value take no part. The normal equations are solved by pseudo-inverse, so a
    degenerate system (no frame left, collinear supports, ``ridge`` 0) gives the minimum-norm answer,
    and where even that has no finite step onto ``sum(w) = 1`` the original weights ``w0`` stay."""
    keep = torch.isfinite(A).all(dim=(1, 2)) & torch.isfinite(b).all(dim=-1)
    one = torch.ones_like(w0)
    w = w0
    for _ in range(2):
        if not bool(keep.any()):
            return w
        Ak, bk = A[keep].reshape(-1, A.shape[-1]), b[keep].reshape(-1)
        mu = ridge * int(keep.sum())
        M = Ak.T @ Ak + mu * torch.eye(len(w0), dtype=A.dtype)
        Mg, M1 = _solve_symmetric(M, torch.stack([Ak.T @ bk + mu * w0, one], dim=1)).unbind(1)
        step = one @ M1
        if not bool(torch.isfinite(step)) or abs(float(step)) < 1e-12:
            return w
        w = Mg - (one @ Mg - 1.0) / step * M1  # the Lagrange step onto sum(w) = 1
        residual = torch.linalg.norm(A @ w - b, dim=-1)
        keep = keep & (residual <= OUTLIER_FACTOR * residual[keep].median())
    return w


def _solve_symmetric(M: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``M⁻¹ rhs`` for a symmetric positive semi-definite ``M``; the minimum-norm least-squares answer
    (pseudo-inverse) where ``M`` is singular."""
    try:
        return torch.linalg.solve(M, rhs)
    except torch.linalg.LinAlgError:
        return torch.linalg.pinv(M, hermitian=True) @ rhs
