"""Camera and capture artefacts, each switchable (:class:`~.config.ArtefactConfig`).

- interlace: even rows exposed at the frame time, odd rows half a frame period later (done by the
  capture loop rendering two fields; see :func:`interlace`).
- occlusion: a finger passes in front of the lips for a few frames. It is a 3D object of the
  scene (:func:`finger`), so it hides markers consistently in all three views and the ground
  truth marks them not visible.
- glare: a moving saturated specular highlight on the face (:func:`add_glare`); it may cover a
  marker, which ground truth records in ``glare`` but still counts as visible.
- noise: Gaussian sensor noise in digital numbers (:func:`add_noise`).
- jpeg: JPEG compression round trip (:func:`jpeg_roundtrip`).
All are deterministic for the seed and frame index.
"""
from __future__ import annotations

import cv2
import numpy as np

from .config import ArtefactConfig
from .raycast import Ellipsoid

FINGER_BGR = (0.45, 0.55, 0.78)
FINGER_SEMI_MM = (8.0, 45.0, 8.0)
FINGER_FRONT_MM = 22.0      # finger axis in front of the lips (head frame -z)
FINGER_SWEEP_MM = 16.0      # the finger moves across the mouth by +- this


def occlusion_active(cfg: ArtefactConfig, frame: int, fps: float) -> bool:
    start = int(round(cfg.occlusion_start_s * fps))
    return cfg.occlusion and start <= frame < start + cfg.occlusion_frames


def finger(cfg: ArtefactConfig, frame: float, fps: float, mouth_centre: np.ndarray,
           R: np.ndarray, t: np.ndarray) -> tuple:
    """The occluder ellipsoids at (possibly fractional) frame index ``frame``: a vertical finger
    in front of the mouth (head frame ``mouth_centre`` (3,)), sweeping across it; empty outside
    the occlusion window."""
    if not occlusion_active(cfg, int(np.floor(frame)), fps):
        return ()
    start = int(round(cfg.occlusion_start_s * fps))
    s = (frame - start) / max(cfg.occlusion_frames - 1, 1)          # 0 .. 1 over the window
    centre = mouth_centre + np.array([FINGER_SWEEP_MM * (2 * s - 1), 28.0, -FINGER_FRONT_MM])
    return (Ellipsoid(centre, np.eye(3), np.array(FINGER_SEMI_MM), FINGER_BGR).moved(R, t),)


def interlace(even_field: np.ndarray, odd_field: np.ndarray) -> np.ndarray:
    """Weave two fields (H, W, 3): even rows from the first, odd rows from the second."""
    out = even_field.copy()
    out[1::2] = odd_field[1::2]
    return out


def glare_centre(cfg: ArtefactConfig, frame: int, fps: float, seed: int,
                 face_px: np.ndarray, face_radius_px: float) -> np.ndarray:
    """Pixel centre (2,) of the highlight: a slow Lissajous path over the front-view face around
    ``face_px`` (2,)."""
    rng = np.random.default_rng([seed, 0x676c61])               # glare stream ("gla")
    fx, fy = rng.uniform(0.15, 0.35, 2)
    px, py = rng.uniform(0, 2 * np.pi, 2)
    t = frame / fps
    return face_px + 0.7 * face_radius_px * np.array(
        [np.sin(2 * np.pi * fx * t + px), 0.8 * np.sin(2 * np.pi * fy * t + py)])


def add_glare(image: np.ndarray, centre: np.ndarray, radius_px: float) -> np.ndarray:
    """Saturate a soft disc (float image in [0, 1], (H, W, 3)) around ``centre``: a specular
    highlight whose core (within ``radius_px``) is white."""
    h, w = image.shape[:2]
    r = int(np.ceil(radius_px * 2.5))
    x0, x1 = max(int(centre[0]) - r, 0), min(int(centre[0]) + r + 1, w)
    y0, y1 = max(int(centre[1]) - r, 0), min(int(centre[1]) + r + 1, h)
    if x0 >= x1 or y0 >= y1:
        return image
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - centre[0], yy - centre[1]) / radius_px
    g = np.where(d <= 1, 1.0, np.exp(-3.0 * (d - 1) ** 2)).astype(image.dtype)[..., None]
    out = image.copy()
    out[y0:y1, x0:x1] = out[y0:y1, x0:x1] * (1 - g) + g
    return out


def add_noise(image_u8: np.ndarray, sigma_dn: float, seed: int, frame: int) -> np.ndarray:
    """Gaussian sensor noise (sigma in DN) on an 8-bit image, deterministic per seed and frame."""
    rng = np.random.default_rng([seed, 0x6e6f69, frame])        # noise stream ("noi")
    noisy = image_u8.astype(np.float32) + rng.normal(0, sigma_dn, image_u8.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def jpeg_roundtrip(image_u8: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode as JPEG at ``quality``."""
    ok, buf = cv2.imencode(".jpg", image_u8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)
