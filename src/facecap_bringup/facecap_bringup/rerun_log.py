"""Logging facecap data to rerun (an ``.rrd`` file or a live viewer); no rclpy here.

Entity layout (one per concept, as the rerun ``ros_node`` example does):
    /world                       camera optical frame (RDF: x right, y down, z forward), metres
    /world/camera                the pinhole camera; its image plane carries the 2D data
    /world/camera/image          the camera frame (JPEG passthrough or raw BGR)
    /world/camera/image/views    the view polygons of the session (static)
    /world/camera/image/<src>_2d markers_2d per view (``src`` = ``tracked`` or ``truth``)
    /world/<src>_3d              markers_3d
Timelines: ``frame`` (sequence) and ``stamp`` (the message stamp, integer nanoseconds).
Markers carry class ids = their index in the session, so names and colours come from one static
annotation context.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from facecap_common.session import VIEWS, Session
from facecap_common.stages import Markers2D

APPLICATION_ID = "facecap"
_VIEW_COLOURS = {"front": (255, 255, 255), "mirror_left": (80, 200, 255),
                 "mirror_right": (255, 160, 60)}


def default_blueprint() -> rrb.Blueprint:
    """The layout the viewer opens on: the camera image with 2D markers beside the 3D scene."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="camera", origin="/world/camera/image"),
            rrb.Spatial3DView(name="3D markers", origin="/world"),
            column_shares=[3, 2]),
        collapse_panels=True)


class RerunLog:
    """One rerun recording of a facecap session.

    ``save`` writes an ``.rrd`` file; ``connect`` streams to a running viewer (gRPC url).
    """

    def __init__(self, session: Session, *, save: str | Path | None = None,
                 connect: str | None = None, recording_id: str | None = None):
        self.session = session
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        if save is not None:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(save), default_blueprint=default_blueprint())
        elif connect is not None:
            self.rec.connect_grpc(connect, default_blueprint=default_blueprint())
        self._log_static()

    def _log_static(self) -> None:
        s, rec = self.session, self.rec
        rec.log("/world", rr.ViewCoordinates.RDF, static=True)
        rec.log("/world/camera", rr.Pinhole(image_from_camera=s.camera.K,
                                             resolution=[s.camera.width, s.camera.height],
                                             camera_xyz=rr.ViewCoordinates.RDF,
                                             image_plane_distance=0.1), static=True)
        colours = s.marker_colours()
        rec.log("/world", rr.AnnotationContext([
            rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=m.name,
                                                       color=tuple(int(c) for c in colours[i])))
            for i, m in enumerate(s.markers)]), static=True)
        names = [v for v in VIEWS if v in s.views]
        rec.log("/world/camera/image/views",
                rr.LineStrips2D([np.vstack([s.views[v], s.views[v][:1]]) for v in names],
                                labels=names, colors=[_VIEW_COLOURS[v] for v in names]),
                static=True)

    def set_frame(self, index: int, stamp_ns: int) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))

    def log_image(self, *, bgr: np.ndarray | None = None, jpeg: bytes | None = None) -> None:
        if jpeg is not None:
            self.rec.log("/world/camera/image", rr.EncodedImage(contents=jpeg,
                                                                media_type="image/jpeg"))
        elif bgr is not None:
            self.rec.log("/world/camera/image", rr.Image(bgr, color_model="BGR"))

    def log_markers_2d(self, m: Markers2D, source: str = "tracked") -> None:
        """The tracked (MEASURED or PREDICTED) markers of every view, as one point set."""
        view, marker = np.nonzero(m.tracked)
        self.rec.log(f"/world/camera/image/{source}_2d",
                     rr.Points2D(m.uv[view, marker], class_ids=marker,
                                 radii=3.0 if source == "tracked" else 1.5))

    def log_markers_3d(self, points: np.ndarray, source: str = "tracked") -> None:
        """``points``: a structured array in the ``markers_3d`` layout, metres."""
        self.rec.log(f"/world/{source}_3d",
                     rr.Points3D(np.stack([points["x"], points["y"], points["z"]], axis=1),
                                 class_ids=points["marker"], radii=0.0015))

    def log_head_pose(self, R: np.ndarray, t: np.ndarray, source: str = "tracked") -> None:
        self.rec.log(f"/world/{source}_head", rr.Transform3D(translation=t, mat3x3=R))
        self.rec.log(f"/world/{source}_head", rr.TransformAxes3D(axis_length=0.05))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # writes the footer of an .rrd

    def __enter__(self) -> "RerunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
