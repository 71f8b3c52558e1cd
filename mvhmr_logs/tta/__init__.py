"""Multi-view test-time adaptation: the virtual view, its losses and the alternating optimiser.

``batch = build_batch([(cameras, detections, estimates), ...], body_model)`` stacks frames into
``[F, V, ...]`` tensors with masks; ``run_tta(backbone, body_model, batch, config, mode, device)``
adapts them and returns a ``TTAResult`` (the fused body per frame, in ``world`` or a named
camera's frame). Faithful to the paper (Sec. 3.3-3.5 and its supplementary) except where noted:

- **Translation of the fused body.** The paper's virtual view is root-relative; its position
  "comes from the views". Per-view monocular depth is unreliable, so the output translation is
  solved so that the fused body's keypoints reproject onto the 2D observations of every
  calibrated camera (linear least squares with Huber re-weighting, ``translation.py``); the
  median of the views' own positions is the fallback. Calibration-free: the same solve in the
  reference camera alone.
- **L_virtual_2d (calibrated, ours; weight ``virtual_2d``, 0 in the paper's columns).** The virtual
  view also carries a world position of its root and is fitted, like the per-view bodies, to the
  2D observations, but of every calibrated camera at once (each camera's residual scaled to the
  distance it means at the subject, as in the triangulation). Per-view fits resolve depth from one view; the
  consensus of biased per-view poses is what the paper's virtual view follows, and on real footage
  that leaves the fused body a pixel or two off the views it never saw.
- **1-δ filter.** ``Std`` is read as the standard deviation of the joint's 6D samples about
  their mean (``sqrt(mean d²)``); taken as the standard deviation of the distances it keeps no
  view at all whenever the distances are equal (always with two views). See ``init.py``.
- **Norms.** Written out in ``losses.py``: per-point Euclidean 2D distance in crop units
  (px / box side), per-joint Frobenius distance of rotation matrices, Euclidean norm of shape
  differences, mean per-vertex distance of root-relative body-frame meshes (so the vertex terms
  measure pose and shape only, the same in both modes), all smoothed at zero.
- **Vertex subset.** The vertex terms compare a fixed 256-vertex subset (the body model's own
  farthest-point sample); ``vertex_subset=0`` uses the full mesh.
- **Alternation.** Exactly the paper's order (per-view step, then the virtual step against the
  updated views), arranged so that it costs no extra body evaluation (``optimise.py``).
- **Per-frame clipping** and a per-element optimiser (Adam) so frames never couple.
"""

from mvhmr_logs.tta.batch import FrameInput, KeypointGroup, TTABatch, build_batch
from mvhmr_logs.tta.losses import TERM_NAMES
from mvhmr_logs.tta.optimise import MODES, run_tta
from mvhmr_logs.tta.output import TTAResult

__all__ = [
    "MODES",
    "TERM_NAMES",
    "FrameInput",
    "KeypointGroup",
    "TTABatch",
    "TTAResult",
    "build_batch",
    "run_tta",
]
