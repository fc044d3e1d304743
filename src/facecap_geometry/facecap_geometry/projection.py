"""The real camera and the virtual cameras of the mirrors (paper section 4, fig. 4).

A mirror view is the image of a "virtual camera": the camera sees a point X of mirror k at the
position of its reflection ``X' = H_k X + 2 d_k u_k`` (eq. 12 with Θ on the plane). Every view v
is therefore an affine map ``X_v = A_v X + b_v`` followed by the pinhole projection of the one
physical camera: ``A_0 = I, b_0 = 0`` for the front view, ``A_k = H_k, b_k = 2 d_k u_k`` for a
mirror. Arrays are indexed ``[view, marker]`` in :data:`facecap_common.session.VIEWS` order.

Two coordinate kinds: raw pixels (distorted, what the tracker measures) and normalised image
coordinates ``(x, y) = (X / Z, Y / Z)`` of the undistorted pinhole camera. Undistortion happens
once per frame, here.
"""
from __future__ import annotations

import cv2
import numpy as np

from facecap_common.camera import CameraIntrinsics

from .mirror import MirrorPlane

# cv2.undistortPoints iterates the inverse of the plumb_bob model; its default (5 iterations)
# leaves ~0.05 px at the image corners of a strongly distorted lens: iterate to convergence.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)


def undistort_normalised(uv: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """Normalised undistorted coordinates (..., 2) of raw pixel positions (..., 2); NaN stays
    NaN."""
    uv = np.asarray(uv, float)
    shape = uv.shape
    flat = uv.reshape(-1, 2)
    out = np.full_like(flat, np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        if np.any(camera.D):
            out[ok] = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), camera.K, camera.D,
                                          criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        else:
            K = camera.K
            out[ok] = (flat[ok] - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    return out.reshape(shape)


def distort_normalised(xy: np.ndarray, D: np.ndarray) -> np.ndarray:
    """The plumb_bob model (k1, k2, p1, p2, k3) applied to normalised coordinates (..., 2)."""
    if D is None or not np.any(D):
        return np.array(xy, float)             # the same values as the model's with zeros
    D = np.asarray(D, float)
    k1, k2, p1, p2, k3 = (list(D[:5]) + [0.0] * 5)[:5]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def to_pixels(xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) of (distorted) normalised coordinates (..., 2)."""
    return np.stack([K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2],
                     K[1, 1] * xy[..., 1] + K[1, 2]], axis=-1)


def view_transforms(planes) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (V, 3, 3) and ``b`` (V, 3) of the views: the front view, then one per entry of
    ``planes`` (a :class:`MirrorPlane`, or None for a view the session does not have: NaN)."""
    V = 1 + len(planes)
    A = np.full((V, 3, 3), np.nan)
    b = np.full((V, 3), np.nan)
    A[0], b[0] = np.eye(3), 0.0
    for k, plane in enumerate(planes, start=1):
        if plane is not None:
            A[k] = plane.householder
            b[k] = 2.0 * plane.d * plane.u
    return A, b


def project_views(X: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Normalised coordinates (V, N, 2) of points X (N, 3) in every view (undistorted)."""
    Xv = np.einsum("vij,nj->vni", A, X) + b[:, None, :]
    return Xv[..., :2] / Xv[..., 2:3]


def project_pixels(X: np.ndarray, planes, camera: CameraIntrinsics) -> np.ndarray:
    """Raw (distorted) pixel positions (V, N, 2) of points X (N, 3) in every view."""
    A, b = view_transforms(planes)
    return to_pixels(distort_normalised(project_views(np.asarray(X, float), A, b), camera.D),
                     camera.K)


def rays(xy: np.ndarray) -> np.ndarray:
    """Homogeneous image points p = (x, y, 1) (..., 3) of normalised coordinates (..., 2)."""
    xy = np.asarray(xy, float)
    return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)


def planes_from_truth(mirror_planes: np.ndarray, unit: float = 1.0) -> tuple[MirrorPlane, ...]:
    """Mirror planes of a (K, 4) ``(a, b, c, d)`` array (e.g. ground_truth.npz, d in metres);
    ``unit`` scales d."""
    return tuple(MirrorPlane(row[:3], row[3] * unit) for row in np.asarray(mirror_planes, float))
