"""Per-frame triangulation across the real and the virtual cameras, planes fixed (beyond the
paper: the paper's eqs. 14-15 use the front view and one mirror at a time).

Each marker is placed where its reprojection error over every view that sees it (front, either
mirror, or both mirrors) is smallest. Vectorised over markers: a closed-form linear (DLT)
triangulation over all views, then a few Gauss-Newton steps on the reprojection error in
normalised image coordinates (one 3x3 system per marker, batched). Views are the affine maps
``X_v = A_v X + b_v`` of :func:`.projection.view_transforms`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Gauss-Newton steps after the linear solution: the DLT is within a fraction of a pixel of the
#: optimum and one step reaches it (measured on the rig: the 3D error of 1 and 3 steps agrees to
#: 1e-8 mm at 0.5 px noise).
GAUSS_NEWTON_STEPS = 1
#: A marker needs this many views for a 3D point (one view is a ray, not a point).
MIN_VIEWS = 2


@dataclass(frozen=True)
class Triangulation:
    """X (N, 3) (NaN where fewer than MIN_VIEWS views); residual_px (N,) RMS reprojection error
    over the views used; used (V, N) bool, the views that contributed."""

    X: np.ndarray
    residual_px: np.ndarray
    used: np.ndarray

    @property
    def views_used(self) -> np.ndarray:
        """(N,) uint8 bit mask, bit v set when view v contributed (stages.Markers3D)."""
        bits = (self.used.astype(np.uint16) << np.arange(len(self.used))[:, None]).sum(0)
        return bits.astype(np.uint8)


def triangulate(xy: np.ndarray, A: np.ndarray, b: np.ndarray, focal_px: float,
                steps: int = GAUSS_NEWTON_STEPS) -> Triangulation:
    """Triangulate every marker of xy (V, N, 2) normalised undistorted coordinates (NaN where a
    view does not see it) in the views A (V, 3, 3), b (V, 3) (NaN for a view without a plane).
    ``focal_px`` converts the normalised residual to pixels."""
    xy = np.asarray(xy, float)
    V, N, _ = xy.shape
    seen = np.isfinite(xy).all(-1) & np.isfinite(A).all((1, 2))[:, None]       # (V, N)
    w = seen.astype(float)[..., None]                                          # (V, N, 1)
    x = np.where(seen[..., None], xy, 0.0)
    A0 = np.nan_to_num(A)
    b0 = np.nan_to_num(b)
    # DLT: x (a3 . X + b3) = a1 . X + b1  ->  (x a3 - a1) . X = b1 - x b3   (and the same for y)
    a12 = A0[:, None, :2, :]                                                   # (V, 1, 2, 3)
    a3 = A0[:, None, 2, :]                                                     # (V, 1, 3)
    rows = x[..., None] * a3[:, :, None, :] - a12                              # (V, N, 2, 3)
    rhs = b0[:, None, :2] - x * b0[:, None, 2:3]                               # (V, N, 2)
    M, y = _normal_equations(rows * w[..., None], rhs * w)
    n_views = seen.sum(0)
    ok = n_views >= MIN_VIEWS
    X = np.full((N, 3), np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(M[ok], y[ok][..., None])[..., 0]
        Xo, xo, wo, so = X[ok], x[:, ok], w[:, ok], seen[:, ok]
        for _ in range(steps):
            r, J = _residual_jacobian(Xo, xo, A0, b0)
            JtJ, Jtr = _normal_equations(J * wo[..., None], r * wo)
            Xo = Xo - np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
        r, _ = _residual_jacobian(Xo, xo, A0, b0, jacobian=False)
        X[ok] = Xo
        rms = np.sqrt((r * r * wo).sum((0, 2)) / so.sum(0))
    residual = np.full(N, np.nan)
    if ok.any():
        residual[ok] = focal_px * rms
    return Triangulation(X, residual, seen & ok[None])


def _normal_equations(rows: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per marker ``sum rows^T rows`` (M, 3, 3) and ``sum rows^T rhs`` (M, 3) of rows
    (V, M, 2, 3) and rhs (V, M, 2), as batched matrix products."""
    V, M = rows.shape[:2]
    R = rows.transpose(1, 0, 2, 3).reshape(M, 2 * V, 3)
    Rt = R.transpose(0, 2, 1)
    return Rt @ R, (Rt @ rhs.transpose(1, 0, 2).reshape(M, 2 * V, 1))[..., 0]


def _residual_jacobian(X, x, A, b, jacobian: bool = True):
    """Reprojection residual (V, M, 2) of X (M, 3) against x (V, M, 2), and its Jacobian
    (V, M, 2, 3) with respect to X."""
    Xv = X @ A.transpose(0, 2, 1) + b[:, None, :]                             # (V, M, 3)
    z = Xv[..., 2:3]
    z = np.where(np.abs(z) > 0, z, 1.0)
    proj = Xv[..., :2] / z
    r = proj - x
    if not jacobian:
        return r, None
    # d proj / d Xv = (1/z) [[1, 0, -px], [0, 1, -py]]; d Xv / d X = A_v
    dproj = np.zeros(r.shape + (3,))
    dproj[..., 0, 0] = dproj[..., 1, 1] = 1.0
    dproj[..., :, 2] = -proj
    dproj /= z[..., None]
    J = dproj @ A[:, None]
    return r, J
