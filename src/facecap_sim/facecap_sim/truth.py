"""Per-frame ground truth: 2D positions per view and visibility, from the same tracing rule as the
renderer (:func:`~.scene.trace`).

For view 0 (front) the 2D position of a marker is the (distorted) projection of its 3D position;
for a mirror view it is the projection of its reflection H (X - Theta) + Theta (paper eq. 12).
A marker is visible in a view when its disc faces the (virtual) camera by more than
``min_facing_cos``, the whole disc (centre and a rim slightly outside it) is reached by rays of
that view (inside that mirror's glass for a mirror view) and not hidden by the head, the ruler
or an occluder, and its box lies inside the image.
"""
from __future__ import annotations

import numpy as np

from .render import BOX_HALF_PX
from .scene import Scene, trace

RIM_SAMPLES = 8
RIM_MARGIN_MM = 0.5       # the rim tested for occlusion lies this far outside the disc


def _disc_samples(centres: np.ndarray, normals: np.ndarray, radius: float) -> np.ndarray:
    """Centre plus RIM_SAMPLES rim points of each disc: (N, 1 + RIM_SAMPLES, 3)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    a = np.cross(normals, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(normals, a)
    ang = np.linspace(0, 2 * np.pi, RIM_SAMPLES, endpoint=False)
    rim = (np.cos(ang)[None, :, None] * a[:, None] + np.sin(ang)[None, :, None] * b[:, None])
    return np.concatenate([centres[:, None], centres[:, None] + radius * rim], axis=1)


def views_truth(scene: Scene, rig) -> tuple[np.ndarray, np.ndarray]:
    """2D positions (3, N, 2) (raw pixels) and visibility (3, N) bool of every marker per view."""
    n = len(scene.markers)
    w, h = rig.camera.width, rig.camera.height
    uv = np.zeros((3, n, 2))
    visible = np.zeros((3, n), bool)
    r = rig.cfg.marker_radius_mm + RIM_MARGIN_MM
    for view in range(3):
        centres, normals = scene.marker_discs(view, rig.mirrors)
        uv[view] = rig.project(centres)
        dist = np.linalg.norm(centres, axis=1)
        facing = -np.einsum("ij,ij->i", normals, centres) / dist > rig.cfg.min_facing_cos
        pts = _disc_samples(centres, normals, r).reshape(-1, 3)
        plen = np.linalg.norm(pts, axis=1)
        tr = trace(pts / plen[:, None], scene, rig)
        seen = ((tr.view == view) & (plen < tr.occ_depth)).reshape(n, -1).all(axis=1)
        m = BOX_HALF_PX
        inside = (uv[view, :, 0] >= m) & (uv[view, :, 0] <= w - 1 - m) \
            & (uv[view, :, 1] >= m) & (uv[view, :, 1] <= h - 1 - m)
        visible[view] = facing & seen & inside
    return uv, visible
