"""``tracker``: camera images in, 2D marker positions of every view out (paper section 3).

Subscribes ``image_raw`` (sensor_msgs/Image) or, with ``compressed:=true``,
``image_raw/compressed``; publishes ``markers_2d`` (the layout of
:mod:`facecap_common.wire.markers`, the image's stamp and frame_id) and a ``/diagnostics``
status (rate, measured/predicted/lost marker-views and the measured ones found on epipolar
lines, dropped and refused frames).

The node only converts messages: :class:`~facecap_tracker.tracker.MarkerTracker` (the same
object ``facecap process`` runs) does the tracking, on a worker thread with a short queue
(``queue_depth``, 2: one frame may wait behind the one in progress; beyond that the oldest is
dropped and counted): frames are never queued without bound. Only while it starts (the first
frame's snap or layout registration, ~0.3 s, and the catch-up after it) up to
``startup_queue_depth`` frames wait, so that the track follows the face from its first frame
instead of jumping ahead by the frames a live queue would drop. A frame of the wrong size or
encoding is refused with one logged error per cause, and the node keeps running.

Initialisation (``tracker.initialise``, docs/tracking.md): with ``auto`` the node starts at the
session's initial positions only when its first frame is the session's reference frame: the
session's source is a bag and the frame carries the recorded stamp of its frame
``source.start_frame``. Otherwise (a restart mid-stream, a live device, a video file whose frames
carry publish times) it registers the session's layout to the dots of its first frame.

    tracker --ros-args -p session:=session.yaml
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass

from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from facecap_common import intra, qos, topics
from facecap_common.node import param, run_node
from facecap_common.stage_node import StageNode
from facecap_common.session import VIEWS
from facecap_common.stages import MarkerStatus
from facecap_common.wire.header import stamp_ns
from facecap_common.wire.image import compressed_from_msg, image_from_cdr, image_from_msg
from facecap_common.wire.markers import markers_2d_to_cdr

from .sources import SourceError, open_source

NODE_NAME = "tracker"
#: What a warm spare subscribes to ahead (facecap_common.node._prime_inputs): the frames.
STANDBY_INPUTS = ((Image, topics.IMAGE_RAW), (CompressedImage, topics.IMAGE_COMPRESSED))


@dataclass(frozen=True)
class TrackerParams:
    session: str = param("", "Session YAML (required): markers, colours, first-frame positions, "
                             "view polygons and the tracker section.")
    compressed: bool = param(False, "Subscribe image_raw/compressed (jpeg/png) instead of "
                                    "image_raw.")
    queue_depth: int = param(2, "Frames that may wait while the tracker is busy; the oldest is "
                                "dropped beyond that. 2 (live): one frame may wait behind the "
                                "one in progress, so a single slow frame drops nothing; 1: "
                                "always the newest frame; a recording's length: nothing is "
                                "dropped, latency grows instead.", minimum=1)
    startup_queue_depth: int = param(60, "Frames that may wait while the tracker starts: its "
                                         "first frame (snapping the clicks, or registering "
                                         "the layout on a live frame: ~0.3 s) and the catch-up "
                                         "after it, so that tracking follows the motion from "
                                         "the first frame on instead of jumping ahead; then "
                                         "queue_depth.", minimum=1)
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


class TrackerNode(StageNode):
    def __init__(self):
        super().__init__(NODE_NAME, TrackerParams(), "marker tracking")
        compressed = self.params.compressed
        self._decode = compressed_from_msg if compressed else image_from_msg
        self.pub = intra.create_publisher(self, PointCloud2, topics.MARKERS_2D, qos.BURST_QOS)
        self._status_lock = threading.Lock()
        # since the last status: measured, predicted, lost; of the measured, found on epipolar
        # lines (step 9); of the predicted, withheld by the epipolar check and unconfirmed
        self._status_sum = [0] * 6
        # the core (imported and its compiled search loaded by warm_up, before rclpy started)
        # before the image subscription: a frame source that waits for its subscribers must
        # not start while this node cannot take frames (the reader keeps only IMAGE_QOS.depth)
        from .tracker import MarkerTracker
        self.tracker = MarkerTracker(self.session)
        self._reference_ns = reference_stamp_ns(self.session)
        kind, topic = ((CompressedImage, topics.IMAGE_COMPRESSED) if compressed
                       else (Image, topics.IMAGE_RAW))
        # until the first frame is tracked and the frames that came meanwhile are caught up
        self._starting = True
        worker = self.start_worker(self._track, max(self.params.queue_depth,
                                                    self.params.startup_queue_depth))
        # image_raw is taken serialised (raw): a frame the worker drops costs no deserialising,
        # one it tracks is read in place (wire.image.image_from_cdr); in-process from a frame
        # source composed into this process (facecap_common.intra)
        self.sub = (self.create_subscription(kind, topic, worker.submit, qos.IMAGE_QOS)
                    if compressed else
                    self.subscribe_stage(kind, topic, worker.submit, qos.IMAGE_QOS))
        cam = self.session.camera
        self.get_logger().info(
            f"{self.session.name}: tracking {len(self.session.markers)} markers in "
            f"{cam.width}x{cam.height} frames from {self.sub.topic_name}, publishing "
            f"{self.pub.topic_name}")

    def _track(self, msg) -> None:
        try:
            if isinstance(msg, bytes):
                msg = image_from_cdr(msg)
            image = self._decode(msg)
        except ValueError as e:                 # ImageEncodingError: malformed / unsupported
            cause = getattr(msg, "encoding", getattr(msg, "format", ""))
            self.refuse(f"encoding '{cause}'", f"{self.sub.topic_name}: frame refused: {e}")
            return
        cam = self.session.camera
        h, w = image.shape[:2]
        if (w, h) != (cam.width, cam.height):
            self.refuse(f"size {w}x{h}", f"{self.sub.topic_name}: frame refused: frame is "
                                         f"{w}x{h} but the session's camera is "
                                         f"{cam.width}x{cam.height}")
            return
        stamp = stamp_ns(msg.header)
        if self.tracker.frame == 0:
            self.tracker.at_reference = stamp == self._reference_ns
            if self.tracker.registers:
                self.get_logger().info(f"first frame (stamp {stamp}) is not the session's "
                                       f"reference frame: registering its marker layout")
        first = self.tracker.frame == 0
        unchecked = self.tracker.epipolar.unfitted
        markers = self.tracker.update(image, stamp)
        if first:                   # step 8's mirror normals were fitted on this frame
            for line in self.tracker.epipolar.skipped.values():
                self.get_logger().warning(f"epipolar check: {line}")
        elif unchecked != self.tracker.epipolar.unfitted:     # fitted later (every 10 frames)
            for v in set(unchecked) - set(self.tracker.epipolar.unfitted):
                self.get_logger().info(f"epipolar check: {VIEWS[v]} checked from frame "
                                       f"{self.tracker.frame - 1}")
        self.pub.publish(markers_2d_to_cdr(markers, msg.header.frame_id))
        if self._starting and self.worker.pending <= self.params.queue_depth:
            self._starting = False            # caught up: live from here on
            self.worker.set_depth(self.params.queue_depth)
        counts = [int((markers.status == s).sum()) for s in MarkerStatus]
        counts += [self.tracker.line_measured, self.tracker.withheld_epipolar,
                   self.tracker.withheld_unconfirmed]
        with self._status_lock:
            self._status_sum = [a + b for a, b in zip(self._status_sum, counts)]
        self.published()

    def status(self, frames: int):
        with self._status_lock:
            measured, predicted, lost, on_lines, off_line, unconfirmed = (
                v / max(frames, 1) for v in self._status_sum)
            self._status_sum = [0] * 6
        return (f"{measured:.0f} measured / {predicted:.0f} predicted / {lost:.0f} lost per "
                f"frame", {"measured": f"{measured:.1f}", "predicted": f"{predicted:.1f}",
                           "lost": f"{lost:.1f}", "measured_on_epipolar_lines": f"{on_lines:.1f}",
                           "predicted_withheld_off_epipolar_lines": f"{off_line:.1f}",
                           "predicted_withheld_unconfirmed": f"{unconfirmed:.1f}"},
                bool(frames) and predicted + lost > measured)


def reference_stamp_ns(session) -> int | None:
    """The recorded stamp (ns) of the frame the session's initial positions were set on: frame
    ``source.start_frame`` of the session's source when that is a bag; None otherwise (a
    device, a video file or image folder, which record no stamps, or a source that cannot be
    read)."""
    uri = session.source.uri
    if not uri or not str(uri).endswith(".mcap"):
        return None
    try:
        src = open_source(str(uri), start_frame=session.source.start_frame)
    except SourceError:
        return None
    try:
        frame = src.read()
    except SourceError:
        return None
    finally:
        src.close()
    return None if frame is None else frame.stamp_ns


def warm_up() -> None:
    """Run before rclpy starts, and by a warm spare before it waits
    (:mod:`facecap_common.node`): import the core (numba, scipy) and load its compiled search
    from numba's cache."""
    from facecap_common.bag import BagReader  # noqa: F401  (a bag source's reader)

    from . import search_kernel
    from .tracker import MarkerTracker  # noqa: F401

    search_kernel.compile_now()


def main(args=None):
    sys.exit(run_node(TrackerNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
