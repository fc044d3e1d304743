"""``animator``: facial motion in, the deformed face model out (paper section 5.2).

Subscribes ``facial_motion`` (the PointCloud2 layout of :mod:`facecap_common.wire.markers`: head
frame, one point per session marker with its neutral position); publishes ``face_mesh``
(visualization_msgs/Marker TRIANGLE_LIST, :mod:`facecap_common.wire.mesh`) and
``face_mesh/vertices`` (PointCloud2, the model's vertex order), both with the input's stamp and
frame (``facecap_head``), and a ``/diagnostics`` status.

The node only converts messages: :class:`~facecap_animator.animator.Animator` (the same object
``facecap process`` runs) deforms the model. The markers are attached to the model from the
first message's neutral positions (or read from ``attachment``), on a worker thread that always
takes the newest message. A malformed message is refused with one logged error per cause and the
node keeps running.

    animator --ros-args -p session:=session.yaml [-p model:=head.obj] [-p attachment:=att.json]
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker

from facecap_common import qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import declare_parameters, param, run_node
from facecap_common.outputs import check_output
from facecap_common.session import load_session
from facecap_common.worker import LatestWorker
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.markers import facial_motion_from_msg
from facecap_common.wire.mesh import mesh_marker_cdr, vertices_to_cloud
from facecap_common.wire.pointcloud import PointCloudLayoutError

from .animator import Animator
from .attach import attach_markers, load_attachment
from .face_model import generic_model, load_model

NODE_NAME = "animator"
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10


@dataclass(frozen=True)
class AnimatorParams:
    session: str = param("", "Session YAML (required): the markers (names, regions) and the "
                             "animation section.")
    model: str = param("", "Face model mesh (.obj/.ply with a .json sidecar, e.g. from facecap "
                           "fit-model); empty: the generic model.")
    attachment: str = param("", "Marker attachment JSON to use; empty: attach automatically "
                                "from the first message's neutral positions.")
    save_attachment: str = param("", "Write the automatic attachment to this JSON file.")
    overwrite: bool = param(False, "Replace an existing save_attachment file.")
    publish_marker: bool = param(True, "Publish face_mesh (Marker TRIANGLE_LIST) besides "
                                       "face_mesh/vertices.")
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=1e-3)


class AnimatorNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, AnimatorParams())
        if not p.session:
            raise FacecapError("parameter 'session': a session file is required "
                               "(-p session:=session.yaml)")
        self.session = load_session(p.session)
        self.model = load_model(p.model) if p.model else generic_model()
        self.attachment = load_attachment(p.attachment, self.model) if p.attachment else None
        if self.attachment is not None and \
                self.attachment.names != self.session.marker_names:
            raise FacecapError(f"parameter 'attachment': {p.attachment} is for other markers "
                               f"than {self.session.path} (names differ)")
        if p.save_attachment:
            check_output(p.save_attachment, p.overwrite, "attachment",
                         flag="-p overwrite:=true")
        self.animator: Animator | None = None
        self.pub_mesh = self.create_publisher(Marker, topics.FACE_MESH, qos.DATA_QOS)
        self.pub_vertices = self.create_publisher(PointCloud2, topics.FACE_MESH_VERTICES,
                                                  qos.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self._lock = threading.Lock()
        self._counts = {"refused": 0, "published": 0, "missing": 0}
        self._window = (time.monotonic(), 0)
        self._refusals_logged: set[str] = set()
        self.worker = LatestWorker(self._animate, name="animator", on_error=self._worker_error)
        self.sub = self.create_subscription(PointCloud2, topics.FACIAL_MOTION, self.worker.submit,
                                            qos.DATA_QOS)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(
            f"{self.session.name}: animating model {self.model.name!r} "
            f"({self.model.n_vertices} vertices) from {self.sub.topic_name}, publishing "
            f"{self.pub_mesh.topic_name} and {self.pub_vertices.topic_name}")

    # -- the worker --------------------------------------------------------------------------
    def _start(self, motion) -> Animator:
        att = self.attachment
        if att is None:
            regions = [m.region for m in self.session.markers]
            att = attach_markers(self.model, motion.neutral_m, regions, self.session.marker_names)
            if self.params.save_attachment:
                att.save(Path(self.params.save_attachment))
            self.get_logger().info(
                f"attached {int(att.attached.sum())} markers to the model (scale "
                f"{att.similarity.scale:.3f}, largest distance "
                f"{1e3 * float(max(att.distance_m[att.attached], default=0)):.1f} mm)")
        return Animator(self.model, att, self.session.animation)

    def _animate(self, msg) -> None:
        with self._lock:
            frame = self._counts["published"]
        try:
            motion = facial_motion_from_msg(msg, len(self.session.markers), frame)
        except PointCloudLayoutError as e:
            self._refuse(type(e).__name__ + str(e)[:20], f"facial motion refused: {e}")
            return
        if self.animator is None:
            self.animator = self._start(motion)
        mesh = self.animator.update(motion)
        frame_id = msg.header.frame_id or topics.HEAD_FRAME
        self.pub_vertices.publish(vertices_to_cloud(mesh.vertices_m, mesh.stamp_ns, frame_id))
        if self.params.publish_marker:
            self.pub_mesh.publish(mesh_marker_cdr(mesh.vertices_m, self.model.triangles,
                                                  mesh.stamp_ns, frame_id))
        with self._lock:
            self._counts["published"] += 1
            self._counts["missing"] += int(np.isnan(motion.xyz_m[self.animator.feature])
                                           .any(axis=1).sum())

    def _refuse(self, cause: str, problem: str) -> None:
        with self._lock:
            self._counts["refused"] += 1
            first = cause not in self._refusals_logged
            self._refusals_logged.add(cause)
        if first:   # one logged error per cause; the count is in /diagnostics
            self.get_logger().error(f"{self.sub.topic_name}: {problem} (further messages like "
                                    f"it are counted in /diagnostics)")

    def _worker_error(self, error: BaseException) -> None:
        self._refuse(type(error).__name__, f"animation failed: {error}")

    # -- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            published, refused = self._counts["published"], self._counts["refused"]
            missing = self._counts["missing"]
            self._counts["missing"] = 0
        t_prev, n_prev = self._window
        now = time.monotonic()
        self._window = (now, published)
        frames = published - n_prev
        rate = frames / (now - t_prev) if now > t_prev else 0.0
        values = {"frames_animated": published, "rate_hz": f"{rate:.2f}",
                  "frames_dropped": self.worker.dropped, "frames_refused": refused,
                  "missing_markers": f"{missing / max(frames, 1):.1f}"}
        level = WARN if refused else OK
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: face animation",
            f"{rate:.1f} Hz, {missing / max(frames, 1):.1f} missing markers per frame", values,
            self.get_clock().now().nanoseconds, level=level, hardware_id=self.session.name))

    def destroy_node(self):
        self.worker.stop()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(AnimatorNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
