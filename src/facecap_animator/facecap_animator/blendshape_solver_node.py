"""``blendshape_solver``: facial motion in, ARKit-52 blendshape weights out.

Subscribes ``facial_motion`` (the PointCloud2 of :mod:`facecap_common.wire.markers`: head frame,
one point per session marker with its neutral position); publishes ``blendshapes``
(sensor_msgs/JointState of :mod:`facecap_common.wire.blendshapes`: the 52 ARKit names, weights
in [0, 1], the input's stamp) and a ``/diagnostics`` status.

The node only converts messages: :class:`~facecap_animator.blendshapes.BlendshapeSolver` solves.
The markers are attached to the face model from the first message's neutral positions (or read
from ``attachment``). No marker sees the eyelids: with ``blinks`` (default) eyeBlinkLeft and
eyeBlinkRight are the closure of the animator's blink process (:mod:`.blink`, the session's
``animation`` section, timed by the message stamps from the first message), the same blinks the
``animator`` node gives the mesh when both start on the same message; the eye gaze and the
tongue stay 0. A malformed message is refused with one logged error per cause and the node keeps
running.

    blendshape_solver --ros-args -p session:=session.yaml [-p model:=head.obj]
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from facecap_common import qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import declare_parameters, param, run_node
from facecap_common.session import load_session
from facecap_common.wire.blendshapes import blendshapes_to_msg
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.markers import facial_motion_from_msg
from facecap_common.wire.pointcloud import PointCloudLayoutError

from .attach import attach_markers, load_attachment
from .blendshapes import BlendshapeSolver, arkit_basis, generic_basis
from .blink import BlinkProcess
from .face_model import generic_model, load_model

NODE_NAME = "blendshape_solver"
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10


@dataclass(frozen=True)
class BlendshapeSolverParams:
    session: str = param("", "Session YAML (required): the markers (names, regions).")
    model: str = param("", "Face model mesh (.obj/.ply with a .json sidecar); empty: the "
                           "generic model.")
    attachment: str = param("", "Marker attachment JSON; empty: attach automatically from the "
                                "first message's neutral positions.")
    blinks: bool = param(True, "eyeBlinkLeft/Right from the animator's blink process (the "
                               "session's animation section); false: 0.")
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


class BlendshapeSolverNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, BlendshapeSolverParams())
        if not p.session:
            raise FacecapError("parameter 'session': a session file is required "
                               "(-p session:=session.yaml)")
        self.session = load_session(p.session)
        self.model = load_model(p.model) if p.model else generic_model()
        self.basis = arkit_basis(self.model) if p.model else generic_basis()
        self.attachment = load_attachment(p.attachment, self.model) if p.attachment else None
        if self.attachment is not None and self.attachment.names != self.session.marker_names:
            raise FacecapError(f"parameter 'attachment': {p.attachment} is for other markers "
                               f"than {self.session.path} (names differ)")
        self.solver: BlendshapeSolver | None = None
        a = self.session.animation
        self.blink = BlinkProcess(a.blink_period_s, a.blink_duration_s, a.blink_seed) \
            if p.blinks else None
        self.frames = self.refused = 0
        self._refusals_logged: set[str] = set()
        self._window = (time.monotonic(), 0)
        self.pub = self.create_publisher(JointState, topics.BLENDSHAPES, qos.DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self.sub = self.create_subscription(PointCloud2, topics.FACIAL_MOTION, self._on_motion,
                                            qos.DATA_QOS)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(f"{self.session.name}: solving ARKit-52 blendshapes from "
                               f"{self.sub.topic_name} on model {self.model.name!r}, "
                               f"publishing {self.pub.topic_name}")

    def _start(self, motion) -> BlendshapeSolver:
        att = self.attachment
        if att is None:
            regions = [m.region for m in self.session.markers]
            att = attach_markers(self.model, motion.neutral_m, regions, self.session.marker_names)
        solver = BlendshapeSolver.for_markers(att, self.basis)
        hidden = [n for n, o in zip(solver.names, solver.observable) if not o]
        self.get_logger().info(f"{int(att.attached.sum())} markers on the model; "
                               f"{len(hidden)} shapes no marker observes stay 0")
        return solver

    def _on_motion(self, msg: PointCloud2) -> None:
        try:
            motion = facial_motion_from_msg(msg, len(self.session.markers), self.frames)
        except PointCloudLayoutError as e:
            self._refuse(type(e).__name__ + str(e)[:20], f"facial motion refused: {e}")
            return
        try:
            if self.solver is None:
                self.solver = self._start(motion)
        except FacecapError as e:          # e.g. too few markers with a neutral position
            self._refuse(type(e).__name__, str(e))
            return
        blink = None
        if self.blink is not None:
            closure = self.blink.closure(motion.stamp_ns * 1e-9)
            blink = (closure, closure)
        b = self.solver.update(motion, blink)
        self.pub.publish(blendshapes_to_msg(b, msg.header.frame_id or topics.HEAD_FRAME))
        self.frames += 1

    def _refuse(self, cause: str, problem: str) -> None:
        self.refused += 1
        if cause not in self._refusals_logged:   # one logged error per cause
            self._refusals_logged.add(cause)
            self.get_logger().error(f"{self.sub.topic_name}: {problem} (further messages like "
                                    f"it are counted in /diagnostics)")

    def _publish_diagnostics(self) -> None:
        t_prev, n_prev = self._window
        now, n = time.monotonic(), self.frames
        self._window = (now, n)
        rate = (n - n_prev) / (now - t_prev) if now > t_prev else 0.0
        stats = self.solver.stats if self.solver is not None else None
        values = {"frames_solved": n, "rate_hz": f"{rate:.2f}", "frames_refused": self.refused,
                  "residual_mm": f"{stats.residual_mm:.3f}" if stats else "",
                  "solver_fallbacks": stats.fallbacks if stats else 0}
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: blendshapes", f"{rate:.1f} Hz", values,
            self.get_clock().now().nanoseconds, level=WARN if self.refused else OK,
            hardware_id=self.session.name))


def main(args=None):
    sys.exit(run_node(BlendshapeSolverNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
