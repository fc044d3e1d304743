"""``reconstructor``: 2D markers of every view in, 3D markers, head pose and facial motion out
(paper section 4).

Subscribes ``markers_2d`` (the tracker's PointCloud2) and ``camera_info``; publishes
``markers_3d`` (camera optical frame, metres, each marker's reprojection residual), ``head_pose``
(geometry_msgs/PoseStamped, the head frame in the camera frame), ``facial_motion`` (head frame),
``mirrors`` (visualization_msgs/MarkerArray, latched, once the planes are known), ``/tf``
(``facecap_camera_optical -> facecap_head``, when the tf2_msgs wheel is installed) and a
``/diagnostics`` status (rate, points per frame, dropped for their residual, seen in one view,
median residual, held head poses, plane state).

The node only converts messages (markers_2d taken and the point clouds published serialised, by
:mod:`facecap_common.wire`: docs/performance.md, "Node overhead"):
:class:`~facecap_geometry.reconstructor.Reconstructor` (the object ``facecap reconstruct`` /
``facecap process`` run) does the work, on a worker thread
(well under a millisecond per frame). The first plane estimate comes after
``first_plane_frames`` frames, then again at twice as many, and so on, until ``plane_frames``
(the core's ``progressive`` mode: output starts after ~1 s, the planes reach the accuracy of
the whole calibration window after it); each estimate takes up to a few seconds: the executor
keeps taking messages meanwhile and the worker's queue (``queue_depth``) holds them, and the
frames received before the first planes are published once they are known
(``publish_backfill``), with their own stamps. A
malformed or inconsistent message is refused with one logged error per cause (counted in
/diagnostics) and the node keeps running.

    reconstructor --ros-args -p session:=session.yaml [-p mirrors_file:=mirrors.yaml]
                  [-p head_frame_file:=head_frame.yaml] [-p state_dir:=DIR]

With ``state_dir`` the node keeps its planes and head frame there, and a reconstructor started
with the same folder takes them over (:mod:`.handover`): a restart mid-take goes on with the
same planes and the same neutral face instead of waiting for a new neutral frame.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, replace

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, PointCloud2
from visualization_msgs.msg import MarkerArray

from facecap_common import intra, qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import param, run_node
from facecap_common.session import ReconstructionConfig
from facecap_common.stage_node import StageNode
from facecap_common.wire.camera_info import camera_info_from_msg
from facecap_common.wire.header import header
from facecap_common.wire.markers import (facial_motion_to_cdr, markers_2d_from_msg,
                                         markers_3d_stage_to_cdr)
from facecap_common.wire.mirrors import mirrors_to_msg
from facecap_common.wire.pointcloud import cloud_from_cdr
from facecap_common.wire.pose import pose_to_msg
from facecap_common.wire.tf import tf_available, tf_message, transform_stamped

from .handover import HEAD_FRAME, Handover
from .reconstructor import Reconstructor

NODE_NAME = "reconstructor"
#: What a warm spare subscribes to ahead (facecap_common.node._prime_inputs).
STANDBY_INPUTS = ((PointCloud2, topics.MARKERS_2D), (CameraInfo, topics.CAMERA_INFO))
# markers_2d DDS queue: the executor takes them at once into the worker's queue; this covers a
# stalled executor on a loaded machine.
MARKERS_QUEUE_DEPTH = 100
# camera_info differing from the session's by more than this (pixels in K) is "another camera".
CAMERA_TOLERANCE_PX = 1e-3
# Frames kept without a neutral frame (fewer than three rigid markers in 3D) before the node
# says so in its log, once: about a second of video.
NEUTRAL_WAIT_WARN_FRAMES = 30


@dataclass(frozen=True)
class ReconstructorParams:
    session: str = param("", "Session YAML (required): markers, rigid set, rulers, views and "
                             "the reconstruction section.")
    mirrors_file: str = param("", "A previous run's mirrors.yaml (overrides the session's "
                                  "reconstruction.mirrors_file): no plane estimate.")
    head_frame_file: str = param("", "A previous run's head_frame.yaml (overrides the "
                                     "session's reconstruction.head_frame_file): its neutral "
                                     "face, not this take's first frame.")
    state_dir: str = param("", "Hand-over folder (facecap launch gives one): the planes and the "
                               "head frame are kept there as they change, and taken over from "
                               "there at start, so a restarted reconstructor goes on where the "
                               "last one stopped (facecap_geometry.handover). Empty: none.")
    state_period: float = param(1.0, "Seconds between writes of the head frame's last pose to "
                                     "state_dir.", minimum=0.0)
    publish_backfill: bool = param(True, "Publish the frames received before the planes were "
                                         "known once they are (with their own stamps).")
    use_camera_info: bool = param(True, "Take the intrinsics from camera_info when it arrives "
                                        "before the first markers_2d (else the session's).")
    queue_depth: int = param(600, "markers_2d messages that may wait for the worker (the plane "
                                  "estimate takes seconds once: 600 is 20 s at 30 Hz); the "
                                  "oldest is dropped beyond that.", minimum=1)
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


def inputs_line(c: ReconstructionConfig, first: int) -> str:
    """The start-up line's account of the planes and the head frame: from the files ``c``
    names, or the planes estimated from the first ``first`` frames (again at twice as many, up
    to ``plane_frames``)."""
    planes = f"planes estimated from the first {first} frames"
    if c.mirrors_file:
        planes = f"planes from {c.mirrors_file}"
    elif first < c.plane_frames:
        planes += f", again at twice as many up to {c.plane_frames}"
    if c.head_frame_file:
        planes += f"; head frame from {c.head_frame_file}"
    return planes


class ReconstructorNode(StageNode):
    def __init__(self):
        super().__init__(NODE_NAME, ReconstructorParams(), "reconstruction")
        p = self.params
        self.config = self.session.reconstruction
        if p.mirrors_file:
            self.config = replace(self.config, mirrors_file=p.mirrors_file)
        if p.head_frame_file:
            self.config = replace(self.config, head_frame_file=p.head_frame_file)
        self.handover = None
        if p.state_dir:
            self.handover = Handover(p.state_dir, self.session, p.state_period)
            self.config, taken = self.handover.resume(self.config)
            if taken:
                self.get_logger().info(f"{p.state_dir}: taken over from the previous "
                                       f"reconstructor: {'; '.join(taken)}")
        #: the head frame is the hand-over folder's, this take's: its last pose too
        self._resume_pose = self.handover is not None and \
            self.config.head_frame_file == str(self.handover.path / HEAD_FRAME)
        self.rec = Reconstructor(self.session, config=self.config, progressive=True,
                                 resume_pose=self._resume_pose)
        self.frame_id = self.session.camera_frame_id
        self.pub_3d = intra.create_publisher(self, PointCloud2, topics.MARKERS_3D,
                                             qos.BURST_QOS)
        self.pub_pose = self.create_publisher(PoseStamped, topics.HEAD_POSE, qos.BURST_QOS)
        self.pub_motion = intra.create_publisher(self, PointCloud2, topics.FACIAL_MOTION,
                                                 qos.BURST_QOS)
        self.pub_mirrors = self.create_publisher(MarkerArray, topics.MIRRORS, qos.LATCHED_QOS)
        self.pub_tf = None
        if tf_available():
            from tf2_msgs.msg import TFMessage
            self.pub_tf = self.create_publisher(TFMessage, "/tf", qos.BURST_QOS)
        else:
            self.get_logger().warning("tf2_msgs is not installed: /tf is not published "
                                      "(head_pose carries the same transform)")
        depth = QoSProfile(depth=MARKERS_QUEUE_DEPTH, reliability=qos.DATA_QOS.reliability,
                           durability=qos.DATA_QOS.durability, history=qos.DATA_QOS.history)
        # camera_info goes through the same worker: the reconstructor's state has one thread.
        # markers_2d is taken serialised (raw): the worker reads the bytes (wire.pointcloud)
        worker = self.start_worker(self._on_message, p.queue_depth)
        self.sub = self.subscribe_stage(PointCloud2, topics.MARKERS_2D, worker.submit, depth)
        self.sub_info = self.create_subscription(CameraInfo, topics.CAMERA_INFO, worker.submit,
                                                 qos.LATCHED_QOS)
        self.frames = 0                   # markers_2d messages accepted (the frame index)
        self._mirrors_sent = None
        self._sums = {"points": 0, "rejected": 0, "single_view": 0, "held": 0,
                      "from_images": 0, "frames": 0}
        self._residuals: list[float] = []
        self._camera_checked = False
        if self.rec.planes is not None:
            self._publish_mirrors()
        self.get_logger().info(
            f"{self.session.name}: reconstructing {len(self.session.markers)} markers from "
            f"{self.sub.topic_name} ({self.config.method}; "
            f"{inputs_line(self.config, self.rec.first_window)})")

    # -- inputs --------------------------------------------------------------------------------
    def _on_message(self, msg) -> None:
        if isinstance(msg, CameraInfo):
            self._on_camera_info(msg)
        else:
            self._on_markers(msg)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            cam = camera_info_from_msg(msg)
        except Exception as e:  # noqa: BLE001 - a malformed message must not stop the node
            self.refuse("camera_info", f"{self.sub_info.topic_name}: refused: {e}")
            return
        current = self.rec.camera
        same = (cam.width, cam.height) == (current.width, current.height) \
            and np.allclose(cam.K, current.K, atol=CAMERA_TOLERANCE_PX) \
            and np.allclose(np.resize(cam.D, 5), np.resize(current.D, 5), atol=1e-9)
        if same or self._camera_checked:
            if not same:
                self.refuse("camera_info changed", f"{self.sub_info.topic_name}: the "
                             f"intrinsics changed after reconstruction started; ignored")
            return
        self._camera_checked = True
        if self.params.use_camera_info and self.frames == 0:
            self.get_logger().info(f"{self.sub_info.topic_name}: using its intrinsics "
                                   f"(fx {cam.K[0, 0]:.1f}) instead of the session's")
            self.rec = Reconstructor(self.session, camera=cam, config=self.config,
                                     progressive=True, resume_pose=self._resume_pose)
        elif not same:
            self.get_logger().warning(f"{self.sub_info.topic_name}: differs from the session's "
                                      f"camera; keeping the session's")

    def _on_markers(self, data: bytes) -> None:
        try:
            msg = cloud_from_cdr(data)
        except ValueError as e:           # PointCloudLayoutError: not a serialised PointCloud2
            self.refuse(f"layout {type(e).__name__}: {str(e)[:40]}",
                        f"{self.sub.topic_name}: message refused: {e}")
            return
        if msg.header.frame_id and msg.header.frame_id != self.frame_id:
            self.refuse(f"frame_id {msg.header.frame_id}",
                         f"{self.sub.topic_name}: frame_id '{msg.header.frame_id}' is not the "
                         f"session's camera frame '{self.frame_id}': refused")
            return
        try:
            m2d = markers_2d_from_msg(msg, len(self.session.markers), frame=self.frames)
        except ValueError as e:           # PointCloudLayoutError: wrong fields / indices
            self.refuse(f"layout {type(e).__name__}: {str(e)[:40]}",
                         f"{self.sub.topic_name}: message refused: {e}")
            return
        self.frames += 1
        self._camera_checked = True
        estimate = self.rec.estimates_next
        if estimate:                      # a bundle adjustment: seconds, nothing comes out
            self.get_logger().info(f"estimating the mirror planes on {estimate} frames "
                                   f"({self.config.method})")
        try:
            result = self.rec.update(m2d)
        except FacecapError as e:         # e.g. no ruler visible in the plane frames
            self.refuse(f"stage {type(e).__name__}", f"reconstruction: {e} (will try again "
                                                      f"with the next frames)")
            return
        except Exception as e:  # noqa: BLE001 - one bad frame must not stop the node
            self.refuse(f"stage {type(e).__name__}", f"{self.sub.topic_name}: frame "
                                                      f"{self.frames - 1} refused: "
                                                      f"reconstruction failed ({e})")
            return
        ready = [] if result.pending else [result]
        late = self.rec.drain()
        if self.params.publish_backfill:
            ready = sorted(late + ready, key=lambda r: r.frame)
        if self.rec.planes is not None and self._mirrors_sent is not self.rec.mirrors:
            self._publish_mirrors()
        for r in ready:
            self._publish(r)
        if self.handover is not None:
            try:
                self.handover.save(self.rec)
            except FacecapError as e:
                self.get_logger().error(f"state_dir: {e}; no longer kept (a restart would "
                                        f"start the take again)")
                self.handover = None
        if self.rec.waiting_for_neutral == NEUTRAL_WAIT_WARN_FRAMES:
            self.get_logger().warning(
                f"no neutral frame after {NEUTRAL_WAIT_WARN_FRAMES} frames: fewer than three of "
                f"the rigid markers ({', '.join(self.session.rigid_markers)}) are reconstructed, "
                f"so nothing is published yet (head motion removal needs them, section 4.2)")

    # -- outputs -------------------------------------------------------------------------------
    def _publish(self, r) -> None:
        self.pub_3d.publish(markers_3d_stage_to_cdr(r.markers_3d, self.frame_id))
        pose = r.head_pose
        if pose is not None and np.isfinite(pose.R).all():
            hdr = header(r.stamp_ns, self.frame_id)
            self.pub_pose.publish(pose_to_msg(pose.R, pose.t_m, hdr))
            if self.pub_tf is not None:
                self.pub_tf.publish(tf_message([transform_stamped(pose.R, pose.t_m, hdr,
                                                                  topics.HEAD_FRAME)]))
        if r.facial_motion is not None:
            self.pub_motion.publish(facial_motion_to_cdr(r.facial_motion, topics.HEAD_FRAME))
        self.published()
        s = self._sums
        s["frames"] += 1
        s["points"] += int(r.markers_3d.valid.sum())
        s["rejected"] += int(r.rejected.sum()) if r.rejected is not None else 0
        s["single_view"] += int(r.single_view.sum()) if r.single_view is not None else 0
        s["held"] += int(pose is not None and pose.held)
        s["from_images"] += int(pose is not None and pose.from_images)
        res = r.markers_3d.residual_px
        self._residuals.extend(res[np.isfinite(res)].tolist())

    def _publish_mirrors(self) -> None:
        self._mirrors_sent = self.rec.mirrors
        hint = self.rec.head.origin
        self.pub_mirrors.publish(mirrors_to_msg(self.rec.mirrors, header(
            self.get_clock().now().nanoseconds, self.frame_id), centre_hint=hint))
        planes = "; ".join(f"{m.view} u=({m.u[0]:.4f}, {m.u[1]:.4f}, {m.u[2]:.4f}) "
                           f"d={1000 * m.d_m:.1f} mm, {m.residual_px:.2f} px"
                           for m in self.rec.mirrors)
        r = self.rec.report
        frames = (f", {r.frames} of {self.config.plane_frames} frames" if self.rec.calibrating
                  else f", {r.frames} frames" if r.frames else "")
        self.get_logger().info(f"mirror planes ({r.method}{frames}): {planes}")

    def status(self, frames: int):
        s, self._sums = self._sums, dict.fromkeys(self._sums, 0)
        res, self._residuals = self._residuals, []
        per = max(s["frames"], 1)
        median = f"{np.median(res):.3f}" if res else "nan"
        planes = "pending" if self.rec.planes is None else self.rec.report.method
        if self.rec.calibrating:
            planes += f" ({self.rec.report.frames} of {self.config.plane_frames} frames)"
        values = {"frames_received": self.frames, "points_per_frame": f"{s['points'] / per:.1f}",
                  "dropped_residual_per_frame": f"{s['rejected'] / per:.2f}",
                  "single_view_per_frame": f"{s['single_view'] / per:.2f}",
                  "residual_px_median": median, "head_pose_held": s["held"],
                  "head_pose_from_images": s["from_images"],
                  "planes": planes, "max_residual_px": self.config.max_residual_px}
        waiting = self.rec.waiting_for_neutral
        values["frames_waiting_for_neutral"] = waiting
        message = f"{s['points'] / per:.0f} points per frame, planes {planes}"
        if waiting:
            message += (f", {waiting} frames kept: no neutral frame yet (fewer than three rigid "
                        f"markers in 3D)")
        return message, values, bool(s["held"] or s["rejected"] or waiting)


def main(args=None):
    sys.exit(run_node(ReconstructorNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
