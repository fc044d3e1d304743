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


def markers_2d_to_msg(points: np.ndarray, header):
    return points_to_cloud(np.asarray(points, dtype=MARKERS_2D_DTYPE), header)


def markers_2d_from_msg(msg) -> np.ndarray:
    return cloud_to_points(msg, MARKERS_2D_DTYPE)


def markers_3d_to_msg(points: np.ndarray, header):
    return points_to_cloud(np.asarray(points, dtype=MARKERS_3D_DTYPE), header)


def markers_3d_from_msg(msg) -> np.ndarray:
    return cloud_to_points(msg, MARKERS_3D_DTYPE)
