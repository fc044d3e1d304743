"""The animator as its own process on real DDS topics (issue 7, paper section 5.2).

The test node publishes recorded facial motion (the sample bag's ground-truth markers and head
pose, taken into the head frame against its first frame) one message at a time; the animator
answers each with face_mesh and face_mesh/vertices of the same stamp, equal to what the core
computes in this process. Malformed messages in between are refused with one logged error per
cause, and the node keeps animating.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, console_script
from facecap_common.bag import BagReader
from facecap_common.topics import (FACE_MESH, FACE_MESH_VERTICES, FACIAL_MOTION, GT_HEAD_POSE,
                                   GT_MARKERS_3D, HEAD_FRAME, NAMESPACE)

SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
FRAMES = 12
VERTEX_TOL_M = 2e-6          # float32 on the wire


def _recorded_facial_motion(n_frames: int):
    """FacialMotion of the first frames of the bag: head frame = ground-truth pose inverse."""
    from facecap_common.stages import FacialMotion
    from facecap_common.wire.markers import markers_3d_from_msg
    from facecap_common.wire.pose import pose_from_msg

    X, poses = {}, {}
    topics = [f"{NAMESPACE}/{GT_MARKERS_3D}", f"{NAMESPACE}/{GT_HEAD_POSE}"]
    for topic, msg, _, _ in BagReader(SAMPLE).messages(topics=topics):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if topic.endswith(GT_MARKERS_3D):
            p = markers_3d_from_msg(msg)
            x = np.full((int(p["marker"].max()) + 1, 3), np.nan)
            x[p["marker"]] = np.stack([p["x"], p["y"], p["z"]], 1)
            X[stamp] = x
        else:
            poses[stamp] = pose_from_msg(msg)
    stamps = sorted(set(X) & set(poses))[:n_frames]
    head = [(X[s] - poses[s][1]) @ poses[s][0] for s in stamps]     # R^T (x - t)
    return [FacialMotion(i, s, h, head[0]) for i, (s, h) in enumerate(zip(stamps, head))]


@pytest.fixture(scope="module")
def expected():
    from facecap_animator.animator import Animator
    from facecap_animator.attach import attach_markers
    from facecap_animator.face_model import generic_model
    from facecap_common.session import load_session

    session = load_session(SAMPLE_SESSION)
    motions = _recorded_facial_motion(FRAMES)
    regions = [m.region for m in session.markers]
    model = generic_model()
    n = len(session.markers)
    motions = [type(m)(m.frame, m.stamp_ns, m.xyz_m[:n], m.neutral_m[:n]) for m in motions]
    att = attach_markers(model, motions[0].neutral_m, regions, session.marker_names)
    an = Animator(model, att, session.animation)
    return session, model, motions, [an.update(m) for m in motions]


def test_animator_process_answers_each_facial_motion(processes, ros_node, expected):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import Marker

    from facecap_common import qos
    from facecap_common.stages import FacialMotion
    from facecap_common.wire.markers import facial_motion_to_msg
    from facecap_common.wire.mesh import triangle_points_from_marker, vertices_from_cloud

    session, model, motions, meshes = expected
    qos_in = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    got_vertices, got_mesh = {}, {}
    def on_vertices(msg):
        V, stamp = vertices_from_cloud(msg)
        got_vertices[stamp] = (msg, V)

    ros_node.create_subscription(PointCloud2, f"{NAMESPACE}/{FACE_MESH_VERTICES}", on_vertices,
                                 qos_in)
    ros_node.create_subscription(
        Marker, f"{NAMESPACE}/{FACE_MESH}",
        lambda m: got_mesh.__setitem__(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                                       m), qos_in)
    pub = ros_node.create_publisher(PointCloud2, f"{NAMESPACE}/{FACIAL_MOTION}", qos.DATA_QOS)
    refused = {"n": 0}

    def on_diag(msg):
        from facecap_common.wire.diagnostics import status_values
        for name, values in status_values(msg).items():
            if name.startswith(f"{NAMESPACE}/animator"):
                refused["n"] = int(values["frames_refused"])

    from diagnostic_msgs.msg import DiagnosticArray
    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    node = processes.start(console_script("animator"), "--ros-args", "-p",
                           f"session:={SAMPLE_SESSION}", "-p", "diagnostics_period:=0.05")
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0, timeout=30)

    n = len(session.markers)
    bad_count = FacialMotion(0, 5, np.zeros((n - 3, 3)), np.zeros((n - 3, 3)))
    for i, m in enumerate(motions):
        if i == 3:        # malformed in between: refused, no answer, the node keeps running;
            for k in (1, 2):   # each taken before the next (the worker takes the newest)
                pub.publish(facial_motion_to_msg(bad_count, HEAD_FRAME))
                assert ros_node.spin_until(lambda: refused["n"] >= k, timeout=30)
        pub.publish(facial_motion_to_msg(m, HEAD_FRAME))
        assert ros_node.spin_until(lambda: m.stamp_ns in got_vertices and m.stamp_ns in got_mesh,
                                   timeout=30), f"no face mesh for frame {i}"
    rc, _, err = processes.stop(node)
    assert rc == 0, err
    assert 5 not in got_vertices and 5 not in got_mesh
    assert sorted(got_vertices) == [m.stamp_ns for m in motions]
    for m, mesh in zip(motions, meshes):
        cloud, V = got_vertices[m.stamp_ns]
        assert cloud.header.frame_id == HEAD_FRAME
        np.testing.assert_allclose(V, mesh.vertices_m, atol=VERTEX_TOL_M)
        marker = got_mesh[m.stamp_ns]
        assert marker.header.frame_id == HEAD_FRAME and marker.type == Marker.TRIANGLE_LIST
        np.testing.assert_allclose(triangle_points_from_marker(marker),
                                   mesh.vertices_m[model.triangles], atol=VERTEX_TOL_M)
    # the face moved over these frames (the test would pass on a frozen mesh otherwise)
    assert np.abs(meshes[-1].vertices_m - model.vertices).max() > 1e-3
    assert err.count("facial motion refused") == 1, err
