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
#: Rigid markers spread less than this (second singular value of the centred set, metres) are
#: treated as colinear: the rotation about their line is undetermined, the last pose is held.
MIN_RIGID_SPREAD_M = 0.005
#: Residual floor (px) of the optional 1 / residual^2 weights: ground-truth input has residual 0.
WEIGHT_FLOOR_PX = 0.1


def arun(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion ``Q ~ R P + t`` of (M, 3) point sets (Arun, Huang and Blostein
    1987), optional (M,) weights. R is always a proper rotation: when the SVD gives a reflection
    (det = -1: noisy or nearly planar points) the singular vector of the smallest singular value
    is flipped (Umeyama's correction)."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    pc, qc = w @ P, w @ Q
    H = ((P - pc) * w[:, None]).T @ (Q - qc)
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ S @ U.T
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
        held = ok.sum() < MIN_RIGID or _spread(X[ok]) < MIN_RIGID_SPREAD_M
        if not held:
            weights = None
            if self.weighted:
                weights = 1.0 / np.maximum(np.nan_to_num(m.residual_px[self.rigid][ok]),
                                           WEIGHT_FLOOR_PX) ** 2
            R, t = arun(self.rigid_head[ok], X[ok], weights)
            self.last = (R, t)
        if self.last is None:
            R, t = np.full((3, 3), np.nan), np.full(3, np.nan)
        else:
            R, t = self.last
        head_xyz = (m.xyz_m - t) @ R          # R^-1 (v - t) for each row
        if not held:
            new_rigid = np.isfinite(X).all(1) & ~np.isfinite(self.rigid_head).all(1)
            self.rigid_head[new_rigid] = head_xyz[self.rigid][new_rigid]
            new = np.isfinite(head_xyz).all(1) & ~np.isfinite(self.neutral).all(1)
            self.neutral[new] = head_xyz[new]
        pose = HeadPose(m.frame, m.stamp_ns, R, t, held=bool(held), n_rigid=int(ok.sum()))
        return pose, FacialMotion(m.frame, m.stamp_ns, head_xyz, self.neutral.copy())


def _spread(X: np.ndarray) -> float:
    """Second singular value of the centred points (0 for colinear ones), metres."""
    if len(X) < 2:
        return 0.0
    s = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return float(s[1]) if len(s) > 1 else 0.0
