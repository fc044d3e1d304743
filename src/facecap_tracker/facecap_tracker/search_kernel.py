"""The covariance-gated search of paper section 3.2 (step 3), compiled: one loop over the tracks.

:meth:`.tracker.MarkerTracker._search` in NumPy is the reference: every step of a search is a
pass over memory for all tracks of a window size at once (~60 NumPy calls a batch, ~100 us of
CPU per track in all). The work of one track is small (a ~21 x 21 region, the colour prior on
~300 pixels, eq. 3 at ~41 candidates of 7 x 7 x 3, a 5 x 5 centroid), so the same procedure as
one compiled function per frame (numba, cached on disk) costs ~18 us per track. The steps and
their order are those of ``_search`` / ``_search_bucket`` (docs/tracking.md, "The procedure"):

1. the region around the rounded search centre, read as :func:`.templates.extract` reads it
   (edge pixels repeated; an interlaced field line-doubled);
2. the colour prior (:func:`.subpixel.colour_match`: the 3 x 3 mean chromaticity match with
   the dot) and the motion prior over the window; candidates past the gate, or next to a dot
   another track holds, do not exist;
3. eq. 3 (:meth:`.templates.Templates.cost_of`, the channel-weighted NCC with the noise floor)
   at the ``search_candidates`` best candidates by the priors (quickselect) plus the 3 x 3
   around the centre (or at every candidate), the patch variances from integral images;
4. the best total, its distinctiveness margin, its eq. 3 + colour cost and whether it lies on
   the gate's rim;
5. the contrast centroid around it (:func:`.subpixel.intensity_centroid`).

Differences to the NumPy path, none of which changes a decision except through rounding: sums
are float64 (NumPy's are float32 on regions offset by their centre pixel), candidates whose
priors are infinite are skipped (they cannot be chosen nor lower a margin), and each track's
window is its own gate's size (NumPy rounds sizes up to a few buckets; the extra candidates lie
past the gate). ``tests/test_search_kernel.py`` compares the two on rig frames.
"""
from __future__ import annotations

import numpy as np

try:  # numba is a pinned dependency; the NumPy path still runs without it (tracker.kernel)
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is not installed
    numba = None

from .subpixel import BACKGROUND_RING_PX, CHROMA_OFF_AXIS, COVERAGE_FLOOR
from .templates import NOISE_DN

#: No interlaced field: read whole frames (``field`` None of :func:`.templates.extract`).
NO_FIELD = -1


def available() -> bool:
    """True when the compiled search can run (numba is installed)."""
    return numba is not None


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn


@_jit
def _row(y, field, h):
    """Rows (a, b) whose mean is image row ``y`` of ``field`` (-1: the frame itself), as
    :func:`.templates.extract` reads them."""
    if field < 0:
        r = min(max(y, 0), h - 1)
        return r, r
    other = (y - field) % 2 == 1
    ya = min(max(y - 1 if other else y, 0), h - 1)
    yb = min(max(y + 1 if other else y, 0), h - 1)
    if (ya - field) % 2 == 1:
        ya = min(ya + 1, h - 1)
    if (yb - field) % 2 == 1:
        yb = max(yb - 1, 0)
    return ya, yb


@_jit
def _gather(img, cx, cy, half, field, out):
    """The (2 half + 1)^2 x 3 float32 patch of ``img`` around pixel (cx, cy) into ``out``."""
    h, w = img.shape[0], img.shape[1]
    s = 2 * half + 1
    for a in range(s):
        ya, yb = _row(cy - half + a, field, h)
        for b in range(s):
            x = min(max(cx - half + b, 0), w - 1)
            for ch in range(3):
                if field < 0:
                    out[a, b, ch] = img[ya, x, ch]
                else:
                    out[a, b, ch] = np.float32(0.5) * (np.float32(img[ya, x, ch])
                                                      + np.float32(img[yb, x, ch]))


@_jit
def _chroma_unit(dot, bg):
    """chroma(bg) (3,), the unit direction toward chroma(dot) (3,) and its length (paper
    beyond: :func:`.subpixel.chroma_shift`)."""
    tb = max(bg[0] + bg[1] + bg[2], 1.0)
    td = max(dot[0] + dot[1] + dot[2], 1.0)
    cb = np.empty(3)
    u = np.empty(3)
    n2 = 0.0
    for ch in range(3):
        cb[ch] = bg[ch] / tb
        u[ch] = dot[ch] / td - cb[ch]
        n2 += u[ch] * u[ch]
    dn = max(np.sqrt(n2), 1e-6)
    for ch in range(3):
        u[ch] /= dn
    return cb, u, dn


@_jit
def _centroid(img, bx, by, half, field, ring, w, vals):
    """The contrast centroid (x, y) around pixel (bx, by) (:func:`.subpixel.intensity_centroid`);
    NaN where no contrast."""
    r = BACKGROUND_RING_PX
    hr = half + r
    sr = 2 * hr + 1
    s = 2 * half + 1
    _gather(img, bx, by, hr, field, ring)
    nb = sr * sr - s * s
    bg0 = bg1 = bg2 = np.float32(0.0)
    for ch in range(3):
        k = 0
        for a in range(sr):
            for b in range(sr):
                if r <= a < sr - r and r <= b < sr - r:
                    continue
                vals[k] = ring[a, b, ch]
                k += 1
        mid = nb // 2
        med = _kth_smallest(vals, nb, mid)
        if nb % 2 == 0:               # and the largest below it: the even median's mean
            lower = vals[0]
            for q in range(1, mid):
                lower = max(lower, vals[q])
            med = np.float32((lower + med) / np.float32(2.0))
        if ch == 0:
            bg0 = med
        elif ch == 1:
            bg1 = med
        else:
            bg2 = med
    top = 0.0
    for a in range(s):
        for b in range(s):
            d0 = ring[a + r, b + r, 0] - bg0
            d1 = ring[a + r, b + r, 1] - bg1
            d2 = ring[a + r, b + r, 2] - bg2
            w[a, b] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            top = max(top, w[a, b])
    tot = 0.0
    sx = 0.0
    sy = 0.0
    for a in range(s):
        for b in range(s):
            wt = max(w[a, b] - COVERAGE_FLOOR * top, 0.0)
            tot += wt
            sx += wt * (b - half)
            sy += wt * (a - half)
    if tot <= 0.0:
        return np.nan, np.nan
    return bx + sx / tot, by + sy / tot


@_jit
def _kth_smallest(buf, n, k):
    """The ``k``-th smallest (0-based) of ``buf[:n]``, which it reorders (quickselect, Hoare
    partition about the median of three: O(n), no allocation)."""
    lo, hi = 0, n - 1
    while lo < hi:
        mid = (lo + hi) // 2
        a, b, c = buf[lo], buf[mid], buf[hi]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while buf[i] < pivot:
                i += 1
            while buf[j] > pivot:
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return buf[k]
    return buf[k]


@_jit
def _smallest(values, n, k, buf, out):
    """Indices of the ``k`` smallest of ``values[:n]`` (ties: the lower indices) into ``out``;
    returns k. ``buf`` (>= n) is scratch."""
    for q in range(n):
        buf[q] = values[q]
    kth = _kth_smallest(buf, n, k - 1)
    m = 0
    for q in range(n):
        if values[q] < kth:
            out[m] = q
            m += 1
    for q in range(n):
        if m >= k:
            break
        if values[q] == kth:
            out[m] = q
            m += 1
    return m


@_jit
def _integrals(region, size, sums, squares):
    """Integral images (3, size + 1, size + 1) of the first ``size`` rows and columns of
    ``region`` (R, R, 3) and of its squares, per channel."""
    for ch in range(3):
        for x in range(size + 1):
            sums[ch, 0, x] = 0.0
            squares[ch, 0, x] = 0.0
        for y in range(size):
            sums[ch, y + 1, 0] = 0.0
            squares[ch, y + 1, 0] = 0.0
            row = 0.0
            row2 = 0.0
            for x in range(size):
                v = np.float64(region[y, x, ch])
                row += v
                row2 += v * v
                sums[ch, y + 1, x + 1] = sums[ch, y, x + 1] + row
                squares[ch, y + 1, x + 1] = squares[ch, y, x + 1] + row2


@_jit
def _window_variance(sums, squares, ch, i, j, s):
    """n var of channel ``ch`` in the s x s window at row ``i``, column ``j`` (energy minus
    sum^2 / n, n = s^2) from the integral images."""
    u = sums[ch, i + s, j + s] - sums[ch, i, j + s] - sums[ch, i + s, j] + sums[ch, i, j]
    e = (squares[ch, i + s, j + s] - squares[ch, i, j + s] - squares[ch, i + s, j]
         + squares[ch, i, j])
    return max(e - u * u / (s * s), 0.0)


@_jit
def search(img, field, centres, gate, dot, bg, dotness, zero_mean, norm, weight, exclude,
           template_half, colour_weight, distance_weight, n_best, exclusion_px,
           search_window_px, rim_margin_px, unique_radius_px, centroid_half):
    """Search every track (paper 3.2 step 3, as :meth:`.tracker.MarkerTracker._search`).

    ``img`` (H, W, 3) uint8 BGR; per track (k,): ``centres`` (k, 2) search centres (x, y),
    ``gate`` (k,) px, the dot's and the skin's colours ``dot``, ``bg`` (k, 3), ``dotness``
    (k,), the zero-mean templates ``zero_mean`` (k, S, S, 3) with their channel norms and
    weights (k, 3), ``exclude`` (k, E, 2) dots held by other tracks (NaN: none). Returns the
    best integer pixels (k, 2) int64, their sub-pixel centroids (k, 2) (NaN: no contrast),
    the cost (eq. 3 + colour prior, inf: no candidate) (k,), the margin to the best candidate
    beyond ``unique_radius_px`` (k,) and (k,) True where the best lies on the gate's rim.
    """
    k = centres.shape[0]
    th = template_half
    s = 2 * th + 1
    npx = s * s
    noise = npx * NOISE_DN * NOISE_DN
    best = np.zeros((k, 2), np.int64)
    sub = np.full((k, 2), np.nan)
    cost = np.full(k, np.inf)
    margin = np.full(k, np.inf)
    rim = np.zeros(k, np.bool_)
    rmax = 1
    for t in range(k):
        if np.isfinite(gate[t]):
            rmax = max(rmax, int(np.ceil(gate[t])))
    rr = 2 * (rmax + th) + 1
    region = np.empty((rr, rr, 3), np.float32)
    cmax = 2 * rmax + 1
    match = np.empty((cmax + 2, cmax + 2))
    prior = np.empty((cmax, cmax))
    pre = np.empty(cmax * cmax)
    scratch = np.empty(cmax * cmax)
    cand = np.empty(cmax * cmax, np.int64)
    total = np.empty(cmax * cmax)
    eq3 = np.empty(cmax * cmax)
    sums = np.empty((3, rr + 1, rr + 1))
    squares = np.empty((3, rr + 1, rr + 1))
    cw = 2 * (centroid_half + BACKGROUND_RING_PX) + 1
    ring = np.empty((cw, cw, 3), np.float32)
    wbuf = np.empty((2 * centroid_half + 1, 2 * centroid_half + 1))
    vbuf = np.empty(cw * cw, np.float32)
    sep2 = exclusion_px * exclusion_px
    for t in range(k):
        if not (np.isfinite(centres[t, 0]) and np.isfinite(centres[t, 1])
                and np.isfinite(gate[t]) and gate[t] > 0):
            continue
        g = gate[t]
        r = max(int(np.ceil(g)), 1)
        c = 2 * r + 1
        cx = int(np.rint(centres[t, 0]))
        cy = int(np.rint(centres[t, 1]))
        _gather(img, cx, cy, r + th, field, region)
        # the colour prior: 3x3 mean of the chromaticity match with the dot
        cb, u, dn = _chroma_unit(dot[t], bg[t])
        for a in range(c + 2):
            for b in range(c + 2):
                p0 = region[th - 1 + a, th - 1 + b, 0]
                p1 = region[th - 1 + a, th - 1 + b, 1]
                p2 = region[th - 1 + a, th - 1 + b, 2]
                inv = 1.0 / max(p0 + p1 + p2, 1.0)
                q0, q1, q2 = p0 * inv - cb[0], p1 * inv - cb[1], p2 * inv - cb[2]
                along = q0 * u[0] + q1 * u[1] + q2 * u[2]
                if along > 0:
                    perp2 = max(q0 * q0 + q1 * q1 + q2 * q2 - along * along, 0.0)
                    keep = np.exp(-perp2 / max(CHROMA_OFF_AXIS * along, 1e-9) ** 2)
                    match[a, b] = min(along * keep / dn, 1.0)
                else:
                    match[a, b] = 0.0
        g2 = g * g
        n_fin = 0
        for i in range(c):
            for j in range(c):
                m3 = 0.0
                for a in range(3):
                    for b in range(3):
                        m3 += match[i + a, j + b]
                f = min(max(m3 / 9.0 / dotness[t], 0.0), 1.0)
                prior[i, j] = colour_weight * (1.0 - f)
                dx = cx + j - r - centres[t, 0]
                dy = cy + i - r - centres[t, 1]
                d2 = dx * dx + dy * dy
                v = np.inf
                if d2 <= g2:
                    v = prior[i, j] + distance_weight * d2 / g2
                    for e in range(exclude.shape[1]):
                        ex = exclude[t, e, 0] - cx
                        ey = exclude[t, e, 1] - cy
                        if (i - r - ey) ** 2 + (j - r - ex) ** 2 < sep2:
                            v = np.inf
                            break
                pre[i * c + j] = v
                if v < np.inf:
                    n_fin += 1
        # eq. 3 only at the n_best candidates by the priors plus the 3x3 around the centre
        m = 0
        if 0 < n_best < c * c - 9 and n_fin > n_best:
            m = _smallest(pre, c * c, n_best, scratch, cand)
            for a in range(-1, 2):
                for b in range(-1, 2):
                    q = (r + a) * c + r + b
                    if pre[q] < np.inf:
                        dup = False
                        for z in range(m):
                            if cand[z] == q:
                                dup = True
                                break
                        if not dup:
                            cand[m] = q
                            m += 1
        else:
            for q in range(c * c):
                if pre[q] < np.inf:
                    cand[m] = q
                    m += 1
        if m == 0:
            continue
        # eq. 3: channel-weighted NCC of the zero-mean template with each candidate patch;
        # the patch sums and energies from integral images of the region (exact: the pixels
        # are integers, or halves of integers on a line-doubled field)
        _integrals(region, 2 * (r + th) + 1, sums, squares)
        ib = -1
        s1 = np.inf
        for z in range(m):
            i, j = cand[z] // c, cand[z] % c
            a0 = a1 = a2 = 0.0
            for a in range(s):
                for b in range(s):
                    a0 += region[i + a, j + b, 0] * zero_mean[t, a, b, 0]
                    a1 += region[i + a, j + b, 1] * zero_mean[t, a, b, 1]
                    a2 += region[i + a, j + b, 2] * zero_mean[t, a, b, 2]
            r0 = a0 / (norm[t, 0] * np.sqrt(_window_variance(sums, squares, 0, i, j, s) + noise))
            r1 = a1 / (norm[t, 1] * np.sqrt(_window_variance(sums, squares, 1, i, j, s) + noise))
            r2 = a2 / (norm[t, 2] * np.sqrt(_window_variance(sums, squares, 2, i, j, s) + noise))
            eq3[z] = 1.0 - (weight[t, 0] * r0 + weight[t, 1] * r1 + weight[t, 2] * r2)
            total[z] = pre[cand[z]] + eq3[z]
            if total[z] < s1:
                s1 = total[z]
                ib = z
        if ib < 0:
            continue
        bi, bj = cand[ib] // c, cand[ib] % c
        s2 = np.inf
        for z in range(m):
            i, j = cand[z] // c, cand[z] % c
            if (i - bi) ** 2 + (j - bj) ** 2 > unique_radius_px * unique_radius_px:
                s2 = min(s2, total[z])
        margin[t] = s2 - s1
        cost[t] = eq3[ib] + prior[bi, bj]
        best[t, 0] = cx + bj - r
        best[t, 1] = cy + bi - r
        dx = cx + bj - r - centres[t, 0]
        dy = cy + bi - r - centres[t, 1]
        rim[t] = (np.sqrt(dx * dx + dy * dy) > g - rim_margin_px) and (g < search_window_px)
        sub[t, 0], sub[t, 1] = _centroid(img, best[t, 0], best[t, 1], centroid_half, field,
                                         ring, wbuf, vbuf)
    return best, sub, cost, margin, rim


def compile_now() -> None:
    """Compile (or load from numba's on-disk cache) :func:`search` for the argument types the
    tracker passes (a writable or a read-only frame), so that the first frame of a run does not pay the ~10-20 s compilation
    (`make venv` calls it once after installing)."""
    if numba is None:
        return
    one = np.ones(1)
    colour = np.ones((1, 3), np.float32)
    frozen = np.zeros((8, 8, 3), np.uint8)
    frozen.flags.writeable = False
    # numba types a read-only array apart: frames decoded in place from a message
    # (wire.image) are read-only, frames from a video or a bag decode writable
    for img in (np.zeros((8, 8, 3), np.uint8), frozen):
        search(img, NO_FIELD, np.full((1, 2), 4.0), 2.0 * one, colour, colour, one,
               np.zeros((1, 3, 3, 3), np.float32), colour, colour, np.empty((1, 0, 2)),
               1, 0.5, 0.5, 32, 3.0, 15.0, 1.0, 2.5, 2)


if __name__ == "__main__":
    compile_now()
