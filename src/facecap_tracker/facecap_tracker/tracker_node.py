"""``tracker``: camera images in, 2D marker positions of every view out (paper section 3).

Subscribes ``image_raw`` (sensor_msgs/Image) or, with ``compressed:=true``,
``image_raw/compressed``; publishes ``markers_2d`` (the layout of
:mod:`facecap_common.wire.markers`, the image's stamp and frame_id) and a ``/diagnostics``
status (rate, measured/predicted/lost marker-views, dropped and refused frames).

The node only converts messages: :class:`~facecap_tracker.tracker.MarkerTracker` (the same
object ``facecap process`` runs) does the tracking, on a worker thread that always takes the
newest frame. A frame that arrives while the worker is busy replaces the waiting one and is
counted as dropped: frames are never queued without bound. A frame of the wrong size or
encoding is refused with one logged error per cause, and the node keeps running.

    tracker --ros-args -p session:=session.yaml
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from facecap_common import qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import declare_parameters, param, run_node
from facecap_common.session import load_session
from facecap_common.stages import MarkerStatus
from facecap_common.worker import LatestWorker
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.header import stamp_ns
from facecap_common.wire.image import compressed_from_msg, image_from_msg
from facecap_common.wire.markers import markers_2d_to_msg

from .tracker import MarkerTracker

NODE_NAME = "tracker"
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10


@dataclass(frozen=True)
class TrackerParams:
    session: str = param("", "Session YAML (required): markers, colours, first-frame positions, "
                             "view polygons and the tracker section.")
    compressed: bool = param(False, "Subscribe image_raw/compressed (jpeg/png) instead of "
                                    "image_raw.")
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


class TrackerNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, TrackerParams())
        if not p.session:
            raise FacecapError("parameter 'session': a session file is required "
                               "(-p session:=session.yaml)")
        self.session = load_session(p.session)
        self.tracker = MarkerTracker(self.session)
        self._decode = compressed_from_msg if p.compressed else image_from_msg
        self.pub = self.create_publisher(PointCloud2, topics.MARKERS_2D, qos.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self._lock = threading.Lock()
        self._counts = {"refused": 0, "published": 0}
        self._status_sum = [0, 0, 0]            # measured, predicted, lost since the last status
        self._window = (time.monotonic(), 0)
        self._refusals_logged: set[str] = set()
        self.worker = LatestWorker(self._track, name="tracker", on_error=self._worker_error)
        kind, topic = ((CompressedImage, topics.IMAGE_COMPRESSED) if p.compressed
                       else (Image, topics.IMAGE_RAW))
        self.sub = self.create_subscription(kind, topic, self.worker.submit, qos.IMAGE_QOS)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        cam = self.session.camera
        self.get_logger().info(
            f"{self.session.name}: tracking {len(self.session.markers)} markers in "
            f"{cam.width}x{cam.height} frames from {self.sub.topic_name}, publishing "
            f"{self.pub.topic_name}")

    # -- the worker --------------------------------------------------------------------------
    def _track(self, msg) -> None:
        try:
            image = self._decode(msg)
        except ValueError as e:                 # ImageEncodingError: malformed / unsupported
            self._refuse(f"encoding '{getattr(msg, 'encoding', getattr(msg, 'format', ''))}'",
                         str(e))
            return
        cam = self.session.camera
        h, w = image.shape[:2]
        if (w, h) != (cam.width, cam.height):
            self._refuse(f"size {w}x{h}", f"frame is {w}x{h} but the session's camera is "
                                          f"{cam.width}x{cam.height}")
            return
        markers = self.tracker.update(image, stamp_ns(msg.header))
        self.pub.publish(markers_2d_to_msg(markers, msg.header.frame_id))
        counts = [int((markers.status == s).sum()) for s in MarkerStatus]
        with self._lock:
            self._counts["published"] += 1
            self._status_sum = [a + b for a, b in zip(self._status_sum, counts)]

    def _refuse(self, cause: str, problem: str) -> None:
        with self._lock:
            self._counts["refused"] += 1
            first = cause not in self._refusals_logged
            self._refusals_logged.add(cause)
        if first:   # one logged error per cause; the count is in /diagnostics
            self.get_logger().error(f"{self.sub.topic_name}: frame refused: {problem} "
                                    f"(further frames like it are counted in /diagnostics)")

    def _worker_error(self, error: BaseException) -> None:
        self._refuse(type(error).__name__, f"tracking failed: {error}")

    # -- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            published, refused = self._counts["published"], self._counts["refused"]
            measured, predicted, lost = self._status_sum
            self._status_sum = [0, 0, 0]
        t_prev, n_prev = self._window
        now = time.monotonic()
        self._window = (now, published)
        frames = published - n_prev
        rate = frames / (now - t_prev) if now > t_prev else 0.0
        per = max(frames, 1)
        values = {"frames_tracked": published, "rate_hz": f"{rate:.2f}",
                  "frames_dropped": self.worker.dropped, "frames_refused": refused,
                  "measured": f"{measured / per:.1f}", "predicted": f"{predicted / per:.1f}",
                  "lost": f"{lost / per:.1f}"}
        level = WARN if refused or (frames and predicted + lost > measured) else OK
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: marker tracking",
            f"{rate:.1f} Hz, {measured / per:.0f} measured / {predicted / per:.0f} predicted / "
            f"{lost / per:.0f} lost per frame", values, self.get_clock().now().nanoseconds,
            level=level, hardware_id=self.session.name))

    def destroy_node(self):
        self.worker.stop()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(TrackerNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
