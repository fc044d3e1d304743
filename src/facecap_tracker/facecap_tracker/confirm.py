"""Confirmation of re-acquired tracks (step 7 of :mod:`.tracker`; docs/tracking.md).

Track management's M-of-N rule, plus the layout: a track measured again after it was
predicted or lost is *tentative* until it was measured ``frames`` frames in a row and, with
``layout_px`` > 0, its offsets to its layout neighbours (the ``neighbours`` nearest markers of
its view in the first frame) moved by at most ``layout_px`` (the median over the neighbours
confirmed then and now) since they were last confirmed together. A re-acquisition of the wrong
dot seldom holds three frames, and when it does it sits off the layout of the markers around
it. Pure numpy; the tracker reports tentative tracks as PREDICTED.
"""
from __future__ import annotations

import numpy as np

#: A tentative track's layout is judged against at least this many neighbours (fewer: it is
#: confirmed by its run of measurements alone).
LAYOUT_MIN_NEIGHBOURS = 2


class TrackConfirmation:
    """The confirmation state of every track (marker x view); :meth:`update` once per frame."""

    def __init__(self, frames: int, layout_px: float, neighbours: int, groups=None):
        self.frames = int(frames)
        self.layout_px = float(layout_px)
        self.neighbours = int(neighbours)
        #: (N,) each marker's motion group: layout neighbours are of the same group (None: one)
        self.groups = None if groups is None else np.asarray(groups)
        self._nb = None             # (T, K) flat indices of each track's layout neighbours
        self._offset = None         # (T, K, 2) offsets to them when last confirmed together
        self._run = None            # (T,) consecutive measured frames
        self.confirmed = None       # (T,) confirmed in the last update

    @property
    def started(self) -> bool:
        """The layout neighbours are fixed and the M-of-N rule applies (``frames`` > 1): the
        state :func:`.confirm_kernel.report` takes on from here."""
        return self.frames > 1 and self._nb is not None

    def update(self, uv: np.ndarray, measured: np.ndarray, trusted: np.ndarray) -> np.ndarray:
        """(V, N) True where a track is confirmed this frame: measured (``measured`` (V, N)
        bool) and confirmed last frame, ``trusted`` (V, N) (snapped or placed by a user), or
        newly confirmed by the rule of the module docstring; ``uv`` (V, N, 2) pixels. The first
        call fixes the layout neighbours from ``uv``. ``frames`` 0 or 1: every measurement is
        confirmed (no layout check either)."""
        if self.frames <= 1:
            return measured.copy()
        shape = measured.shape
        measured, trusted = measured.reshape(-1), trusted.reshape(-1)
        flat = uv.reshape(-1, 2)
        if self._nb is None:
            nb = layout_neighbours(uv, self.neighbours, self.groups)       # (V, N, K)
            self._nb = (nb + np.arange(shape[0])[:, None, None] * shape[1]).reshape(
                -1, nb.shape[2])
            self._offset = np.full(self._nb.shape + (2,), np.nan)
            groups = np.zeros(shape[1], np.int64) if self.groups is None else self.groups
            g = np.tile(groups, shape[0])
            self._same = g[self._nb] == g[:, None]              # (T, K) of the track's group
            self._run = np.zeros(len(measured), np.int64)
            self.confirmed = np.zeros(len(measured), bool)
        nb, was = self._nb, self.confirmed
        offset = flat[:, None, :] - flat[nb]                                # (T, K, 2)
        self._run = np.where(measured, self._run + 1, 0)
        new = measured & ~was & ~trusted & (self._run >= self.frames)
        if self.layout_px > 0 and new.any():
            k = np.flatnonzero(new)
            together = was[nb[k]] & measured[nb[k]] & self._same[k]         # (k, K)
            step = offset[k] - self._offset[k]
            moved = np.where(together, np.sqrt((step * step).sum(axis=-1)), np.nan)
            judged = np.isfinite(moved).sum(axis=-1) >= LAYOUT_MIN_NEIGHBOURS
            new[k[judged]] = row_median(moved[judged]) <= self.layout_px
        confirmed = self.confirmed = measured & (was | trusted | new)
        np.copyto(self._offset, offset, where=(confirmed[:, None] & confirmed[nb])[..., None])
        return confirmed.reshape(shape)


def row_median(values: np.ndarray) -> np.ndarray:
    """(R,) median of the finite values of each row of ``values`` (R, K), each row holding at
    least one (``np.nanmedian``'s result; it takes ~0.5 ms on small arrays, this ~10 us)."""
    s = np.sort(values, axis=-1)                                           # NaN last
    count = np.isfinite(values).sum(axis=-1)
    rows = np.arange(len(s))
    return 0.5 * (s[rows, (count - 1) // 2] + s[rows, count // 2])


def layout_neighbours(uv: np.ndarray, k: int, groups=None) -> np.ndarray:
    """(V, N, k) indices of each marker's ``k`` nearest markers of its view in ``uv`` (V, N, 2),
    of its own group in ``groups`` (N,) if given (NaN points and other groups are nobody's
    neighbour; a marker with fewer gets them anyway: offsets to NaN points are NaN and never
    count, and :meth:`TrackConfirmation.update` leaves other groups out)."""
    d = np.linalg.norm(uv[:, :, None] - uv[:, None], axis=-1)             # (V, N, N)
    d = np.where(np.isfinite(d), d, np.inf)
    if groups is not None:
        d[:, groups[:, None] != groups[None]] = np.inf
    n = uv.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return np.argsort(d, axis=-1, kind="stable")[:, :, :min(k, n - 1)]
