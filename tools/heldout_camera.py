"""Held-out-camera check: are our tracks at least as good as plain DLT in a view they never saw?

For each camera C of a calibrated recording in turn:

1. ``process`` the recording with the other cameras only (``--cameras``);
2. project the tracked world COCO joints into C (its K, distortion, R, t);
3. compare with C's own detections (the detector + subject selection run on
   all cameras once, the same as ``process`` does), keypoints with confidence
   >= 0.5, COCO joints named in the detector's layout;
4. beside it, triangulate the other cameras' detections of the same joints by
   DLT (confidence-weighted, undistorted pixels) and project those into C.

Reports, per held-out camera, the median over frame sets of the per-frame-set
median pixel error, for both, and how many frame sets got a track row; then the
same over the 12 body joints only (shoulders to ankles, no face points), and
per joint the median error over all held-out cameras and frame sets.

Why the body-joint figure: a detector's face points are partly view-dependent
guesses (BlazePose places an ear it cannot see near the head's silhouette), so
their DLT lands inside the head, where no body surface is; triangulation
reproduces such biases in an unseen view, a body model cannot.

    python tools/heldout_camera.py ../shared/data/pose2sim_single_foxglove.mcap --out heldout/ [--steps N]
        [--held cam03,cam04] [--smooth-hz 6] [--config FILE.toml] [--[no-]flip-test]

``--config`` runs every held-out ``process`` with that settings file (as ``process --config``: ``[tta]``
and ``[tta.weights]`` included), to score a setting against the same DLT baseline.

Beside each gap (tracks minus DLT, median px over the frame sets both cover) is its 95 % interval from a
moving-block bootstrap (mvhmr_logs/eval/intervals.py; runs of 10 frame sets, since consecutive frame
sets are not independent): a gap whose interval holds 0 is within what these frame sets can tell apart.

``--smooth-hz`` also scores each run's tracks after ``mvhmr-logs smooth`` (zero-lag Butterworth)
at that cut-off, as ``smoothed_tracks_median_px``.

The baseline (``triangulate_keypoints``) is the confidence-weighted least-squares point of the views' DLT
planes, each residual in metres at the point, which no choice of world frame changes. Until 2026-12-20 it was
the homogeneous SVD solution with each DLT row normalised whole (translation included), whose points moved
with the world origin: on this recording it gave cam01 13.44, cam02 6.83, cam03 14.86, cam04 7.84 px, and
12.43, 7.32, 15.85, 8.77 with the origin moved 3 m along x (9.31 in cam04 for 3 m along y). For comparison,
the unnormalised DLT that Pose2Sim uses gives 13.32, 6.57, 15.40, 8.50, a pixel least-squares triangulation
13.13, 6.58, 15.38, 8.98, the baseline now 13.26, 6.57, 15.46, 8.35 (one-off script, 2026-12-20). Every figure
below this paragraph and before 2026-12-20 is against the old baseline.

Measured 2026-12-21 with BlazePose's flip test, the default for one person since that day (``process
--flip-test``, detect/blazepose.py; the held-out camera's detections are made with it too, so the DLT
baseline moves with it; AMD EPYC, 2 cores), median px, tracks / DLT, gap [95 % interval]: cam01 12.28 /
12.31, -0.03 [-0.55, +0.39]; cam02 6.72 / 7.21, -0.49 [-0.68, +0.03]; cam03 14.65 / 14.96, -0.32 [-0.73,
+0.61]; cam04 7.91 / 8.12, -0.21 [-0.66, +0.62] (mean gap -0.26 px); body joints 12.09 / 12.02, 6.33 /
6.94, 14.91 / 14.81, 6.39 / 6.76 (-0.20 px); a track row for every frame set; the same to 0.01 px with
``--batch-frames 16``. Smoothed at 6 Hz: 12.40, 6.72, 14.68, 7.73 (-0.27 px). Every 2nd frame set
(``--every 2``, 50 frame sets): -0.31 / -0.32 / +0.12 / -0.26 (mean -0.19; body joints -0.14 / -0.62 /
+0.58 / -0.72), and without the flip test -0.34 / +0.13 / +0.15 / -0.04 (-0.03; body joints -0.11 / +0.04
/ +0.80 / -0.63). The detections themselves agree better across cameras with it: DLT of three cameras
predicts the fourth's at 12.31, 7.21, 14.96, 8.12 px (mean 10.65) against 13.26, 6.57, 15.46, 8.35
(10.91). Averaging every landmark's two answers, however far apart (a one-off patch, before the 10 crop px
agreement test): -> 12.70 / 12.45, 7.18 / 7.57, 14.79 / 15.14, 8.31 / 8.15 (+0.25 / -0.39 / -0.34 /
+0.16, mean -0.08). Putting the mirrored answer's x back as 255.5 - x instead of 255 - x (the two answers
then agree on average, but that is not the crop's mirror) made the DLT of three cameras worse (mean 11.12
px), 256 - x worse still (11.39). Every figure below this paragraph is without the flip test.

Measured 2026-12-20 with that day's defaults (landmark_ridge 1e-5, virtual_orient 30; AMD EPYC,
2 cores), median px, tracks / DLT, gap [95 % interval]: cam01 13.13 / 13.26, -0.14 [-0.81, +0.76];
cam02 6.56 / 6.57, -0.01 [-0.47, +0.36]; cam03 15.53 / 15.46, +0.07 [-0.37, +0.59]; cam04 8.50 /
8.35, +0.15 [-0.36, +0.74] (mean gap +0.02 px); body joints 13.03 / 12.72, 5.84 / 6.32, 15.42 /
15.01, 6.84 / 7.45 (-0.10 px); a track row for every frame set. Smoothed at 6 Hz: 12.77, 6.62,
15.37, 8.21 (-0.17 px).

Tried on top of those defaults (same machine, same day), none kept; gap cam01 / cam02 / cam03 / cam04 px
(mean; body joints' mean), against the default's in the paragraph above (+0.02; -0.09):
``virtual_orient`` 10: -0.37 / -0.03 / +0.02 / +0.01 (-0.09; -0.16), but `mvhmr-logs demo` seeds 0 / 1 / 2
MPJPE 25.7 / 19.6 / 29.7 -> 25.8 / 20.7 / 30.2 mm and synthetic seeds 0 / 1 16.9 / 13.7 -> 17.1 / 14.0
(the crossing demo 0.5 mm better); ``virtual_orient`` 3: +0.01 / +0.01 / +0.15 / +0.06 (+0.06; -0.12);
``virtual_pose`` 3 (the paper's 10): -0.45 / +0.07 / +0.35 / +0.70 (+0.17); 30: +0.09 / -0.10 / +0.32 /
+0.12 (+0.11); a second landmark round (fit again with the new points, redefine again): -0.30 / +0.09 /
+0.31 / +0.40 (+0.13); 400 steps: -0.09 / +0.04 / +0.35 / +0.14 (+0.11); 2D points weighted by their
confidence past the threshold: -0.09 / +0.04 / +0.19 / +0.15 (+0.07); each per-view body's pose also pulled
towards the fused body's (detached, weight 15, so the per-view bodies follow the cameras instead of holding
the fused one): -0.43 / +0.04 / +0.28 / +0.88 (+0.19; right knee RMS flexion difference to DLT 10.5 ->
10.0 deg); the fused body's shape held at one value for the whole run (the median of the default run's
rows, a test of the idea before building it): -0.04 / +0.12 / +0.30 / +0.29 (+0.17). cam03's gap is +0.19
to +0.35 px in seven of these nine runs, so the default's +0.07 is likely the lucky side of its noise.
A temporal prior inside the fit (tried 2026-12-21, a one-off patch): the fused body's world keypoints'
second difference over each three consecutive frame sets of a chunk (L1 in metres, on the virtual view's
objective), weight 30: -0.22 / -0.07 / +0.13 / +0.09 (-0.02; -0.02); 100: -0.40 / +0.01 / +0.07 / +0.11
(-0.05; -0.10). The default's tracks filtered after the fit (6 Hz, above: -0.17) gain more; neither brings
cam03 and cam04 to DLT.
The recording's cameras disagree with each other by 1-2 deg (the data's README), but refining them on the
person does not carry over to a camera left out: with the centres fixed and the rotations refined by
bundle adjustment on the person's keypoints (soft-L1), the four cameras' median residual halves (6.6 ->
3.7 px, rotations moved 0.8-2.0 deg), yet DLT of three refined cameras predicts the fourth 3.5-12.6 px
worse than with the recorded rotations; refining the poses of two cameras against a third held fixed gives
cam01 13.34 / 14.66 / 13.58 px (by the camera fixed) against 13.26. The person's points fit each camera's
own view-dependent bias.

Every figure below this paragraph is from the defaults before that change (landmark_ridge 1e-4,
virtual_orient 300).

Measured 2026-12-20 (AMD EPYC, 2 cores; landmark targets and L_virtual_2d in metres at the subject), median
px, tracks / DLT: cam01 13.50 / 13.26, cam02 6.46 / 6.57, cam03 15.64 / 15.46, cam04 8.92 / 8.35 (mean gap
+0.22 px); body joints 13.33 / 12.72, 6.11 / 6.32, 15.34 / 15.01, 7.21 / 7.45 (+0.12 px); a track row for
every frame set. Same day, same machine: with the new triangulation but every camera's pixel alike in
L_virtual_2d, 13.28, 6.86, 15.39, 8.96 (+0.21; body joints +0.12); with the translation's Huber threshold
still in pixels, 13.00, 6.60, 15.67, 8.82 (+0.11; body joints -0.06). Runs that differ this little move
single cameras by 0.3-0.5 px. In cam04 the face points and shoulders sit 1.5-2.5 px lower in the image than
DLT's, the right knee 5 px lower over frames 30-59, where cam03 does not see it. Rerun the same day on a fresh
machine of the same kind (commit b28e444): cam01 13.46, cam02 6.46, cam03 15.64, cam04 8.90 (+0.21 px); body
joints 13.29, 6.11, 15.34, 7.08 (+0.08 px); per joint the shoulders (9.45 / 8.37, 11.38 / 10.36), the right
ear (11.68 / 10.56) and the right knee (10.90 / 9.27) trail most, the right hip leads (10.59 / 13.15).

Tried 2026-12-20 (same machine), none closing it; mean gap to DLT, all joints / body joints, against the
default's +0.21 / +0.08 px: a cosine learning-rate decay after the warm-up (13.47, 6.77, 15.58, 8.87; +0.26 /
+0.01; `mvhmr-logs demo` MPJPE +1 to +2 mm: 200 steps are not converged, a decay stops them short);
``[tta] view_outlier`` (Pose2Sim's camera exclusion, config.py) at 0.1 box sides 13.22, 6.67, 15.62, 8.70
(+0.14 / +0.07), at 0.2 13.39, 6.46, 15.59, 8.90 (+0.18 / +0.06). The default's right knee is 14-19 deg
bent over frame sets 36-66 where the DLT of all four cameras says 25-41 deg (tools/compare_pose2sim.py gives
the flexions; the per-view bodies' tie holds it, see config.BLAZEPOSE_FIT_TTA_NOTES), which is the right
knee's +1.6 px here. A tie to the per-view bodies across each view's image plane only (their depth left free;
tried and not kept, config.BLAZEPOSE_FIT_TTA_NOTES): 13.01, 6.61, 15.49, 9.23 (+0.18 / +0.26 px; cam03's body
joints 16.24 / 15.01). Smoothing: the default's tracks through `mvhmr-logs smooth` (zero-lag Butterworth)
at 12 / 8 / 6 / 4 Hz give a mean gap of +0.02 / +0.05 / +0.00 / -0.07 px, cam04 still +0.43 / +0.20 / +0.20 /
+0.29; but DLT filtered the same way (6 Hz, per point over time) gains too, 13.00, 6.45, 15.51, 8.27 against
the smoothed tracks' 13.07, 6.69, 15.34, 8.55 (+0.11 px; body joints -0.14): a filter is no answer to the
per-frame comparison. The 2D terms of the fused body made quadratic up to 0.05 box sides (a pseudo-Huber
with the same linear tails; re-tried with the residuals in metres): 13.55, 6.50, 15.21, 9.20 (+0.21 / +0.27
px; cam03's body joints 16.46 / 15.01), synthetic seeds 0 / 1 MPJPE 17.7 / 13.5 -> 15.7 / 12.4 mm, but
`mvhmr-logs demo` 27.4 / 20.3 / 29.4 -> 29.4 / 21.1 / 30.8 mm: the real detector's errors have heavier tails
than the simulated ones. With the gaps' 95 % intervals (runs of 10 frame sets): the default cam01 +0.19
[-0.45, +0.67], cam02 -0.11 [-0.50, +0.29], cam03 +0.18 [-0.43, +0.75], cam04 +0.55 [+0.04, +1.02]; with
``view_outlier = 0.1`` -0.04 [-0.69, +1.05], +0.10 [-0.33, +0.50], +0.15 [-0.41, +0.74], +0.35 [-0.11,
+0.80]: no camera's interval excludes 0 there, though every gap but cam01's is still above it.

Measured again on another 2-core machine (AMD EPYC, AVX2; 2026-12-18), where float rounding, and so the
detections and the fits, differ a little: cam01 13.25 / 13.35, cam02 6.63 / 6.99, cam03 15.64 / 15.32,
cam04 9.10 / 7.74 (mean gap +0.30 px); body joints 12.72 / 13.16, 6.14 / 6.43, 15.67 / 14.59, 7.28 / 6.95;
smoothed (6 Hz) 12.70, 6.59, 15.77, 8.86; a track row for every frame set. Per joint, the shoulders
(9.90 / 8.25, 11.39 / 9.69) and the right knee (10.73 / 9.05) trail most, the hips lead (11.19 / 12.35,
10.82 / 12.92).

Measured on that recording (all 100 frame sets, defaults, 2 CPU cores, 2026-12-17), median px,
tracks / DLT of the other three, all 17 COCO joints: cam01 13.37 / 13.44, cam02 6.76 / 6.83,
cam03 15.62 / 14.86, cam04 8.81 / 7.84 (mean gap +0.40 px); body joints only 13.20 / 12.70,
6.04 / 6.38, 15.22 / 14.89, 7.32 / 7.16. A track row for every frame set. With ``--smooth-hz 6``
the smoothed tracks: 13.11, 6.58, 15.53, 8.80 (+0.26 px). With chunks of 16 frame sets (the
earlier default; float rounding differs with the batch, and 200 Adam steps amplify it in a few
frame sets) the same run gave 13.17, 6.64, 15.67, 8.94 (+0.36 px). Figures below this paragraph
were measured with chunks of 16 and 32 sample frame sets. Landmark self-calibration
of other point sets (``[tta] landmark_points``): face only 13.40, 6.85, 16.10, 9.56 (+0.74 px); all
13.09, 6.56, 15.60, 8.91 (+0.30 px); with 64 sample frame sets instead of 32, 12.94, 6.82, 15.71,
8.74 (+0.31 px). Without it: 13.84, 7.42, 15.74, 9.29 (+0.83 px); without the calibrated
L_virtual_2d term too: 14.85, 7.87, 15.95, 10.16 (+1.47 px). Runs that differ only in the
calibration sample move cam03 and cam04 by about 0.5 px. Per joint (default), the hips, elbows and
left ankle are ahead of DLT; the shoulders (9.8 / 8.2, 11.1 / 9.6), the right knee (10.7 / 9.1) and
the face points (about 1 px) behind.

Tried since, none closing cam03 / cam04 (2026-12-17, same machine): the subject's proportions
(Anny local changes, ``load_body_model("anny", proportions=True)``) learnt from two extra fits of
the sample: 13.33, 6.70, 15.99, 8.70 (+0.44 px; body joints +0.10 against +0.27, but demo MPJPE
+4 to +7 mm, see body/anny.py). Temporal Gaussian smoothing of the tracked joints (offline, on
this default's tracks; 60 fps): sigma 1 / 2 / 3 frames, mean gap +0.22 / +0.13 / +0.09 px, cam03
and cam04 still +0.57 and +0.60 at 3. More TTA steps (every 2nd frame set, cam03 and cam04 only):
400 and 800 steps 0.1-0.2 px closer than 200; weaker consistency or virtual-view weights, a
larger virtual-view learning rate: within the noise.

Why cam03 and cam04 stay behind (2026-12-17, every 2nd frame set unless said; the lab baseline
is cam01 -0.29, cam02 -0.14, cam03 +0.68, cam04 +0.31 px): in cam03 both our tracks and DLT miss
its detections by a median (-12, -7) px signed, so cam03 disagrees with the other cameras'
calibration by about 14 px, and that sets its floor. The rig punishes robust fits: an L1 (IRLS)
triangulation of the same three cameras predicts the held-out one worse than DLT, 14.06, 6.90,
15.31, 10.08 px against 13.44, 6.83, 14.86, 7.84 (all frame sets); cam01 and cam03 look along
nearly the same line (their pair alone: 21.4 px in cam04). Yet making our 2D terms quadratic up
to ~35 px (pseudo-Huber, lambda 500) did not help (mean gap +0.20, +0.17 without the virtual-view
consistency); nor did weighting 2D points by confidence (lab -0.15, but all frame sets +0.44 and
demo MPJPE 26.3 -> 27.6 mm), gating the virtual view's pose consensus where two calibrated views
see a limb (+0.84 on cam03 / cam04 against +0.50), solving the landmarks against each target's
triangulation information rather than in metres (+0.43), a second landmark round (+0.76), hips
redefined with their own ridge (+0.70), or a Butterworth 6 Hz zero-lag filter of the default
tracks (all frame sets, the filter Pose2Sim uses: cam03 15.62, cam04 8.73). Refining the cameras'
extrinsics from the subject's triangulated keypoints (soft prior) makes DLT worse in three of four
held-out cameras (cam04 7.84 -> 9.05): the detector's points are view-dependent, so the person is
no calibration target at this precision. In cam04 our head and shoulders sit about 1 cm lower
than DLT's; the right elbow in cam03 (frames 32-46) is where DLT's forearm is 4 cm longer than
the body's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mvhmr_logs.body.keypoints import COCO17, get_layout
from mvhmr_logs.detect import make_detector
from mvhmr_logs.eval.intervals import median_gap_interval
from mvhmr_logs.export.options import load_options
from mvhmr_logs.export.smoothing import smooth_tracks_file
from mvhmr_logs.export.views import point_errors, project_into
from mvhmr_logs.geometry.triangulation import triangulate_keypoints
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.pipeline import process
from mvhmr_logs.track.selection import SubjectSelector
from mvhmr_logs.tta.landmarks import FACE_POINTS

MIN_CONFIDENCE = 0.5
GAP_BLOCK = 10  # frame sets per resampled run: 1/6 s at 60 fps, over which a fit's error barely changes


def detections_all_views(
    path: Path, detector_name: str, end_s: float | None, every: int = 1, flip_test: bool = False
) -> tuple[dict, dict, str]:
    """frame_index → camera → (K, 3) subject keypoints; the cameras; the layout."""
    rec = open_recording(path, IngestOptions(end_s=end_s, every=every))
    detector = make_detector(detector_name, recording=path, flip_test=flip_test)
    selector = None
    out: dict[int, dict[str, np.ndarray]] = {}
    layout = ""
    for fs in rec.iter_framesets():
        det = detector.detect(fs)
        if selector is None:
            layout = next((p[0].layout for p in det.per_camera.values() if p), "")
            if not layout:
                continue
            selector = SubjectSelector(get_layout(layout).names)
        det = selector.update(det, rec.cameras)
        out[fs.frame_index] = {
            c: np.asarray(det.subject(c).keypoints) for c in det.per_camera if det.subject(c) is not None
        }
    return out, dict(rec.cameras), layout


def coco_from(layout: str) -> tuple[list[int], list[int]]:
    """Indices into the detector layout and into COCO17 of the COCO joints the layout names."""
    names = get_layout(layout).names
    pairs = [(names.index(n), i) for i, n in enumerate(COCO17) if n in names]
    return [a for a, _ in pairs], [b for _, b in pairs]


def dlt_into(held: str, cameras: dict, views: dict[str, np.ndarray], det_idx: list[int]) -> np.ndarray | None:
    """Triangulate the non-held-out views' keypoints (subset ``det_idx``), project into ``held``."""
    others = {c: v[det_idx] for c, v in views.items() if c != held and cameras[c].has_extrinsics}
    if len(others) < 2:
        return None
    return project_into(cameras[held], triangulate_keypoints(cameras, others, MIN_CONFIDENCE), "world")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("recording", type=Path)
    parser.add_argument("--out", type=Path, default=Path("heldout"))
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--end", type=float, default=None, help="seconds from the start (default: all)")
    parser.add_argument("--every", type=int, default=1, help="keep every N-th frame set (default: all)")
    parser.add_argument("--detector", default="blazepose")
    parser.add_argument("--batch-frames", type=int, default=32)
    parser.add_argument("--held", default=None, help="cameras to hold out in turn, a,b (default: every one)")
    parser.add_argument(
        "--smooth-hz",
        type=float,
        default=None,
        help="also score the tracks after `mvhmr-logs smooth` at this cut-off",
    )
    parser.add_argument("--config", type=Path, default=None, help="settings file for each process run")
    parser.add_argument(
        "--flip-test", action=argparse.BooleanOptionalAction, default=None, help="as process's (default: its)"
    )
    args = parser.parse_args()

    # the held-out camera's detections are made as the runs make theirs
    flip_test = load_options(
        args.recording, {"detector": args.detector, "flip_test": args.flip_test}, args.config
    ).uses_flip_test()
    t0 = time.perf_counter()
    dets, cameras, layout = detections_all_views(
        args.recording, args.detector, args.end, args.every, flip_test
    )
    det_idx, coco_idx = coco_from(layout)
    print(
        f"detections: {len(dets)} frame sets, layout {layout}, {len(det_idx)} COCO joints compared "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    body_mask = np.array([COCO17[i] not in FACE_POINTS for i in coco_idx])
    table, body_table = {}, {}
    per_joint_ours, per_joint_dlt = [], []
    held_out = (
        sorted(cameras) if args.held is None else [c.strip() for c in args.held.split(",") if c.strip()]
    )
    unknown = [c for c in held_out if c not in cameras]
    if unknown:
        parser.error(f"--held: {args.recording} has no {', '.join(unknown)}; it has {', '.join(cameras)}")
    for held in held_out:
        others = tuple(c for c in sorted(cameras) if c != held)
        out = args.out / f"without_{held}"
        t1 = time.perf_counter()
        process(
            load_options(
                args.recording,
                {
                    "out_dir": out,
                    "cameras": ",".join(others),
                    "steps": args.steps,
                    "end_s": args.end,
                    "every": args.every,
                    "detector": args.detector,
                    "batch_frames": args.batch_frames,
                    "flip_test": flip_test,
                    "rrd_images": "none",
                    "quiet": True,
                },
                args.config,
            )
        )
        tracks = pq.read_table(out / "tracks.parquet")
        names = json.loads(tracks.schema.metadata[b"joint_names"])
        joint_idx = [names.index(COCO17[i]) for i in coco_idx]
        ours, dlt, ours_body, dlt_body = [], [], [], []
        paired: list[tuple[float, float]] = []  # (tracks, DLT) per frame set both cover: all joints
        paired_body: list[tuple[float, float]] = []
        rows = {r["frame_index"]: r for r in tracks.to_pylist()}
        for frame, views in dets.items():
            observed = views.get(held)
            if observed is None:
                continue
            observed = observed[det_idx]
            mine = _collect(
                _tracks_into(held, cameras, rows, frame, joint_idx),
                observed,
                body_mask,
                ours,
                ours_body,
                per_joint_ours,
            )
            uv = dlt_into(held, cameras, views, det_idx)
            if uv is not None:
                theirs = _collect(uv, observed, body_mask, dlt, dlt_body, per_joint_dlt)
                for pairs, x, y in ((paired, mine[0], theirs[0]), (paired_body, mine[1], theirs[1])):
                    if np.isfinite(x) and np.isfinite(y):
                        pairs.append((x, y))
        if args.smooth_hz:
            smoothed, _ = smooth_tracks_file(
                out / "tracks.parquet", out / "tracks.smoothed.parquet", cutoff_hz=args.smooth_hz
            )
            smoothed_rows = {r["frame_index"]: r for r in pq.read_table(smoothed).to_pylist()}
            ours_smoothed: list[float] = []
            for frame, views in dets.items():
                if views.get(held) is not None:
                    uv = _tracks_into(held, cameras, smoothed_rows, frame, joint_idx)
                    _collect(uv, views[held][det_idx], body_mask, ours_smoothed, [], [])
        n_sets = sum(1 for v in dets.values() if any(c != held for c in v))
        table[held] = {
            "tracks_median_px": round(float(np.median(ours)), 2) if ours else None,
            "dlt_median_px": round(float(np.median(dlt)), 2) if dlt else None,
            "framesets_compared_tracks": len(ours),
            "framesets_compared_dlt": len(dlt),
            "track_rows": len(rows),
            "framesets": n_sets,
            "process_s": round(time.perf_counter() - t1, 1),
            "gap_px": _gap(paired),
        }
        if args.smooth_hz:
            table[held]["smoothed_tracks_median_px"] = round(float(np.median(ours_smoothed)), 2)
        body_table[held] = {
            "tracks_median_px": round(float(np.median(ours_body)), 2) if ours_body else None,
            "dlt_median_px": round(float(np.median(dlt_body)), 2) if dlt_body else None,
            "gap_px": _gap(paired_body),
        }
        print(held, table[held], "body joints:", body_table[held], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    joints = {
        COCO17[i]: {
            "tracks_median_px": _nanmedian([row[k] for row in per_joint_ours]),
            "dlt_median_px": _nanmedian([row[k] for row in per_joint_dlt]),
        }
        for k, i in enumerate(coco_idx)
    }
    summary = {"coco17": table, "body_joints": body_table, "per_joint": joints}
    (args.out / "heldout.json").write_text(json.dumps(summary, indent=2))
    print(
        "| held-out camera | tracks (median px) | DLT of the other 3 (median px) | gap [95 % interval] "
        "| body joints: tracks / DLT | body gap [95 % interval] | track rows / frame sets |"
    )
    print("|---|---|---|---|---|---|---|")
    for cam, r in table.items():
        b = body_table[cam]
        print(
            f"| {cam} | {r['tracks_median_px']} | {r['dlt_median_px']} | {_gap_text(r['gap_px'])} "
            f"| {b['tracks_median_px']} / {b['dlt_median_px']} | {_gap_text(b['gap_px'])} "
            f"| {r['track_rows']} / {r['framesets']} |"
        )
    print("| joint | tracks (median px) | DLT (median px) |")
    print("|---|---|---|")
    for name, r in joints.items():
        print(f"| {name} | {r['tracks_median_px']} | {r['dlt_median_px']} |")
    print(json.dumps(summary))


def _tracks_into(
    held: str, cameras: dict, rows: dict[int, dict], frame: int, joint_idx: list[int]
) -> np.ndarray | None:
    """The track row of ``frame``'s world COCO joints projected into ``held`` (None: no row)."""
    if frame not in rows:
        return None
    return project_into(cameras[held], np.asarray(rows[frame]["joints3d"])[joint_idx], "world")


def _collect(
    uv: np.ndarray | None,
    observed: np.ndarray,
    body_mask: np.ndarray,
    all_out: list[float],
    body_out: list[float],
    per_joint: list[np.ndarray],
) -> tuple[float, float]:
    """Append one frame set's median error over all compared joints, over the body joints, and
    its per-joint errors (NaN where not observed); return the first two (NaN where none)."""
    if uv is None:
        return np.nan, np.nan
    err = point_errors(uv, observed, MIN_CONFIDENCE)
    keep = np.isfinite(err)
    medians = [np.nan, np.nan]
    if keep.any():
        medians[0] = float(np.nanmedian(err))
        all_out.append(medians[0])
    if (keep & body_mask).any():
        medians[1] = float(np.nanmedian(err[body_mask]))
        body_out.append(medians[1])
    per_joint.append(err)
    return medians[0], medians[1]


def _gap(pairs: list[tuple[float, float]]) -> dict | None:
    """Tracks minus DLT, median px over the frame sets both cover, with its 95 % moving-block bootstrap
    interval (runs of ``GAP_BLOCK`` frame sets); None where too few frame sets."""
    if len(pairs) < 2 * GAP_BLOCK:
        return None
    x = np.asarray(pairs)
    return median_gap_interval(x[:, 0], x[:, 1], block=GAP_BLOCK).to_json()


def _gap_text(gap: dict | None) -> str:
    return "-" if gap is None else f"{gap['gap']:+.2f} [{gap['low']:+.2f}, {gap['high']:+.2f}]"


def _nanmedian(values: list[float]) -> float | None:
    x = np.asarray(values, dtype=np.float64)
    return round(float(np.nanmedian(x)), 2) if np.isfinite(x).any() else None


if __name__ == "__main__":
    main()
