"""Held-out-camera check: are our tracks at least as good as plain DLT in a view they never saw?

For each camera C of a calibrated recording in turn:

1. ``process`` the recording with the other cameras only (``--cameras``);
2. for every person in view (the detector and the people tracker run on all
   cameras once, as ``process`` runs them), triangulate the other cameras'
   detections of that person's COCO joints by DLT (confidence-weighted,
   undistorted pixels): the baseline, and what says which track row is theirs
   (the row whose joints lie within 0.3 m of it, median);
3. project that row's world COCO joints and the DLT points into C (its K,
   distortion, R, t) and compare both with C's own detections of the person,
   keypoints with confidence >= 0.5, COCO joints named in the detector's layout.

Reports, per held-out camera, the median over people and frame sets of the
per-frame-set median pixel error, for both, and how many frame sets got a track row; then the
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
planes, each residual in metres at the point, which no choice of world frame changes.

The figures it gave are in docs/results.md; the settings scored with it and not kept, and the history
of the baseline, in docs/notes/heldout-camera.md.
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
from mvhmr_logs.export.smoothing import smooth_tracks_file
from mvhmr_logs.export.views import point_errors, project_into
from mvhmr_logs.geometry.triangulation import triangulate_keypoints
from mvhmr_logs.ingest import IngestOptions, open_recording
from mvhmr_logs.pipeline import process
from mvhmr_logs.settings import ProcessOptions, load_options
from mvhmr_logs.track.trackers import make_tracker
from mvhmr_logs.tta.landmarks import FACE_POINTS

MIN_CONFIDENCE = 0.5
SAME_PERSON_M = 0.3  # a track row is a person's when its joints are this close to their triangulation
GAP_BLOCK = 10  # frame sets per resampled run: 1/6 s at 60 fps, over which a fit's error barely changes


def detections_all_views(
    path: Path, options: ProcessOptions, end_s: float | None, every: int = 1
) -> tuple[dict, dict, str]:
    """frame_index → person id → camera → (K, 3) that person's keypoints (everyone in view told
    apart on all cameras, as ``process`` tells them apart); the cameras; the layout."""
    rec = open_recording(path, IngestOptions(end_s=end_s, every=every))
    detector = make_detector(
        options.detector,
        recording=path,
        flip_test=options.uses_flip_test(),
        max_people=options.people_per_view,
    )
    tracker = make_tracker(None, posed=True, up_to=options.people_per_view)
    out: dict[int, dict[int, dict[str, np.ndarray]]] = {}
    layout = ""
    for fs in rec.iter_framesets():
        det = detector.detect(fs)
        layout = layout or next((p[0].layout for p in det.per_camera.values() if p), "")
        out[fs.frame_index] = {
            pid: {c: np.asarray(d.subject(c).keypoints) for c in d.per_camera if d.subject(c) is not None}
            for pid, d in tracker.update(det, rec.cameras).items()
        }
    return out, dict(rec.cameras), layout


def coco_from(layout: str) -> tuple[list[int], list[int]]:
    """Indices into the detector layout and into COCO17 of the COCO joints the layout names."""
    names = get_layout(layout).names
    pairs = [(names.index(n), i) for i, n in enumerate(COCO17) if n in names]
    return [a for a, _ in pairs], [b for _, b in pairs]


def dlt_without(
    held: str, cameras: dict, views: dict[str, np.ndarray], det_idx: list[int]
) -> np.ndarray | None:
    """The non-held-out views' keypoints (subset ``det_idx``) triangulated: (J, 3) world metres, NaN
    where too few views; None with fewer than two such views."""
    others = {c: v[det_idx] for c, v in views.items() if c != held and cameras[c].has_extrinsics}
    if len(others) < 2:
        return None
    return triangulate_keypoints(cameras, others, MIN_CONFIDENCE)


def same_person_row(rows: list[dict], points3d: np.ndarray, joint_idx: list[int]) -> dict | None:
    """Of one frame set's track rows, the one whose joints lie nearest ``points3d`` (the person's
    triangulation from the other views; median distance, metres), if within ``SAME_PERSON_M``."""
    best, best_m = None, SAME_PERSON_M
    for row in rows:
        joints = np.asarray(row["joints3d"])[joint_idx]
        distance = np.linalg.norm(joints - points3d, axis=1)
        if np.isfinite(distance).any() and (m := float(np.nanmedian(distance))) < best_m:
            best, best_m = row, m
    return best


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
    parser.add_argument("--batch-frames", type=int, default=None, help="as process's (default: its)")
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
    settings = load_options(
        args.recording, {"detector": args.detector, "flip_test": args.flip_test}, args.config
    )
    flip_test = settings.uses_flip_test()
    t0 = time.perf_counter()
    dets, cameras, layout = detections_all_views(args.recording, settings, args.end, args.every)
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
        paired: list[tuple[float, float]] = []  # (tracks, DLT) per person and frame set both cover
        paired_body: list[tuple[float, float]] = []
        rows = _rows_by_frame(tracks.to_pylist())
        for frame, people in dets.items():
            for views in people.values():
                observed = views.get(held)
                points = dlt_without(held, cameras, views, det_idx)
                if observed is None or points is None:
                    continue
                observed = observed[det_idx]
                row = same_person_row(rows.get(frame, []), points, joint_idx)
                mine = _collect(
                    _tracks_into(held, cameras, row, joint_idx),
                    observed,
                    body_mask,
                    ours,
                    ours_body,
                    per_joint_ours,
                )
                uv = project_into(cameras[held], points, "world")
                theirs = _collect(uv, observed, body_mask, dlt, dlt_body, per_joint_dlt)
                for pairs, x, y in ((paired, mine[0], theirs[0]), (paired_body, mine[1], theirs[1])):
                    if np.isfinite(x) and np.isfinite(y):
                        pairs.append((x, y))
        if args.smooth_hz:
            smoothed, _ = smooth_tracks_file(
                out / "tracks.parquet", out / "tracks.smoothed.parquet", cutoff_hz=args.smooth_hz
            )
            smoothed_rows = _rows_by_frame(pq.read_table(smoothed).to_pylist())
            ours_smoothed: list[float] = []
            for frame, people in dets.items():
                for views in people.values():
                    points = dlt_without(held, cameras, views, det_idx)
                    if views.get(held) is not None and points is not None:
                        row = same_person_row(smoothed_rows.get(frame, []), points, joint_idx)
                        uv = _tracks_into(held, cameras, row, joint_idx)
                        _collect(uv, views[held][det_idx], body_mask, ours_smoothed, [], [])
        n_sets = sum(1 for people in dets.values() if any(c != held for v in people.values() for c in v))
        table[held] = {
            "tracks_median_px": round(float(np.median(ours)), 2) if ours else None,
            "dlt_median_px": round(float(np.median(dlt)), 2) if dlt else None,
            "framesets_compared_tracks": len(ours),
            "framesets_compared_dlt": len(dlt),
            "track_rows": sum(len(r) for r in rows.values()),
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


def _tracks_into(held: str, cameras: dict, row: dict | None, joint_idx: list[int]) -> np.ndarray | None:
    """A track row's world COCO joints projected into ``held`` (None: no row)."""
    if row is None:
        return None
    return project_into(cameras[held], np.asarray(row["joints3d"])[joint_idx], "world")


def _rows_by_frame(rows: list[dict]) -> dict[int, list[dict]]:
    """frame_index → that frame set's track rows (one per person)."""
    out: dict[int, list[dict]] = {}
    for row in rows:
        out.setdefault(row["frame_index"], []).append(row)
    return out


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
