"""Planar mirrors and the reflection they induce (paper section 4.1, eqs. 4, 5, 12).

A mirror is the plane u . x = d with unit normal u = (a, b, c), c < 0 (the paper's convention),
bounded by a rectangle. A point X has the virtual image X' = H (X - Theta) + Theta, with the
Householder matrix H = I - 2 u u^T and Theta any point of the plane (eq. 12); equivalently
X' = X - 2 (u . X - d) u = X + k u (eq. 5). The camera sees X' where a ray reflected by the
mirror reaches X, so the mirror view is a flipped image taken by the virtual camera at the
reflection of the camera centre, 2 d u (fig. 4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import Rectangle


@dataclass(frozen=True)
class Mirror:
    """One physical mirror of the rig: the plane u . x = d (unit u with c < 0, d in mm), a name
    and its reflecting rectangle.

    The rig keeps its own reflection rather than importing facecap_geometry's: the rig is the
    ground truth that the geometry stage is tested against, so the two must not share code.
    """

    u: np.ndarray
    d: float
    name: str = ""
    rect: Rectangle | None = None

    @property
    def H(self) -> np.ndarray:
        """Householder matrix I - 2 u u^T (eq. 12), as used on directions and normals."""
        return np.eye(3) - 2.0 * np.outer(self.u, self.u)

    def reflect(self, points: np.ndarray) -> np.ndarray:
        """Mirror image H (X - Theta) + Theta of (..., 3) points (eq. 12)."""
        points = np.asarray(points, float)
        return points - 2.0 * (points @ self.u - self.d)[..., None] * self.u

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(...,) u . x - d: positive on the camera's side."""
        return np.asarray(points, float) @ self.u - self.d


def make_mirror(name: str, side: int, angle_deg: float, offset_mm: float, depth_mm: float,
                y_mm: float, front_mm: float, back_mm: float, half_height_mm: float) -> Mirror:
    """A vertical mirror beside the head, ``side`` +1 on the image right (camera +x), -1 left.

    The plane contains the camera's y axis direction and makes ``angle_deg`` with the optical
    axis, opening toward the camera like the side panels of a triple mirror; it passes through
    (side * offset_mm, y_mm, depth_mm). The rectangle runs ``front_mm`` toward the camera and
    ``back_mm`` away from that point, and +-``half_height_mm`` along y.
    """
    a = np.radians(angle_deg)
    along = np.array([-side * np.sin(a), 0.0, np.cos(a)])   # in-plane, pointing away from camera
    ey = np.array([0.0, 1.0, 0.0])
    u = np.cross(along, ey)                                  # plane normal
    if u[2] > 0:
        u = -u                                               # paper convention c < 0
    p0 = np.array([side * offset_mm, y_mm, depth_mm])
    centre = p0 + along * (back_mm - front_mm) / 2.0
    half_along = (front_mm + back_mm) / 2.0
    e1, e2 = along, ey
    if np.cross(e1, e2) @ u < 0:                              # rectangle normal = u
        e1 = -e1
    rect = Rectangle(centre, e1, e2, half_along, half_height_mm)
    return Mirror(u=u, d=float(u @ p0), name=name, rect=rect)
