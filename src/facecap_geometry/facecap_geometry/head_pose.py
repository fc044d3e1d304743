"""Head motion removal (paper section 4.2): the head pose from the rigid marker set by Arun's SVD
method each frame, and the facial motion in the head frame.

Head frame (``facecap_head``): origin at the centroid of the rigid markers in the neutral frame,
axes those of the camera in the neutral frame. The pose maps head to camera coordinates,
``x_cam = R x_head + t`` (eq. 16 with the neutral frame as time j); the facial motion of a
marker is ``R^-1 (v - t)`` compared with its neutral position (the paper's
``disp_i = R^-1 (v_i(j+1) - t) - v_ij``).
"""
from __future__ import annotations

import numpy as np

from facecap_common.stages import FacialMotion, HeadPose, Markers3D

#: Arun's method needs three non-colinear points (section 4.2).
MIN_RIGID = 3
#: Rigid markers spread less than this across their main axis (RMS, metres) are treated as
#: colinear: the rotation about their line is undetermined, the last pose is held. (Four ear
#: markers spread ~12 mm.)
MIN_RIGID_SPREAD_M = 0.002
#: Residual floor (px) of the optional 1 / residual^2 weights: ground-truth input has residual 0.
WEIGHT_FLOOR_PX = 0.1


def arun(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None, *,
         spread: bool = False):
    """Least-squares rigid motion ``Q ~ R P + t`` of (M, 3) point sets (Arun, Huang and Blostein
    1987), optional (M,) weights. R is always a proper rotation: when the SVD gives a reflection
    (det = -1: noisy or nearly planar points) the singular vector of the smallest singular value
    is flipped (Umeyama's correction). With ``spread``, also the square root of the second
    singular value of the (weighted, normalised) cross-covariance: the RMS extent of the point
    set across its main axis (0 for colinear points), metres."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    pc, qc = w @ P, w @ Q
    H = ((P - pc) * w[:, None]).T @ (Q - qc)
    U, sv, Vt = np.linalg.svd(H)
    V = Vt.T
    if _det3(V @ U.T) < 0:          # a reflection: flip the least significant direction
        V[:, 2] = -V[:, 2]
    R = V @ U.T
    if spread:
        return R, qc - R @ pc, float(np.sqrt(max(sv[1], 0.0)))
    return R, qc - R @ pc


class HeadMotion:
    """Per-frame head pose and facial motion; stateful (the neutral frame, the last pose).

    ``update(markers_3d)`` returns ``(HeadPose, FacialMotion)``, or ``None`` while the neutral
    frame has not been seen: the neutral frame is the first frame at or after ``neutral_frame``
    with at least :data:`MIN_RIGID` rigid markers. With fewer than three usable rigid markers
    the last pose is held (``HeadPose.held``); before any pose it is NaN. A rigid marker hidden
    in the neutral frame joins the rigid set when first seen with a pose; a face marker hidden in
    the neutral frame gets the head-frame position of its first sighting as its neutral position.
    """

    def __init__(self, rigid: np.ndarray, n_markers: int, neutral_frame: int = 0,
                 weighted: bool = False):
        self.rigid = np.asarray(rigid, int)
        self.n = n_markers
        self.neutral_frame = neutral_frame
        self.weighted = weighted
        self.rigid_head: np.ndarray | None = None      # (len(rigid), 3) head frame
        self.neutral: np.ndarray | None = None         # (N, 3) head frame
        self.origin: np.ndarray | None = None          # (3,) camera frame, neutral centroid
        self.last: tuple[np.ndarray, np.ndarray] | None = None
        self._complete = False                         # every neutral position known

    @property
    def referenced(self) -> bool:
        return self.rigid_head is not None

    def try_reference(self, m: Markers3D) -> bool:
        """Take ``m`` as the neutral frame if it qualifies; returns whether the head frame is
        set."""
        if self.referenced:
            return True
        if m.frame < self.neutral_frame:
            return False
        X = m.xyz_m[self.rigid]
        ok = np.isfinite(X).all(1)
        if ok.sum() < MIN_RIGID or _spread(X[ok]) < MIN_RIGID_SPREAD_M:
            return False
        self.origin = X[ok].mean(0)
        self.rigid_head = X - self.origin
        self.neutral = m.xyz_m - self.origin
        return True

    def update(self, m: Markers3D):
        if not self.try_reference(m):
            return None
        X = m.xyz_m[self.rigid]
        ok = np.isfinite(X).all(1) & np.isfinite(self.rigid_head).all(1)
        held = ok.sum() < MIN_RIGID
        if not held:
            weights = None
            if self.weighted:
                weights = 1.0 / np.maximum(np.nan_to_num(m.residual_px[self.rigid][ok]),
                                           WEIGHT_FLOOR_PX) ** 2
            R, t, spread = arun(self.rigid_head[ok], X[ok], weights, spread=True)
            held = spread < MIN_RIGID_SPREAD_M
            if not held:
                self.last = (R, t)
        if self.last is None:
            R, t = np.full((3, 3), np.nan), np.full(3, np.nan)
        else:
            R, t = self.last
        head_xyz = (m.xyz_m - t) @ R          # R^-1 (v - t) for each row
        if not held and not self._complete:  # markers hidden in the neutral frame join now
            new_rigid = np.isfinite(X).all(1) & ~np.isfinite(self.rigid_head).all(1)
            self.rigid_head[new_rigid] = head_xyz[self.rigid][new_rigid]
            new = np.isfinite(head_xyz).all(1) & ~np.isfinite(self.neutral).all(1)
            self.neutral[new] = head_xyz[new]
            self._complete = bool(np.isfinite(self.neutral).all())
        pose = HeadPose(m.frame, m.stamp_ns, R, t, held=bool(held), n_rigid=int(ok.sum()))
        neutral = self.neutral if self._complete else self.neutral.copy()   # frozen once complete
        return pose, FacialMotion(m.frame, m.stamp_ns, head_xyz, neutral)


def _det3(M: np.ndarray) -> float:
    """Determinant of a 3x3 matrix (cheaper than np.linalg.det for one small matrix)."""
    return float(M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
                 - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
                 + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


def _spread(X: np.ndarray) -> float:
    """RMS extent (metres) of points (M, 3) across their main axis (0 for colinear ones): the
    measure of :func:`arun`'s ``spread``."""
    if len(X) < 2:
        return 0.0
    s = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return float(s[1] / np.sqrt(len(X))) if len(s) > 1 else 0.0
