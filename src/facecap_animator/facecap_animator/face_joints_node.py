"""``face_joints``: robot face joint commands from blendshapes and the head pose.

Subscribes ``blendshapes`` and ``head_pose``; per blendshapes message publishes
``face_joint_commands`` (sensor_msgs/JointState: the retargeting file's joints, positions within
their limits, velocities within their velocity limits; :mod:`facecap_animator.retarget`), with
the blendshapes' stamp. The head angles are those of the latest head pose (held while none
arrives).

    face_joints --ros-args -p retarget_file:=my_robot_face.yaml
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from facecap_common import qos, topics
from facecap_common.node import declare_parameters, param, run_node
from facecap_common.refusals import Refusals
from facecap_common.wire.blendshapes import (JointStateLayoutError, blendshapes_from_msg,
                                             joint_commands_to_msg)
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.pose import pose_from_msg

from .arkit import ArkitVector
from .head_angles import head_ypr
from .retarget import EXAMPLE_FILE, Retargeter, load_retarget

NODE_NAME = "face_joints"
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10


@dataclass(frozen=True)
class FaceJointsParams:
    retarget_file: str = param("", "Retargeting YAML (joints, gains, offsets, limits); empty: "
                                   "the shipped example for a simple face.")
    frame_id: str = param("", "frame_id of the joint commands.")
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


class FaceJointsNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, FaceJointsParams())
        path = p.retarget_file or EXAMPLE_FILE
        self.retargeter = Retargeter(load_retarget(path))
        self._arkit = ArkitVector()
        self._ypr: np.ndarray | None = None
        self.refusals = Refusals(self.get_logger().error)
        self.frames = 0
        self._window = (time.monotonic(), 0)
        self.pub = self.create_publisher(JointState, topics.FACE_JOINT_COMMANDS, qos.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self.sub_shapes = self.create_subscription(JointState, topics.BLENDSHAPES,
                                                   self._on_blendshapes, qos.DATA_QOS)
        self.sub_head = self.create_subscription(PoseStamped, topics.HEAD_POSE, self._on_head,
                                                 qos.DATA_QOS)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(f"{path}: {len(self.retargeter.map.names)} joints "
                               f"({', '.join(self.retargeter.map.names)}) on "
                               f"{self.pub.topic_name}")

    def _malformed(self, topic: str, error) -> None:
        self.refusals.refuse(f"{topic}: {type(error).__name__}",   # one logged line per cause
                             f"{topic}: refused a malformed message ({error}; further "
                             f"messages like it are counted in /diagnostics)")

    def _on_head(self, msg: PoseStamped) -> None:
        try:
            R, _ = pose_from_msg(msg)
            ypr = head_ypr(R)
            if not np.isfinite(ypr).all():
                raise ValueError("pose is not finite")
        except ValueError as e:
            self._malformed(self.sub_head.topic_name, e)
            return
        self._ypr = ypr

    def _on_blendshapes(self, msg: JointState) -> None:
        try:
            b = blendshapes_from_msg(msg)
        except JointStateLayoutError as e:
            self._malformed(self.sub_shapes.topic_name, e)
            return
        cmd = self.retargeter.update(self._arkit.vector(b.names, b.weights), self._ypr,
                                     b.stamp_ns)
        self.pub.publish(joint_commands_to_msg(cmd.names, cmd.position, cmd.velocity,
                                               cmd.stamp_ns, self.params.frame_id))
        self.frames += 1

    def _publish_diagnostics(self) -> None:
        t_prev, n_prev = self._window
        now, n = time.monotonic(), self.frames
        self._window = (now, n)
        rate = (n - n_prev) / (now - t_prev) if now > t_prev else 0.0
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: face joints", f"{rate:.1f} Hz",
            {"frames": n, "rate_hz": f"{rate:.2f}", "joints": len(self.retargeter.map.names),
             "messages_refused": self.refusals.count},
            self.get_clock().now().nanoseconds, level=WARN if self.refusals.count else OK))


def main(args=None):
    sys.exit(run_node(FaceJointsNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
