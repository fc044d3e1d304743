"""Stage results survive the PointCloud2 round trip field by field; malformed clouds are refused."""
import numpy as np
import pytest

from facecap_common.stages import MarkerStatus, Markers2D
from facecap_common.wire.header import header
from facecap_common.wire.markers import (markers_2d_from_msg, markers_2d_points_from_msg,
                                         markers_2d_to_msg, markers_3d_from_msg,
                                         markers_3d_from_positions, markers_3d_to_msg)
from facecap_common.wire.pointcloud import PointCloudLayoutError


def _markers(seed=1, n=5):
    rng = np.random.default_rng(seed)
    m = Markers2D.from_truth(rng.uniform(0, 700, (3, n, 2)), rng.random((3, n)) > 0.4, 7, 123)
    m.status[1, 0] = MarkerStatus.PREDICTED
    m.uv[1, 0] = (10.0, 20.0)
    m.cost[m.measured], m.sigma_px[m.measured] = 0.25, 0.7
    m.cost[~m.measured] = m.sigma_px[~m.measured] = np.nan   # only measurements have a cost
    return m


def test_markers_2d_is_view_major_and_round_trips():
    m = _markers()
    msg = markers_2d_to_msg(m, "cam")
    points = markers_2d_points_from_msg(msg)
    assert list(points["view"]) == [0] * 5 + [1] * 5 + [2] * 5
    assert list(points["marker"]) == list(range(5)) * 3
    assert msg.is_dense == bool(m.tracked.all())
    back = markers_2d_from_msg(msg, 5, frame=7)
    assert back.stamp_ns == 123 and back.frame == 7
    assert np.array_equal(back.status, m.status)
    np.testing.assert_allclose(back.uv, m.uv, atol=1e-4)      # NaN where LOST, on both sides
    np.testing.assert_allclose(back.cost, m.cost, atol=1e-6)
    np.testing.assert_allclose(back.sigma_px, m.sigma_px, atol=1e-6)


def test_markers_2d_from_a_partial_shuffled_cloud():
    m = _markers()
    points = markers_2d_points_from_msg(markers_2d_to_msg(m, "cam"))
    from facecap_common.wire.pointcloud import points_to_cloud
    keep = np.random.default_rng(0).permutation(len(points))[:9]
    back = markers_2d_from_msg(points_to_cloud(points[keep], header(123, "cam")), 5)
    view, marker = points["view"][keep], points["marker"][keep]
    assert np.array_equal(back.status[view, marker], m.status[view, marker])
    missing = np.ones((3, 5), bool)
    missing[view, marker] = False
    assert np.all(back.status[missing] == MarkerStatus.LOST)


@pytest.mark.parametrize("field,value,match", [
    ("marker", 9, "marker index 9 out of range"), ("view", 3, "view index 3"),
    ("status", 7, "status 7"), ("x", np.nan, "NaN/inf position")])
def test_markers_2d_that_do_not_fit_the_session_are_refused(field, value, match):
    from facecap_common.wire.pointcloud import points_to_cloud
    points = markers_2d_points_from_msg(markers_2d_to_msg(_markers(), "cam"))
    points[field][points["status"] == MarkerStatus.MEASURED] = value
    with pytest.raises(PointCloudLayoutError, match=match):
        markers_2d_from_msg(points_to_cloud(points, header(1, "cam")), 5)


def test_markers_3d_from_positions_round_trips():
    X = np.array([[0.01, -0.02, 0.5], [0.03, 0.0, 0.52]])
    back = markers_3d_from_msg(markers_3d_to_msg(markers_3d_from_positions(X), header(1, "c")))
    assert list(back["marker"]) == [0, 1]
    np.testing.assert_allclose(np.stack([back["x"], back["y"], back["z"]], 1), X, atol=1e-7)
