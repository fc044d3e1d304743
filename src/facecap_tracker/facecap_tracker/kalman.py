"""Batched constant-velocity Kalman filter of the marker tracks (paper section 3.2).

Every marker of every view is one track with the paper's 4-state model

    s = [x, vx, y, vy]          A = [[1, T, 0, 0],       C = [[1, 0, 0, 0],
                                     [0, 1, 0, 0],            [0, 0, 1, 0]]
                                     [0, 0, 1, T],
                                     [0, 0, 0, 1]]

in pixels and frames (T = 1 frame; T = 1/2 when the two interlaced fields are tracked as
separate images). The process noise is the change of velocity over the interval: the closed
form of filterpy's ``Q_continuous_white_noise`` with spectral density ``velocity_sigma_px**2``
(tests/test_kalman.py checks it against filterpy; the node does not import filterpy, whose import
pulls in scipy.stats and costs ~1.5 s of a restarted tracker's start-up): the
velocity changes by ``velocity_sigma_px`` (1 sigma) over one frame whatever T is, so frame and
field rates share one setting. The measurement noise is per track and per frame, the paper's
adaptive sigma_p^2 = sigma_base^2 + alpha * Cost (:mod:`.templates`).

All tracks are filtered together. Because A, C, Q and R = sigma^2 I act on x and y separately,
a covariance that starts block-diagonal stays so; the filter therefore keeps, per track and axis,
the 2x2 block of (position, velocity) and runs the Kalman equations in closed form on arrays of
shape (n, 2): a few dozen elementwise numpy operations per frame for any number of tracks.
:attr:`BatchedKalman.x` and :attr:`BatchedKalman.P` give the paper's 4-vector and 4x4
covariance, equal to ``filterpy.kalman.KalmanFilter`` run per track (tests/test_kalman.py).
"""
from __future__ import annotations

import numpy as np

STATE_ORDER = ("x", "vx", "y", "vy")   #: the paper's s = [spx, svx, spy, svy]


def transition(dt: float = 1.0) -> np.ndarray:
    """The paper's A (4, 4) for an interval of ``dt`` frames."""
    A = np.eye(4)
    A[0, 1] = A[2, 3] = dt
    return A


def observation() -> np.ndarray:
    """The paper's C (2, 4): the position is measured, the velocity is not."""
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 2] = 1.0
    return C


def process_noise(velocity_sigma_px: float, dt: float = 1.0) -> np.ndarray:
    """Q (4, 4): white-noise acceleration whose velocity change over one frame has standard
    deviation ``velocity_sigma_px`` (px/frame); states ordered as :data:`STATE_ORDER`."""
    q = velocity_sigma_px ** 2
    block = q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0],
                          [dt ** 2 / 2.0, dt]])
    Q = np.zeros((4, 4))
    Q[:2, :2] = Q[2:, 2:] = block
    return Q


class BatchedKalman:
    """``n`` independent constant-velocity filters, one per track (marker x view).

    Internally ``s`` (n, 2, 2) is [axis, (position, velocity)] and ``cov`` (n, 2, 3) the
    per-axis covariance blocks as (p_pos, p_cross, p_vel).
    """

    def __init__(self, n: int, velocity_sigma_px: float, dt: float = 1.0):
        self.n = int(n)
        self.velocity_sigma_px = float(velocity_sigma_px)
        self.s = np.zeros((self.n, 2, 2))
        self.cov = np.zeros((self.n, 2, 3))
        self.set_interval(dt)

    def set_interval(self, dt: float) -> None:
        """Use an interval of ``dt`` frames for the following :meth:`predict` calls."""
        self.dt = float(dt)
        q = process_noise(self.velocity_sigma_px, self.dt)
        self._q = np.array([q[0, 0], q[0, 1], q[1, 1]])

    # ---- the paper's view of the state ---------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """(n, 4) states [x, vx, y, vy]."""
        return self.s.reshape(self.n, 4).copy()

    @property
    def P(self) -> np.ndarray:
        """(n, 4, 4) covariances (block-diagonal in (x, vx) and (y, vy))."""
        P = np.zeros((self.n, 4, 4))
        for a in range(2):
            i = 2 * a
            P[:, i, i] = self.cov[:, a, 0]
            P[:, i, i + 1] = P[:, i + 1, i] = self.cov[:, a, 1]
            P[:, i + 1, i + 1] = self.cov[:, a, 2]
        return P

    @property
    def position(self) -> np.ndarray:
        """(n, 2) positions (x, y) in pixels."""
        return self.s[:, :, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """(n, 2) velocities in pixels per frame."""
        return self.s[:, :, 1].copy()

    @property
    def position_sigma(self) -> np.ndarray:
        """(n, 2) standard deviation of the position along x and y (pixels)."""
        return np.sqrt(self.cov[:, :, 0])

    # ---- the filter ----------------------------------------------------------------------
    def initialise(self, index, position: np.ndarray, position_sigma_px: float,
                   velocity_sigma_px: float, velocity: np.ndarray | None = None) -> None:
        """(Re)start tracks ``index`` at ``position`` (k, 2) with velocity ``velocity`` (k, 2)
        (paper step 1: zero) and diagonal covariance from the two sigmas."""
        index = np.atleast_1d(np.asarray(index))
        self.s[index, :, 0] = position
        self.s[index, :, 1] = 0.0 if velocity is None else velocity
        self.cov[index, :, 0] = position_sigma_px ** 2
        self.cov[index, :, 1] = 0.0
        self.cov[index, :, 2] = velocity_sigma_px ** 2

    def predict(self) -> None:
        """s(t+1|t) = A s(t), P = A P A' + Q for every track (paper step 2)."""
        dt = self.dt
        self.s[:, :, 0] += dt * self.s[:, :, 1]
        p0, p1, p2 = self.cov[:, :, 0], self.cov[:, :, 1], self.cov[:, :, 2]
        q = self._q
        new0 = p0 + 2.0 * dt * p1 + dt * dt * p2 + q[0]
        new1 = p1 + dt * p2 + q[1]
        self.cov[:, :, 0] = new0
        self.cov[:, :, 1] = new1
        self.cov[:, :, 2] = p2 + q[2]

    def update(self, z: np.ndarray, variance: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Measurement update with positions ``z`` (n, 2) of variance ``variance`` (n,) px^2
        (sigma_p^2 of the paper, the same along x and y); tracks where ``mask`` (n,) is False
        (no measurement this frame) keep their prediction. The covariance is updated in
        Joseph form, as filterpy does."""
        idx = slice(None) if mask is None else np.flatnonzero(mask)
        s, cov = self.s[idx], self.cov[idx]
        r = np.asarray(variance, float)[idx][:, None]
        p0, p1, p2 = cov[:, :, 0], cov[:, :, 1], cov[:, :, 2]
        S = p0 + r
        k0, k1 = p0 / S, p1 / S                           # Kalman gain (position, velocity)
        y = np.asarray(z, float)[idx] - s[:, :, 0]        # innovation
        s = s + np.stack([k0 * y, k1 * y], axis=2)
        # Joseph form (I - KC) P (I - KC)' + K R K' with I - KC = [[1 - k0, 0], [-k1, 1]]
        a = 1.0 - k0
        n0 = a * a * p0 + k0 * k0 * r
        n1 = a * (p1 - k1 * p0) + k0 * k1 * r
        n2 = p2 - 2.0 * k1 * p1 + k1 * k1 * p0 + k1 * k1 * r
        self.s[idx] = s
        self.cov[idx] = np.stack([n0, n1, n2], axis=2)

    def innovation_sigma(self, variance: np.ndarray | float = 0.0) -> np.ndarray:
        """(n, 2) standard deviation of the predicted measurement, sqrt(C P C' + R), per axis."""
        return np.sqrt(self.cov[:, :, 0] + np.asarray(variance, float).reshape(-1, 1))
