"""Layouts of the marker topics (PointCloud2, one point per marker, or per marker per view).

``/facecap/markers_2d``: raw (distorted) pixel positions, one point per marker per view:
    x, y     float32  pixel coordinates (OpenCV convention, origin at the top-left pixel centre)
    marker   uint16   index of the marker in the session file's ``markers`` list
    view     uint8    index of the view in :data:`VIEWS` (0 front, 1 mirror_left, 2 mirror_right)
    status   uint8    :class:`MarkerStatus`
    cost     float32  RGB correlation cost of the measurement (paper eq. 3; 0 for ground truth)
    variance float32  measurement variance sigma_base^2 + alpha * cost (paper section 3.2, step 4)

``/facecap/markers_3d`` and ``/facecap/facial_motion``: metres, one point per marker:
    x, y, z  float32
    marker   uint16
    residual float32  reconstruction residual in pixels (0 for ground truth)
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np

from ..session import VIEWS  # noqa: F401  (re-exported: view index on the wire)
from .pointcloud import cloud_to_points, points_to_cloud


class MarkerStatus(IntEnum):
    MEASURED = 0   # found in the search window
    PREDICTED = 1  # occluded or unreliable: the Kalman prediction is published
    LOST = 2       # not visible / not tracked in this view


MARKERS_2D_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("marker", "<u2"), ("view", "u1"),
                             ("status", "u1"), ("cost", "<f4"), ("variance", "<f4")])
MARKERS_3D_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("marker", "<u2"),
                             ("residual", "<f4")])


def markers_2d_array(n: int) -> np.ndarray:
    return np.zeros(n, dtype=MARKERS_2D_DTYPE)


def markers_3d_array(n: int) -> np.ndarray:
    return np.zeros(n, dtype=MARKERS_3D_DTYPE)


def markers_2d_from_views(uv: np.ndarray, status: np.ndarray) -> np.ndarray:
    """The ``markers_2d`` points of every marker in every view: ``uv`` (V, N, 2) pixels,
    ``status`` (V, N) :class:`MarkerStatus` values; view-major, marker index within a view."""
    uv = np.asarray(uv, float)
    V, N = uv.shape[:2]
    points = markers_2d_array(V * N)
    points["x"], points["y"] = uv[..., 0].ravel(), uv[..., 1].ravel()
    points["marker"] = np.tile(np.arange(N), V)
    points["view"] = np.repeat(np.arange(V), N)
    points["status"] = np.asarray(status).ravel()
    return points


def status_from_visibility(visible: np.ndarray) -> np.ndarray:
    """MEASURED where ``visible`` (bool, any shape), LOST elsewhere (ground truth)."""
    return np.where(visible, MarkerStatus.MEASURED, MarkerStatus.LOST).astype(np.uint8)


def markers_3d_from_positions(X: np.ndarray) -> np.ndarray:
    """The ``markers_3d`` points of (N, 3) positions in metres, marker index = row."""
    X = np.asarray(X, float)
    points = markers_3d_array(len(X))
    points["x"], points["y"], points["z"] = X[:, 0], X[:, 1], X[:, 2]
    points["marker"] = np.arange(len(X))
    return points


def markers_2d_to_msg(points: np.ndarray, header):
    return points_to_cloud(np.asarray(points, dtype=MARKERS_2D_DTYPE), header)


def markers_2d_from_msg(msg) -> np.ndarray:
    return cloud_to_points(msg, MARKERS_2D_DTYPE)


def markers_3d_to_msg(points: np.ndarray, header):
    return points_to_cloud(np.asarray(points, dtype=MARKERS_3D_DTYPE), header)


def markers_3d_from_msg(msg) -> np.ndarray:
    return cloud_to_points(msg, MARKERS_3D_DTYPE)
