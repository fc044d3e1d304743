"""Radial-basis scattered-data interpolation (paper section 5.1, eq. 17) and its region-local
use for animation (section 5.2).

Eq. 17: f(p) = sum_i c_i phi(|p - p_i|) + M p + t with phi(r) = exp(-r / r0). The paper writes
exp(-r/64) for a head of a few hundred units across; facecap measures r in **millimetres** with
r0 = ``AnimationConfig.rbf_scale_mm`` (64 mm by default). With n control points p_i and their
displacements u_i the n + 4 unknowns per coordinate (c_i, M, t) solve the n + 4 equations
f(p_i) = u_i, sum_i c_i = 0 and sum_i c_i p_i^T = 0. phi is positive definite (the exponential /
Laplace kernel), so the system has a unique solution whenever the p_i are not all coplanar; when
they are (a region with 3 markers in a row), the affine part is reduced to the directions the
points span (see :class:`RBFInterpolator`).

The system depends only on the control-point *layout*: it is factored once, and the interpolant at
fixed evaluation points is a constant matrix W (M, n) with f(points) = W @ u. Animation of a mesh is
then one matrix product per frame (:class:`RegionalRBF`).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from facecap_common.session import FACE_REGIONS

__all__ = ["phi", "RBFInterpolator", "RegionalRBF", "region_blend_weights"]

MM_PER_M = 1000.0
#: singular values of the centred control points below this (mm) mean the points do not span
#: that direction: the affine term is restricted to the directions they do span
SPAN_TOLERANCE_MM = 0.5


def phi(r_mm: np.ndarray, scale_mm: float) -> np.ndarray:
    """The radial basis of eq. 17, phi(r) = exp(-r / r0), r and r0 in millimetres."""
    return np.exp(-np.asarray(r_mm) / scale_mm)


def _distances_mm(a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    d = a_m[:, None, :] - b_m[None, :, :]
    return np.sqrt((d * d).sum(-1)) * MM_PER_M


class RBFInterpolator:
    """Eq. 17 for one control-point layout: centres (n, 3) in metres, r0 = ``scale_mm``.

    The (n + 1 + k) system [[Phi, P], [P^T, 0]] is inverted once (k = 3 for points spanning 3D, the
    affine term M p + t; fewer when they are coplanar or collinear: M acts only along the spanned
    directions, k = 0 for a single point, a pure translation). :meth:`weights` gives W (M, n) with
    f(points) = W @ u for any displacements u (n, ...).
    """

    def __init__(self, centres_m: np.ndarray, scale_mm: float):
        self.centres_m = np.asarray(centres_m, float).reshape(-1, 3)
        self.scale_mm = float(scale_mm)
        if self.scale_mm <= 0:
            raise ValueError(f"rbf scale must be > 0 mm, got {scale_mm}")
        n = len(self.centres_m)
        if n == 0:
            raise ValueError("an RBF needs at least one control point")
        c_mm = self.centres_m * MM_PER_M
        self._mean_mm = c_mm.mean(axis=0)
        if n > 1:
            _, s, vt = np.linalg.svd(c_mm - self._mean_mm, full_matrices=False)
            self._axes = vt[s > SPAN_TOLERANCE_MM]          # (k, 3) spanned directions
        else:
            self._axes = np.zeros((0, 3))
        P = self._poly(self.centres_m)                        # (n, 1 + k)
        m = P.shape[1]
        A = np.zeros((n + m, n + m))
        A[:n, :n] = phi(_distances_mm(self.centres_m, self.centres_m), self.scale_mm)
        A[:n, n:] = P
        A[n:, :n] = P.T
        # the columns of A^-1 that multiply the displacements (the rest multiply zeros)
        rhs = np.zeros((n + m, n))
        rhs[:n] = np.eye(n)
        try:
            self._coef = np.linalg.solve(A, rhs)              # (n + m, n)
        except np.linalg.LinAlgError:     # coincident control points: least-squares fit
            self._coef = np.linalg.lstsq(A, rhs, rcond=None)[0]

    @property
    def affine_rank(self) -> int:
        """How many directions the affine term M p acts along (3 for points spanning 3D)."""
        return len(self._axes)

    def _poly(self, points_m: np.ndarray) -> np.ndarray:
        """[1, coordinates along the spanned axes] (M, 1 + k), millimetres about the mean."""
        q = (np.asarray(points_m, float) * MM_PER_M - self._mean_mm) @ self._axes.T
        return np.hstack([np.ones((len(q), 1)), q])

    def weights(self, points_m: np.ndarray) -> np.ndarray:
        """W (M, n): f(points (M, 3)) = W @ u for control displacements u (n, ...)."""
        points_m = np.asarray(points_m, float).reshape(-1, 3)
        basis = np.hstack([phi(_distances_mm(points_m, self.centres_m), self.scale_mm),
                           self._poly(points_m)])
        return basis @ self._coef

    def __call__(self, points_m: np.ndarray, displacements: np.ndarray) -> np.ndarray:
        """f at points (M, 3) for control displacements (n, 3): (M, 3)."""
        return self.weights(points_m) @ np.asarray(displacements, float)


def region_blend_weights(vertices_m: np.ndarray, triangles: np.ndarray, region: np.ndarray,
                         band_mm: float) -> np.ndarray:
    """Soft region membership (V, R), rows summing to 1 (paper 5.2: "interpolation is applied to
    smooth the jitter effect at the boundary of two regions").

    A vertex deep inside region r belongs to r only; within ``band_mm`` of another region q
    (distance along the mesh's edges, so the mouth slit separates the lips) it belongs partly to
    q, with a weight falling linearly from 1 at q to 0 at ``band_mm`` from it.
    """
    V = len(vertices_m)
    e = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)          # each edge once (COO would sum repeats)
    length = np.linalg.norm(vertices_m[e[:, 0]] - vertices_m[e[:, 1]], axis=1) * MM_PER_M
    graph = coo_matrix((np.r_[length, length], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                       shape=(V, V)).tocsr()
    R = len(FACE_REGIONS)
    w = np.zeros((V, R))
    for r in range(R):
        src = np.flatnonzero(region == r)
        if not len(src):
            continue
        if band_mm > 0:
            d = dijkstra(graph, directed=False, indices=src, min_only=True, limit=band_mm)
            w[:, r] = np.clip(1.0 - d / band_mm, 0.0, 1.0)
        w[src, r] = 1.0
    return w / w.sum(axis=1, keepdims=True)


class RegionalRBF:
    """Region-local RBF deformation of a mesh (paper 5.2): each region's control points drive
    only the vertices of that region (and its blend band), through that region's own eq. 17.

    vertices_m (V, 3) the neutral mesh; control_m (n, 3) the control points; control_region (n,)
    their region indices (into FACE_REGIONS); membership (V, R) from :func:`region_blend_weights`;
    mobility (V,) in [0, 1] scales every region's effect (0: never moves). The vertex-to-control
    matrix ``W`` (V, n) is computed once; a frame is ``displacement = W @ control_displacements``.
    """

    def __init__(self, vertices_m: np.ndarray, control_m: np.ndarray, control_region: np.ndarray,
                 membership: np.ndarray, scale_mm: float, mobility: np.ndarray | None = None):
        V = len(vertices_m)
        control_region = np.asarray(control_region, int)
        n = len(control_m)
        W = np.zeros((V, n))
        self.interpolators = {}
        for r in range(membership.shape[1]):
            ctrl = np.flatnonzero(control_region == r)
            rows = np.flatnonzero(membership[:, r] > 0)
            if not len(ctrl) or not len(rows):
                continue
            rbf = RBFInterpolator(control_m[ctrl], scale_mm)
            self.interpolators[r] = (ctrl, rbf)
            W[np.ix_(rows, ctrl)] = membership[rows, r, None] * rbf.weights(vertices_m[rows])
        if mobility is not None:
            W *= np.asarray(mobility, float)[:, None]
        self.W = W

    def __call__(self, control_displacements: np.ndarray) -> np.ndarray:
        """Vertex displacements (V, 3) for control displacements (n, 3)."""
        return self.W @ control_displacements
