"""``animator``: facial motion in, the deformed face model and its blendshapes out (paper 5.2).

Subscribes ``facial_motion`` (the PointCloud2 layout of :mod:`facecap_common.wire.markers`: head
frame, one point per session marker with its neutral position); publishes ``face_mesh``
(visualization_msgs/Marker TRIANGLE_LIST, :mod:`facecap_common.wire.mesh`),
``face_mesh/vertices`` (PointCloud2, the model's vertex order), both in the input's frame
(``facecap_head``), ``blendshapes`` (sensor_msgs/JointState: the 52 ARKit names, weights in
[0, 1], :mod:`facecap_common.wire.blendshapes`; eyeBlinkLeft/Right are the mesh's own blinks),
all with the input's stamp, and a ``/diagnostics`` status.

The node only converts messages (facial_motion taken and the clouds published serialised, by
:mod:`facecap_common.wire`; the ``face_mesh`` Marker built only while it has a subscriber):
:class:`~facecap_animator.face_stage.FaceStage` (the same object ``facecap process`` runs)
attaches the markers to the model from the first message's neutral positions (or reads
``attachment``), deforms the model and solves the blendshapes, on a worker thread
(``queue_depth`` messages may wait). A malformed message is refused with one logged error per
cause and the node keeps running.

    animator --ros-args -p session:=session.yaml [-p model:=head.obj] [-p attachment:=att.json]
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import Marker

from facecap_common import intra, qos, topics
from facecap_common.errors import FacecapError
from facecap_common.node import param, run_node
from facecap_common.outputs import check_output
from facecap_common.stage_node import StageNode
from facecap_common.wire.blendshapes import blendshapes_to_msg
from facecap_common.wire.markers import facial_motion_from_msg
from facecap_common.wire.mesh import mesh_marker_cdr, vertices_to_cloud_cdr
from facecap_common.wire.pointcloud import PointCloudLayoutError, cloud_from_cdr

from .attach import load_attachment
from .face_model import generic_model, load_model
from .face_stage import FaceStage

NODE_NAME = "animator"
#: What a warm spare subscribes to ahead (facecap_common.node._prime_inputs).
STANDBY_INPUTS = ((PointCloud2, topics.FACIAL_MOTION),)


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
    publish_blendshapes: bool = param(True, "Publish the ARKit-52 weights on blendshapes.")
    queue_depth: int = param(600, "Facial motion messages that may wait while the animator is "
                                  "busy (the reconstructor hands over its plane-estimate frames "
                                  "at once, up to its own queue_depth of 600; the first message "
                                  "also attaches the markers); the oldest is dropped beyond "
                                  "that.", minimum=1)
    diagnostics_period: float = param(1.0, "Seconds between /diagnostics statuses.",
                                      minimum=0.0, exclusive_minimum=True)


class AnimatorNode(StageNode):
    def __init__(self):
        super().__init__(NODE_NAME, AnimatorParams(), "face animation")
        p = self.params
        model = load_model(p.model) if p.model else None
        attachment = load_attachment(p.attachment, model or generic_model()) \
            if p.attachment else None
        if attachment is not None and attachment.names != self.session.marker_names:
            raise FacecapError(f"parameter 'attachment': {p.attachment} is for other markers "
                               f"than {self.session.path} (names differ)")
        if p.save_attachment:
            check_output(p.save_attachment, p.overwrite, "attachment",
                         flag="-p overwrite:=true")
        self.stage = FaceStage(self.session, model, attachment)
        self.pub_mesh = self.create_publisher(Marker, topics.FACE_MESH, qos.DATA_QOS)
        self.pub_vertices = intra.create_publisher(self, PointCloud2, topics.FACE_MESH_VERTICES,
                                                   qos.BURST_QOS)
        self.pub_blend = self.create_publisher(JointState, topics.BLENDSHAPES, qos.BURST_QOS) \
            if p.publish_blendshapes else None
        self._missing_lock = threading.Lock()
        self._missing = 0
        worker = self.start_worker(self._animate, self.params.queue_depth)
        self.sub = self.subscribe_stage(PointCloud2, topics.FACIAL_MOTION, worker.submit,
                                        qos.BURST_QOS)      # serialised: the worker reads it
        model = self.stage.model
        self.get_logger().info(
            f"{self.session.name}: animating model {model.name!r} ({model.n_vertices} "
            f"vertices) from {self.sub.topic_name}, publishing {self.pub_vertices.topic_name}"
            + (f" and {self.pub_blend.topic_name}" if self.pub_blend else ""))

    def _animate(self, data: bytes) -> None:
        try:
            msg = cloud_from_cdr(data)
            motion = facial_motion_from_msg(msg, len(self.session.markers),
                                            self.published_count)
        except PointCloudLayoutError as e:
            self.refuse(type(e).__name__ + str(e)[:20],
                        f"{self.sub.topic_name}: facial motion refused: {e}")
            return
        first = self.stage.animator is None
        mesh, blendshapes = self.stage.update(motion)
        if first:
            self._attached()
        frame_id = msg.header.frame_id or topics.HEAD_FRAME
        self.pub_vertices.publish(vertices_to_cloud_cdr(mesh.vertices_m, mesh.stamp_ns,
                                                        frame_id))
        # The Marker (16k triangles, ~1.2 MB) only when someone listens: it is volatile, so a
        # subscriber gets the same messages either way (docs/performance.md, "Node overhead")
        if self.params.publish_marker and self.pub_mesh.get_subscription_count() > 0:
            self.pub_mesh.publish(mesh_marker_cdr(mesh.vertices_m, self.stage.model.triangles,
                                                  mesh.stamp_ns, frame_id))
        if self.pub_blend is not None:
            self.pub_blend.publish(blendshapes_to_msg(blendshapes, frame_id))
        feature = self.stage.animator.feature
        with self._missing_lock:
            self._missing += int(np.isnan(motion.xyz_m[feature]).any(axis=1).sum())
        self.published()

    def _attached(self) -> None:
        att = self.stage.attachment
        if self.params.save_attachment and not self.params.attachment:
            att.save(Path(self.params.save_attachment))
        self.get_logger().info(
            f"attached {int(att.attached.sum())} markers to the model (scale "
            f"{att.similarity.scale:.3f}, largest distance "
            f"{1e3 * float(max(att.distance_m[att.attached], default=0)):.1f} mm)")

    def status(self, frames: int):
        with self._missing_lock:
            missing, self._missing = self._missing / max(frames, 1), 0
        return (f"{missing:.1f} missing markers per frame",
                {"missing_markers": f"{missing:.1f}"}, False)


def warm_up() -> None:
    """Run before rclpy starts, and by a warm spare before it waits
    (:mod:`facecap_common.node`): build the generic face model (cached for the process; an
    animator given its own ``model`` does not use it)."""
    generic_model()


def main(args=None):
    sys.exit(run_node(AnimatorNode, args, name=NODE_NAME))


if __name__ == "__main__":
    main()
