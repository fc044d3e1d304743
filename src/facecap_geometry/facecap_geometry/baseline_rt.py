"""The general-purpose R, t route the paper compares against (section 4.3, fig. 6).

The mirror view is a flipped image from a virtual camera (fig. 4). Flipping its x coordinate
makes it an ordinary (proper) camera, and the classic two-view pipeline applies: the essential
matrix from front/flipped-mirror correspondences (``cv2.findEssentialMat``, 5 degrees of
freedom), the relative pose R, t (``cv2.recoverPose``, t up to scale), the points by
``cv2.triangulatePoints``, and the scale from the same ruler(s) as the mirror method
(:func:`.planes.solve_scales`). Markers seen in both mirrors get the mean of the two estimates.
Everything in normalised undistorted image coordinates (camera matrix I).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .planes import MIN_PLANE_POINTS, PlaneEstimationError, Ruler3D, fuse, solve_scales

#: RANSAC inlier threshold in normalised coordinates: ~1.5 px at an 800 px focal length.
RANSAC_THRESHOLD = 2e-3
RANSAC_CONFIDENCE = 0.999
#: The essential matrix needs five points.
MIN_RT_POINTS = max(5, MIN_PLANE_POINTS)
FLIP = np.diag([-1.0, 1.0, 1.0])       # the mirror image's left-right flip


@dataclass(frozen=True)
class VirtualCamera:
    """Pose of one flipped virtual camera: x_flipped ~ R X + t (metres after scaling)."""

    R: np.ndarray
    t: np.ndarray


def estimate_pose(xy_front: np.ndarray, xy_mirror: np.ndarray, method: int = cv2.RANSAC
                  ) -> VirtualCamera:
    """R and unit t of the flipped virtual camera from (M, 2) correspondences; ``method`` is
    findEssentialMat's robust estimator (RANSAC: OpenCV's default; cv2.USAC_MAGSAC is much
    stronger with many correspondences, see docs/geometry.md)."""
    p1 = np.ascontiguousarray(xy_front, np.float64)
    p2 = np.ascontiguousarray(xy_mirror * [-1.0, 1.0], np.float64)
    E, inliers = cv2.findEssentialMat(p1, p2, np.eye(3), method=method,
                                      prob=RANSAC_CONFIDENCE, threshold=RANSAC_THRESHOLD)
    if E is None or E.shape != (3, 3):
        E = E[:3] if E is not None and E.shape[0] > 3 else None
    if E is None:
        raise PlaneEstimationError("R,t route: no essential matrix from the correspondences")
    _, R, t, _ = cv2.recoverPose(E, p1, p2, np.eye(3), mask=inliers)
    return VirtualCamera(R, t.ravel())


def triangulate_pair(cam: VirtualCamera, xy_front: np.ndarray, xy_mirror: np.ndarray
                     ) -> np.ndarray:
    """(M, 3) points from (M, 2) front and mirror correspondences (``cv2.triangulatePoints``)."""
    if not len(xy_front):
        return np.zeros((0, 3))
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([cam.R, cam.t[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, np.ascontiguousarray(xy_front.T, np.float64),
                               np.ascontiguousarray((xy_mirror * [-1.0, 1.0]).T, np.float64))
    return (Xh[:3] / Xh[3]).T


def _pair(cam: VirtualCamera, xy: np.ndarray, view: int) -> np.ndarray:
    """(F, N, 3) points seen in the front view and ``view`` of xy (F, V, N, 2)."""
    F, _, N, _ = xy.shape
    out = np.full((F, N, 3), np.nan)
    seen = np.isfinite(xy[:, 0]).all(-1) & np.isfinite(xy[:, view]).all(-1)
    out[seen] = triangulate_pair(cam, xy[:, 0][seen], xy[:, view][seen])
    return out


@dataclass(frozen=True)
class RtRig:
    """The R, t route's calibration: a scaled :class:`VirtualCamera` per mirror view (None where
    the session has no such view)."""

    cameras: tuple

    @classmethod
    def estimate(cls, xy: np.ndarray, rulers: list[Ruler3D], view_names=None,
                 method: int = cv2.RANSAC) -> "RtRig":
        """From the calibration frames xy (F, V, N, 2) normalised."""
        V = xy.shape[1]
        unit, cams = {}, [None] * (V - 1)
        for v in range(1, V):
            seen = np.isfinite(xy[:, 0]).all(-1) & np.isfinite(xy[:, v]).all(-1)
            if seen.sum() < MIN_RT_POINTS:
                continue
            cams[v - 1] = estimate_pose(xy[:, 0][seen], xy[:, v][seen], method)
            unit[v] = _pair(cams[v - 1], xy, v)
        if not unit:
            raise PlaneEstimationError("R,t route: too few front/mirror correspondences")
        scales = solve_scales(unit, rulers, view_names)
        cams = [None if c is None else VirtualCamera(c.R, c.t * scales[k + 1])
                for k, c in enumerate(cams)]
        return cls(tuple(cams))

    def reconstruct(self, xy: np.ndarray) -> np.ndarray:
        """(N, 3) points of one frame xy (V, N, 2) normalised, fused over the mirrors."""
        est = [_pair(c, xy[None], k)[0] for k, c in enumerate(self.cameras, start=1)
               if c is not None]
        return fuse(np.stack(est))
