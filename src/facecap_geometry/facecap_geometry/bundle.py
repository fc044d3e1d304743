"""Bundle adjustment of both mirror planes (optionally the intrinsics) and the points over all
views and a window of frames (beyond the paper: it refines the linear estimate of
:mod:`.planes`).

Unknowns: per mirror a plane (two tangent-plane angles of its normal u around the starting
normal, and the offset d), optionally fx, fy, cx, cy, and a point per (frame, marker) seen in at
least two views. Residuals: the reprojection error in raw pixels of every observation (plumb_bob
distortion applied, so the residual is what the tracker measured), and, because reprojection
alone cannot fix the scale of the whole scene, every ruler's length per frame in units of
``ruler_sigma_m`` (one pixel per that many metres). Solved with ``scipy.optimize.least_squares``
(trust region reflective, robust loss, finite differences on the sparse Jacobian pattern given by
``jac_sparsity``, ``x_scale='jac'``). Split as aniposelib's: initialise / residuals / sparsity.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from facecap_common.camera import CameraIntrinsics

from .mirror import MirrorPlane
from .planes import Ruler3D
from .projection import distort_normalised

#: Default robust loss and its scale: a measurement off by more than ~1 px counts less.
LOSS = "soft_l1"
LOSS_SCALE_PX = 1.0
#: A ruler residual of this many metres weighs as much as one pixel of reprojection error.
RULER_SIGMA_M = 1e-4
#: Iteration cap: the linear estimate starts within a few pixels, convergence takes ~10.
MAX_NFEV = 100
PLANE_PARAMS = 3        # two angles of u around the start normal, and d
INTRINSIC_PARAMS = 4    # fx, fy, cx, cy


@dataclass(frozen=True)
class BundleResult:
    """Refined ``planes`` (per mirror view, None where absent), ``camera`` (refined intrinsics
    or the input), ``points`` (F, N, 3) metres, per-view RMS reprojection residual (px) before
    and after, and the solver's status message."""

    planes: tuple
    camera: CameraIntrinsics
    points: np.ndarray
    rms_before_px: np.ndarray
    rms_after_px: np.ndarray
    message: str
    nfev: int


def _tangent_basis(u: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal vectors perpendicular to u."""
    helper = np.array([0.0, 1.0, 0.0]) if abs(u[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1)])


class _Problem:
    """Index bookkeeping of one bundle adjustment: which parameter each residual touches."""

    def __init__(self, uv, camera, planes, X0, rulers, refine_intrinsics, ruler_sigma_m):
        self.uv = np.asarray(uv, float)                   # (F, V, N, 2) raw pixels
        F, V, N, _ = self.uv.shape
        self.camera = camera
        self.planes0 = planes
        self.mirrors = [k for k, p in enumerate(planes) if p is not None]   # index into planes
        self.bases = {k: _tangent_basis(planes[k].u) for k in self.mirrors}
        self.refine_intrinsics = refine_intrinsics
        self.ruler_sigma_m = ruler_sigma_m
        has_point = np.isfinite(X0).all(-1)               # (F, N)
        self.point_index = np.full((F, N), -1)
        self.point_index[has_point] = np.arange(has_point.sum())
        self.X0 = X0[has_point]
        view_ok = np.array([True] + [p is not None for p in planes])
        obs = np.isfinite(self.uv).all(-1) & has_point[:, None, :] & view_ok[None, :, None]
        f, v, n = np.nonzero(obs)
        self.obs_view, self.obs_point = v, self.point_index[f, n]
        self.obs_uv = self.uv[f, v, n]
        r_rows = []
        for r in rulers:
            both = has_point[:, r.i] & has_point[:, r.j]
            for fr in np.nonzero(both)[0]:
                r_rows.append((self.point_index[fr, r.i], self.point_index[fr, r.j],
                               r.length_m))
        self.rulers = np.array(r_rows, float).reshape(-1, 3)
        self.n_plane = PLANE_PARAMS * len(self.mirrors)
        self.n_intr = INTRINSIC_PARAMS if refine_intrinsics else 0
        self.n_points = len(self.X0)

    # -- initialise ----------------------------------------------------------------------------
    def x0(self) -> np.ndarray:
        planes = np.concatenate([[0.0, 0.0, self.planes0[k].d] for k in self.mirrors]) \
            if self.mirrors else np.zeros(0)
        K = self.camera.K
        intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])[:self.n_intr]
        return np.concatenate([planes, intr, self.X0.ravel()])

    def unpack(self, x):
        planes = list(self.planes0)
        for j, k in enumerate(self.mirrors):
            a1, a2, d = x[PLANE_PARAMS * j: PLANE_PARAMS * (j + 1)]
            u = self.planes0[k].u + a1 * self.bases[k][0] + a2 * self.bases[k][1]
            planes[k] = MirrorPlane(u, d * np.linalg.norm(u))
        K = self.camera.K.copy()
        if self.n_intr:
            fx, fy, cx, cy = x[self.n_plane:self.n_plane + self.n_intr]
            K[0, 0], K[1, 1], K[0, 2], K[1, 2] = fx, fy, cx, cy
        X = x[self.n_plane + self.n_intr:].reshape(-1, 3)
        return planes, K, X

    # -- residuals -----------------------------------------------------------------------------
    def residuals(self, x) -> np.ndarray:
        planes, K, X = self.unpack(x)
        V = 1 + len(planes)
        A = np.tile(np.eye(3), (V, 1, 1))
        b = np.zeros((V, 3))
        for k, p in enumerate(planes, start=1):
            if p is not None:
                A[k], b[k] = p.householder, 2.0 * p.d * p.u
        Xp = X[self.obs_point]
        Xv = np.einsum("oij,oj->oi", A[self.obs_view], Xp) + b[self.obs_view]
        xy = distort_normalised(Xv[:, :2] / Xv[:, 2:3], self.camera.D)
        px = np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2],
                       K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)
        r = (px - self.obs_uv).ravel()
        if len(self.rulers):
            i, j = self.rulers[:, 0].astype(int), self.rulers[:, 1].astype(int)
            ell = np.linalg.norm(X[i] - X[j], axis=1)
            r = np.concatenate([r, (ell - self.rulers[:, 2]) / self.ruler_sigma_m])
        return r

    def reprojection_rms(self, x) -> np.ndarray:
        """(V,) RMS reprojection error per view (px)."""
        r = self.residuals(x)[:2 * len(self.obs_view)].reshape(-1, 2)
        e2 = (r * r).sum(1)
        V = 1 + len(self.planes0)
        out = np.full(V, np.nan)
        for v in range(V):
            sel = self.obs_view == v
            if sel.any():
                out[v] = np.sqrt(e2[sel].mean())
        return out

    # -- sparsity ------------------------------------------------------------------------------
    def sparsity(self):
        n_obs, n_rul = len(self.obs_view), len(self.rulers)
        n_par = self.n_plane + self.n_intr + 3 * self.n_points
        S = lil_matrix((2 * n_obs + n_rul, n_par), dtype=np.uint8)
        rows = np.arange(n_obs)
        for c in range(2):
            rr = 2 * rows + c
            for k3 in range(3):
                S[rr, self.n_plane + self.n_intr + 3 * self.obs_point + k3] = 1
            for j, k in enumerate(self.mirrors):
                sel = self.obs_view == k + 1
                for p in range(PLANE_PARAMS):
                    S[rr[sel], PLANE_PARAMS * j + p] = 1
            for p in range(self.n_intr):
                S[rr, self.n_plane + p] = 1
        if n_rul:
            rr = 2 * n_obs + np.arange(n_rul)
            for col in (0, 1):
                pt = self.rulers[:, col].astype(int)
                for k3 in range(3):
                    S[rr, self.n_plane + self.n_intr + 3 * pt + k3] = 1
        return S


def bundle_adjust(uv: np.ndarray, camera: CameraIntrinsics, planes, X0: np.ndarray,
                  rulers: list[Ruler3D], *, refine_intrinsics: bool = False,
                  loss: str = LOSS, loss_scale_px: float = LOSS_SCALE_PX,
                  ruler_sigma_m: float = RULER_SIGMA_M, max_nfev: int = MAX_NFEV
                  ) -> BundleResult:
    """Refine ``planes`` (a tuple per mirror view, None where absent) and the points X0
    (F, N, 3) metres (NaN: no point) from raw pixel observations uv (F, V, N, 2) (NaN: unseen)."""
    prob = _Problem(uv, camera, tuple(planes), np.asarray(X0, float), rulers,
                    refine_intrinsics, ruler_sigma_m)
    x0 = prob.x0()
    before = prob.reprojection_rms(x0)
    sol = least_squares(prob.residuals, x0, jac_sparsity=prob.sparsity(), method="trf",
                        loss=loss, f_scale=loss_scale_px, x_scale="jac", max_nfev=max_nfev)
    refined, K, X = prob.unpack(sol.x)
    F, _, N, _ = prob.uv.shape
    points = np.full((F, N, 3), np.nan)
    has = prob.point_index >= 0
    points[has] = X[prob.point_index[has]]
    cam = replace(camera, K=K) if refine_intrinsics else camera
    return BundleResult(tuple(refined), cam, points, before, prob.reprojection_rms(sol.x),
                        str(sol.message), int(sol.nfev))
