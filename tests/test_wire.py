"""Marker layouts built from per-view arrays survive the PointCloud2 round trip field by field."""
import numpy as np

from facecap_common.wire.header import header
from facecap_common.wire.markers import (MarkerStatus, markers_2d_from_msg, markers_2d_from_views,
                                         markers_2d_to_msg, markers_3d_from_msg,
                                         markers_3d_from_positions, markers_3d_to_msg,
                                         status_from_visibility)


def test_markers_2d_from_views_is_view_major_and_round_trips():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 700, (3, 5, 2))
    visible = rng.random((3, 5)) > 0.4
    points = markers_2d_from_views(uv, status_from_visibility(visible))
    back = markers_2d_from_msg(markers_2d_to_msg(points, header(123, "cam")))
    assert list(back["view"]) == [0] * 5 + [1] * 5 + [2] * 5
    assert list(back["marker"]) == list(range(5)) * 3
    np.testing.assert_allclose(back["x"], uv[..., 0].ravel(), atol=1e-4)
    np.testing.assert_allclose(back["y"], uv[..., 1].ravel(), atol=1e-4)
    assert np.array_equal(back["status"] == MarkerStatus.MEASURED, visible.ravel())
    assert np.all(back["status"][~visible.ravel()] == MarkerStatus.LOST)


def test_markers_3d_from_positions_round_trips():
    X = np.array([[0.01, -0.02, 0.5], [0.03, 0.0, 0.52]])
    back = markers_3d_from_msg(markers_3d_to_msg(markers_3d_from_positions(X), header(1, "c")))
    assert list(back["marker"]) == [0, 1]
    np.testing.assert_allclose(np.stack([back["x"], back["y"], back["z"]], 1), X, atol=1e-7)
