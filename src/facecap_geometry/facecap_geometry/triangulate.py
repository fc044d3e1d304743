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
    over the views used; used (V, N) bool, the views that contributed; n_views (N,) how many
    views saw each marker (1: a single view, no point)."""

    X: np.ndarray
    residual_px: np.ndarray
    used: np.ndarray
    n_views: np.ndarray

    @property
    def views_used(self) -> np.ndarray:
        """(N,) uint8 bit mask, bit v set when view v contributed (stages.Markers3D)."""
        bits = (self.used.astype(np.uint16) << np.arange(len(self.used))[:, None]).sum(0)
        return bits.astype(np.uint8)


def triangulate(xy: np.ndarray, A: np.ndarray, b: np.ndarray, focal_px: float,
                steps: int = GAUSS_NEWTON_STEPS) -> Triangulation:
    """Triangulate every marker of xy (V, N, 2) normalised undistorted coordinates (NaN where a
    view does not see it) in the views A (V, 3, 3), b (V, 3) (NaN for a view without a plane).
    ``focal_px`` converts the normalised residual to pixels. Works marker-major (M, V, ...)
    so that each marker's normal equations are one batched matrix product."""
    xy = np.asarray(xy, float)
    V, N, _ = xy.shape
    view_ok = np.isfinite(A).all((1, 2)) & np.isfinite(b).all(1)
    A0 = np.where(view_ok[:, None, None], A, 0.0)
    b0 = np.where(view_ok[:, None], b, 0.0)
    x = xy.transpose(1, 0, 2)                                                  # (N, V, 2)
    seen = np.isfinite(x).all(-1) & view_ok                                    # (N, V)
    n_views = seen.sum(1)
    ok = n_views >= MIN_VIEWS
    X = np.full((N, 3), np.nan)
    residual = np.full(N, np.nan)
    M = int(ok.sum())
    if M:
        w = seen[ok][..., None].astype(float)                                  # (M, V, 1)
        xo = np.where(w > 0, x[ok], 0.0)                                       # (M, V, 2)
        # DLT: x (a3 . X + b3) = a12 . X + b12  ->  (x a3 - a12) . X = b12 - x b3
        rows = (xo[..., None] * A0[:, None, 2, :] - A0[:, :2, :]) * w[..., None]
        rhs = (b0[:, :2] - xo * b0[:, 2:3]) * w
        Xo = _solve_normal(rows.reshape(M, 2 * V, 3), rhs.reshape(M, 2 * V))
        r = None
        for _ in range(steps):
            proj, J, z = _project_jacobian(Xo, A0, b0)
            r = ((proj - xo) * w).reshape(M, 2 * V)
            J = (J * w[..., None]).reshape(M, 2 * V, 3)
            dX = _solve_normal(J, r)
            Xo = Xo - dX
            r = r - (J @ dX[..., None])[..., 0]        # the residual after the step (linearised)
        if r is None:
            proj, _, _ = _project_jacobian(Xo, A0, b0)
            r = ((proj - xo) * w).reshape(M, 2 * V)
        X[ok] = Xo
        residual[ok] = focal_px * np.sqrt((r * r).sum(1) / n_views[ok])
    return Triangulation(X, residual, (seen & ok[:, None]).T, n_views)


def _solve_normal(R: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Least squares of each marker's rows R (M, K, 3) and rhs (M, K): (M, 3)."""
    Rt = R.transpose(0, 2, 1)
    N, y = Rt @ R, Rt @ rhs[..., None]
    try:
        return np.linalg.solve(N, y)[..., 0]
    except np.linalg.LinAlgError:   # a degenerate marker (parallel rays): minimum-norm solution
        return (np.linalg.pinv(N) @ y)[..., 0]


def _project_jacobian(X: np.ndarray, A: np.ndarray, b: np.ndarray):
    """Projections (M, V, 2) of X (M, 3) in every view, their Jacobian (M, V, 2, 3) with respect
    to X, and the depths (M, V, 1): proj = (a12 . X + b12) / z, d proj / dX = (a12 - proj a3) / z
    with z = a3 . X + b3."""
    Xv = X @ A.reshape(-1, 3).T                                                # (M, 3V)
    Xv = Xv.reshape(len(X), len(A), 3) + b                                     # (M, V, 3)
    z = Xv[..., 2:3]
    z = np.where(np.abs(z) > 0, z, 1.0)
    proj = Xv[..., :2] / z
    J = (A[:, :2, :] - proj[..., None] * A[:, None, 2, :]) / z[..., None]
    return proj, J, z
