"""Wire layouts of the animation topics: facial_motion (PointCloud2) and face_mesh (Marker
TRIANGLE_LIST written as CDR bytes, PointCloud2 vertices)."""
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker

from facecap_common.stages import FacialMotion
from facecap_common.wire.markers import (FACIAL_MOTION_DTYPE, facial_motion_from_msg,
                                         facial_motion_to_msg)
from facecap_common.wire.mesh import (mesh_marker, mesh_marker_cdr, triangle_points_from_marker,
                                      vertices_from_cloud, vertices_to_cloud)
from facecap_common.wire.pointcloud import PointCloudLayoutError, points_to_cloud
from facecap_common.wire.header import header


def test_facial_motion_round_trip():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.1, 0.1, (7, 3))
    xyz[[1, 5]] = np.nan
    neutral = rng.uniform(-0.1, 0.1, (7, 3))
    msg = facial_motion_to_msg(FacialMotion(4, 1_767_225_600_033_333_333, xyz, neutral),
                               "facecap_head")
    assert not msg.is_dense and msg.header.frame_id == "facecap_head"
    back = facial_motion_from_msg(msg, 7, frame=4)
    assert back.stamp_ns == 1_767_225_600_033_333_333 and back.frame == 4
    np.testing.assert_allclose(back.xyz_m, xyz, atol=1e-7)          # float32 on the wire
    np.testing.assert_allclose(back.neutral_m, neutral, atol=1e-7)
    assert np.isnan(back.xyz_m[[1, 5]]).all()


def test_facial_motion_refuses_clouds_that_do_not_fit():
    m = FacialMotion(0, 0, np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(PointCloudLayoutError, match="expected 5"):
        facial_motion_from_msg(facial_motion_to_msg(m, "h"), 5)
    p = np.zeros(4, FACIAL_MOTION_DTYPE)
    p["marker"] = [0, 1, 1, 3]
    with pytest.raises(PointCloudLayoutError, match="once each"):
        facial_motion_from_msg(points_to_cloud(p, header(0, "h")), 4)
    bare = np.zeros(4, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("marker", "<u2")]))
    with pytest.raises(PointCloudLayoutError, match="missing"):
        facial_motion_from_msg(points_to_cloud(bare, header(0, "h")), 4)


def test_mesh_marker_bytes_are_the_rclpy_message():
    rng = np.random.default_rng(1)
    V = rng.uniform(-0.1, 0.1, (9, 3))
    T = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7], [8, 0, 4]])
    stamp = 1_767_225_600_123_456_789
    data = mesh_marker_cdr(V, T, stamp, "facecap_head")
    msg = mesh_marker(V, T, stamp, "facecap_head")
    # the same message as one built field by field with rclpy
    ref = Marker(header=header(stamp, "facecap_head"), ns=msg.ns, id=0,
                 type=Marker.TRIANGLE_LIST, action=Marker.ADD,
                 points=[Point(x=float(a), y=float(b), z=float(c))
                         for a, b, c in V[T].reshape(-1, 3)])
    ref.pose.orientation.w = 1.0
    ref.scale.x = ref.scale.y = ref.scale.z = 1.0
    ref.color = msg.color
    assert msg == ref
    assert len(serialize_message(ref)) == len(data)
    assert msg.type == Marker.TRIANGLE_LIST and msg.header.frame_id == "facecap_head"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_767_225_600, 123_456_789)
    np.testing.assert_array_equal(triangle_points_from_marker(msg), V[T])
    assert msg.pose.orientation.w == 1.0 and msg.scale.x == 1.0 and msg.color.a == 1.0


def test_vertices_cloud_round_trip():
    V = np.random.default_rng(2).uniform(-0.1, 0.1, (50, 3))
    v, stamp = vertices_from_cloud(vertices_to_cloud(V, 77, "facecap_head"), 50)
    np.testing.assert_allclose(v, V, atol=1e-7)
    assert stamp == 77
    with pytest.raises(PointCloudLayoutError, match="50 points"):
        vertices_from_cloud(vertices_to_cloud(V, 77, "facecap_head"), 49)
