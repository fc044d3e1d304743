"""Layouts of the marker topics (PointCloud2, one point per marker, or per marker per view).

``/facecap/markers_2d``: raw (distorted) pixel positions, one point per marker per view:
    x, y     float32  pixel coordinates (OpenCV convention, origin at the top-left pixel centre)
    marker   uint16   index of the marker in the session file's ``markers`` list
    view     uint8    index of the view in :data:`VIEWS` (0 front, 1 mirror_left, 2 mirror_right)
    status   uint8    :class:`~facecap_common.stages.MarkerStatus`
    cost     float32  RGB correlation cost of the measurement (paper eq. 3; 0 for ground truth)
    sigma    float32  measurement standard deviation sqrt(sigma_base^2 + alpha * cost) in pixels
                      (paper section 3.2, step 4; 0 for ground truth)
Every marker of every view has a point (view-major, marker index within a view); a LOST one has
NaN x, y (and the cloud is then not dense). :func:`markers_2d_to_msg` / :func:`markers_2d_from_msg`
convert a :class:`~facecap_common.stages.Markers2D`.

``/facecap/markers_3d`` and ``/facecap/facial_motion``: metres, one point per marker:
    x, y, z  float32
    marker   uint16
    residual float32  reconstruction residual in pixels (0 for ground truth)
``/facecap/facial_motion`` adds the marker's neutral position (head frame, paper section 4.2):
    nx, ny, nz float32  metres
and has x, y, z NaN for a marker missing this frame (the cloud is then not dense).
:func:`facial_motion_to_msg` / :func:`facial_motion_from_msg` convert a
:class:`~facecap_common.stages.FacialMotion`.
"""
from __future__ import annotations

import numpy as np

from ..session import VIEWS  # noqa: F401  (re-exported: view index on the wire)
from ..stages import FacialMotion, MarkerStatus, Markers2D, Markers3D
from .header import header, stamp_ns
from .pointcloud import (PointCloudLayoutError, cloud_to_points, points_to_cloud,
                         points_to_cloud_cdr)

MARKERS_2D_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("marker", "<u2"), ("view", "u1"),
                             ("status", "u1"), ("cost", "<f4"), ("sigma", "<f4")])
MARKERS_3D_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("marker", "<u2"),
                             ("residual", "<f4")])
FACIAL_MOTION_DTYPE = np.dtype(MARKERS_3D_DTYPE.descr + [("nx", "<f4"), ("ny", "<f4"),
                                                         ("nz", "<f4")])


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


def points_from_markers_2d(m: Markers2D) -> np.ndarray:
    """The ``markers_2d`` points of a :class:`Markers2D` (every marker of every view)."""
    points = markers_2d_from_views(m.uv, m.status)
    points["cost"] = np.nan_to_num(np.asarray(m.cost, float).ravel(), nan=0.0)
    points["sigma"] = np.nan_to_num(np.asarray(m.sigma_px, float).ravel(), nan=0.0)
    return points


def markers_2d_from_points(points: np.ndarray, n_markers: int, frame: int = 0,
                           stamp: int = 0) -> Markers2D:
    """The :class:`Markers2D` of ``markers_2d`` points for a session of ``n_markers`` markers.

    Points may come in any order and need not cover every marker (missing ones are LOST);
    raises :class:`PointCloudLayoutError` for a marker or view index out of range, a status
    that is not a :class:`MarkerStatus`, or a tracked point with a non-finite position.
    """
    V = len(VIEWS)
    marker = points["marker"].astype(int)
    view = points["view"].astype(int)
    status = points["status"].astype(int)
    if np.any(marker >= n_markers):
        raise PointCloudLayoutError(f"marker index {int(marker.max())} out of range "
                                    f"(the session has {n_markers} markers)")
    if np.any(view >= V):
        raise PointCloudLayoutError(f"view index {int(view.max())} out of range (0..{V - 1})")
    if np.any(status > MarkerStatus.LOST):
        raise PointCloudLayoutError(f"status {int(status.max())} is not a marker status "
                                    f"(0 measured, 1 predicted, 2 lost)")
    xy = np.stack([points["x"], points["y"]], axis=1).astype(float)
    tracked = status != MarkerStatus.LOST
    if not np.isfinite(xy[tracked]).all():
        raise PointCloudLayoutError("a measured or predicted point has a NaN/inf position")
    out = Markers2D.empty(n_markers, frame, stamp, V)
    t = tracked
    out.uv[view[t], marker[t]] = xy[t]
    out.status[view[t], marker[t]] = status[t]
    meas = status == MarkerStatus.MEASURED
    out.cost[view[meas], marker[meas]] = points["cost"][meas]
    out.sigma_px[view[meas], marker[meas]] = points["sigma"][meas]
    return out


def markers_2d_to_msg(m: Markers2D, frame_id: str):
    """The ``markers_2d`` PointCloud2 of a :class:`Markers2D`, stamped with its stamp."""
    points = points_from_markers_2d(m)
    msg = points_to_cloud(points, header(m.stamp_ns, frame_id))
    msg.is_dense = bool(np.isfinite(points["x"]).all())
    return msg


def markers_2d_to_cdr(m: Markers2D, frame_id: str) -> bytes:
    """The serialised :func:`markers_2d_to_msg`."""
    points = points_from_markers_2d(m)
    return points_to_cloud_cdr(points, m.stamp_ns, frame_id, bool(np.isfinite(points["x"]).all()))


def markers_2d_points_from_msg(msg) -> np.ndarray:
    """The raw ``markers_2d`` points of a message (structured array, :data:`MARKERS_2D_DTYPE`)."""
    return cloud_to_points(msg, MARKERS_2D_DTYPE)


def markers_2d_from_msg(msg, n_markers: int, frame: int = 0) -> Markers2D:
    """The :class:`Markers2D` of a ``markers_2d`` message; raises
    :class:`PointCloudLayoutError` (one line) when the message does not fit the session."""
    return markers_2d_from_points(markers_2d_points_from_msg(msg), n_markers, frame,
                                  stamp_ns(msg.header))


def markers_3d_to_msg(points: np.ndarray, header):
    return points_to_cloud(np.asarray(points, dtype=MARKERS_3D_DTYPE), header)


def markers_3d_from_msg(msg) -> np.ndarray:
    return cloud_to_points(msg, MARKERS_3D_DTYPE)


def facial_motion_to_msg(m: FacialMotion, frame_id: str):
    """The ``facial_motion`` PointCloud2 of a :class:`FacialMotion` (head frame), stamped with
    its stamp; one point per marker, x, y, z NaN where missing."""
    points = _facial_motion_points(m)
    msg = points_to_cloud(points, header(m.stamp_ns, frame_id))
    msg.is_dense = bool(np.isfinite(m.xyz_m).all())
    return msg


def facial_motion_to_cdr(m: FacialMotion, frame_id: str) -> bytes:
    """The serialised :func:`facial_motion_to_msg`."""
    return points_to_cloud_cdr(_facial_motion_points(m), m.stamp_ns, frame_id,
                               bool(np.isfinite(m.xyz_m).all()))


def _facial_motion_points(m: FacialMotion) -> np.ndarray:
    xyz, neutral = np.asarray(m.xyz_m, float), np.asarray(m.neutral_m, float)
    points = np.zeros(len(xyz), FACIAL_MOTION_DTYPE)
    points["x"], points["y"], points["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    points["nx"], points["ny"], points["nz"] = neutral[:, 0], neutral[:, 1], neutral[:, 2]
    points["marker"] = np.arange(len(xyz))
    return points


def facial_motion_from_msg(msg, n_markers: int | None = None, frame: int = 0) -> FacialMotion:
    """The :class:`FacialMotion` of a ``facial_motion`` message; raises
    :class:`PointCloudLayoutError` (one line) when it does not fit (a field missing, marker
    indices not 0..N-1 once each, N not the session's ``n_markers``)."""
    p = cloud_to_points(msg, FACIAL_MOTION_DTYPE)
    n = len(p) if n_markers is None else n_markers
    if len(p) != n:
        raise PointCloudLayoutError(f"facial_motion has {len(p)} markers, expected {n}")
    marker = p["marker"].astype(int)
    if len(np.unique(marker)) != n or (n and (marker.min() < 0 or marker.max() >= n)):
        raise PointCloudLayoutError(f"facial_motion marker indices must be 0..{n - 1} once each")
    xyz = np.full((n, 3), np.nan)
    neutral = np.full((n, 3), np.nan)
    xyz[marker] = np.stack([p["x"], p["y"], p["z"]], 1)
    neutral[marker] = np.stack([p["nx"], p["ny"], p["nz"]], 1)
    return FacialMotion(frame, stamp_ns(msg.header), xyz, neutral)


def markers_3d_stage_to_msg(m: Markers3D, frame_id: str):
    """The ``markers_3d`` PointCloud2 of a :class:`Markers3D` (camera optical frame), stamped
    with its stamp; one point per marker, x, y, z NaN where the marker has no point, residual
    its reprojection residual in pixels."""
    msg = points_to_cloud(_markers_3d_points(m), header(m.stamp_ns, frame_id))
    msg.is_dense = bool(np.isfinite(m.xyz_m).all())
    return msg


def markers_3d_stage_to_cdr(m: Markers3D, frame_id: str) -> bytes:
    """The serialised :func:`markers_3d_stage_to_msg`."""
    return points_to_cloud_cdr(_markers_3d_points(m), m.stamp_ns, frame_id,
                               bool(np.isfinite(m.xyz_m).all()))


def _markers_3d_points(m: Markers3D) -> np.ndarray:
    points = markers_3d_from_positions(np.asarray(m.xyz_m, float))
    points["residual"] = np.asarray(m.residual_px, float)
    return points


def markers_3d_stage_from_msg(msg, n_markers: int | None = None, frame: int = 0) -> Markers3D:
    """The :class:`Markers3D` of a ``markers_3d`` message (``views_used`` is not on the wire:
    0); raises :class:`PointCloudLayoutError` when a marker index is out of range."""
    p = markers_3d_from_msg(msg)
    n = len(p) if n_markers is None else n_markers
    marker = p["marker"].astype(int)
    if len(marker) and (marker.min() < 0 or marker.max() >= n):
        raise PointCloudLayoutError(f"markers_3d marker index {int(marker.max())} out of range "
                                    f"(the session has {n} markers)")
    xyz = np.full((n, 3), np.nan)
    residual = np.full(n, np.nan)
    xyz[marker] = np.stack([p["x"], p["y"], p["z"]], 1)
    residual[marker] = p["residual"]
    return Markers3D(frame, stamp_ns(msg.header), xyz, residual, np.zeros(n, np.uint8))

