"""The fixed vertex subset that the vertex-consistency and vertex-regularisation terms compare.

Evaluating all vertices of the mesh every step dominates the cost of TTA
(13,718 for Anny, ×(views + 1) bodies × 200 steps). The vertex terms only need
the mesh's shape to be compared, so they use ``n`` vertices chosen by
farthest-point sampling on the rest mesh (rest pose, mean shape), starting
from vertex 0 (or the body model's own subset when it defines one): a
deterministic, roughly uniform cover of the surface, the same for every frame
and run with the same body model. ``vertex_subset = 0`` in ``TTAConfig`` uses
the full mesh instead (the ablation in tools/bench_tta.py --full-mesh).
"""

from __future__ import annotations

import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.geometry.sampling import farthest_point_sampling

_CACHE: dict[tuple[int, str, int, int], torch.Tensor] = {}


def consistency_vertex_ids(body_model: BodyModel, n: int) -> torch.Tensor:
    """``[n]`` int64 vertex indices (sorted) of the body model's fixed consistency subset.

    A body model that defines its own ``consistency_vertex_ids()`` (Anny: 256 skin vertices by
    farthest-point sampling, seeded near the root) is used when it has ``n`` vertices.
    """
    own = getattr(body_model, "consistency_vertex_ids", None)
    if callable(own):
        ids = own()
        if ids.numel() == n:
            return ids.to(torch.int64)
    key = (id(body_model), body_model.name, body_model.num_vertices, n)
    if key not in _CACHE:
        tensors = [*body_model.buffers(), *body_model.parameters()]
        device = tensors[0].device if tensors else None
        with torch.no_grad():
            z = body_model.zero_params(1, device=device)
            out = body_model(z["global_orient"], z["body_pose"], z["shape"], z["transl"], rotation="rotmat")
        rest = out.vertices[0].detach().cpu().double()
        _CACHE[key] = torch.sort(farthest_point_sampling(rest, n)).values
    return _CACHE[key]
