"""``frame_source``: publishes a camera, video file, image folder or bag as ``image_raw``.

Topics (relative, default namespace ``/facecap``): ``image_raw`` (sensor_msgs/Image bgr8),
``camera_info`` (every frame, same stamp), optionally ``image_raw/compressed`` (jpeg), and
``/diagnostics`` at 1 Hz. Header stamps: the acquisition time for a device; for a bag, each
frame's recorded header stamp (as ``ros2 bag play`` does), so outputs line up with the bag's
ground truth by stamp, or with ``restamp:=true`` the publish time (for latency runs); the publish
time for a video file or an image folder, which record no stamps.

Session: the ``session`` parameter, else, when the source is a bag that carries one (an
attachment, :mod:`facecap_common.bag.session`; ``facecap sim --bag`` and ``bags/sample.mcap``
do), the bag's own session: its camera and source settings are the defaults.

A worker thread reads, paces (absolute deadlines, :class:`~facecap_tracker.sources.Pacer`) and
publishes; the executor only serves discovery, parameters and the diagnostics timer. At the end of
a non-looping source the node waits (at most ``END_ACK_TIMEOUT_S``) until the reliable subscribers
acknowledged the last frames, so the tail is not lost when the process exits, logs a summary and
the process exits 0.

``rate:=max`` means "as fast as the slowest reliable subscriber": the image publishers keep the
last ``qos.IMAGE_QOS.depth`` frames, so before that many frames are unacknowledged the worker
waits until every reliable subscriber acknowledged them (at most ``MAX_RATE_ACK_TIMEOUT_S``, then
it goes on with a warning); no frame is overwritten before a subscriber received it. (Fast DDS
acknowledges on writer heartbeats: frames of ~64 KB and more carry one, smaller ones may wait for
the periodic heartbeat.) camera_info is latched with depth 1: a slow subscriber gets the latest.
A subscriber that takes messages more slowly than they arrive still needs a queue (depth) of its
own deep enough for the run.

    frame_source --ros-args -p source:=capture.mkv -p rate:=30.0 -p camera_info_url:=cam.yaml
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from facecap_common import intra, qos, topics
from facecap_common.camera import CameraIntrinsics
from facecap_common.errors import FacecapError, SessionError
from facecap_common.node import declare_parameters, param, run_node, wait_for_acks
from facecap_common.session import parse_rate
from facecap_common.wire.camera_info import camera_info_to_msg
from facecap_common.wire.header import cdr_with_stamp, header
from facecap_common.wire.image import compressed_to_msg, image_to_cdr

from .sources import Pacer, open_source

NODE_NAME = "frame_source"
# Period of the /diagnostics status (and of the rate it reports).
DIAGNOSTICS_PERIOD_S = 1.0
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10
# Poll period of the subscriber count while waiting for subscribers.
SUBSCRIBER_POLL_S = 0.02
# How long destroy_node waits for the worker thread (a pending ack wait ends within ACK_POLL_S).
WORKER_JOIN_TIMEOUT_S = 2.0
# rate:=max: longest wait for the reliable subscribers to acknowledge the queued frames before
# going on (more than Fast DDS's default 3 s writer heartbeat period, which small frames may need).
MAX_RATE_ACK_TIMEOUT_S = 5.0
# End of a non-looping source: longest wait for the last messages to be acknowledged before exit.
END_ACK_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class SessionParam:
    """Declared first: they choose the session whose values are the defaults of the rest."""

    session: str = param("", "Session YAML; its `source` and `camera` sections give the defaults "
                             "of the parameters below. Optional: a bag source that carries a "
                             "session uses its own.")
    source: str = param("", "Frame source: /dev/videoN or an index, a video file, an image "
                            "folder or an .mcap bag (default: the session's source.uri).")


@dataclass(frozen=True)
class FrameSourceParams:
    rate: str = param("realtime", "realtime (the source's fps, or the recorded stamps of a bag), "
                                  "max (as fast as the slowest reliable subscriber "
                                  "acknowledges each frame), or a rate in Hz.")
    loop: bool = param(False, "Start again at start_frame at the end of a file, folder or bag.")
    start_frame: int = param(0, "First frame of a file, folder or bag.", minimum=0)
    max_frames: int = param(0, "Stop after this many frames (0: all).", minimum=0)
    width: int = param(0, "Device frame width to request (0: the device's default).", minimum=0)
    height: int = param(0, "Device frame height to request (0: the device's default).",
                        minimum=0)
    fps: float = param(0.0, "Device frame rate to request; nominal rate of an image folder "
                            "(0: device default / 30 Hz).", minimum=0)
    fourcc: str = param("", "Device pixel format to request, e.g. MJPG or YUYV (empty: default).")
    camera_info_url: str = param("", "camera_info YAML (path or file:// URL). Default: the "
                                     "session's camera, else the camera_info recorded in a bag; "
                                     "without any no camera_info is sent.")
    frame_id: str = param(topics.CAMERA_FRAME, "frame_id of image_raw and camera_info.")
    restamp: bool = param(False, "Stamp a bag's frames with the publish time instead of their "
                                 "recorded header stamps (latency runs; a looping bag repeats "
                                 "its stamps otherwise). Devices always keep the acquisition "
                                 "time, files and folders always get the publish time.")
    publish_compressed: bool = param(False, "Also publish image_raw/compressed (jpeg).")
    jpeg_quality: int = param(90, "JPEG quality of image_raw/compressed (1-100).",
                             minimum=1, maximum=100)
    wait_for_subscribers: int = param(0, "Hold the first frame until the image topics "
                                         "(image_raw and image_raw/compressed together) have "
                                         "this many subscribers (0: do not wait).", minimum=0)
    wait_for_subscribers_timeout: float = param(30.0, "Seconds to wait for those subscribers "
                                                      "before giving up with an error.",
                                                minimum=0)


class FrameSourceNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME, namespace=topics.NAMESPACE)
        self.done = Future()
        first = declare_parameters(self, SessionParam())
        session = _session(first.session, first.source)
        if session is not None and not first.session:
            self.get_logger().info(f"{first.source}: using the session the bag carries")
        defaults, camera = _session_defaults(session)
        p = self.params = declare_parameters(self, defaults)
        self.source_uri = first.source or (session.source.uri if session is not None else "")
        self.rate = _checked(parse_rate, p.rate)
        if p.max_frames < 0:
            raise FacecapError(f"parameter 'max_frames': must be >= 0, got {p.max_frames}")
        if not 1 <= p.jpeg_quality <= 100:
            raise FacecapError(f"parameter 'jpeg_quality': must be in 1..100, got {p.jpeg_quality}")
        if p.camera_info_url:
            camera = _load_camera_info(p.camera_info_url)

        self.src = open_source(self.source_uri, width=p.width, height=p.height, fps=p.fps,
                               fourcc=p.fourcc, start_frame=p.start_frame, loop=p.loop)
        for note in self.src.notes:
            self.get_logger().warning(note)
        if camera is None and self.src.camera is not None:
            camera = self.src.camera
            self.get_logger().info(f"{self.src.name}: camera_info as recorded in the bag")
        self.camera: CameraIntrinsics | None = camera

        # serialised frames, also handed in-process to a tracker composed into this process
        self.pub_image = intra.create_publisher(self, Image, topics.IMAGE_RAW, qos.IMAGE_QOS)
        self.pub_info = (self.create_publisher(CameraInfo, topics.CAMERA_INFO, qos.LATCHED_QOS)
                         if camera is not None else None)
        self.pub_compressed = (self.create_publisher(CompressedImage, topics.IMAGE_COMPRESSED,
                                                     qos.IMAGE_QOS)
                               if p.publish_compressed else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        if camera is None:
            self.get_logger().warning("no camera_info_url and no session camera: camera_info "
                                      "is not published")
        self.published = 0
        self._image_publishers = [pub for pub in (self.pub_image, self.pub_compressed)
                                  if pub is not None]
        self._unacked = 0   # rate max: frames published since all were last acknowledged
        self._window = (time.monotonic(), 0)
        self._pacer: Pacer | None = None
        self._stop = threading.Event()
        self._unacked_warned = False
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(f"{self.src.name}: {self.src.frame_count or 'unknown'} frames, "
                               f"rate {self.rate}, publishing {self.pub_image.topic_name}")
        self._worker = threading.Thread(target=self._run, name="frame_source", daemon=True)

    def start(self) -> None:
        """Start publishing (:func:`~facecap_common.node.run_node` calls it once the node is
        constructed)."""
        self._worker.start()

    # -- the worker ----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._wait_for_subscribers()
            self._publish_all()
        except FacecapError as e:
            self._finish(error=e)
        except Exception as e:  # noqa: BLE001 - after shutdown rclpy raises from publish()
            self._finish(error=None if self._stop.is_set() or not self.context.ok() else e)
        else:
            self._finish()

    def _wait_for_subscribers(self) -> None:
        want, timeout = self.params.wait_for_subscribers, self.params.wait_for_subscribers_timeout
        if want <= 0:
            return
        deadline = time.monotonic() + timeout
        while self._image_subscribers() < want:
            if self._stop.wait(SUBSCRIBER_POLL_S):
                return
            if time.monotonic() > deadline:
                raise FacecapError(f"{self.pub_image.topic_name}: fewer than {want} "
                                   f"subscriber(s) after {timeout:g} s "
                                   f"(parameter wait_for_subscribers)")

    def _image_subscribers(self) -> int:
        """Subscribers of the frames: image_raw plus image_raw/compressed (e.g. a recorder)."""
        n = self.pub_image.get_subscription_count()
        return n + (self.pub_compressed.get_subscription_count() if self.pub_compressed else 0)

    def _publish_all(self) -> None:
        p, src = self.params, self.src
        pacer = self._pacer = Pacer.for_source(self.rate, src, sleep=self._stop.wait)
        clock = self.get_clock()
        self._t_first = None
        size_checked = False
        info_cdr = None
        while not self._stop.is_set() and not (p.max_frames and self.published >= p.max_frames):
            frame = src.read()
            if frame is None:
                break
            if not size_checked and self.camera is not None:
                size_checked = True
                h, w = frame.image.shape[:2]
                if (w, h) != (self.camera.width, self.camera.height):
                    self.get_logger().warning(f"frames are {w}x{h} but camera_info is "
                                              f"{self.camera.width}x{self.camera.height}")
            pacer.wait(frame)
            if self._stop.is_set():
                break
            keep = frame.stamp_ns and (src.live or not p.restamp)   # recorded or acquired
            stamp = frame.stamp_ns if keep else clock.now().nanoseconds
            hdr = header(stamp, p.frame_id)
            # serialised by wire.image (one copy of the pixels, ~0.1 ms): rclpy neither converts
            # the 1 MB to C nor serialises it again
            self.pub_image.publish(image_to_cdr(frame.image, stamp, p.frame_id))
            if self.pub_info is not None:
                if info_cdr is None:     # the same camera every frame: serialised once
                    info_cdr = serialize_message(camera_info_to_msg(self.camera, header(
                        0, p.frame_id)))
                self.pub_info.publish(cdr_with_stamp(info_cdr, stamp))
            if self.pub_compressed is not None:
                self.pub_compressed.publish(compressed_to_msg(frame.image, hdr,
                                                              quality=p.jpeg_quality))
            self.published += 1
            if self._t_first is None:
                self._t_first = time.monotonic()
            if self.rate == "max":
                self._throttle()
        if not self._stop.is_set():
            elapsed = time.monotonic() - (self._t_first or time.monotonic())
            mean = (self.published - 1) / elapsed if elapsed > 0 else 0.0
            self.get_logger().info(f"{src.name}: end of source, published {self.published} "
                                   f"frames in {elapsed:.2f} s (mean {mean:.2f} Hz, "
                                   f"{pacer.late} late)")
            # the tail must not die with the process
            self._wait_for_acks(self._image_publishers + [self.pub_info], END_ACK_TIMEOUT_S)

    def _throttle(self) -> None:
        """rate max: before the image queues could overwrite an unacknowledged frame, wait."""
        self._unacked += 1
        if wait_for_acks(self._image_publishers, 0.0):
            self._unacked = 0
        elif self._unacked >= qos.IMAGE_QOS.depth:
            self._wait_for_acks(self._image_publishers, MAX_RATE_ACK_TIMEOUT_S)
            self._unacked = 0

    def _wait_for_acks(self, publishers, timeout: float) -> None:
        """Until the reliable subscribers acknowledged everything ``publishers`` published."""
        if not wait_for_acks(publishers, timeout, stop=self._stop):
            if not self._stop.is_set() and not self._unacked_warned:
                self._unacked_warned = True
                self.get_logger().warning(f"frame {self.published - 1} not acknowledged by every "
                                          f"subscriber within {timeout:g} s (a subscriber is "
                                          f"stalled); going on, frames may be lost")

    def _finish(self, error: BaseException | None = None) -> None:
        if not self.done.done():
            if error is None:
                self.done.set_result(0)
            else:
                self.done.set_exception(error)

    # -- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        t_prev, n_prev = self._window
        now, n = time.monotonic(), self.published
        self._window = (now, n)
        rate = (n - n_prev) / (now - t_prev) if now > t_prev else 0.0
        late = self._pacer.late if self._pacer is not None else 0
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK, name=f"{self.get_fully_qualified_name()}: frame source",
            message=f"{rate:.1f} Hz", hardware_id=str(self.src.name),
            values=[KeyValue(key=k, value=str(v)) for k, v in (
                ("source", self.src.name), ("frames_published", n), ("rate_hz", f"{rate:.2f}"),
                ("late_frames", late), ("target_rate", self.rate))])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def destroy_node(self):
        self._stop.set()
        if self._worker.is_alive():
            self._worker.join(timeout=WORKER_JOIN_TIMEOUT_S)
        self.src.close()
        return super().destroy_node()


def _checked(fn, value, name: str = "rate"):
    try:
        return fn(value)
    except FacecapError as e:
        problem = str(e).split(": ", 1)[-1]
        raise FacecapError(f"parameter '{name}': {problem}") from None


def _session(session_path: str, source: str):
    """The session file if one is given, else the session a bag source carries, else None."""
    if session_path:
        from facecap_common.session import load_session
        return load_session(session_path)
    if source.lower().endswith(".mcap") and Path(source).expanduser().is_file():
        from facecap_common.bag.session import session_from_bag
        return session_from_bag(Path(source).expanduser())
    return None


def _session_defaults(s):
    """Parameter defaults (and the camera) from the session, if there is one."""
    defaults = FrameSourceParams()
    if s is None:
        return defaults, None
    return replace(defaults, rate=str(s.source.rate), loop=s.source.loop,
                   start_frame=s.source.start_frame,
                   frame_id=s.camera_frame_id or topics.CAMERA_FRAME), s.camera


def _load_camera_info(url: str) -> CameraIntrinsics:
    if url.startswith("file://"):
        url = url[len("file://"):]
    elif "://" in url:
        raise SessionError(f"camera_info_url {url!r}: only paths and file:// URLs are supported")
    return CameraIntrinsics.load(Path(url).expanduser())


def main(args=None):
    sys.exit(run_node(FrameSourceNode, args, name=NODE_NAME,
                      parameters=(SessionParam, FrameSourceParams),
                      description=__doc__.split("\n\n")[0]))


if __name__ == "__main__":
    main()
