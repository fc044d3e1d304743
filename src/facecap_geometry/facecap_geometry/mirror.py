"""Planar mirrors and the reflection they induce (paper section 4.1).

A mirror is the plane ``u . x = d`` with unit normal ``u = (a, b, c)``, ``||u|| = 1`` (eq. 4);
of the two possible normals the paper takes the one with ``c < 0`` (pointing back toward the
camera, whose centre O is the origin). A physical point m and its mirror image m' satisfy
``m' = m + k u`` (eq. 5) and ``m' - Θ = H (m - Θ)`` for any Θ on the plane, with the Householder
matrix ``H = I - 2 u u^T`` (eq. 12). H is its own inverse, so mirroring back (eq. 15) is the same
map.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MirrorPlane:
    """The plane ``u . x = d`` in the camera optical frame, normalised so that ``c < 0``."""

    u: np.ndarray  # (3,) unit normal
    d: float       # signed offset, same unit as the points it reflects

    def __post_init__(self):
        u = np.asarray(self.u, dtype=float)
        n = np.linalg.norm(u)
        if not np.isfinite(n) or n == 0:
            raise ValueError("mirror normal must be a non-zero finite vector")
        u, d = u / n, float(self.d) / n
        if u[2] > 0:  # the paper's convention: c < 0
            u, d = -u, -d
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "d", d)

    @classmethod
    def from_point_normal(cls, point, normal) -> "MirrorPlane":
        normal = np.asarray(normal, float)
        normal = normal / np.linalg.norm(normal)
        return cls(normal, float(np.dot(normal, point)))

    @property
    def householder(self) -> np.ndarray:
        """H = I - 2 u u^T (eq. 12): a reflection, symmetric, orthogonal, H @ H = I."""
        return np.eye(3) - 2.0 * np.outer(self.u, self.u)

    @property
    def theta(self) -> np.ndarray:
        """Θ = (0, 0, d / c): the plane's point on the optical axis (the paper's choice)."""
        return np.array([0.0, 0.0, self.d / self.u[2]])

    def reflect(self, points: np.ndarray) -> np.ndarray:
        """Mirror image of (..., 3) points: ``x - 2 (u . x - d) u`` (eqs. 5, 12, 15)."""
        points = np.asarray(points, float)
        return points - 2.0 * (points @ self.u - self.d)[..., None] * self.u

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(...,) ``u . x - d``: positive on the camera's side (c < 0 makes d < 0 there)."""
        return np.asarray(points, float) @ self.u - self.d

    @property
    def virtual_camera_centre(self) -> np.ndarray:
        """Centre of the "virtual camera" (fig. 4): the reflection of the lens centre O."""
        return self.reflect(np.zeros(3))
