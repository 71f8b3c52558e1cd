"""Keypoint regressors for Anny, defined on its rest mesh (reference shape, canonical frame).

Canonical frame: x = the body's left, y up, z forward, metres, root at 0;
``s = +1`` for the left side, ``-1`` for the right.

Where each point comes from:

* **COCO-17 and the 6 foot points**: Anny's own regressor (``anny/data/keypoints/coco.pth``,
  vertex weights; truncated to the heaviest vertices holding 99 % of each
  point's weight, renormalised), used for every layout's nose, eyes, ears, shoulders,
  elbows, wrists, hips, knees, ankles, big/small toes and heels.
* **BlazePose extras** (rules on the rest mesh, skin vertices only):
  ``*_pinky``/``*_index`` = the pinky / index MCP knuckles (heads of
  ``finger5-1``/``finger2-1``), ``*_thumb`` = the thumb MCP (head of
  ``finger1-2``; MediaPipe's "thumb #2 knuckle"), each as the mean of the 6 skin
  vertices nearest the bone head; ``*_foot_index`` = the most forward skin vertex
  in a 12 mm strip around the second toe (its tip); eye corners = the most
  forward skin vertex 16 mm (inner) / 18 mm (outer) beside the COCO eye point at
  its height; mouth corners = the most forward skin vertex 24 mm beside the
  midline, 35 mm below the COCO nose.
* **OpenPose-25 + 19** (HMR2's 44): COCO/feet as above, ``neck`` = the neck01
  joint, ``mid_hip`` and ``mpii_pelvis`` = the root joint, ``gt_*`` = the joint
  centres (heads of upperleg01, lowerleg01, foot, upperarm01, lowerarm01,
  wrist), ``lsp_neck`` = neck02, ``mpii_thorax`` = neck01, ``h36m_spine`` =
  spine03, ``lsp_head_top`` = the highest skin vertex, ``h36m_jaw`` = the most
  forward skin vertex on the midline 75 mm below the nose, ``h36m_head`` = the
  mean of the two COCO ear points.
* **anatomical35** (nearest anatomical equivalents of SynthPose's markers;
  one skin vertex each, on the named side): acromion (``*shoulder``) = nearest to
  10 cm above the humeral head; lateral/medial epicondyles = nearest to 10 cm
  beside the elbow joint, perpendicular to the upper arm in the frontal plane;
  radial (``*_lwrist``) / ulnar (``*_mwrist``) styloids = nearest to 8 cm beside
  the wrist joint along the pinky→index knuckle direction; knee and ankle
  markers = nearest to 12 cm / 10 cm (7 cm medially at the ankle) beside the
  joint; ASIS = the most forward vertex 7 cm above the hip joint, PSIS = the
  most backward 4.5 cm off the midline 10 cm above it; ``*_5meta`` = nearest to
  6 cm lateral of the fifth toe's base; ``*_toe`` = nearest to 8 cm above the
  second toe's base; ``*_big_toe`` = the big toe's tip; ``*_calc`` = the most
  backward vertex 4 cm below the ankle joint; ``sternum`` = the most forward
  midline vertex 3 cm below the clavicles' heads; C7, T6, T11, L2 = the most
  backward midline vertex at the height of neck01, spine02, spine03, spine04.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from mvhmr_logs.body.keypoints import COCO17, COCO_FEET, KeypointRegressor, get_layout
from mvhmr_logs.geometry.sampling import farthest_point_sampling
from mvhmr_logs.safe_pickle import load_torch

Term = tuple[list[int], list[float], dict[int, float]]
# Anny's COCO weights spread thinly over up to 4105 vertices (an ear); the heaviest vertices holding 99 %
# of each point's weight, renormalised, move the points by under a millimetre (tests/test_body_anny.py)
# and keep the vertex support of a layout small enough for subset evaluation to pay off.
_COCO_MASS = 0.99


def _coco_terms(base_mesh_vertex_indices: torch.Tensor) -> dict[str, Term]:
    from anny.paths import get_anny_root_dir

    data = load_torch(get_anny_root_dir() / "data" / "keypoints" / "coco.pth", "Anny's keypoint table")
    terms: dict[str, Term] = {}
    for name in COCO17 + COCO_FEET:
        w = data[name][base_mesh_vertex_indices].double()
        w = w / w.sum()
        order = torch.argsort(w, descending=True)
        keep = int((torch.cumsum(w[order], 0) < _COCO_MASS).sum()) + 1
        ids = order[:keep]
        ww = w[ids] / w[ids].sum()
        terms[name] = (ids.tolist(), ww.tolist(), {})
    return terms


class _Rules:
    """Vertex picking on the rest mesh (canonical frame)."""

    def __init__(self, verts: torch.Tensor, skin: torch.Tensor) -> None:
        self.v = verts.double()
        self.skin = skin

    def side_mask(self, s: float) -> torch.Tensor:
        return self.skin if s == 0 else self.skin & (self.v[:, 0] * s > 0.005)

    def nearest(self, target: torch.Tensor, s: float = 0.0, k: int = 1) -> Term:
        mask = self.side_mask(s)
        d = torch.linalg.norm(self.v - target.double(), dim=-1)
        d = torch.where(mask, d, torch.full_like(d, float("inf")))
        ids = torch.topk(d, k, largest=False).indices
        return ids.tolist(), [1.0 / k] * k, {}

    def extreme(self, x0: float, y0: float, axis: int, sign: float, win_x: float = 0.025,
                win_y: float = 0.025, s: float = 0.0) -> Term:
        """The vertex with the largest ``sign * coord[axis]`` within the ``(x0, y0)`` window."""
        m = self.side_mask(s) & ((self.v[:, 0] - x0).abs() < win_x) & ((self.v[:, 1] - y0).abs() < win_y)
        if not bool(m.any()):
            raise RuntimeError(f"anny layout rule found no vertex near x={x0:.3f}, y={y0:.3f}")
        score = torch.where(m, sign * self.v[:, axis], torch.full_like(self.v[:, 0], -float("inf")))
        return [int(torch.argmax(score))], [1.0], {}

    def point(self, term: Term) -> torch.Tensor:
        ids, w, _ = term
        return (self.v[ids] * torch.tensor(w, dtype=torch.float64)[:, None]).sum(0)


def _mix(a: Term, b: Term) -> Term:
    return a[0] + b[0], [0.5 * w for w in a[1]] + [0.5 * w for w in b[1]], {}


def _anatomical_terms(r: _Rules, H: dict[str, torch.Tensor]) -> dict[str, Term]:
    """The anatomical markers' terms (``anatomical35``), from the rest mesh and the bone heads ``H``."""
    t: dict[str, Term] = {}
    sides = (("left", "L", 1.0), ("right", "R", -1.0))
    for side, b, s in sides:
        p = side[0]
        xs = torch.tensor([s, 0.0, 0.0], dtype=torch.float64)
        up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        sh, el, wr = H[f"upperarm01.{b}"], H[f"lowerarm01.{b}"], H[f"wrist.{b}"]
        t[f"{p}shoulder"] = r.nearest(sh + 0.1 * up, s)
        d = (el - sh) / torch.linalg.norm(el - sh)
        out = xs - (xs @ d) * d
        out = out / torch.linalg.norm(out)
        t[f"{p}_lelbow"] = r.nearest(el + 0.1 * out, s)
        t[f"{p}_melbow"] = r.nearest(el - 0.1 * out, s)
        fa = (wr - el) / torch.linalg.norm(wr - el)
        u = H[f"finger2-1.{b}"] - H[f"finger5-1.{b}"]
        u = u - (u @ fa) * fa
        u = u / torch.linalg.norm(u)
        t[f"{p}_lwrist"] = r.nearest(wr + 0.08 * u, s)
        t[f"{p}_mwrist"] = r.nearest(wr - 0.08 * u, s)
        hip, kn, an = H[f"upperleg01.{b}"], H[f"lowerleg01.{b}"], H[f"foot.{b}"]
        t[f"{p}_ASIS"] = r.extreme(float(hip[0]), float(hip[1] + 0.07), 2, 1.0, s=s)
        t[f"{p}_PSIS"] = r.extreme(float(s * 0.045), float(hip[1] + 0.10), 2, -1.0, s=s)
        t[f"{p}_knee"] = r.nearest(kn + 0.12 * xs, s)
        t[f"{p}_mknee"] = r.nearest(kn - 0.12 * xs, s)
        t[f"{p}_ankle"] = r.nearest(an + 0.10 * xs, s)
        t[f"{p}_mankle"] = r.nearest(an - 0.07 * xs, s)
        t[f"{p}_5meta"] = r.nearest(H[f"toe5-1.{b}"] + 0.06 * xs, s)
        t[f"{p}_toe"] = r.nearest(H[f"toe2-1.{b}"] + 0.08 * up, s)
        bt = H[f"toe1-2.{b}"]
        t[f"{p}_big_toe"] = r.extreme(float(bt[0]), float(bt[1]), 2, 1.0, 0.012, 0.03, s)
        t[f"{p}_calc"] = r.extreme(float(an[0]), float(an[1] - 0.04), 2, -1.0, 0.015, 0.015, s)
    clav_y = 0.5 * float(H["clavicle.L"][1] + H["clavicle.R"][1])
    t["sternum"] = r.extreme(0.0, clav_y - 0.03, 2, 1.0, 0.015)
    for name, bone in (("C7", "neck01"), ("T6", "spine02"), ("T11", "spine03"), ("L2", "spine04")):
        t[name] = r.extreme(0.0, float(H[bone][1]), 2, -1.0, 0.015)
    return t


def build_anny_regressors(
    rest_vertices: torch.Tensor,
    rest_joints: torch.Tensor,
    joint_names: tuple[str, ...],
    all_bone_heads: dict[str, torch.Tensor],
    skin_mask: torch.Tensor,
    base_mesh_vertex_indices: torch.Tensor,
) -> dict[str, KeypointRegressor]:
    """Regressors for every layout in ``keypoints.LAYOUTS`` (see the module doc for the rules)."""
    r = _Rules(rest_vertices, skin_mask)
    H = {k: v.double() for k, v in all_bone_heads.items()}
    coco = _coco_terms(base_mesh_vertex_indices)
    J = len(joint_names)

    def joint(name: str) -> Term:
        return [], [], {joint_names.index(name): 1.0}

    sides = (("left", "L", 1.0), ("right", "R", -1.0))
    t: dict[str, Term] = dict(coco)
    nose = r.point(coco["nose"])
    for side, b, s in sides:
        eye = r.point(coco[f"{side}_eye"])
        t[f"{side}_eye_inner"] = r.extreme(float(eye[0] - s * 0.016), float(eye[1]), 2, 1.0, 0.004, 0.004)
        t[f"{side}_eye_outer"] = r.extreme(float(eye[0] + s * 0.018), float(eye[1]), 2, 1.0, 0.004, 0.004)
        t[f"mouth_{side}"] = r.extreme(float(s * 0.024), float(nose[1] - 0.035), 2, 1.0, 0.005, 0.005)
        t[f"{side}_pinky"] = r.nearest(H[f"finger5-1.{b}"], s, k=6)
        t[f"{side}_index"] = r.nearest(H[f"finger2-1.{b}"], s, k=6)
        t[f"{side}_thumb"] = r.nearest(H[f"finger1-2.{b}"], s, k=6)
        toe2 = H[f"toe2-1.{b}"]
        t[f"{side}_foot_index"] = r.extreme(float(toe2[0]), float(toe2[1]), 2, 1.0, 0.012, 0.04, s)
        for jn, bone in (("ankle", "foot"), ("knee", "lowerleg01"), ("hip", "upperleg01"),
                         ("wrist", "wrist"), ("elbow", "lowerarm01"), ("shoulder", "upperarm01")):
            t[f"gt_{side}_{jn}"] = joint(f"{bone}.{b}")
    t["neck"] = joint("neck01")
    t["mid_hip"] = joint("root")
    t["mpii_pelvis"] = joint("root")
    t["lsp_neck"] = joint("neck02")
    t["mpii_thorax"] = joint("neck01")
    t["h36m_spine"] = joint("spine03")
    top = torch.where(skin_mask, r.v[:, 1], torch.full_like(r.v[:, 1], -float("inf")))
    t["lsp_head_top"] = ([int(torch.argmax(top))], [1.0], {})
    t["h36m_jaw"] = r.extreme(0.0, float(nose[1] - 0.075), 2, 1.0, 0.006, 0.006)
    t["h36m_head"] = _mix(coco["left_ear"], coco["right_ear"])

    t.update(_anatomical_terms(r, H))

    build: Callable[[str], KeypointRegressor] = lambda layout: KeypointRegressor.from_terms(  # noqa: E731
        layout, [t[n] for n in get_layout(layout).names], J)
    from mvhmr_logs.body.keypoints import LAYOUTS

    return {name: build(name) for name in LAYOUTS}


def consistency_ids(rest_vertices: torch.Tensor, skin_mask: torch.Tensor, n: int = 256) -> torch.Tensor:
    """``n`` skin vertex ids by farthest-point sampling, seeded at the skin vertex nearest the root."""
    ids_all = torch.nonzero(skin_mask).flatten()
    pts = rest_vertices[ids_all].double()
    chosen = farthest_point_sampling(pts, n, start=int(torch.argmin(torch.linalg.norm(pts, dim=-1))))
    return torch.sort(ids_all[chosen]).values
