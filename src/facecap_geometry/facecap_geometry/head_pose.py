"""Head motion removal (paper section 4.2): the head pose from the rigid marker set by Arun's SVD
method each frame, and the facial motion in the head frame.

Head frame (``facecap_head``): origin at the centroid of the rigid markers in the neutral frame,
axes those of the camera in the neutral frame. The pose maps head to camera coordinates,
``x_cam = R x_head + t`` (eq. 16 with the neutral frame as time j); the facial motion of a
marker is ``R^-1 (v - t)`` compared with its neutral position (the paper's
``disp_i = R^-1 (v_i(j+1) - t) - v_ij``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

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
#: A rigid marker further than this (metres) from the fitted reference is not averaged into the
#: refined reference shape (a mistracked dot; the 3D noise of a good one is ~0.5 mm).
REFINE_MAX_RESIDUAL_M = 0.002
#: Gauss-Newton steps of :func:`refine_pose` from Arun's fit (which is a fraction of a pixel
#: off: two steps converge, the third changes < 1e-4 deg), before and after leaving out images.
POSE_ITERATIONS = 3
#: Gauss-Newton steps of :func:`pose_from_images` from the predicted pose. One: from a start
#: 2 deg and 5 mm off, three images, it lands within 0.04 deg of the converged pose (two steps
#: 1e-3), and the prediction is usually nearer; one and two steps gave the same poses to 0.01
#: deg RMS on the bench's takes (docs/geometry.md). Each step costs ~40 us.
IMAGE_POSE_ITERATIONS = 1
#: :func:`pose_from_images` needs this many images of :data:`MIN_RIGID` markers: three give
#: the 6 equations of the pose's 6 unknowns (the sample's ears, one per view, for most of the
#: take); from a fourth on, an image off the pose shows in the residuals and is left out.
MIN_POSE_IMAGES = 3
#: The prior of :func:`pose_from_images` on the head's motion: one standard deviation of its
#: turn (deg) and of its translation (mm) per frame away from the predicted pose (constant
#: velocity, :meth:`HeadMotion._predicted`), weighed against image residuals of 1 px. 4 deg
#: is 120 deg/s at 30 frames/s, a fast head turn; 2 deg and 2 mm, 8 deg and 10 mm gave the
#: same within 0.1 deg RMS (docs/geometry.md).
HEAD_TURN_DEG = 4.0
HEAD_MOVE_MM = 5.0
#: A pose taken over from another run (:meth:`HeadMotion.resume`) is some frames old: the
#: first pose from the images widens the prior by the square root of the frames since (the
#: head's motion a random walk; at most this factor, and this factor when the gap is not
#: known) and takes :data:`POSE_ITERATIONS` steps. (A restart 1 s into the sample, the head 6
#: deg and 14 mm away: with the usual prior and one step it took 6 frames to come within 0.5
#: deg; but a wider prior lets the noise of three or four images in: docs/geometry.md.)
STALE_PRIOR_SCALE = 5.0


@dataclass(frozen=True)
class RigidViews:
    """The rigid markers' images in one frame, for :func:`refine_pose` and
    :func:`pose_from_images`: ``xy`` (V, R, 2)
    normalised undistorted coordinates of each rigid marker in each view (NaN: not measured),
    the views' transforms ``A`` (V, 3, 3), ``b`` (V, 3) (``x_view = A x + b``: the camera and
    the mirrors' virtual cameras, :func:`.projection.view_transforms`), ``limit`` (normalised
    units): an image further than this from the fitted pose is left out, and ``pixel``: one
    pixel in normalised units (1 / focal length)."""

    xy: np.ndarray
    A: np.ndarray
    b: np.ndarray
    limit: float
    pixel: float


def refine_pose(R: np.ndarray, t: np.ndarray, P: np.ndarray, views: RigidViews,
                use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beyond the paper: the pose ``x_cam = R P + t`` that best reprojects the rigid reference
    shape P (R, 3) onto the images of its markers ``use`` (R,) bool in every view, from Arun's
    ``R, t`` (Gauss-Newton on the reprojection error, rotation updated as exp(w) R). Arun fits
    the triangulated points, whose depth is ~2x noisier than their lateral position, and only
    markers seen in two views; the images weigh every direction as measured and add the rigid
    markers seen in one view (docs/geometry.md, "Head pose"). Images off by more than
    ``views.limit`` are left out (the worst first) and the pose refitted; with fewer than
    :data:`MIN_RIGID` markers imaged, Arun's pose is returned."""
    fit = _fit_images(R, t, P, views, use, POSE_ITERATIONS, min_images=1)
    return (R, t) if fit is None else fit[:2]


def pose_from_images(R: np.ndarray, t: np.ndarray, P: np.ndarray, views: RigidViews,
                     use: np.ndarray, stale: float = 0.0):
    """Beyond the paper: the pose from the rigid markers' images alone, for a frame in which
    fewer than three of them were reconstructed (each seen in one view: the ears one per
    mirror, the front view edge-on), where section 4.2 has no pose. Gauss-Newton on the
    reprojection error of the reference shape P (R, 3), markers ``use``, from the predicted
    pose ``R, t``, as :func:`refine_pose`, with a prior on the distance from it
    (:data:`HEAD_TURN_DEG`, :data:`HEAD_MOVE_MM`): what a few images leave undetermined (three
    or four images fix the pose only to several degrees per pixel of noise) stays near the
    prediction instead of following the noise. Returns ``(R, t, markers imaged)``, or None
    when fewer than :data:`MIN_POSE_IMAGES` images of :data:`MIN_RIGID` markers remain after
    leaving out those off by more than ``views.limit``. ``stale`` > 0: ``R, t`` is a pose taken
    over, that many frames old (:data:`STALE_PRIOR_SCALE`; inf: unknown)."""
    w = views.pixel * np.concatenate([np.full(3, 1.0 / np.radians(HEAD_TURN_DEG)),
                                      np.full(3, 1000.0 / HEAD_MOVE_MM)])
    iterations = IMAGE_POSE_ITERATIONS
    if stale > 0:
        w = w / min(math.sqrt(max(stale, 1.0)), STALE_PRIOR_SCALE)
        iterations = POSE_ITERATIONS
    return _fit_images(R, t, P, views, use, iterations, MIN_POSE_IMAGES, prior=(R, t, w))


def _fit_images(R, t, P, views: RigidViews, use, iterations: int, min_images: int,
                prior=None):
    """The pose fitted to the images of the markers ``use`` in every view (``prior``: see
    :func:`_gauss_newton`), the image furthest off left out and the pose refitted while one is
    off by more than ``views.limit`` (one wrong dot pulls the fit, and with it the good images,
    off: they are not left out with it): ``(R, t, markers imaged)``, or None when fewer than
    ``min_images`` images of :data:`MIN_RIGID` markers remain."""
    seen = np.isfinite(views.xy).all(-1) & use[None, :]                  # (V, R)
    while seen.any(0).sum() >= MIN_RIGID and seen.sum() >= min_images:
        v, k = np.nonzero(seen)
        R1, t1, r = _gauss_newton(R, t, P[k], views.xy[v, k], views.A[v], views.b[v],
                                  iterations, prior)
        off = np.hypot(r[:, 0], r[:, 1])
        worst = int(np.argmax(off))
        if off[worst] <= views.limit:
            return R1, t1, int(seen.any(0).sum())
        seen[v[worst], k[worst]] = False
    return None                          # too few images left: not a pose


def _gauss_newton(R, t, P, obs, A, b, iterations: int, prior=None):
    """``iterations`` Gauss-Newton steps on O images ``obs`` (O, 2) of points P (O, 3) through
    view transforms A (O, 3, 3), b (O, 3), the rotation updated in the head frame as
    R exp(w); returns R, t and the residuals (O, 2) of the result. ``prior`` = (R0, t0,
    w (6,)): six more residuals w * (log(R0^T R), t - t0), in the images' units (a pose change
    of 1 / w costs as much as an image off by one unit)."""
    Px = _cross_matrices(P)
    for step in range(iterations + 1):
        uv, J = pose_jacobian(R, t, P, A, b, Px, jacobian=step < iterations)
        r = uv - obs
        if step == iterations:
            return R, t, r
        Jf = J.reshape(-1, 6)
        if prior is None:
            dx = np.linalg.lstsq(Jf, -r.reshape(-1), rcond=None)[0]
        else:       # the normal equations: the prior makes them well conditioned (and cheap)
            R0, t0, w = prior
            rp = w * np.concatenate([_log_so3(R0.T @ R), t - t0])
            dx = -np.linalg.solve(Jf.T @ Jf + np.diag(w * w), Jf.T @ r.reshape(-1) + w * rp)
        R = R @ _exp_so3(dx[:3])
        t = t + dx[3:]


def pose_jacobian(R, t, P, A, b, Px=None, jacobian: bool = True):
    """The images ``uv`` (O, 2) of points P (O, 3) posed by ``x = R P + t`` through view
    transforms A (O, 3, 3), b (O, 3), and their Jacobian (O, 2, 6) by the pose's turn w in the
    head frame (``R exp(w)``) and its translation (None without ``jacobian``); ``Px``: the
    points' cross-product matrices, if already made (:func:`_gauss_newton` reuses them)."""
    Xv = np.einsum("oij,oj->oi", A, P @ R.T + t) + b
    z = Xv[:, 2:3]
    uv = Xv[:, :2] / z
    if not jacobian:
        return uv, None
    Px = _cross_matrices(P) if Px is None else Px
    # d(x/z, y/z)/dXv, times A: the image's derivative by the camera-frame point (O, 2, 3)
    dp = (A[:, :2, :] - uv[:, :, None] * A[:, 2:3, :]) / z[:, :, None]
    J = np.empty((len(P), 2, 6))
    J[:, :, 3:] = dp
    # R exp(w) P = R P + R (w x P) = R P - R [P]x w: the point's derivative by w is -R [P]x
    J[:, :, :3] = -((dp @ R) @ Px)
    return uv, J


def _cross_matrices(P: np.ndarray) -> np.ndarray:
    """(O, 3, 3) [p]x of each point of P (O, 3): [p]x w = p x w."""
    Px = np.zeros((len(P), 3, 3))
    Px[:, 0, 1], Px[:, 0, 2], Px[:, 1, 2] = -P[:, 2], P[:, 1], -P[:, 0]
    Px[:, 1, 0], Px[:, 2, 0], Px[:, 2, 1] = P[:, 2], -P[:, 1], P[:, 0]
    return Px


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of the rotation matrix R (the inverse of :func:`_exp_so3`, angles below
    180 deg)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    theta = math.acos(min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0))))
    scale = 0.5 if theta < 1e-8 else 0.5 * theta / math.sin(theta)
    return np.array([scale * (r21 - r12), scale * (r02 - r20), scale * (r10 - r01)])


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues; plain floats: it runs a few times
    per frame on one vector)."""
    x, y, z = w.tolist()
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        a, c = 1.0, 0.0
    else:
        a, c = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta ** 2
    # I + a K + c K^2, K the cross-product matrix of w (K^2 = w w^T - theta^2 I)
    return np.array([[1.0 + c * (x * x - theta * theta), c * x * y - a * z, c * x * z + a * y],
                     [c * x * y + a * z, 1.0 + c * (y * y - theta * theta), c * y * z - a * x],
                     [c * x * z - a * y, c * y * z + a * x, 1.0 + c * (z * z - theta * theta)]])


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


@dataclass(frozen=True)
class HeadFrame:
    """The head frame of a take as another run takes it over (section 4.2's neutral frame, kept:
    :mod:`.head_frame_file`): ``origin`` (3,) the head frame's origin in the camera frame,
    ``neutral`` (N, 3) each marker's neutral position in the head frame (NaN: not seen yet),
    ``rigid_head`` (len(rigid), 3) the rigid set's reference shape, ``anchor`` the neutral
    frame's own rigid positions (the refined reference is anchored on them), ``counts``
    (len(rigid),) the frames averaged into the reference, ``neutral_frame`` the frame that set
    it, ``last`` = (frame, stamp_ns, R, t) the last pose (None: none yet) and
    ``frame_period_ns`` the interval between frames (to tell how old ``last`` is)."""

    neutral_frame: int
    origin: np.ndarray
    neutral: np.ndarray
    rigid_head: np.ndarray
    anchor: np.ndarray
    counts: np.ndarray
    last: tuple | None = None
    frame_period_ns: int = 0          #: stamp interval between frames (0: not known)


class HeadMotion:
    """Per-frame head pose and facial motion; stateful (the neutral frame, the last pose).

    ``update(markers_3d)`` returns ``(HeadPose, FacialMotion)``, or ``None`` while the neutral
    frame has not been seen: the neutral frame is the first frame at or after ``neutral_frame``
    with at least :data:`MIN_RIGID` rigid markers. With fewer than three usable rigid markers
    the last pose is held (``HeadPose.held``); before any pose it is NaN. With ``images_pose``
    and the frame's images given, a frame with fewer than three rigid markers reconstructed but
    enough of them imaged is posed from the images (:func:`pose_from_images`, beyond the paper:
    ``HeadPose.from_images``) instead of held. A rigid marker hidden
    in the neutral frame joins the rigid set when first seen with a pose; a face marker hidden in
    the neutral frame gets the head-frame position of its first sighting as its neutral position.

    ``refine``: the rigid set's head-frame shape (``rigid_head``, the reference Arun fits each
    frame to) is the mean of every posed frame's ``R^-1 (v - t)`` instead of the one noisy
    neutral frame (a generalised-Procrustes average, see :meth:`_refine`); the head frame stays
    the neutral frame's. The neutral frame's own noise still sets the head frame (a constant
    error of every pose, docs/geometry.md); what the refinement removes is the noise of the
    shape, which changes the pose whenever the set of visible rigid markers changes (and of
    the markers that join after the neutral frame, whose first sighting was their reference).

    ``outlier_m`` (metres, 0 = off): a rigid marker further than this from the fitted reference
    is left out and the pose refitted, the worst first, while more than three remain
    (:meth:`_reject`; ``HeadPose.n_rigid`` counts the markers used); when the last three still
    disagree with the reference by more, the pose is held. With the tracker's points
    (a dot now and then on the wrong blob) 2 mm with ``refine`` took the headband rig's pose from
    0.52 to 0.35 deg RMS (docs/geometry.md); on Gaussian noise it changes nothing.

    ``reproject``: with the frame's images given to :meth:`update`, Arun's pose is refined on
    them (:func:`refine_pose`); ``images_pose``: a frame Arun cannot pose is posed from them
    (:func:`pose_from_images`, above). The reconstructor gives the images when either is on.

    :meth:`head_frame` and :meth:`resume` hand the head frame over: to a later take of the same
    rig and subject (its facial motion then has the same neutral face) or to a node restarted
    mid-take, which would otherwise wait for a frame with three rigid markers in 3D (with the
    paper's ears, often only the first frames of a take have one).
    """

    def __init__(self, rigid: np.ndarray, n_markers: int, neutral_frame: int = 0,
                 weighted: bool = False, refine: bool = False, outlier_m: float = 0.0,
                 images_pose: bool = False, reproject: bool = True):
        self.rigid = np.asarray(rigid, int)
        self.images_pose = images_pose
        self.reproject = reproject
        self._previous = self._before = None     # (frame, R, t) of the last two posed frames
        self.n = n_markers
        self.neutral_frame = neutral_frame
        self.weighted = weighted
        self.refine = refine
        self.outlier_m = outlier_m
        self.rigid_head: np.ndarray | None = None      # (len(rigid), 3) head frame
        self.neutral: np.ndarray | None = None         # (N, 3) head frame
        self.origin: np.ndarray | None = None          # (3,) camera frame, neutral centroid
        self.last: tuple[np.ndarray, np.ndarray] | None = None
        self._last_at: tuple[int, int] | None = None   # (frame, stamp_ns) of the last pose
        self._neutral_at = -1                          # the frame that set the head frame
        self._stale = False                            # last: taken over from another run
        self._period_ns = 0                            # stamp interval of the last two updates
        self._stamp_ns: int | None = None
        self._complete = False                         # every neutral position known
        self._anchor: np.ndarray | None = None         # (len(rigid), 3) the neutral frame's
        self._sum: np.ndarray | None = None            # (len(rigid), 3) sum of R^-1 (v - t)
        self._count: np.ndarray | None = None          # (len(rigid),) frames in the sum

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
        self._neutral_at = m.frame
        self.rigid_head = X - self.origin
        self.neutral = m.xyz_m - self.origin
        self._anchor = self.rigid_head.copy()
        self._sum = np.zeros_like(self.rigid_head)
        self._count = np.zeros(len(self.rigid))
        return True

    def update(self, m: Markers3D, views: RigidViews | None = None):
        """The pose and facial motion of ``m``; with ``views`` (the rigid markers' images in
        this frame) Arun's pose is refined on them (:func:`refine_pose`, with ``reproject``)
        and, with ``images_pose``, a frame Arun cannot pose is posed from them
        (:func:`pose_from_images`)."""
        if self._stamp_ns is not None and m.stamp_ns > self._stamp_ns:
            self._period_ns = m.stamp_ns - self._stamp_ns
        self._stamp_ns = m.stamp_ns
        if not self.try_reference(m):
            return None
        X = m.xyz_m[self.rigid]
        ok = np.isfinite(X).all(1) & np.isfinite(self.rigid_head).all(1)
        held = ok.sum() < MIN_RIGID
        n_rigid, from_images = int(ok.sum()), False
        if held and self.images_pose and views is not None:
            fit = pose_from_images(*self._predicted(), self.rigid_head, views,
                                   np.isfinite(self.rigid_head).all(1), self._staleness(m))
            if fit is not None:
                R, t, n_rigid = fit
                self.last = (R, t)
                held, from_images = False, True
        elif not held:
            weights = None
            if self.weighted:
                weights = 1.0 / np.maximum(np.nan_to_num(m.residual_px[self.rigid][ok]),
                                           WEIGHT_FLOOR_PX) ** 2
            R, t, spread = arun(self.rigid_head[ok], X[ok], weights, spread=True)
            consistent = True
            if self.outlier_m > 0:
                R, t, spread, ok, consistent = self._reject(X, ok, R, t, spread, weights)
                n_rigid = int(ok.sum())
            held = spread < MIN_RIGID_SPREAD_M or not consistent
            if not held:
                if views is not None and self.reproject:   # the 3D outliers' images too
                    known = np.isfinite(self.rigid_head).all(1)
                    R, t = refine_pose(R, t, self.rigid_head, views,
                                       known & ~(np.isfinite(X).all(1) & ~ok))
                self.last = (R, t)
                if self.refine:
                    self._refine(X, R, t)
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
        self._before = self._previous
        self._previous = None if held else (m.frame, R, t)
        if not held:
            self._last_at, self._stale = (m.frame, m.stamp_ns), False
        pose = HeadPose(m.frame, m.stamp_ns, R, t, held=bool(held), n_rigid=n_rigid,
                        from_images=from_images)
        neutral = self.neutral if self._complete else self.neutral.copy()   # frozen once complete
        return pose, FacialMotion(m.frame, m.stamp_ns, head_xyz, neutral)

    def head_frame(self) -> HeadFrame | None:
        """The head frame and the last pose, for :meth:`resume` (None before the neutral
        frame)."""
        if not self.referenced:
            return None
        last = None if self.last is None or self._last_at is None else \
            (*self._last_at, self.last[0].copy(), self.last[1].copy())
        return HeadFrame(self._neutral_at, self.origin.copy(), self.neutral.copy(),
                         self.rigid_head.copy(), self._anchor.copy(), self._count.copy(), last,
                         self._period_ns)

    def resume(self, frame: HeadFrame, last_pose: bool = True) -> None:
        """Take over ``frame`` (from :meth:`head_frame` of another run, or a file): the head
        frame, neutral positions and reference shape are its, not this take's first frame's;
        the pose starts from its last one (``last_pose``: the same take, a node restarted in
        it; else, or with none, from the neutral pose: another take) and from the first frame
        Arun or the images can pose."""
        n_rigid = len(self.rigid)
        if np.shape(frame.neutral) != (self.n, 3) or np.shape(frame.rigid_head) != (n_rigid, 3):
            raise ValueError(f"head frame of {len(frame.neutral)} markers, {len(frame.rigid_head)} "
                             f"rigid; this session has {self.n}, {n_rigid}")
        self._neutral_at = int(frame.neutral_frame)
        self.origin = np.array(frame.origin, float)
        self.neutral = np.array(frame.neutral, float)
        self.rigid_head = np.array(frame.rigid_head, float)
        self._anchor = np.array(frame.anchor, float)
        self._count = np.array(frame.counts, float)
        # the running mean as far as it went: the reference times its frames
        self._sum = np.nan_to_num(self.rigid_head) * self._count[:, None]
        self._complete = bool(np.isfinite(self.neutral).all())
        self._previous = self._before = None
        self.last = self._last_at = None
        self._stale, self._period_ns, self._stamp_ns = True, int(frame.frame_period_ns), None
        if frame.last is not None and last_pose:
            f, stamp, R, t = frame.last
            self.last, self._last_at = (np.array(R, float), np.array(t, float)), (f, stamp)

    def _staleness(self, m: Markers3D) -> float:
        """0, or for a pose taken over (:meth:`resume`) not yet followed by one of this run's,
        the frames since it: from the stamps and the taken-over frame period (inf: unknown)."""
        if not self._stale:
            return 0.0
        if self._last_at is None or self._period_ns <= 0 or m.stamp_ns <= self._last_at[1]:
            return math.inf
        return (m.stamp_ns - self._last_at[1]) / self._period_ns

    def _predicted(self):
        """The pose this frame is expected at, the start and the prior of
        :func:`pose_from_images`: the last pose moved on by the motion between the last two
        frames when both were posed one after the other (constant velocity: a head turning
        steadily is not lagged behind, docs/geometry.md), else the last pose, and before any
        pose the neutral one (a head frame taken over by :meth:`resume`)."""
        if self.last is None:
            return np.eye(3), self.origin.copy()
        if self._previous is None or self._before is None \
                or self._previous[0] - self._before[0] != 1:
            return self.last
        _, R1, t1 = self._previous
        _, R0, t0 = self._before
        # the increment through log and exp, a rotation again: R1 R0^T R1 itself doubles its
        # factors' rounding off SO(3) every frame (det 1 + 1e-5 after ~20 frames, then the
        # poses ran off by tens of degrees)
        return R1 @ _exp_so3(_log_so3(R0.T @ R1)), 2.0 * t1 - t0

    def _reject(self, X, ok, R, t, spread, weights):
        """Drop the rigid marker furthest from the fitted reference while it is more than
        ``outlier_m`` off and more than :data:`MIN_RIGID` remain, refitting each time (a
        mistracked dot turns the whole pose); returns the last fit, the markers it used and
        whether they agree with the reference to ``outlier_m`` (three points still have a shape
        to check: a fit that cannot be made consistent is not a pose, it is held)."""
        ok = ok.copy()
        w = None if weights is None else np.asarray(weights, float)
        used = np.flatnonzero(ok)
        while True:
            r = np.linalg.norm(self.rigid_head[used] @ R.T + t - X[used], axis=1)
            worst = int(np.argmax(r))
            if r[worst] <= self.outlier_m or len(used) <= MIN_RIGID:
                break
            keep = np.arange(len(used)) != worst
            used = used[keep]
            if w is not None:
                w = w[keep]
            R, t, spread = arun(self.rigid_head[used], X[used], w, spread=True)
        ok[:] = False
        ok[used] = True
        return R, t, spread, ok, bool(r[worst] <= self.outlier_m)

    def _refine(self, X: np.ndarray, R: np.ndarray, t: np.ndarray) -> None:
        """Add this frame's rigid markers X (len(rigid), 3), camera frame, brought into the head
        frame by its pose, to the running mean shape, and make the reference that mean
        re-anchored on the neutral frame.

        The mean alone is defined only up to a rigid motion (each frame's pose was fitted to the
        previous reference), and re-using it unanchored lets that motion random-walk: the head
        frame would drift. Re-anchoring fits the mean to the neutral frame's own rigid markers
        (Arun, the markers seen in both) and takes the fitted mean: the head frame stays, by
        definition, the neutral frame's (origin at the neutral rigid centroid, camera axes), to
        within that frame's noise, and cannot drift because the anchor never changes."""
        Y = (X - t) @ R                              # R^-1 (v - t), (len(rigid), 3)
        seen = np.isfinite(Y).all(1)
        known = np.isfinite(self.rigid_head).all(1)
        seen[seen & known] = np.linalg.norm(Y[seen & known] - self.rigid_head[seen & known],
                                            axis=1) <= REFINE_MAX_RESIDUAL_M
        self._sum[seen] += Y[seen]
        self._count[seen] += 1
        known = self._count > 0
        both = known & np.isfinite(self._anchor).all(1)
        if both.sum() < MIN_RIGID:
            return
        mean = self._sum[known] / self._count[known][:, None]
        Ra, ta = arun(mean[both[known]], self._anchor[both])
        self.rigid_head[known] = mean @ Ra.T + ta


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
