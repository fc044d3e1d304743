"""Steps 7 and 8's report of a frame (:meth:`.tracker.MarkerTracker._confirm`), compiled: one
loop over the tracks.

The NumPy forms are the reference: :meth:`.confirm.TrackConfirmation.update` (the M-of-N run
and the layout's median offset change) and the doubt and run bookkeeping around it in
``_confirm``. Some forty small NumPy passes over 165 tracks cost ~0.25 ms a frame; this does
the same arithmetic (the same float64 offsets, distances and medians, the same order) in a few
microseconds, so the two are bit-identical (tests/test_confirm.py runs both over rig frames).
"""
from __future__ import annotations

import numpy as np

from facecap_common.stages import MarkerStatus

from .confirm import LAYOUT_MIN_NEIGHBOURS
from .search_kernel import _jit, numba


#: the statuses as the kernel reads them
MEASURED, PREDICTED, LOST = (int(MarkerStatus.MEASURED), int(MarkerStatus.PREDICTED),
                             int(MarkerStatus.LOST))


@_jit
def report(uv, status, cost, sigma, trusted, blamed, strict, normals, first_frame, frames,
           layout_px, nb, same, offset, run, confirmed, runs, doubted, twins, unverified,
           tentative, out_status, out_cost, out_sigma):
    """One frame of ``_confirm`` after the blame, for the (V, N) tracks flattened to (T,):
    ``uv`` (T, 2) px, ``status``, ``cost``, ``sigma`` (T,) the step's report; ``trusted`` (T,)
    snapped or placed this frame; ``blamed`` (T,) step 8's blame; ``strict`` (T,) the cost
    limits without the ``paired_`` costs (length 0: none); ``normals`` (V, 3) the checked
    mirrors' normals (NaN rows: not checked, as
    :attr:`.epipolar.EpipolarCheck.normal_rows`). Updates in place the doubt ``doubted``
    (T,), the measured runs ``runs`` (T,) and the confirmation state of
    :class:`.confirm.TrackConfirmation` (``offset`` (T, K, 2), ``run`` (T,), ``confirmed``
    (T,); ``nb``, ``same`` (T, K) its layout neighbours) and ``unverified`` (T,) (re-acquired
    while one of its ``twins`` (T, K2), -1 padded, was not measured, and neither in a checked
    pair on its line nor beside a measured twin since); sets ``tentative`` (T,) (measured, not
    confirmed or unverified) and the report ``out_status``, ``out_cost``, ``out_sigma`` (T,)
    with the tentative tracks PREDICTED, with no cost or sigma. ``first_frame``: frame 0 (the user's
    clicks get no longest run). Returns how many tracks are tentative, and how many of them
    doubted."""
    n_tracks = status.shape[0]
    n_views = normals.shape[0]
    n_markers = n_tracks // n_views
    kn = nb.shape[1]
    measured = np.empty(n_tracks, np.bool_)
    any_trusted = False
    for t in range(n_tracks):
        measured[t] = status[t] == MEASURED
        any_trusted |= trusted[t]
    # the tracks in a checked pair: the marker measured in the front view and a checked mirror
    checked = np.zeros(n_tracks, np.bool_)
    for v in range(1, n_views):
        if np.isfinite(normals[v, 0]):
            for i in range(n_markers):
                if measured[i] and measured[v * n_markers + i]:
                    checked[i] = True
                    checked[v * n_markers + i] = True
    consistent = np.empty(n_tracks, np.bool_)
    top = 0
    for t in range(n_tracks):
        doubted[t] = not trusted[t] and status[t] != LOST and (
            blamed[t] or (doubted[t] and not checked[t]))
        consistent[t] = measured[t] and not doubted[t]
        runs[t] = runs[t] + 1 if measured[t] else 0
        top = max(top, runs[t])
        if strict.shape[0] and measured[t] and cost[t] > strict[t] and not checked[t]:
            consistent[t] = False
    if any_trusted and not first_frame:
        for t in range(n_tracks):
            if trusted[t]:
                runs[t] = top + 1
    # TrackConfirmation.update with ``consistent`` as its measurements
    now = np.empty(n_tracks, np.bool_)
    moved = np.empty(kn)
    for t in range(n_tracks):
        run[t] = run[t] + 1 if consistent[t] else 0
        was = confirmed[t]
        new = consistent[t] and not was and not trusted[t] and run[t] >= frames
        if layout_px > 0 and new:
            count = 0
            for q in range(kn):
                o = nb[t, q]
                if confirmed[o] and consistent[o] and same[t, q]:
                    s0 = (uv[t, 0] - uv[o, 0]) - offset[t, q, 0]
                    s1 = (uv[t, 1] - uv[o, 1]) - offset[t, q, 1]
                    d = np.sqrt(s0 * s0 + s1 * s1)
                    if np.isfinite(d):
                        moved[count] = d
                        count += 1
            if count >= LAYOUT_MIN_NEIGHBOURS:
                s = np.sort(moved[:count])
                new = 0.5 * (s[(count - 1) // 2] + s[count // 2]) <= layout_px
        now[t] = consistent[t] and (was or trusted[t] or new)
    held = n_tentative = 0
    for t in range(n_tracks):
        confirmed[t] = now[t]
        twin_missing = False
        for q in range(twins.shape[1]):
            twin_missing |= twins[t, q] >= 0 and not measured[twins[t, q]]
        unverified[t] = ((unverified[t] or (measured[t] and runs[t] == 1 and twin_missing))
                         and measured[t] and twin_missing
                         and not (checked[t] and not doubted[t]) and not trusted[t])
        tentative[t] = measured[t] and (not now[t] or unverified[t])
        n_tentative += tentative[t]
        held += tentative[t] and doubted[t]
        out_status[t] = PREDICTED if tentative[t] else status[t]
        out_cost[t] = np.nan if tentative[t] else cost[t]
        out_sigma[t] = np.nan if tentative[t] else sigma[t]
        if now[t]:
            for q in range(kn):
                o = nb[t, q]
                if now[o]:
                    offset[t, q, 0] = uv[t, 0] - uv[o, 0]
                    offset[t, q, 1] = uv[t, 1] - uv[o, 1]
    return n_tentative, held


def compile_now() -> None:
    """Compile (or load from numba's cache) :func:`report` for the tracker's argument types."""
    if numba is None:
        return
    no = np.zeros(2, np.bool_)
    nan = np.full(2, np.nan)
    report(np.zeros((2, 2)), np.zeros(2, np.uint8), nan, nan, no, no, np.zeros(2),
           np.ones((2, 3)), False, 3, 1.0, np.zeros((2, 1), np.int64), np.ones((2, 1), np.bool_),
           np.zeros((2, 1, 2)), np.zeros(2, np.int64), no.copy(), np.zeros(2, np.int64),
           no.copy(), np.full((2, 1), -1, np.int64), no.copy(), no.copy(),
           np.zeros(2, np.uint8), nan.copy(), nan.copy())
