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
Timelines: ``frame`` (sequence) and ``stamp`` (the message stamp, integer nanoseconds); the
live viewer (:mod:`facecap_bringup.viewer_node`) logs on ``stamp`` only (:meth:`RerunLog.set_stamp`:
a topic message carries no frame index), from one thread per stream (rerun's time is per thread).
Sinks: an ``.rrd`` file (``save``), a running viewer (``connect``), a spawned native viewer
(``spawn``) or rerun's gRPC server with its web viewer (``serve``).
Offline (``columns=True``: ``facecap process``, the files of a recorded bag) the per-frame data
is not logged call by call: each entity's rows are kept with their times and sent as columns
(``send_columns``, :data:`COLUMN_ROWS` rows at a time and at :meth:`RerunLog.close`), the same
components at the same times, ~10x cheaper than one ``log`` per entity per frame.
Markers carry class ids = their index in the session, so names and colours come from one static
annotation context.
"""
from __future__ import annotations

import os
import shutil
import socket
import sys
from collections import defaultdict
from pathlib import Path
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from facecap_common.errors import FacecapError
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
TRACK_RADIUS_PX = 0.6             # the 2D track segments
MARKER_RADIUS_M = 0.0015          # 3D markers: the 3 mm dots
HEAD_AXES_M = 0.05                # drawn length of the head frame's axes
#: blendshape weights plotted over time (the ones the rig's motions drive, and the blinks)
PLOTTED_BLENDSHAPES = ("jawOpen", "mouthFunnel", "mouthPucker", "mouthSmileLeft",
                       "mouthSmileRight", "browInnerUp", "eyeBlinkLeft", "eyeBlinkRight")
SKIN_RGBA = (230, 190, 170, 255)
MIRROR_DRAWN_M = 0.25             # drawn extent of a mirror plane (its glass is not estimated)
#: rerun's own defaults: the gRPC port a spawned viewer / ``serve`` listens on, the web viewer's
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
#: at close, how long a live sink may take to send what is buffered (a file: as long as it takes)
LIVE_FLUSH_TIMEOUT_S = 5.0
#: ``columns`` mode: an entity's kept rows are sent once it has this many (bounds the memory: the
#: face mesh is ~100 kB a row)
COLUMN_ROWS = 128


class ViewerError(FacecapError):
    """A live rerun sink cannot be opened (no viewer binary, no display, port taken)."""


def viewer_executable() -> str | None:
    """The ``rerun`` viewer binary: the one next to this interpreter (the venv's), else PATH."""
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.is_file() else shutil.which("rerun")


def check_spawn() -> str:
    """The viewer binary ``spawn`` would start; :class:`ViewerError` (one line) when there is
    none or no display to open its window on (a headless machine: use ``serve`` or an .rrd)."""
    exe = viewer_executable()
    if exe is None:
        raise ViewerError("--spawn: no 'rerun' viewer binary next to python nor on PATH "
                          "(pip install rerun-sdk), or use --serve / --rrd FILE")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("--spawn: no display (DISPLAY and WAYLAND_DISPLAY are unset) to open "
                          "the rerun viewer on: use --serve (web viewer) or --rrd FILE")
    return exe


def _listening(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:``port``."""
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


def web_viewer_url(grpc_url: str, web_port: int) -> str:
    """The address of rerun's web viewer showing the stream served at ``grpc_url``."""
    return f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe=':/')}"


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

    ``save`` writes an ``.rrd`` file; ``connect`` streams to a running viewer (gRPC url);
    ``spawn`` starts a native viewer listening on ``grpc_port`` (or joins the one there) and
    streams to it; ``serve`` hosts rerun's gRPC server on ``grpc_port`` and its web viewer on
    ``web_port`` (:attr:`url`, :attr:`web_url`). ``plotted``: the blendshape names plotted.
    ``columns``: keep the per-frame rows and send them as columns (one thread only: the times
    are the instance's, not rerun's per-thread ones).
    """

    def __init__(self, session: Session, *, save: str | Path | None = None,
                 connect: str | None = None, spawn: bool = False, serve: bool = False,
                 grpc_port: int | None = None, web_port: int | None = None,
                 recording_id: str | None = None,
                 plotted: tuple[str, ...] = PLOTTED_BLENDSHAPES, columns: bool = False):
        self.session = session
        self.columns = columns
        self._time: tuple[int | None, int | None] = (None, None)     # (frame, stamp ns)
        # columns mode: (entity, kind) -> [(frame, stamp, data)] not yet sent
        self._rows: dict[tuple[str, str], list] = defaultdict(list)
        self.plotted = tuple(plotted)
        self.url: str | None = connect
        self.web_url: str | None = None
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self._live = save is None and (connect is not None or spawn or serve)
        if save is not None:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(save), default_blueprint=default_blueprint())
        elif connect is not None:
            self.rec.connect_grpc(connect, default_blueprint=default_blueprint())
        elif spawn:
            port = grpc_port or DEFAULT_GRPC_PORT
            rr.spawn(port=port, recording=self.rec, executable_path=check_spawn(),
                     default_blueprint=default_blueprint())
            self.url = f"rerun+http://127.0.0.1:{port}/proxy"
            if not _listening(port):      # it died: e.g. a DISPLAY it cannot open
                raise ViewerError(f"--spawn: the rerun viewer did not start listening on port "
                                  f"{port} (its error is above): use --serve or --rrd FILE")
        elif serve:
            gport = grpc_port or DEFAULT_GRPC_PORT
            wport = DEFAULT_WEB_PORT if web_port is None else web_port
            try:
                self.url = self.rec.serve_grpc(grpc_port=gport,
                                               default_blueprint=default_blueprint())
                rr.serve_web_viewer(web_port=wport, open_browser=False, connect_to=self.url)
            except Exception as e:  # noqa: BLE001 - rerun raises plain errors for a taken port
                raise ViewerError(f"--serve: cannot serve on gRPC port {gport} / web port "
                                  f"{wport}: {' '.join(str(e).split())}") from None
            self.web_url = web_viewer_url(self.url, wport)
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
        if self.columns:
            self._time = (int(index), int(stamp_ns))
            return
        self.rec.set_time("frame", sequence=int(index))
        self.set_stamp(stamp_ns)

    def set_stamp(self, stamp_ns: int) -> None:
        """The ``stamp`` timeline only (live: a message has a stamp, not a frame index); for
        the calling thread."""
        if self.columns:
            self._time = (None, int(stamp_ns))
            return
        self.rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))

    def _put(self, entity: str, kind: str, **data) -> None:
        """One row of ``entity`` at the current time: logged now, or kept for its columns."""
        if not self.columns:
            self.rec.log(entity, _ARCHETYPE[kind](**data))
            return
        rows = self._rows[entity, kind]
        rows.append((*self._time, data))
        if len(rows) >= COLUMN_ROWS:
            self._send(entity, kind)

    def _send(self, entity: str, kind: str) -> None:
        """The kept rows of ``entity``/``kind`` as one ``send_columns`` per timeline set."""
        rows = self._rows.pop((entity, kind), [])
        groups: dict[tuple[bool, bool], list] = defaultdict(list)
        for frame, stamp, data in rows:
            groups[frame is not None, stamp is not None].append((frame, stamp, data))
        for (has_frame, has_stamp), group in groups.items():
            indexes = []
            if has_frame:
                indexes.append(rr.TimeColumn("frame", sequence=[r[0] for r in group]))
            if has_stamp:
                indexes.append(rr.TimeColumn("stamp", timestamp=np.array(
                    [r[1] for r in group], np.int64).astype("datetime64[ns]")))
            self.rec.send_columns(entity, indexes=indexes,
                                  columns=_COLUMNS[kind]([r[2] for r in group]))

    def _log_now(self, entity: str, archetype) -> None:
        """``log`` at once, also in ``columns`` mode (at the instance's current time)."""
        if self.columns:
            frame, stamp = self._time
            if frame is not None:
                self.rec.set_time("frame", sequence=frame)
            if stamp is not None:
                self.rec.set_time("stamp", timestamp=np.datetime64(stamp, "ns"))
        self.rec.log(entity, archetype)

    def send_kept(self) -> None:
        """Send every row kept in ``columns`` mode (done by :meth:`close`)."""
        for entity, kind in list(self._rows):
            self._send(entity, kind)

    def log_image(self, *, bgr: np.ndarray | None = None, jpeg: bytes | None = None,
                  media_type: str = "image/jpeg") -> None:
        """The camera frame: encoded bytes passed through (``jpeg``, of ``media_type``) or a
        BGR array (H, W, 3) uint8."""
        if jpeg is not None:
            self._put("/world/camera/image", "image", blob=bytes(jpeg), media_type=media_type)
        elif bgr is not None:
            self._log_now("/world/camera/image", rr.Image(bgr, color_model="BGR"))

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
                    self._put(f"{base}/{name}", "clear")
                    continue
                radius = MARKER_RADIUS_PX["truth" if source == "truth" else name]
                colours = PREDICTED_COLOUR if status == MarkerStatus.PREDICTED else None
                self._put(f"{base}/{name}", "points2d", positions=m.uv[v, marker],
                          class_ids=marker, radius=radius, colour=colours)
            # segments between consecutive positions where both exist: (M, 2, 2)
            a, b = past[:-1, v], past[1:, v]                       # (K-1, N, 2)
            ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
            if ok.any():
                seg = np.stack([a[ok], b[ok]], axis=1)
                self._put(f"{base}/tracks", "strips2d", strips=seg,
                          class_ids=np.nonzero(ok)[1], radius=TRACK_RADIUS_PX)
            else:
                self._put(f"{base}/tracks", "clear")

    def log_markers_3d(self, xyz_m: np.ndarray, source: str = "tracked") -> None:
        """3D markers (N, 3) metres, camera optical frame, NaN where missing (not drawn; a
        frame without any clears the entity)."""
        ok = np.isfinite(xyz_m).all(axis=1)
        if not ok.any():
            self._put(f"/world/{source}_3d", "clear")
            return
        self._put(f"/world/{source}_3d", "points3d", positions=xyz_m[ok],
                  class_ids=np.nonzero(ok)[0], radius=MARKER_RADIUS_M)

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
        self._put("/face/mesh", "mesh", vertex_positions=vertices_m)

    def log_blendshapes(self, b) -> None:
        """The weights of :attr:`plotted` (default :data:`PLOTTED_BLENDSHAPES`) of a
        :class:`~facecap_common.stages.Blendshapes`, one scalar plot each."""
        index = {n: i for i, n in enumerate(b.names)}
        for name in self.plotted:
            if name in index:
                self._put(f"/blendshapes/{name}", "scalar", value=float(b.weights[index[name]]))

    def log_head_pose(self, R: np.ndarray, t: np.ndarray, source: str = "tracked") -> None:
        self._put(f"/world/{source}_head", "transform", translation=t, mat3x3=R)
        self._put(f"/world/{source}_head", "axes", length=HEAD_AXES_M)

    def close(self) -> None:
        """Flush and close (an .rrd gets its footer); a live viewer that went away is
        :class:`ViewerError`."""
        try:
            self.send_kept()
            if self._live:
                self.rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
            else:
                self.rec.flush()
        except RuntimeError as e:      # the gRPC sink gave up: the viewer is gone
            raise ViewerError(f"rerun viewer at {self.url}: {' '.join(str(e).split())}; "
                              f"what was not sent is lost") from None
        finally:
            self.rec.disconnect()  # writes the footer of an .rrd

    def __enter__(self) -> "RerunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- the per-frame rows: as one archetype (``log``) or as columns of many rows (``send_columns``)
def _flat(rows: list, key: str, width: int) -> tuple[np.ndarray, list[int]]:
    """The ``key`` arrays of ``rows`` stacked to (sum, width), and each row's length."""
    parts = [np.asarray(r[key], float).reshape(-1, width) for r in rows]
    return np.concatenate(parts), [len(p) for p in parts]


def _points_columns(archetype, width: int):
    def columns(rows: list) -> list:
        xyz, lengths = _flat(rows, "positions", width)
        ids = np.concatenate([np.asarray(r["class_ids"], np.uint16) for r in rows])
        cols = [*archetype.columns(positions=xyz, class_ids=ids).partition(lengths),
                *archetype.columns(radii=[r["radius"] for r in rows])]
        coloured = [r.get("colour") is not None for r in rows]
        if any(coloured):
            if not all(coloured):
                raise ValueError("rows of one entity with and without colours")
            cols += archetype.columns(colors=[r["colour"] for r in rows])
        return cols
    return columns


def _strips_columns(rows: list) -> list:
    lengths = [len(r["strips"]) for r in rows]
    strips = np.concatenate([np.asarray(r["strips"], float).reshape(-1, 2, 2) for r in rows])
    ids = np.concatenate([np.asarray(r["class_ids"], np.uint16) for r in rows])
    return [*rr.LineStrips2D.columns(strips=strips, class_ids=ids).partition(lengths),
            *rr.LineStrips2D.columns(radii=[r["radius"] for r in rows])]


def _mesh_columns(rows: list) -> list:
    xyz, lengths = _flat(rows, "vertex_positions", 3)
    return list(rr.Mesh3D.columns(vertex_positions=xyz).partition(lengths))


_ARCHETYPE = {
    "clear": lambda: rr.Clear(recursive=False),
    "image": lambda blob, media_type: rr.EncodedImage(contents=blob, media_type=media_type),
    "points2d": lambda positions, class_ids, radius, colour: rr.Points2D(
        positions, class_ids=class_ids, radii=radius, colors=colour),
    "points3d": lambda positions, class_ids, radius: rr.Points3D(
        positions, class_ids=class_ids, radii=radius),
    "strips2d": lambda strips, class_ids, radius: rr.LineStrips2D(
        strips, class_ids=class_ids, radii=radius),
    "mesh": lambda vertex_positions: rr.Mesh3D.from_fields(vertex_positions=vertex_positions),
    "scalar": lambda value: rr.Scalars(value),
    "transform": lambda translation, mat3x3: rr.Transform3D(translation=translation,
                                                           mat3x3=mat3x3),
    "axes": lambda length: rr.TransformAxes3D(axis_length=length),
}
_COLUMNS = {
    "clear": lambda rows: rr.Clear.columns(is_recursive=[False] * len(rows)),
    "image": lambda rows: rr.EncodedImage.columns(blob=[r["blob"] for r in rows],
                                                  media_type=[r["media_type"] for r in rows]),
    "points2d": _points_columns(rr.Points2D, 2),
    "points3d": _points_columns(rr.Points3D, 3),
    "strips2d": _strips_columns,
    "mesh": _mesh_columns,
    "scalar": lambda rows: rr.Scalars.columns(scalars=[r["value"] for r in rows]),
    "transform": lambda rows: rr.Transform3D.columns(
        translation=np.array([r["translation"] for r in rows], float).reshape(-1, 3),
        mat3x3=np.array([r["mat3x3"] for r in rows], float).reshape(-1, 3, 3)),
    "axes": lambda rows: rr.TransformAxes3D.columns(axis_length=[r["length"] for r in rows]),
}
