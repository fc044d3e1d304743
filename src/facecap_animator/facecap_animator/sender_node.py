"""The shared skeleton of the UDP sender nodes (``vmc_sender``, ``livelink_sender``).

Subscribes ``blendshapes`` (sensor_msgs/JointState, :mod:`facecap_common.wire.blendshapes`) and
``head_pose`` (geometry_msgs/PoseStamped); each blendshapes message is encoded with the latest
head pose by the subclass's :meth:`SenderNode.datagrams` and sent through a
:class:`~facecap_animator.udp.UdpLink` in the subscription callback (encoding takes ~0.1 ms, far
below a 60 Hz frame). A receiver that is not there, a host that does not resolve or a local port
that is taken is logged as one line when it appears and when it clears; the node keeps running,
retries, and reports the link on ``/diagnostics`` (WARN while there is a problem).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from facecap_common import qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import declare_parameters, param
from facecap_common.refusals import Refusals
from facecap_common.wire.blendshapes import JointStateLayoutError, blendshapes_from_msg
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.header import stamp_ns
from facecap_common.wire.pose import pose_from_msg

from .arkit import ArkitVector
from .udp import UdpLink

# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10
# A head pose older than this (stamps) than the blendshapes it would go with counts as lost.
HEAD_POSE_MAX_AGE_S = 0.5
MAX_PORT = 65535


@dataclass(frozen=True)
class HeadState:
    """The latest head pose: R (3, 3), t (3,) metres, its stamp, and the first translation
    received (the neutral frame's) t0 (3,)."""

    R: np.ndarray
    t: np.ndarray
    stamp_ns: int
    t0: np.ndarray


def port_param(default: int, description: str, allow_zero: bool = False):
    """A UDP port parameter (1..65535, or 0..65535 when 0 means "any")."""
    return param(default, description, minimum=0 if allow_zero else 1, maximum=MAX_PORT)


def diagnostics_param():
    return param(1.0, "Seconds between /diagnostics statuses.", minimum=0.0,
                 exclusive_minimum=True)


class SenderNode(Node):
    """Base of the UDP senders. ``defaults`` is the parameter dataclass (with ``host``, ``port``,
    ``local_port`` and ``diagnostics_period`` fields); subclasses implement :meth:`configure` and
    :meth:`datagrams`."""

    def __init__(self, name: str, defaults):
        super().__init__(name, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, defaults)
        if not p.host.strip():
            raise FacecapError("parameter 'host': must not be empty")
        self.configure(p)
        self.link = UdpLink(p.host, p.port, p.local_port)
        self.head: HeadState | None = None
        self.frames = 0
        self._arkit = ArkitVector()
        self._unknown_warned = False
        self.refusals = Refusals(self.get_logger().error)
        self._window = (time.monotonic(), 0)
        self.sub_shapes = self.create_subscription(JointState, topics.BLENDSHAPES,
                                                   self._on_blendshapes, qos.DATA_QOS)
        self.sub_head = self.create_subscription(PoseStamped, topics.HEAD_POSE, self._on_head,
                                                 qos.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(f"streaming {self.sub_shapes.topic_name} and "
                               f"{self.sub_head.topic_name} to {self.link.where}")
        line = self.link.connect()
        if line is not None:
            self.get_logger().warning(line)

    # -- to implement --------------------------------------------------------------------------
    def configure(self, params) -> None:
        """Validate the subclass's parameters (raise FacecapError) and build its encoder."""
        raise NotImplementedError

    def datagrams(self, arkit: np.ndarray, stamp: int, head: HeadState | None) -> list[bytes]:
        """The datagrams of one frame: (52,) ARKit weights, the frame's stamp (ns), and the
        latest head pose if it is at most HEAD_POSE_MAX_AGE_S older (else None)."""
        raise NotImplementedError

    # -- callbacks -----------------------------------------------------------------------------
    def _malformed(self, topic: str, error) -> None:
        self.refusals.refuse(f"{topic}: {type(error).__name__}",   # one logged line per cause
                             f"{topic}: refused a malformed message ({error}; further "
                             f"messages like it are counted in /diagnostics)")

    def _on_head(self, msg: PoseStamped) -> None:
        try:
            R, t = pose_from_msg(msg)
            if not (np.isfinite(R).all() and np.isfinite(t).all()):
                raise ValueError("pose is not finite")
        except (ValueError, ZeroDivisionError, FloatingPointError) as e:
            self._malformed(self.sub_head.topic_name, e)
            return
        t0 = self.head.t0 if self.head is not None else t
        self.head = HeadState(R, t, stamp_ns(msg.header), t0)

    def _on_blendshapes(self, msg: JointState) -> None:
        try:
            b = blendshapes_from_msg(msg)
        except JointStateLayoutError as e:
            self._malformed(self.sub_shapes.topic_name, e)
            return
        arkit = self._arkit.vector(b.names, b.weights)
        if self._arkit.unknown and not self._unknown_warned:
            self._unknown_warned = True
            self.get_logger().warning(f"{self.sub_shapes.topic_name}: ignoring names that are "
                                      f"not ARKit shapes: {', '.join(self._arkit.unknown[:5])}")
        head = self.head
        if head is not None and abs(b.stamp_ns - head.stamp_ns) > HEAD_POSE_MAX_AGE_S * 1e9:
            head = None
        line = self.link.send(self.datagrams(arkit, b.stamp_ns, head))
        self.frames += 1
        if line is not None and self.link.problem:
            self.get_logger().warning(line)
        elif line is not None:   # rclpy: one severity per call site
            self.get_logger().info(line)

    # -- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        t_prev, n_prev = self._window
        now, n = time.monotonic(), self.frames
        self._window = (now, n)
        rate = (n - n_prev) / (now - t_prev) if now > t_prev else 0.0
        problem = self.link.problem
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: {self.link.where}",
            problem or f"{rate:.1f} Hz", {
                "destination": self.link.where, "frames": n, "rate_hz": f"{rate:.2f}",
                "datagrams_sent": self.link.sent, "datagrams_dropped": self.link.failed,
                "messages_refused": self.refusals.count, "problem": problem or ""},
            self.get_clock().now().nanoseconds, level=WARN if problem or self.refusals.count else OK))

    def destroy_node(self):
        self.link.close()
        return super().destroy_node()
