"""A small software rasteriser for pictures of the face mesh (docs, tests): flat Lambert shading,
painter's algorithm with OpenCV polygon filling, supersampled.

The camera looks at the head frame's origin from the front (from -z; the head frame has the
camera's axes at the neutral frame, so x is right and y is down in the picture), optionally turned
about the vertical axis by ``yaw_deg``. Back faces (the inside of the head seen through the open
mouth) are drawn dark, which is what an open mouth looks like.
"""
from __future__ import annotations

import cv2
import numpy as np

LIGHT_DIR = np.array([-0.35, -0.45, -0.82])     # toward the light: up-left, in front
AMBIENT = 0.28
INSIDE_RGB = np.array([0.22, 0.06, 0.07])       # the inside of the mouth (back faces)
BACKGROUND_RGB = (0.93, 0.93, 0.95)
SUPERSAMPLE = 3
_SHIFT = 4                                      # fixed-point bits of cv2.fillConvexPoly


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def render_mesh(vertices_m: np.ndarray, triangles: np.ndarray, colours: np.ndarray,
                size: tuple[int, int] = (480, 560), distance_m: float = 0.75,
                focal_px: float | None = None, yaw_deg: float = 0.0,
                centre_m=(0.0, 0.0, -0.03)) -> np.ndarray:
    """Render a mesh: vertices (V, 3) head frame (m), triangles (T, 3), colours (V, 3) RGB in
    [0, 1]; returns a (H, W, 3) uint8 BGR image of ``size`` (W, H)."""
    W, H = size
    ss = SUPERSAMPLE
    f = (focal_px if focal_px is not None else 2.6 * W) * ss
    R = _rot_y(yaw_deg)
    P = (np.asarray(vertices_m, float) - centre_m) @ R.T
    P[:, 2] += distance_m                      # camera at z = -distance looking along +z
    uv = np.stack([f * P[:, 0] / P[:, 2] + W * ss / 2, f * P[:, 1] / P[:, 2] + H * ss / 2], 1)
    tri = np.asarray(triangles)
    a, b, c = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    centre = (a + b + c) / 3
    facing = np.einsum("ij,ij->i", n, centre) < 0        # toward the camera
    light = LIGHT_DIR / np.linalg.norm(LIGHT_DIR)
    lambert = np.clip(np.abs(n @ light) * np.where(facing, np.sign(n @ light), 1.0), 0, 1)
    albedo = np.asarray(colours, float)[tri].mean(axis=1)
    shade = albedo * (AMBIENT + (1 - AMBIENT) * lambert[:, None])
    shade[~facing] = INSIDE_RGB * (0.6 + 0.4 * lambert[~facing, None])
    order = np.argsort(-centre[:, 2])                   # far to near
    img = np.empty((H * ss, W * ss, 3), np.uint8)
    img[:] = np.array(BACKGROUND_RGB[::-1]) * 255
    pts = np.rint(uv[tri] * (1 << _SHIFT)).astype(np.int32)
    bgr = np.rint(shade[:, ::-1] * 255).astype(int)
    for k in order:
        cv2.fillConvexPoly(img, pts[k], bgr[k].tolist(), lineType=cv2.LINE_8, shift=_SHIFT)
    return cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)


def render_model(model, vertices_m: np.ndarray | None = None, **kw) -> np.ndarray:
    """Render a :class:`~.face_model.FaceModel` (optionally with deformed vertices (V, 3))."""
    V = model.vertices if vertices_m is None else vertices_m
    return render_mesh(V, model.triangles, model.colours, **kw)
