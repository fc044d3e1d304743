"""The assembled mirror rig: camera, two mirrors, the generic head, the world-fixed ruler.

Image layout (paper fig. 3): the ``mirror_left`` view (the mirror seen on the image left, which
shows the subject's right cheek) in the left part of the image, the front view in the middle,
``mirror_right`` on the right. Views are indexed as in :data:`facecap_common.wire.markers.VIEWS`:
0 front, 1 mirror_left, 2 mirror_right; ``rig.mirrors[k - 1]`` is the mirror of view k.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_common.session import VIEWS

from .config import RigConfig
from .head import HeadModel, generic_head
from .mirrors import make_mirror
from .raycast import Rectangle

RULER_NAMES = ("ruler_left", "ruler_centre", "ruler_right")
MIRROR_FRAME_MM = 4.0          # non-reflecting frame around each mirror's glass
RULER_BGR = (0.85, 0.85, 0.80)
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass
class Rig:
    """Camera (pinhole + optional plumb_bob), mirrors, head model and ruler.

    camera: the intrinsics; mirrors: (mirror_left, mirror_right); head: :class:`HeadModel`;
    head_origin (3,) the head frame origin in the camera frame at frame 0; ruler_points (3, 3)
    and ruler_normal (3,) the world-fixed ruler dots; ruler_plate the bar carrying them
    (a thin rod when the dots are beads, ``cfg.ruler_beads``).
    """

    cfg: RigConfig
    camera: CameraIntrinsics
    mirrors: tuple
    head: HeadModel
    head_origin: np.ndarray
    ruler_plate: Rectangle
    ruler_points: np.ndarray
    ruler_normal: np.ndarray

    # ---- markers: the head's 54 (60 with the headband) plus the ruler's 3 ---------------------
    @property
    def marker_names(self) -> tuple:
        return self.head.names + RULER_NAMES

    @property
    def marker_regions(self) -> tuple:
        return self.head.regions + ("ruler",) * len(RULER_NAMES)

    @property
    def marker_colours(self) -> np.ndarray:
        """(N, 3) uint8 BGR."""
        pal = self.cfg.marker_palette_bgr
        ruler = [pal[i % len(pal)] for i in range(len(RULER_NAMES))]
        return np.vstack([self.head.colours, np.array(ruler, np.uint8)])

    @property
    def beads(self) -> np.ndarray:
        """(N,) bool: markers that are spheres (the ruler's, with ``cfg.ruler_beads``), whose
        disc faces every (virtual) camera; the others are flat discs on their surface."""
        out = np.zeros(self.n_markers, bool)
        out[self.head.n:] = self.cfg.ruler_beads
        return out

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)

    # ---- projection --------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return self.camera.K

    @property
    def D(self) -> np.ndarray:
        return self.camera.D

    def project(self, X: np.ndarray) -> np.ndarray:
        """Raw (distorted) pixel positions (M, 2) of camera-frame points (M, 3) in mm."""
        X = np.asarray(X, float).reshape(-1, 3)
        if not len(X):
            return np.zeros((0, 2))
        uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), self.K, self.D)
        return uv.reshape(-1, 2)

    def project_view(self, X: np.ndarray, view: int) -> np.ndarray:
        """Pixel positions (M, 2) of points (M, 3) in view ``view`` (a mirror view projects the
        reflection H (X - Theta) + Theta, paper eq. 12)."""
        return self.project(X if view == 0 else self.mirrors[view - 1].reflect(X))

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (M, 3) through raw pixel positions (M, 2) (undistorted first)."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        if np.any(self.D):
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.D,
                                     criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        else:
            xy = (uv - self.K[:2, 2]) / np.diag(self.K)[:2]
        d = np.hstack([xy, np.ones((len(xy), 1))])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @cached_property
    def ray_grid(self) -> np.ndarray:
        """Unit rays (H, W, 3) float32 through every pixel centre, computed once."""
        h, w = self.camera.height, self.camera.width
        v, u = np.mgrid[0:h, 0:w].astype(float)
        return self.pixel_rays(np.stack([u.ravel(), v.ravel()], 1)).reshape(h, w, 3) \
            .astype(np.float32)

    # ---- view regions --------------------------------------------------------------------------
    def mirror_glass(self, k: int) -> Rectangle:
        """The reflecting part of mirror k (0 left, 1 right): its rectangle inside the frame."""
        r = self.mirrors[k].rect
        return Rectangle(r.centre, r.e1, r.e2, r.half1 - MIRROR_FRAME_MM,
                         r.half2 - MIRROR_FRAME_MM)

    def view_polygons(self, samples_per_edge: int = 6) -> dict:
        """Image regions {view name: (M, 2) polygon} of the front view and the mirrors (clipped
        to the image), as a user would outline them in the session file."""
        w, h = self.camera.width, self.camera.height
        image = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float32)
        polys, inner = {}, []
        s = np.linspace(0, 1, samples_per_edge, endpoint=False)
        for k, name in enumerate(VIEWS[1:]):
            c = self.mirror_glass(k).corners
            edge = np.vstack([c[i] + s[:, None] * (c[(i + 1) % 4] - c[i]) for i in range(4)])
            uv = self.project(edge).astype(np.float32)
            hull = cv2.convexHull(uv)
            _, clipped = cv2.intersectConvexConvex(hull, image)
            polys[name] = np.round(clipped.reshape(-1, 2).astype(float), 1)
            # the mirror's edge nearest the image centre bounds the front view
            inner.append(uv[:, 0].max() if k == 0 else uv[:, 0].min())
        x0, x1 = float(np.ceil(inner[0])), float(np.floor(inner[1]))
        polys["front"] = np.array([[x0, 0], [x1, 0], [x1, h - 1], [x0, h - 1]], float)
        return {v: polys[v] for v in VIEWS}


def build_rig(cfg: RigConfig = RigConfig(), distortion: bool = False) -> Rig:
    """The rig of ``cfg``: mirrors designed beside the cheeks of a head whose ear markers are
    centred at ``head_origin_mm`` at frame 0."""
    D = np.array(cfg.distortion, float) if distortion else np.zeros(5)
    camera = CameraIntrinsics.from_focal(cfg.width, cfg.height, cfg.focal_px, cfg.focal_px,
                                         cfg.cx, cfg.cy, D=D, name="facecap_sim")
    origin = np.array(cfg.head_origin_mm, float)
    mirrors = tuple(
        make_mirror(name, side, cfg.mirror_angle_deg, cfg.mirror_offset_mm,
                    origin[2] + cfg.mirror_depth_mm,
                    origin[1], cfg.mirror_front_mm, cfg.mirror_back_mm,
                    cfg.mirror_half_height_mm)
        for name, side in ((VIEWS[1], -1), (VIEWS[2], +1)))
    tilt, yaw = np.radians(cfg.ruler_tilt_deg), np.radians(cfg.ruler_yaw_deg)
    # faces the camera, tilted up; turned by the yaw about the vertical axis
    normal = np.array([-np.sin(yaw) * np.cos(tilt), np.sin(tilt), -np.cos(yaw) * np.cos(tilt)])
    ex = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])         # along the bar
    ey = np.cross(normal, ex)                                 # so that ex x ey = normal
    centre = np.array(cfg.ruler_centre_mm, float)
    # printed dots lie 0.3 mm proud of the plate; a bead's centre is on the rod's axis
    plate_centre = centre if cfg.ruler_beads else centre - 0.3 * normal
    plate = Rectangle(plate_centre, ex, ey, *cfg.ruler_plate_half_mm, RULER_BGR)
    points = centre[None] + np.array([-1.0, 0.0, 1.0])[:, None] * cfg.ruler_spacing_mm * ex
    head = generic_head(cfg.marker_palette_bgr, headband=cfg.headband)
    head_origin = origin
    if cfg.headband:     # the head frame origin is the centroid of all rigid dots: the ear
        #                  markers' centroid stays at head_origin_mm
        head_origin = origin - head.neutral[np.array(head.groups) == "ear"].mean(axis=0)
    return Rig(cfg, camera, mirrors, head, head_origin, plate, points, normal)
