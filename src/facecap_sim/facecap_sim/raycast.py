"""Ray intersection with the rig's primitives, for rays leaving the camera centre (the origin).

Every ray here starts at the camera centre O = 0, also for the mirror views: a mirror view is
traced against the *reflected* scene (paper section 4, eq. 12: X' = H(X - Theta) + Theta, the
virtual scene seen by the "virtual camera" of fig. 4), so the ray parameter ``t`` of a unit
direction is the optical path length from the camera, through the mirror, to the surface.
The renderer and the ground truth share these functions, so what is drawn is what is declared
visible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Ellipsoid:
    """An ellipsoid {x : |A^T (x - centre) / semi| = 1}.

    centre (3,), axes (3, 3) whose columns are the local axes (orthogonal, det +1, or -1 after a
    reflection), semi (3,) semi-axis lengths, colour (3,) BGR in [0, 1].
    """

    centre: np.ndarray
    axes: np.ndarray
    semi: np.ndarray
    colour: tuple = (0.55, 0.66, 0.86)

    def moved(self, R: np.ndarray, t: np.ndarray) -> "Ellipsoid":
        """The ellipsoid after the rigid motion x -> R x + t."""
        return Ellipsoid(R @ self.centre + t, R @ self.axes, self.semi, self.colour)

    def reflected(self, mirror) -> "Ellipsoid":
        """Its virtual image in a :class:`~.mirrors.Mirror` (paper eq. 12)."""
        return Ellipsoid(mirror.reflect(self.centre), mirror.H @ self.axes, self.semi,
                         self.colour)


def intersect_ellipsoid(dirs: np.ndarray, e: Ellipsoid) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of origin rays with an ellipsoid.

    dirs (P, 3) unit directions -> t (P,) path length (inf for a miss), and the local hit
    coordinates q (P, 3) (on the unit sphere; meaningless for misses) for :func:`ellipsoid_normal`.
    """
    dtype = dirs.dtype
    M = (e.axes / e.semi[None, :]).astype(dtype)            # world -> scaled local
    o = (-e.centre @ M).astype(dtype)                       # origin in local coordinates (3,)
    d = dirs @ M                                            # (P, 3)
    a = np.einsum("ij,ij->i", d, d)
    b = d @ o
    c = float(o @ o) - 1.0
    disc = b * b - a * c                                    # quarter discriminant
    hit = disc >= 0
    sq = np.sqrt(np.where(hit, disc, 0))
    t = (-b - sq) / a
    t = np.where(hit & (t > 0), t, np.inf).astype(dtype)
    q = o[None, :] + np.where(np.isfinite(t), t, 0)[:, None] * d
    return t, q


def ellipsoid_normal(q: np.ndarray, e: Ellipsoid) -> np.ndarray:
    """Outward unit normals (P, 3) at local unit-sphere coordinates q (P, 3)."""
    n = (q / e.semi[None, :].astype(q.dtype)) @ e.axes.T.astype(q.dtype)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def ellipsoid_point_normal(points: np.ndarray, e: Ellipsoid) -> np.ndarray:
    """Unit gradient of the ellipsoid's implicit function at arbitrary points (P, 3) -> (P, 3)."""
    q = (points - e.centre) @ e.axes / e.semi
    return ellipsoid_normal(q, e)


def _cone(dirs: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Indices of the origin rays that can meet the sphere (centre, radius)."""
    dist = float(np.linalg.norm(centre))
    if dist <= radius:
        return np.arange(len(dirs))
    cos_cone = np.sqrt(1.0 - (radius / dist) ** 2)
    return np.flatnonzero(dirs @ (centre / dist).astype(dirs.dtype) >= cos_cone)


def intersect_union(dirs: np.ndarray, ellipsoids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit among several ellipsoids: t (P,), index of the ellipsoid (P,) (-1 for a miss),
    and unit normals (P, 3) (zero for a miss).

    Rays are culled with the cone of a bounding sphere of the union, then of each ellipsoid
    (one dot product per ray), so only rays that can hit an ellipsoid are solved exactly.
    """
    P = dirs.shape[0]
    best = np.full(P, np.inf, dirs.dtype)
    which = np.full(P, -1, np.int32)
    normal = np.zeros((P, 3), dirs.dtype)
    if not ellipsoids:
        return best, which, normal
    centres = np.array([e.centre for e in ellipsoids])
    mid = centres.mean(axis=0)
    reach = max(float(np.linalg.norm(e.centre - mid) + e.semi.max()) for e in ellipsoids)
    g = _cone(dirs, mid, reach)
    sub = dirs[g]
    b_sub = np.full(len(g), np.inf, dirs.dtype)
    w_sub = np.full(len(g), -1, np.int32)
    n_sub = np.zeros((len(g), 3), dirs.dtype)
    for k, e in enumerate(ellipsoids):
        idx = _cone(sub, e.centre, float(e.semi.max()))
        if not len(idx):
            continue
        t, q = intersect_ellipsoid(sub[idx], e)
        closer = t < b_sub[idx]
        if not closer.any():
            continue
        sel = idx[closer]
        b_sub[sel] = t[closer]
        w_sub[sel] = k
        n_sub[sel] = ellipsoid_normal(q[closer], e)
    best[g], which[g], normal[g] = b_sub, w_sub, n_sub
    return best, which, normal


def intersect_plane(dirs: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Path length (P,) of origin rays to the plane through ``point`` with ``normal`` (inf if the
    ray is parallel or the plane is behind the camera)."""
    nd = dirs @ normal.astype(dirs.dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(normal @ point) / nd
    return np.where(np.isfinite(t) & (t > 0), t, np.inf).astype(dirs.dtype)


@dataclass(frozen=True)
class Rectangle:
    """A planar rectangle: centre (3,), orthonormal in-plane edges e1, e2 (3,), half sizes (mm);
    its normal is e1 x e2."""

    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    half1: float
    half2: float
    colour: tuple = (0.2, 0.2, 0.2)

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)

    @property
    def corners(self) -> np.ndarray:
        """(4, 3) corners in order (-,-), (+,-), (+,+), (-,+)."""
        s = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        return (self.centre[None] + s[:, :1] * self.half1 * self.e1
                + s[:, 1:] * self.half2 * self.e2)

    def moved(self, R, t) -> "Rectangle":
        return Rectangle(R @ self.centre + t, R @ self.e1, R @ self.e2, self.half1, self.half2,
                         self.colour)

    def reflected(self, mirror) -> "Rectangle":
        """The mirror image. A reflection reverses handedness (det H = -1), so H e1 x H e2 =
        -H n: e2 is negated to keep the normal H n, the face that is lit (shading)."""
        return Rectangle(mirror.reflect(self.centre), mirror.H @ self.e1, -(mirror.H @ self.e2),
                         self.half1, self.half2, self.colour)


def intersect_rectangle(dirs: np.ndarray, r: Rectangle) -> np.ndarray:
    """Path length (P,) of origin rays to a rectangle (inf outside it)."""
    t = intersect_plane(dirs, r.normal, r.centre)
    p = np.where(np.isfinite(t), t, 0)[:, None] * dirs - r.centre.astype(dirs.dtype)
    inside = (np.abs(p @ r.e1.astype(dirs.dtype)) <= r.half1) & \
             (np.abs(p @ r.e2.astype(dirs.dtype)) <= r.half2)
    return np.where(inside, t, np.inf)


def intersect_discs(dirs: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                    radius: float) -> np.ndarray:
    """Path length of ray k to disc k (paired, not all-pairs): dirs, centres, normals (P, 3) ->
    t (P,), inf outside the disc or for a disc seen from behind."""
    nd = np.einsum("ij,ij->i", dirs, normals)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", centres, normals) / nd
    p = t[:, None] * dirs - centres
    inside = (np.einsum("ij,ij->i", p, p) <= radius * radius) & (nd < 0) & (t > 0)
    return np.where(inside, t, np.inf)
