"""A synthetic SMPL-format model file (right keys, shapes and dtypes; seeded random numbers).

Lets the tests and tools/bench_body.py exercise the SMPL loader, ``smplx`` and the
SMPL-based backbones without the licensed model. The geometry is a crude skeleton-shaped point
cloud (each vertex jittered around its joint's bone, skinned mostly to that
joint) so that posed outputs stay finite and of human scale; it is not a body.

``write_fake_smpl(path)`` writes ``.pkl`` (latin-1 compatible pickle of numpy
arrays and a scipy sparse ``J_regressor``, as the official file) or ``.npz``
depending on the suffix. ``chumpy=True`` pickles ``shapedirs``/``v_template``
as chumpy ``Ch`` objects (the official file's layout) through a throw-away
stand-in module, so the loader's no-chumpy path is exercised.
"""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse

NUM_VERTICES = 6890
NUM_JOINTS = 24
NUM_FACES = 13776
NUM_POSE_BASIS = 207  # 23 joints x 9
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
# Rough SMPL rest-joint positions (metres, y up, x = body's left, z forward).
REST_JOINTS = np.array([
    [0.0, -0.22, 0.02], [0.06, -0.31, 0.0], [-0.06, -0.31, 0.0], [0.0, -0.11, -0.02],
    [0.1, -0.69, 0.0], [-0.1, -0.69, 0.0], [0.0, 0.02, 0.0], [0.09, -1.09, -0.04],
    [-0.09, -1.09, -0.04], [0.0, 0.07, 0.01], [0.12, -1.15, 0.08], [-0.12, -1.15, 0.08],
    [0.0, 0.29, -0.02], [0.08, 0.2, -0.01], [-0.08, 0.2, -0.01], [0.0, 0.36, 0.03],
    [0.17, 0.23, -0.02], [-0.17, 0.23, -0.02], [0.43, 0.21, -0.04], [-0.43, 0.21, -0.04],
    [0.69, 0.22, -0.04], [-0.69, 0.22, -0.04], [0.77, 0.21, -0.05], [-0.77, 0.21, -0.05],
])


def fake_smpl_data(seed: int = 0, num_betas: int = 10) -> dict[str, object]:
    """The arrays of a synthetic SMPL model (official key names, shapes and dtypes)."""
    rng = np.random.default_rng(seed)
    owner = rng.integers(0, NUM_JOINTS, NUM_VERTICES)
    parents = np.array(SMPL_PARENTS)
    child_end = REST_JOINTS.copy()
    for j in range(1, NUM_JOINTS):
        child_end[parents[j]] = REST_JOINTS[j]
    along = rng.uniform(0.0, 1.0, (NUM_VERTICES, 1))
    v_template = (REST_JOINTS[owner] * (1 - along) + child_end[owner] * along
                  + rng.normal(0.0, 0.04, (NUM_VERTICES, 3)))
    weights = np.zeros((NUM_VERTICES, NUM_JOINTS))
    weights[np.arange(NUM_VERTICES), owner] = 0.8
    par = np.where(parents[owner] < 0, owner, parents[owner])
    weights[np.arange(NUM_VERTICES), par] += 0.2
    J_dense = np.zeros((NUM_JOINTS, NUM_VERTICES))
    J_dense[owner, np.arange(NUM_VERTICES)] = 1.0
    J_dense /= J_dense.sum(axis=1, keepdims=True)
    kintree = np.stack([np.where(parents < 0, 4294967295, parents), np.arange(NUM_JOINTS)]).astype(np.int64)
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(0.0, 0.01, (NUM_VERTICES, 3, num_betas)),
        "posedirs": rng.normal(0.0, 0.001, (NUM_VERTICES, 3, NUM_POSE_BASIS)),
        "J_regressor": scipy.sparse.csc_matrix(J_dense),
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, NUM_VERTICES, (NUM_FACES, 3)).astype(np.uint32),
        "J": J_dense @ v_template,
        "bs_type": "lrotmin",
        "bs_style": "lbs",
    }


class _ChStandIn:
    """Pickles as ``chumpy.ch.Ch`` with the array in ``x`` (chumpy's own state layout)."""

    def __init__(self, x: np.ndarray) -> None:
        self.x = x


def write_fake_smpl(path: str | Path, seed: int = 0, num_betas: int = 10, chumpy: bool = False) -> Path:
    """Write a synthetic SMPL file to ``path`` (``.pkl`` or ``.npz``) and return the path."""
    path = Path(path)
    data = fake_smpl_data(seed, num_betas)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".npz":
        arrays = dict(data)
        arrays["J_regressor"] = data["J_regressor"].toarray()  # type: ignore[union-attr]
        np.savez(path, **arrays)
        return path
    if path.suffix != ".pkl":
        raise ValueError(f"fake SMPL file must end in .pkl or .npz, got {path}")
    if not chumpy:
        with open(path, "wb") as fh:
            pickle.dump(data, fh, protocol=2)
        return path
    mod_pkg, mod = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    _ChStandIn.__module__, _ChStandIn.__qualname__, _ChStandIn.__name__ = "chumpy.ch", "Ch", "Ch"
    mod.Ch = _ChStandIn  # type: ignore[attr-defined]
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = mod_pkg, mod
    try:
        data = dict(data)
        for key in ("shapedirs", "v_template"):
            data[key] = _ChStandIn(data[key])  # type: ignore[arg-type]
        with open(path, "wb") as fh:
            pickle.dump(data, fh, protocol=2)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
        _ChStandIn.__module__ = __name__
        _ChStandIn.__qualname__ = _ChStandIn.__name__ = "_ChStandIn"
    return path
