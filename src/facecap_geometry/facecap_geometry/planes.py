"""The paper's linear mirror method (section 4.1, eqs. 4-15): mirror planes from front/mirror
correspondences, depths through the Householder matrix, the mirrored-back averaging, and the
scale d from the reference ruler(s).

Inputs are normalised undistorted image coordinates (:func:`.projection.undistort_normalised`)
indexed ``[frame, view, marker]``: the front view and each mirror view in
:data:`facecap_common.session.VIEWS` order, NaN where a marker is not seen. Lengths are metres.

1. Normal (eqs. 6-11): m, m' = m + k u and u are coplanar, so ``u . (p_i x p'_i) = 0`` for every
   correspondence; u is the eigenvector of ``M^T M`` (rows ``p_i x p'_i``) with the smallest
   eigenvalue, taking c < 0.
2. Depths (eqs. 12-14): ``m' - Θ = H (m - Θ)`` with ``m = z p``, ``m' = z' p'`` and
   ``Θ = (0, 0, d / c)`` gives ``z' p' - z H p = 2 d u``: three equations in (z, z'), solved by
   least squares per point. The depths are proportional to d.
3. Averaging (eq. 15): ``m'' = H (m' - Θ) + Θ`` mirrors the virtual point back, and the marker is
   ``(m + m'') / 2``.
4. Scale: the reconstruction is made with ``d = -1`` (c < 0 puts the camera on the negative side)
   and scaled so that every ruler has its length (all rulers, all frames, both mirrors together);
   a marker seen in both mirrors ties the two mirrors' scales (the fusion).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecap_common.errors import FacecapError

from .mirror import MirrorPlane
from .projection import rays

#: Fewest correspondences of one mirror for its normal: two determine u (eq. 11); more average
#: the tracking noise out. Below this the mirror is reported as not estimable.
MIN_PLANE_POINTS = 6
#: The plane offset of the unit-scale reconstruction (step 4): c < 0 and the camera in front of
#: the mirror make d negative.
UNIT_D = -1.0


class PlaneEstimationError(FacecapError):
    """The mirror planes cannot be estimated from the frames given (too few points, no ruler)."""


@dataclass(frozen=True)
class Ruler3D:
    """A ruler as marker indices and its length in metres (session ``rulers``)."""

    i: int
    j: int
    length_m: float


def plane_normal(p: np.ndarray, p_mirror: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal u (3,) with c < 0 from (M, 3) front rays p and mirror rays p' (eqs. 6-11), and
    the RMS of ``u . (p x p')`` (an algebraic residual, ~0 without noise)."""
    M = np.cross(p, p_mirror)
    w, v = np.linalg.eigh(M.T @ M)
    u = v[:, 0]
    if u[2] > 0:
        u = -u
    return u, float(np.sqrt(max(w[0], 0.0) / len(M)))


def depths(plane: MirrorPlane, p: np.ndarray, p_mirror: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Depths z, z' (M,) of ``m = z p`` and ``m' = z' p'`` by the least squares of eq. 14:
    ``[-H p, p'] (z, z')^T = 2 d u`` (three equations, two unknowns, per point)."""
    g1 = -p @ plane.householder.T                 # (M, 3) first column of G: -H p
    g2 = p_mirror                                 # (M, 3) second column: p'
    rhs = 2.0 * plane.d * plane.u                 # (3,)
    a, b, c = (g1 * g1).sum(1), (g1 * g2).sum(1), (g2 * g2).sum(1)
    r1, r2 = g1 @ rhs, g2 @ rhs
    det = a * c - b * b
    return (c * r1 - b * r2) / det, (a * r2 - b * r1) / det


def mirror_points(plane: MirrorPlane, p: np.ndarray, p_mirror: np.ndarray) -> np.ndarray:
    """Points (M, 3) from front rays p and mirror rays p' (M, 3): the depths of eq. 14 and the
    average of m and the mirrored-back virtual point m'' (eq. 15)."""
    z, zm = depths(plane, p, p_mirror)
    m = z[:, None] * p
    m_back = plane.reflect(zm[:, None] * p_mirror)   # H (m' - Θ) + Θ, H = H^-1
    return 0.5 * (m + m_back)


def pair_points(plane: MirrorPlane, xy: np.ndarray, view: int) -> np.ndarray:
    """(F, N, 3) points of every marker seen in the front view and mirror ``view`` of ``xy``
    (F, V, N, 2); NaN elsewhere."""
    F, _, N, _ = xy.shape
    out = np.full((F, N, 3), np.nan)
    seen = np.isfinite(xy[:, 0]).all(-1) & np.isfinite(xy[:, view]).all(-1)
    if seen.any():
        out[seen] = mirror_points(plane, rays(xy[:, 0][seen]), rays(xy[:, view][seen]))
    return out


def solve_scales(unit_points: dict[int, np.ndarray], rulers: list[Ruler3D],
                 view_names=None) -> dict[int, float]:
    """Scale s_k of each mirror's unit-scale reconstruction (F, N, 3), so that ``s_k X_k`` is in
    metres (step 4).

    One linear least squares over every ruler seen in every frame by every mirror
    (``s_k l_k / L = 1``) and every marker seen by two mirrors (``(s_k X_k - s_j X_j) / |X_k|
    = 0``, the fusion). Raises :class:`PlaneEstimationError` when a mirror's scale is not fixed
    (no ruler reconstructed through it and no marker shared with a mirror that has one).
    """
    keys = sorted(unit_points)
    col = {k: c for c, k in enumerate(keys)}
    rows, rhs = [], []
    ruled = set()
    for k in keys:
        X = unit_points[k]
        for r in rulers:
            lengths = np.linalg.norm(X[:, r.i] - X[:, r.j], axis=1)
            lengths = lengths[np.isfinite(lengths)]
            for ell in lengths:
                row = np.zeros(len(keys))
                row[col[k]] = ell / r.length_m
                rows.append(row)
                rhs.append(1.0)
            if len(lengths):
                ruled.add(k)
    linked = set(ruled)
    for a_i, ka in enumerate(keys):
        for kb in keys[a_i + 1:]:
            Xa, Xb = unit_points[ka], unit_points[kb]
            both = np.isfinite(Xa).all(-1) & np.isfinite(Xb).all(-1)
            if not both.any():
                continue
            xa, xb = Xa[both], Xb[both]
            norm = np.linalg.norm(xa, axis=1, keepdims=True)
            block = np.zeros((3 * len(xa), len(keys)))
            block[:, col[ka]] = (xa / norm).ravel()
            block[:, col[kb]] = -(xb / norm).ravel()
            rows.extend(block)
            rhs.extend([0.0] * len(block))
            if ka in linked or kb in linked:
                linked |= {ka, kb}
    missing = [k for k in keys if k not in linked]
    if missing:
        name = view_names[missing[0]] if view_names else f"view {missing[0]}"
        raise PlaneEstimationError(
            f"session rulers: no ruler is seen in the front view and {name} (nor a marker "
            f"shared with the other mirror) in the plane frames: the scale d of that mirror is "
            f"unknown; add a ruler visible in both views or raise reconstruction.plane_frames")
    s, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return {k: float(s[col[k]]) for k in keys}


@dataclass(frozen=True)
class LinearEstimate:
    """The linear estimate: ``planes`` per mirror view (None where not estimated), the fused
    points (F, N, 3) metres (NaN where a marker is not seen in the front view and a mirror), and
    per mirror the algebraic normal residual and the number of correspondences used."""

    planes: tuple
    points: np.ndarray
    normal_residual: tuple
    n_points: tuple


def estimate_planes_linear(xy: np.ndarray, rulers: list[Ruler3D], view_names=None
                           ) -> LinearEstimate:
    """Both mirror planes and the points of the frames ``xy`` (F, V, N, 2) normalised (steps
    1-4; the views after the front one are mirrors)."""
    xy = np.asarray(xy, float)
    F, V, N, _ = xy.shape
    names = view_names or [f"view {v}" for v in range(V)]
    unit, normals, residual, counts = {}, {}, [None] * (V - 1), [0] * (V - 1)
    for v in range(1, V):
        seen = np.isfinite(xy[:, 0]).all(-1) & np.isfinite(xy[:, v]).all(-1)
        counts[v - 1] = int(seen.sum())
        if counts[v - 1] == 0:
            continue
        if counts[v - 1] < MIN_PLANE_POINTS:
            raise PlaneEstimationError(
                f"{names[v]}: only {counts[v - 1]} markers seen in both the front view and the "
                f"mirror in the plane frames (need {MIN_PLANE_POINTS}); check the view polygons "
                f"or raise reconstruction.plane_frames")
        u, residual[v - 1] = plane_normal(rays(xy[:, 0][seen]), rays(xy[:, v][seen]))
        normals[v] = u
        unit[v] = pair_points(MirrorPlane(u, UNIT_D), xy, v)
    if not unit:
        raise PlaneEstimationError("no marker is seen in the front view and a mirror in the "
                                   "plane frames: check the session's view polygons")
    scales = solve_scales(unit, rulers, names)
    planes = [None] * (V - 1)
    stack = []
    for v, X in unit.items():
        planes[v - 1] = MirrorPlane(normals[v], UNIT_D * scales[v])
        stack.append(scales[v] * X)
    points = fuse(np.stack(stack))
    return LinearEstimate(tuple(planes), points, tuple(residual), tuple(counts))


def fuse(points: np.ndarray) -> np.ndarray:
    """Mean (..., 3) over the first axis of per-mirror estimates (K, ..., 3), ignoring NaN: a
    marker seen in both mirrors gets the average of its two estimates."""
    ok = np.isfinite(points).all(-1)
    n = ok.sum(0)
    total = np.where(ok[..., None], points, 0.0).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((n > 0)[..., None], total / n[..., None], np.nan)


def linear_frame(planes, xy: np.ndarray) -> np.ndarray:
    """The linear method on one frame: (N, 3) points from xy (V, N, 2) normalised and known
    planes (front + each mirror pair, eqs. 14-15, fused over the mirrors); NaN where a marker is
    not seen in the front view and a mirror."""
    est = [pair_points(plane, xy[None], v)[0] for v, plane in enumerate(planes, start=1)
           if plane is not None]
    return fuse(np.stack(est))
