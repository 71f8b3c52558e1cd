"""What run.rrd shows of a run: each frame set's images, detected and fitted 2D keypoints and bodies,
the chunks' loss curves, and the people of later tracking segments re-logged from the stitched tracks."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from mvhmr_logs.body.base import BodyModel
from mvhmr_logs.export.chunked import ChunkRecord, FrameRangeReader
from mvhmr_logs.export.parquet import TraceRows
from mvhmr_logs.export.rrd import BodyVisual, FrameVisual, RrdWriter
from mvhmr_logs.export.views import reproject_all
from mvhmr_logs.settings import ProcessOptions
from mvhmr_logs.track.stitching import SEGMENT_KEY
from mvhmr_logs.tta.output import TTAResult
from mvhmr_logs.types import CameraModel, Detections, FrameSet


def frame_visuals(
    options: ProcessOptions,
    cameras: Mapping[str, CameraModel],
    frame_label: str | None,
    framesets: Sequence[FrameSet],
    detections: Mapping[int, Mapping[int, Detections]],
    images: Mapping[int, dict[str, np.ndarray]],
    fused: Mapping[tuple[int, int], tuple[TTAResult, int]],
) -> list[FrameVisual]:
    """What run.rrd shows, per frame set it shows (``ProcessOptions.in_rrd``); ``fused`` maps a
    (frame index, person id) to (TTA result, its position). 2D keypoints: (persons, K, ·) per view;
    ``frame_label`` names the bodies' frame where the run's world is a recovered rig's camera."""
    coco = 17
    out = []
    for fs in framesets:
        if not options.in_rrd(fs.frame_index):
            continue
        people = detections[fs.frame_index]
        detected_by_view: dict[str, list[np.ndarray]] = {}
        fitted_by_view: dict[str, list[np.ndarray]] = {}
        detected_ids: dict[str, list[int]] = {}
        fitted_ids: dict[str, list[int]] = {}
        bodies = []
        for person_id, det in people.items():
            for c in fs.camera_names:
                if (p := det.subject(c)) is not None:
                    detected_by_view.setdefault(c, []).append(np.asarray(p.keypoints))
                    detected_ids.setdefault(c, []).append(person_id)
            if (fs.frame_index, person_id) in fused:
                result, f = fused[fs.frame_index, person_id]
                ref = result.frame_of_reference[f]
                for c, uv in reproject_all(cameras, result.joints3d[f][:coco], ref).items():
                    fitted_by_view.setdefault(c, []).append(uv)
                    fitted_ids.setdefault(c, []).append(person_id)
                label = frame_label or ref
                bodies.append(BodyVisual(person_id, label, result.joints3d[f], result.vertices[f]))
        detected = {c: np.stack(v) for c, v in detected_by_view.items()}
        fitted = {c: np.stack(v) for c, v in fitted_by_view.items()}
        out.append(
            FrameVisual(
                frame_index=fs.frame_index,
                timestamp_ns=fs.timestamp_ns,
                images=images.get(fs.frame_index, {}),
                detected=detected,
                fitted=fitted,
                bodies=bodies,
                fitted_layout="coco17",  # joints3d's first 17 (TTAResult)
                detected_ids=detected_ids,
                fitted_ids=fitted_ids,
            )
        )
    return out


def log_chunk(
    rrd: RrdWriter,
    first_frame: int,
    visuals: Sequence[FrameVisual],
    traces: Sequence[TraceRows],
    finite: set[tuple[int, int]],
    ids_final: bool,
) -> None:
    """One chunk's part of run.rrd: its frame sets' visuals and its loss curves. ``finite``: the
    (frame index, person id) whose rows were kept; ``ids_final``: False where the chunk's person ids
    await stitching (its bodies and loss curves then come later, ``log_stitched_people``)."""
    rrd.begin_chunk(first_frame)
    for visual in visuals:
        # a dropped (non-finite) fit hides that frame set's fits, every person's
        if any((visual.frame_index, b.person_id) not in finite for b in visual.bodies):
            visual.bodies, visual.fitted = (), {}
        if not ids_final:
            visual.bodies = ()
        rrd.log_frame(visual)
    stamps = {v.frame_index: v.timestamp_ns for v in visuals}
    for tr in traces:
        if tr.frame_index in stamps and ids_final:  # the frame sets run.rrd shows
            rrd.log_losses(tr.frame_index, stamps[tr.frame_index], tr.person_id, tr.losses)
    rrd.end_chunk()


def log_stitched_people(
    rrd: RrdWriter,
    options: ProcessOptions,
    records: Sequence[ChunkRecord],
    body_model: Callable[[], BodyModel],
) -> None:
    """run.rrd's bodies and loss curves of the chunks tracked after the run's first tracking segment
    (distributed runs with several people), from the stitched tracks.parquet and traces.parquet:
    their chunks' parts left them out, their ids being the segment's own. The meshes are the body
    model (``body_model()``, made only when needed) posed by the stored parameters."""
    segments = [(r, r.info.get(SEGMENT_KEY)) for r in records]
    later = [(r.first_frame, r.last_frame) for r, segment in segments if segment and not segment["first"]]
    if not later:
        return
    body = body_model()
    per_step = ("frame_index", "person_id", "step")

    def people() -> Iterator[tuple[int, int, BodyVisual, dict[str, np.ndarray]]]:
        out = options.output_dir
        tracks, all_traces = (FrameRangeReader(out / f"{n}.parquet") for n in ("tracks", "traces"))
        for first, last in later:
            rows = [r for r in tracks.read(first, last).to_pylist() if options.in_rrd(r["frame_index"])]
            if not rows:
                continue
            traces = all_traces.read(first, last).to_pandas()
            curves = dict(iter(traces.sort_values("step").groupby(["frame_index", "person_id"])))
            for row, vertices in zip(rows, posed_vertices(body, rows), strict=True):
                curve = curves.get((row["frame_index"], row["person_id"]))
                losses = {} if curve is None else {t: curve[t].to_numpy() for t in curve if t not in per_step}
                joints = np.asarray(row["joints3d"])
                visual = BodyVisual(row["person_id"], row["frame_of_reference"], joints, vertices)
                yield row["frame_index"], row["timestamp_ns"], visual, losses

    rrd.write_people(people())


def posed_vertices(body: BodyModel, rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """The mesh (V, 3) of each track row (metres, in its frame of reference): ``body`` posed by the
    row's axis-angle ``global_orient`` and ``body_pose``, ``shape`` and ``transl``."""
    device = body.faces.device

    def column(name: str, *shape: int) -> torch.Tensor:
        values = np.asarray([r[name] for r in rows], dtype=np.float32).reshape(len(rows), *shape)
        return torch.as_tensor(values, device=device)

    with torch.no_grad():
        out = body(
            column("global_orient", 3),
            column("body_pose", -1, 3),
            column("shape", -1),
            column("transl", 3),
            rotation="axis_angle",
        )
    return out.vertices.cpu().numpy()
