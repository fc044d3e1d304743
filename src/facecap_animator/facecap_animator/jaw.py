"""The jaw rule (paper section 5.2, pseudo code) for the jaw's hypothetical control points.

    if the jaw tip is higher than at the neutral face:
        the teeth are clamped together: the jaw's vertices, except near the jaw tip, stay at
        their neutral position (the hypothetical points do not move; the jaw-tip feature point
        still moves the skin around it);
    else if it is lower:
        the jaw, now a rigid object, rotates and stretches about the hypothetical axis near the
        ears: the hypothetical points follow that rotation and stretch.

The axis runs through the two jaw-hinge landmarks of the model (near the ears). The rotation is
the angle, about that axis, from the neutral to the current jaw tip; the stretch the ratio of their
distances from the axis. "Higher" is -y (the head frame's y points down).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["JawRule", "JawPose"]


@dataclass(frozen=True)
class JawPose:
    """angle_rad about the hinge axis (> 0 opening), stretch (1 at rest), clamped: tip above
    neutral (teeth together)."""

    angle_rad: float
    stretch: float
    clamped: bool


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class JawRule:
    """Hypothetical jaw points (K, 3) (model frame, m) driven by the jaw tip.

    hinge_left, hinge_right (3,) the axis near the ears; tip_neutral (3,) the jaw tip (a jaw
    feature point's attachment point) at the neutral face.
    """

    def __init__(self, points_m: np.ndarray, hinge_left: np.ndarray, hinge_right: np.ndarray,
                 tip_neutral: np.ndarray):
        self.points_m = np.asarray(points_m, float).reshape(-1, 3)
        self.pivot = (np.asarray(hinge_left, float) + np.asarray(hinge_right, float)) / 2
        axis = np.asarray(hinge_left, float) - np.asarray(hinge_right, float)
        self.axis = axis / np.linalg.norm(axis)           # +x: opening turns the chin down
        self.tip_neutral = np.asarray(tip_neutral, float)
        self._r0 = self._perp(self.tip_neutral)

    def _perp(self, p: np.ndarray) -> np.ndarray:
        q = p - self.pivot
        return q - (q @ self.axis) * self.axis

    def pose(self, tip_displacement: np.ndarray) -> JawPose:
        """The jaw's pose for the jaw tip's displacement (3,) (model frame, m)."""
        d = np.asarray(tip_displacement, float)
        if not np.isfinite(d).all() or d[1] <= 0:           # higher than neutral (or unknown)
            return JawPose(0.0, 1.0, bool(np.isfinite(d).all() and d[1] < 0))
        r1 = self._perp(self.tip_neutral + d)
        angle = float(np.arctan2(np.cross(self._r0, r1) @ self.axis, self._r0 @ r1))
        stretch = float(np.linalg.norm(r1) / np.linalg.norm(self._r0))
        return JawPose(angle, stretch, False)

    def displacements(self, tip_displacement: np.ndarray) -> tuple[np.ndarray, JawPose]:
        """(K, 3) displacements of the hypothetical points and the pose."""
        pose = self.pose(tip_displacement)
        if pose.angle_rad == 0.0 and pose.stretch == 1.0:
            return np.zeros_like(self.points_m), pose
        Rm = _rotation(self.axis, pose.angle_rad)
        q = self.points_m - self.pivot
        along = (q @ self.axis)[:, None] * self.axis
        moved = self.pivot + along + pose.stretch * (q - along) @ Rm.T
        return moved - self.points_m, pose
