"""Where run.rrd's rows go and how they are shown: the 2D planes of each camera's overlays, the
default blueprint, and the header's static rows (each camera's pinholes and coordinate frames)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mvhmr_logs.export.rrd_losses import CURVE_ROOT
from mvhmr_logs.export.rrd_style import thumb_scale
from mvhmr_logs.types import CameraModel

IMAGE_MODES = ("none", "thumb", "full")


def frame_name(camera: CameraModel) -> str:
    """The camera's transform-frame name (its ``frame_id``, else its name), as the importer names it."""
    return camera.frame_id or camera.name


def overlay_plane(cam: str, camera: CameraModel, images: str) -> tuple[str, str, float]:
    """(entity root, frame name, pixel scale) of the 2D plane the overlays of camera ``cam`` live in
    with ``--rrd-images images``."""
    fid = frame_name(camera)
    if images == "thumb":
        return (
            f"/{cam}/thumb",
            f"{fid}_thumb_plane",
            thumb_scale(camera.width, camera.height),
        )
    return f"/{cam}/image", f"{fid}_image_plane", 1.0


def overlay_planes(cam: str, camera: CameraModel, images: str) -> list[tuple[str, str, float]]:
    """Every 2D plane the overlays of camera ``cam`` go to: the importer's image plane always (so they
    lie over the original footage), and the thumbnail plane too with ``--rrd-images thumb``."""
    fid = frame_name(camera)
    planes = [(f"/{cam}/image", f"{fid}_image_plane", 1.0)]
    if images == "thumb":
        planes.append(overlay_plane(cam, camera, images))
    return planes


def blueprint(cameras: Mapping[str, CameraModel], images: str, reference_frame: str) -> rrb.Blueprint:
    """A 3D view of ``reference_frame``, one 2D view per camera, the loss plots."""
    views_2d = [
        rrb.Spatial2DView(
            origin=overlay_plane(cam, camera, images)[0],
            name=cam,
            spatial_information=rrb.archetypes.SpatialInformation(
                target_frame=overlay_plane(cam, camera, images)[1]
            ),
        )
        for cam, camera in cameras.items()
    ]
    view_3d = rrb.Spatial3DView(
        origin="/",
        name="3D",
        contents=["/**", "- /tta/**"],
        spatial_information=rrb.archetypes.SpatialInformation(
            target_frame=reference_frame,
            # the world frames we meet are z-up (MCAP/ROS convention); a camera frame is RDF
            axes=rr.ViewCoordinates.RFU if reference_frame == "world" else rr.ViewCoordinates.RDF,
        ),
    )
    # On the default `frame` timeline: the final losses over frames, and the per-step curves of the
    # frame under the cursor (a 2D plot); all frames' per-step curves overlaid on `tta_step`.
    plots = rrb.Horizontal(
        rrb.Spatial2DView(origin=f"/{CURVE_ROOT}", name="TTA loss per step, this frame set (log10)"),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/tta/loss_final", name="final TTA loss per frame set"),
            rrb.TimeSeriesView(origin="/tta/loss", name="TTA loss per step, every frame set (tta_step)"),
        ),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            view_3d, rrb.Vertical(rrb.Grid(*views_2d), plots, row_shares=[3, 2]), column_shares=[1, 1]
        ),
        rrb.TimePanel(timeline="frame"),
        collapse_panels=True,
    )


def log_cameras(rec: rr.RecordingStream, cameras: Mapping[str, CameraModel], images: str) -> None:
    """The header's static rows of every camera: its pinhole under the importer's name, the
    thumbnails' own pinhole with ``--rrd-images thumb``, and the frames of the overlays and images."""
    for cam, camera in cameras.items():
        fid = frame_name(camera)
        rec.log(
            f"/{cam}/calibration",
            rr.Pinhole(
                image_from_camera=camera.K,
                resolution=[camera.width, camera.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                parent_frame=fid,
                child_frame=f"{fid}_image_plane",
                image_plane_distance=0.3,
            ),
            static=True,
        )
        root, plane, scale = overlay_plane(cam, camera, images)
        if images == "thumb":
            # pixel centres: x' = (x + 0.5) s - 0.5
            shift = 0.5 * scale - 0.5
            K = np.array([[scale, 0, shift], [0, scale, shift], [0, 0, 1]]) @ camera.K
            size = [round(camera.width * scale), round(camera.height * scale)]
            rec.log(
                f"{root}/calibration",
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=size,
                    camera_xyz=rr.ViewCoordinates.RDF,
                    parent_frame=fid,
                    child_frame=plane,
                    image_plane_distance=0.3,
                ),
                static=True,
            )
        for proot, pplane, _ in overlay_planes(cam, camera, images):
            for kind in ("detected", "fitted", "fitted_skeleton"):
                rec.log(f"{proot}/keypoints/{kind}", rr.CoordinateFrame(pplane), static=True)
        if images != "none":
            rec.log(root, rr.CoordinateFrame(plane), static=True)
