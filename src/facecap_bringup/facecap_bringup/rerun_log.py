"""Logging facecap data to rerun (an ``.rrd`` file or a live viewer); no rclpy here.

Entity layout (one per concept, as the rerun ``ros_node`` example does):
    /world                       camera optical frame (RDF: x right, y down, z forward), metres
    /world/camera                the pinhole camera; its image plane carries the 2D data
    /world/camera/image          the camera frame (JPEG passthrough or raw BGR)
    /world/camera/image/views    the view polygons of the session (static)
    /world/camera/image/<src>/<view>/measured    markers_2d of one view, by status (``src`` =
    /world/camera/image/<src>/<view>/predicted   ``tracked`` or ``truth``); emptied (rr.Clear)
                                                 when a view has none, so lost markers vanish
    /world/camera/image/<src>/<view>/tracks      the last TRACK_FRAMES positions as segments
    /world/<src>_3d              markers_3d (camera optical frame)
    /world/<src>_head            the head frame (head pose), with axes
    /world/mirrors               the mirror planes (static)
    /face/mesh                   the animated face model (head frame; triangles static)
    /blendshapes/<name>          a few ARKit weights as scalar plots (PLOTTED_BLENDSHAPES)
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
from facecap_common.stages import MarkerStatus, Markers2D

APPLICATION_ID = "facecap"
_VIEW_COLOURS = {"front": (255, 255, 255), "mirror_left": (80, 200, 255),
                 "mirror_right": (255, 160, 60)}
#: how many past frames of each 2D track are drawn
TRACK_FRAMES = 15
#: predicted markers (occluded, following their neighbours) are drawn in this colour, larger
PREDICTED_COLOUR = (255, 190, 0)
MARKER_RADIUS_PX = {"measured": 2.5, "predicted": 4.0, "truth": 1.2}
MARKER_RADIUS_M = 0.0015          # 3D markers: the 3 mm dots
#: blendshape weights plotted over time (the ones the rig's motions drive, and the blinks)
PLOTTED_BLENDSHAPES = ("jawOpen", "mouthFunnel", "mouthPucker", "mouthSmileLeft",
                       "mouthSmileRight", "browInnerUp", "eyeBlinkLeft", "eyeBlinkRight")
SKIN_RGBA = (230, 190, 170, 255)
MIRROR_DRAWN_M = 0.25             # drawn extent of a mirror plane (its glass is not estimated)


def default_blueprint() -> rrb.Blueprint:
    """The layout the viewer opens on: the camera image with 2D markers beside the 3D scene."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="camera", origin="/world/camera/image"),
            rrb.Vertical(
                rrb.Spatial3DView(name="3D markers, head, mirrors", origin="/world"),
                rrb.Spatial3DView(name="face", origin="/face"),
                rrb.TimeSeriesView(name="blendshapes", origin="/blendshapes")),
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
        self._tracks: dict[str, list[np.ndarray]] = {}     # source -> last uv (V, N, 2)
        self._mesh_logged = False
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
        """Each view's markers by status (measured in the marker's colour, predicted in
        :data:`PREDICTED_COLOUR`) and their recent tracks; a view without any is cleared."""
        history = self._tracks.setdefault(source, [])
        history.append(np.where(m.tracked[..., None], m.uv, np.nan))
        del history[:-TRACK_FRAMES]
        past = np.stack(history)                                   # (K, V, N, 2)
        for v, view in enumerate(VIEWS[:m.n_views]):
            base = f"/world/camera/image/{source}/{view}"
            for status, name in ((MarkerStatus.MEASURED, "measured"),
                                 (MarkerStatus.PREDICTED, "predicted")):
                (marker,) = np.nonzero(m.status[v] == status)
                if not len(marker):
                    self.rec.log(f"{base}/{name}", rr.Clear(recursive=False))
                    continue
                radius = MARKER_RADIUS_PX["truth" if source == "truth" else name]
                colours = PREDICTED_COLOUR if status == MarkerStatus.PREDICTED else None
                self.rec.log(f"{base}/{name}", rr.Points2D(
                    m.uv[v, marker], class_ids=marker, radii=radius, colors=colours))
            # segments between consecutive positions where both exist: (M, 2, 2)
            a, b = past[:-1, v], past[1:, v]                       # (K-1, N, 2)
            ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
            if ok.any():
                seg = np.stack([a[ok], b[ok]], axis=1)
                self.rec.log(f"{base}/tracks", rr.LineStrips2D(
                    seg, class_ids=np.nonzero(ok)[1], radii=0.6))
            else:
                self.rec.log(f"{base}/tracks", rr.Clear(recursive=False))

    def log_markers_3d(self, xyz_m: np.ndarray, source: str = "tracked") -> None:
        """3D markers (N, 3) metres, camera optical frame, NaN where missing (not drawn; a
        frame without any clears the entity)."""
        ok = np.isfinite(xyz_m).all(axis=1)
        if not ok.any():
            self.rec.log(f"/world/{source}_3d", rr.Clear(recursive=False))
            return
        self.rec.log(f"/world/{source}_3d", rr.Points3D(xyz_m[ok], class_ids=np.nonzero(ok)[0],
                                                        radii=MARKER_RADIUS_M))

    def log_mirrors(self, mirrors, centre_m: np.ndarray) -> None:
        """The mirror planes (paper eq. 4) as outlined squares of side MIRROR_DRAWN_M around the
        plane point nearest ``centre_m`` (the face); static: the rig does not move."""
        strips, labels = [], []
        for m in mirrors:
            u = np.asarray(m.u, float)
            c = centre_m - (u @ centre_m - m.d_m) * u
            e1 = np.cross(u, [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(u, e1)
            h = MIRROR_DRAWN_M / 2
            corners = [c + h * (a * e1 + b * e2) for a, b in ((-1, -1), (1, -1), (1, 1),
                                                              (-1, 1), (-1, -1))]
            strips.append(np.array(corners))
            labels.append(m.view)
        self.rec.log("/world/mirrors", rr.LineStrips3D(
            strips, labels=labels, colors=[_VIEW_COLOURS[v] for v in labels]), static=True)

    def log_face_mesh(self, vertices_m: np.ndarray, triangles: np.ndarray) -> None:
        """The animated face: its triangles once (static), the vertex positions per frame."""
        if not self._mesh_logged:
            self.rec.log("/face/mesh", rr.Mesh3D.from_fields(triangle_indices=triangles,
                                                             albedo_factor=SKIN_RGBA),
                         static=True)
            self._mesh_logged = True
        self.rec.log("/face/mesh", rr.Mesh3D.from_fields(vertex_positions=vertices_m))

    def log_blendshapes(self, b) -> None:
        """The weights of :data:`PLOTTED_BLENDSHAPES` (a :class:`~facecap_common.stages.
        Blendshapes`), one scalar plot each."""
        index = {n: i for i, n in enumerate(b.names)}
        for name in PLOTTED_BLENDSHAPES:
            if name in index:
                self.rec.log(f"/blendshapes/{name}", rr.Scalars(float(b.weights[index[name]])))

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
