"""``viewer``: the live graph's topics into rerun (.rrd, a spawned, served or running viewer).

Subscribes ``image_raw`` and/or ``image_raw/compressed``, ``markers_2d``, ``markers_3d``,
``head_pose``, ``mirrors`` (latched), ``face_mesh/vertices``, ``blendshapes`` and, when a bag or
the synthetic rig publishes them, the ``ground_truth/*`` topics, and logs them through
:class:`~facecap_bringup.rerun_log.RerunLog` (the same entities and functions as ``facecap
process``) on one ``stamp`` timeline from the message stamps: the camera image with each view's
2D markers coloured by status and their tracks (a view's markers that are lost are cleared),
the mirror planes, the 3D markers and head pose, the animated mesh and plots of ``blendshapes``.

The mesh's triangles are the model's (``model``, as the animator's parameter; empty: the generic
model): ``face_mesh`` (a 1.2 MB TRIANGLE_LIST per frame, not recorded in bags) is not
subscribed, ``face_mesh/vertices`` animates the model's triangles. The model is loaded by the
first ``face_mesh/vertices`` message (~1.5 s), not at start: the node is up at once.

The viewer never slows the graph: callbacks only hand messages to two workers
(:class:`~facecap_common.worker.LatestWorker`): images at depth 1 (always the newest frame),
everything else in arrival order ``queue_depth`` deep; what they drop is counted in
``/diagnostics``. At SIGINT the workers finish what is queued, the recording is closed (an
``.rrd`` gets its footer) and one line sums up what was logged.

    viewer --ros-args -p session:=session.yaml -p mode:=rrd -p rrd:=view.rrd
    viewer --ros-args -p session:=session.yaml -p mode:=serve     # web viewer, prints its URL
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from sensor_msgs.msg import CompressedImage, Image, JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from facecap_common import qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import param, print_error, run_node
from facecap_common.outputs import check_output
from facecap_common.stage_node import StageNode
from facecap_common.wire.blendshapes import blendshapes_from_msg
from facecap_common.wire.header import stamp_ns
from facecap_common.wire.image import compressed_payload, encode_image, image_from_msg
from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_stage_from_msg
from facecap_common.wire.mesh import vertices_from_cloud
from facecap_common.wire.mirrors import mirrors_from_msg
from facecap_common.wire.pose import pose_from_msg
from facecap_common.worker import LatestWorker

from . import rerun_log
from .rerun_log import RerunLog

NODE_NAME = "viewer"
MODES = ("rrd", "spawn", "serve", "connect")
IMAGE_TRANSPORTS = ("auto", "raw", "compressed")
#: blendshape weights plotted by default: the jaw, a smile, a blink and the brows
DEFAULT_BLENDSHAPES = ["jawOpen", "mouthSmileLeft", "eyeBlinkLeft", "browInnerUp"]
#: images waiting for the image worker: only the newest (a viewer never shows a stale frame)
IMAGE_QUEUE_DEPTH = 1
#: history of the image subscriptions: frames the executor has not taken yet wait there instead
#: of being overwritten unseen (the worker then drops them, counted); a second of 30 Hz
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=30,
                       reliability=qos.IMAGE_QOS.reliability, durability=qos.IMAGE_QOS.durability)
#: where the mirror planes are drawn around until the first 3D markers say where the face is:
#: the rig's face sits about this far in front of the camera (metres, camera optical z)
DEFAULT_FACE_DEPTH_M = 0.5
#: at SIGINT, how long each worker may take to log what it has queued (s)
DRAIN_TIMEOUT_S = 5.0
DEFAULT_URL = f"rerun+http://127.0.0.1:{rerun_log.DEFAULT_GRPC_PORT}/proxy"


@dataclass(frozen=True)
class ViewerParams:
    session: str = param("", "Session YAML (required): the camera, the views and the markers "
                             "(names, colours).")
    mode: str = param("rrd", "Where the recording goes: rrd (a file), spawn (a native rerun "
                             "viewer; needs a display), serve (rerun's gRPC server and web "
                             "viewer), connect (a running viewer at url).", choices=list(MODES))
    rrd: str = param("view.rrd", "The .rrd file of mode rrd.")
    overwrite: bool = param(False, "Replace an existing rrd file.")
    url: str = param(DEFAULT_URL, "The viewer of mode connect (rerun+http://HOST:PORT/proxy).")
    grpc_port: int = param(rerun_log.DEFAULT_GRPC_PORT, "gRPC port of modes spawn and serve.",
                           minimum=1, maximum=65535)
    web_port: int = param(rerun_log.DEFAULT_WEB_PORT, "HTTP port of the web viewer (mode "
                                                      "serve).", minimum=1, maximum=65535)
    image: str = param("auto", "Camera frames from image_raw (raw), image_raw/compressed "
                               "(compressed, passed through), or auto: both, the compressed "
                               "stream once it has been seen.", choices=list(IMAGE_TRANSPORTS))
    jpeg_quality: int = param(85, "Raw frames are logged as JPEG of this quality (a raw "
                                  "720x480 frame is 1 MB); 0: raw pixels.",
                              minimum=0, maximum=100)
    blendshapes: list = param(list(DEFAULT_BLENDSHAPES), "Blendshape weights plotted (ARKit "
                                                         "names).")
    model: str = param("", "Face model of the animator (.obj/.ply with its .json sidecar); "
                           "empty: the generic model. Its triangles are drawn.")
    ground_truth: bool = param(True, "Also show the ground_truth/* topics (a bag of the "
                                     "synthetic rig) as the 'truth' entities.")
    queue_depth: int = param(1000, "Messages other than images that may wait for the logging "
                                   "worker (stage topics come in bursts); the oldest is "
                                   "dropped beyond that.", minimum=1)
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


def _guard(topic: str, kind: str):
    """A handler of ``topic``'s messages: a malformed one is refused (counted, logged once per
    cause), a logged one is counted as ``kind``; a handler returning False logged nothing."""
    def wrap(handler):
        def run(self, msg):
            try:
                logged = handler(self, msg)
            except (FacecapError, ValueError) as e:
                self._refused(topic, e)
                return
            if logged is not False:
                self._done(kind)
        return run
    return wrap


class ViewerNode(StageNode):
    def __init__(self):
        super().__init__(NODE_NAME, ViewerParams(), "rerun view")
        self.log: RerunLog | None = None
        try:
            self._start()
        except Exception:
            if self.context.ok():
                raise
            # Ctrl-C while starting: quietly, the recording closed
            if self.log is not None:
                self.log.rec.disconnect()
            raise ExternalShutdownException() from None

    def _start(self) -> None:
        p = self.params
        unknown = [n for n in p.blendshapes if not isinstance(n, str) or not n]
        if unknown:
            raise FacecapError(f"parameter 'blendshapes': {unknown[0]!r} is not a blendshape "
                               f"name")
        if p.mode == "rrd":
            check_output(p.rrd, p.overwrite, "rrd", flag="-p overwrite:=true")
        if p.model and not Path(p.model).expanduser().is_file():
            raise FacecapError(f"parameter 'model': {p.model}: no such file")
        self.triangles: np.ndarray | None = None      # the model's, at the first vertices
        self.n_markers = len(self.session.markers)
        self.log = RerunLog(self.session, save=p.rrd if p.mode == "rrd" else None,
                            connect=p.url if p.mode == "connect" else None,
                            spawn=p.mode == "spawn", serve=p.mode == "serve",
                            grpc_port=p.grpc_port, web_port=p.web_port,
                            plotted=tuple(p.blendshapes))
        self._count_lock = threading.Lock()
        self.logged: dict[str, int] = {}
        self._compressed_seen = False
        self._centre: np.ndarray | None = None        # the face's centroid (camera frame)
        self._mirrors = None                          # the planes, until the face is known
        self._closed = False
        data = self.start_worker(lambda item: item[0](item[1]), p.queue_depth)
        self.images = LatestWorker(lambda item: item[0](item[1]), name=f"{NODE_NAME}-images",
                                   depth=IMAGE_QUEUE_DEPTH, on_error=lambda e: self.refuse(
                                       type(e).__name__, f"{self.what} failed: {e}"))

        self.received: dict[str, int] = {}            # per topic (executor thread only)

        def sub(cls, topic, handler, profile, worker=data):
            self.received[topic] = 0

            def callback(msg):
                self.received[topic] += 1
                worker.submit((handler, msg))
            return self.create_subscription(cls, topic, callback, profile)

        # stage topics first, the images last: once a frame source sees this node's image
        # subscription (wait_for_subscribers), the stage topics' are there too
        self.subs = [
            sub(PointCloud2, topics.MARKERS_2D, self._markers_2d, qos.BURST_QOS),
            sub(PointCloud2, topics.MARKERS_3D, self._markers_3d, qos.BURST_QOS),
            sub(PoseStamped, topics.HEAD_POSE, self._head_pose, qos.BURST_QOS),
            sub(MarkerArray, topics.MIRRORS, self._mirrors_msg, qos.LATCHED_QOS),
            sub(PointCloud2, topics.FACE_MESH_VERTICES, self._vertices, qos.BURST_QOS),
            sub(JointState, topics.BLENDSHAPES, self._blendshapes, qos.BURST_QOS)]
        if p.ground_truth:
            self.subs += [
                sub(PointCloud2, topics.GT_MARKERS_2D, self._truth_2d, qos.BURST_QOS),
                sub(PointCloud2, topics.GT_MARKERS_3D, self._truth_3d, qos.BURST_QOS),
                sub(PoseStamped, topics.GT_HEAD_POSE, self._truth_pose, qos.BURST_QOS)]
        if p.image in ("auto", "raw"):
            self.subs.append(sub(Image, topics.IMAGE_RAW, self._image_raw, IMAGE_QOS,
                                 self.images))
        if p.image in ("auto", "compressed"):
            self.subs.append(sub(CompressedImage, topics.IMAGE_COMPRESSED,
                                 self._image_compressed, IMAGE_QOS, self.images))
        where = {"rrd": f"to {p.rrd}", "connect": f"to the viewer at {p.url}",
                 "spawn": f"to a spawned viewer ({self.log.url})",
                 "serve": f"served at {self.log.url}; web viewer: {self.log.web_url}"}[p.mode]
        self.get_logger().info(f"{self.session.name}: logging {self.n_markers} markers, "
                               f"the face ({Path(p.model).name if p.model else 'generic'} "
                               f"model) and "
                               f"{', '.join(p.blendshapes) or 'no blendshapes'} {where}")
        if self.log.web_url:
            self.get_logger().info(f"open the web viewer at {self.log.web_url}")

    # -- the handlers (worker threads) ---------------------------------------------------------
    def _done(self, kind: str) -> None:
        with self._count_lock:
            self.logged[kind] = self.logged.get(kind, 0) + 1
        self.published()

    def _refused(self, topic: str, e: Exception) -> None:
        self.refuse(f"{topic}:{type(e).__name__}",
                    f"{topics.NAMESPACE}/{topic}: message refused: {' '.join(str(e).split())}")

    @_guard(topics.IMAGE_RAW, "images")
    def _image_raw(self, msg: Image) -> None:
        if self.params.image == "auto" and self._compressed_seen:
            return False     # the same frames come compressed: pass those through
        bgr = image_from_msg(msg)
        self.log.set_stamp(stamp_ns(msg.header))
        q = self.params.jpeg_quality
        if q:
            self.log.log_image(jpeg=encode_image(bgr, "jpeg", q))
        else:
            self.log.log_image(bgr=bgr)

    @_guard(topics.IMAGE_COMPRESSED, "images")
    def _image_compressed(self, msg: CompressedImage) -> None:
        data, media = compressed_payload(msg)
        self._compressed_seen = True
        self.log.set_stamp(stamp_ns(msg.header))
        self.log.log_image(jpeg=data, media_type=media)

    def _log_2d(self, msg, source: str) -> None:
        m = markers_2d_from_msg(msg, self.n_markers)
        self.log.set_stamp(m.stamp_ns)
        self.log.log_markers_2d(m, source)

    def _log_3d(self, msg, source: str) -> np.ndarray:
        m = markers_3d_stage_from_msg(msg, self.n_markers)
        self.log.set_stamp(m.stamp_ns)
        self.log.log_markers_3d(m.xyz_m, source)
        return m.xyz_m

    def _log_pose(self, msg, source: str) -> None:
        R, t = pose_from_msg(msg)
        self.log.set_stamp(stamp_ns(msg.header))
        self.log.log_head_pose(R, t, source)

    @_guard(topics.MARKERS_2D, "markers_2d")
    def _markers_2d(self, msg) -> None:
        self._log_2d(msg, "tracked")

    @_guard(topics.GT_MARKERS_2D, "truth_markers_2d")
    def _truth_2d(self, msg) -> None:
        self._log_2d(msg, "truth")

    @_guard(topics.MARKERS_3D, "markers_3d")
    def _markers_3d(self, msg) -> None:
        xyz = self._log_3d(msg, "tracked")
        ok = np.isfinite(xyz).all(axis=1)
        if self._centre is None and ok.any():
            self._centre = xyz[ok].mean(axis=0)
            if self._mirrors is not None:       # drawn around the face from now on
                self.log.log_mirrors(self._mirrors, self._centre)

    @_guard(topics.GT_MARKERS_3D, "truth_markers_3d")
    def _truth_3d(self, msg) -> None:
        self._log_3d(msg, "truth")

    @_guard(topics.HEAD_POSE, "head_pose")
    def _head_pose(self, msg) -> None:
        self._log_pose(msg, "tracked")

    @_guard(topics.GT_HEAD_POSE, "truth_head_pose")
    def _truth_pose(self, msg) -> None:
        self._log_pose(msg, "truth")

    @_guard(topics.MIRRORS, "mirrors")
    def _mirrors_msg(self, msg) -> None:
        self._mirrors = mirrors_from_msg(msg)
        centre = self._centre if self._centre is not None else \
            np.array([0.0, 0.0, DEFAULT_FACE_DEPTH_M])
        self.log.log_mirrors(self._mirrors, centre)

    @_guard(topics.FACE_MESH_VERTICES, "face_mesh")
    def _vertices(self, msg) -> None:
        if self.triangles is None:
            from facecap_animator.face_model import generic_model, load_model

            p = self.params
            model = load_model(Path(p.model).expanduser()) if p.model else generic_model()
            self.triangles, self.n_vertices = np.asarray(model.triangles), model.n_vertices
        vertices, stamp = vertices_from_cloud(msg, self.n_vertices)
        self.log.set_stamp(stamp)
        self.log.log_face_mesh(vertices, self.triangles)

    @_guard(topics.BLENDSHAPES, "blendshapes")
    def _blendshapes(self, msg) -> None:
        b = blendshapes_from_msg(msg)
        self.log.set_stamp(b.stamp_ns)
        self.log.log_blendshapes(b)

    # -- diagnostics and the end -----------------------------------------------------------
    def counts(self) -> dict[str, int]:
        with self._count_lock:
            return dict(self.logged)

    def status(self, frames: int):
        c = self.counts()
        extra = {f"{k}_logged": v for k, v in sorted(c.items())}
        extra.update({f"received {t}": n for t, n in self.received.items()})
        queued = sum(w.submitted - w.processed - w.dropped for w in (self.images, self.worker))
        extra.update(images_dropped=self.images.dropped, queued=queued)
        dropped = self.images.dropped + self.worker.dropped
        return (f"{c.get('images', 0)} images, {c.get('markers_2d', 0)} markers_2d logged, "
                f"{dropped} dropped", extra, False)

    def destroy_node(self):
        if not self._closed:
            self._closed = True
            for w in (self.images, self.worker):
                w.wait_idle(DRAIN_TIMEOUT_S)     # log what was received before closing
            self.images.stop()
            self.worker.stop()
            # StageNode's closing log line would go to a context SIGINT has shut down: the line
            # below says it all, on stderr
            result = Node.destroy_node(self)
            try:
                self.log.close()
            except FacecapError as e:
                print_error(NODE_NAME, e)
            c = self.counts()
            others = ", ".join(f"{v} {k}" for k, v in sorted(c.items()) if k != "images")
            where = self.params.rrd if self.params.mode == "rrd" else self.log.url
            # the context may be shut down already (SIGINT): no ROS logging here
            print(f"viewer: logged {c.get('images', 0)} images ({self.images.dropped} dropped), "
                  f"{others or 'nothing else'} ({self.worker.dropped} dropped, "
                  f"{self.refusals.count} refused) to {where}",
                  file=sys.stderr, flush=True)
            return result
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(ViewerNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
