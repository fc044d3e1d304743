"""The covariance-gated search of paper section 3.2 (step 3), compiled: one loop over the tracks.

:meth:`.tracker.MarkerTracker._search` in NumPy is the reference: every step of a search is a
pass over memory for all tracks of a window size at once (~60 NumPy calls a batch, ~100 us of
CPU per track in all). The work of one track is small (a ~23 x 23 region, the colour prior on
~250 pixels, eq. 3 at ~41 candidates of 7 x 7 x 3, a 5 x 5 centroid), so the same procedure as
one compiled function per frame (numba, cached on disk) costs ~13 us per track
(docs/tracking.md, "The compiled search", has the profile per part). The steps and their order
are those of ``_search`` / ``_search_bucket`` (docs/tracking.md, "The procedure"):

1. the region around the rounded search centre, read as :func:`.templates.extract` reads it
   (edge pixels repeated; an interlaced field line-doubled);
2. the colour prior (:func:`.subpixel.colour_match`: the 3 x 3 mean chromaticity match with
   the dot) and the motion prior over the gate's disc (only the pixels the disc's 3 x 3 means
   read); candidates past the gate, or next to a dot another track holds, do not exist;
3. eq. 3 (:meth:`.templates.Templates.cost_of`, the channel-weighted NCC with the noise floor)
   at the ``search_candidates`` best candidates by the priors (a histogram narrows the
   selection to one bin, quickselect there) plus the 3 x 3 around the centre (or at every
   candidate), the patch variances from integral images of the candidates' bounding box;
4. the best total, its distinctiveness margin, its eq. 3 + colour cost and whether it lies on
   the gate's rim;
5. the contrast centroid around it (:func:`.subpixel.intensity_centroid`), read from the region
   when it lies inside, its ring median by counting (the pixels are integers, or halves).

Differences to the NumPy path, none of which changes a decision except through rounding: sums
are float64 (NumPy's are float32 on regions offset by their centre pixel), candidates whose
priors are infinite are skipped (they cannot be chosen nor lower a margin), and each track's
window is its own gate's size (NumPy rounds sizes up to a few buckets; the extra candidates lie
past the gate). ``tests/test_search_kernel.py`` compares the two on rig frames. The image must
be uint8 (the tracker checks it): the ring median counts pixel values. The ``# [part]`` comments
mark the parts ``bench/search_kernel.py --parts`` times.

Besides the search, the steps of ``_step`` that compare tracks pairwise or walk neighbour lists
run here when the search does: :func:`exclusive` (one dot per track), :func:`neighbour_mean`,
:func:`taken_elsewhere` (the re-acquisition ownership test) and :func:`inside_views` (the view
polygons). Each does its NumPy method's arithmetic in the same order, so they decide exactly
as it does (tests/test_search_kernel.py compares them call by call).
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
#: Bins of the histogram that narrows the selection of the best candidates by the priors to
#: the values of one bin (~200 priors of a disc: ~6 a bin, ~32 selected).
SELECT_BINS = 32
#: Relative slack of the sweep of :func:`exclusive`: pairs further apart along x than
#: min_separation_px (1 + this) cannot be closer than min_separation_px, rounding included.
SWEEP_SLACK = 1e-9
#: Bins of the ring median's count: pixels are integers in [0, 255], or halves of them on a
#: line-doubled field (x 2: integers in [0, 510]).
MEDIAN_BINS = 512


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
    """The (2 half + 1)^2 x 3 float32 patch of ``img`` around pixel (cx, cy) into ``out``;
    returns a sum of some of its pixels (see below)."""
    h, w = img.shape[0], img.shape[1]
    s = 2 * half + 1
    x0 = cx - half
    inside = x0 >= 0 and x0 + s <= w          # no column repeated: a plain copy of each row
    # touch each row's first and last byte first: the frame is new to the cache, and these
    # loads wait for memory together instead of one row after the other (returned, so that
    # they are not optimised away)
    touched = 0
    for a in range(s):
        ya, yb = _row(cy - half + a, field, h)
        touched += img[ya, min(max(x0, 0), w - 1), 0] + img[yb, min(max(x0 + s - 1, 0), w - 1), 2]
    for a in range(s):
        ya, yb = _row(cy - half + a, field, h)
        if field < 0:
            if inside:
                for b in range(s):
                    for ch in range(3):
                        out[a, b, ch] = img[ya, x0 + b, ch]
            else:
                for b in range(s):
                    x = min(max(x0 + b, 0), w - 1)
                    for ch in range(3):
                        out[a, b, ch] = img[ya, x, ch]
        else:
            for b in range(s):
                x = min(max(x0 + b, 0), w - 1)
                for ch in range(3):
                    out[a, b, ch] = np.float32(0.5) * (np.float32(img[ya, x, ch])
                                                      + np.float32(img[yb, x, ch]))
    return touched


@_jit
def _chroma_unit(dot, bg):
    """chroma(bg) (3 scalars), the unit direction toward chroma(dot) (3) and its length (paper
    beyond: :func:`.subpixel.chroma_shift`); scalars, not arrays: nothing allocated per track."""
    tb = max(bg[0] + bg[1] + bg[2], 1.0)
    td = max(dot[0] + dot[1] + dot[2], 1.0)
    cb0, cb1, cb2 = bg[0] / tb, bg[1] / tb, bg[2] / tb
    u0, u1, u2 = dot[0] / td - cb0, dot[1] / td - cb1, dot[2] / td - cb2
    n2 = 0.0
    n2 += u0 * u0
    n2 += u1 * u1
    n2 += u2 * u2
    dn = max(np.sqrt(n2), 1e-6)
    return cb0, cb1, cb2, u0 / dn, u1 / dn, u2 / dn, dn


@_jit
def _ring_median(patch, oy, ox, ch, sr, r, scale, counts):
    """The median of channel ``ch`` of ``patch`` over the ring ``r`` wide at the border of the
    sr x sr window whose top-left is row ``oy``, column ``ox`` (an even count: the mean of the
    two middle values, as np.median), by counting the values: exact, each pixel times ``scale``
    being an integer below MEDIAN_BINS. ``counts`` (MEDIAN_BINS,) must be zero and is left so."""
    first = MEDIAN_BINS
    last = 0
    nb = 0
    for a in range(sr):
        inner = r <= a < sr - r
        for b in range(sr):
            if inner and r <= b < sr - r:
                continue
            q = int(patch[oy + a, ox + b, ch] * scale)
            counts[q] += 1
            first = min(first, q)
            last = max(last, q)
            nb += 1
    mid = nb // 2
    below = -1                    # the values of (0-based) ranks mid - 1 and mid
    upper = -1
    seen = 0
    for q in range(first, last + 1):
        seen += counts[q]
        if below < 0 and seen >= mid:
            below = q
        if seen >= mid + 1:
            upper = q
            break
    for q in range(first, last + 1):
        counts[q] = 0
    med = np.float32(upper / scale)
    if nb % 2 == 0:
        med = np.float32((np.float32(below / scale) + med) / np.float32(2.0))
    return med


@_jit
def _centroid(patch, oy, ox, bx, by, half, scale, w, counts):
    """The contrast centroid (x, y) around pixel (bx, by) (:func:`.subpixel.intensity_centroid`)
    from ``patch``, a gathered region holding the (2 (half + ring) + 1)^2 window around it with
    its top-left at row ``oy``, column ``ox``; NaN where no contrast. ``w`` (2 half + 1)^2 and
    ``counts`` (:func:`_ring_median`) are scratch."""
    r = BACKGROUND_RING_PX
    sr = 2 * (half + r) + 1
    s = 2 * half + 1
    bg0 = _ring_median(patch, oy, ox, 0, sr, r, scale, counts)
    bg1 = _ring_median(patch, oy, ox, 1, sr, r, scale, counts)
    bg2 = _ring_median(patch, oy, ox, 2, sr, r, scale, counts)
    top = 0.0
    for a in range(s):
        for b in range(s):
            d0 = patch[oy + a + r, ox + b + r, 0] - bg0
            d1 = patch[oy + a + r, ox + b + r, 1] - bg1
            d2 = patch[oy + a + r, ox + b + r, 2] - bg2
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
def _take_smallest(values, n, k, kth, out):
    """Indices of the ``k`` smallest of ``values[:n]`` given the k-th smallest ``kth``: those
    below it, then those equal in index order (ties: the lower indices), into ``out``;
    returns their count."""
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
def _smallest(values, n, k, buf, out):
    """Indices of the ``k`` smallest of ``values[:n]`` (ties: the lower indices) into ``out``;
    returns k. ``buf`` (>= n) is scratch."""
    for q in range(n):
        buf[q] = values[q]
    return _take_smallest(values, n, k, _kth_smallest(buf, n, k - 1), out)


@_jit
def _bin(v, scale):
    """The histogram bin of ``v`` (monotone in v: the bins of smaller values are not higher;
    inf and values past the top fall in the last bin)."""
    x = v * scale
    if not x < SELECT_BINS:
        return SELECT_BINS
    return int(x) if x > 0 else 0


@_jit
def _smallest_binned(values, n, k, top, counts, buf, out):
    """:func:`_smallest` (the same indices in the same order) for values in [0, ``top``]: a
    histogram of SELECT_BINS bins finds the bin holding the k-th smallest, so that only that
    bin's few values are selected from (quickselect over all of them costs ~4x). ``counts``
    (SELECT_BINS + 1,) and ``buf`` (>= n) are scratch."""
    if not (0.0 < top < np.inf):
        return _smallest(values, n, k, buf, out)
    scale = SELECT_BINS / top
    for b in range(SELECT_BINS + 1):
        counts[b] = 0
    for q in range(n):
        counts[_bin(values[q], scale)] += 1
    below = 0
    star = SELECT_BINS
    for b in range(SELECT_BINS + 1):
        if below + counts[b] >= k:
            star = b
            break
        below += counts[b]
    m = 0
    for q in range(n):
        if _bin(values[q], scale) == star:
            buf[m] = values[q]
            m += 1
    return _take_smallest(values, n, k, _kth_smallest(buf, m, k - 1 - below), out)


@_jit
def _integrals(region, y0, x0, rows, cols, sums, squares):
    """Integral images (3, rows + 1, cols + 1) of the rows x cols block of ``region`` (R, R, 3)
    at row ``y0``, column ``x0`` and of its squares, per channel (float64: exact, the pixels
    being integers or halves of integers)."""
    for ch in range(3):
        for x in range(cols + 1):
            sums[ch, 0, x] = 0.0
            squares[ch, 0, x] = 0.0
        for y in range(rows):
            sums[ch, y + 1, 0] = 0.0
            squares[ch, y + 1, 0] = 0.0
            row = 0.0
            row2 = 0.0
            for x in range(cols):
                v = np.float64(region[y0 + y, x0 + x, ch])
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
def _eq3_one(flat, zm, i, j, rr, us, row_skip, out):
    """Eq. 3's template products of the candidate at window (i, j): the sums over the template's
    pixels (raster order) of the region ``flat`` (rr x rr x 3, flat) times the zero-mean
    template ``zm``, per channel, into ``out`` (3,)."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    a0 = a1 = a2 = 0.0
    pix = np.uint64((i * rr + j) * 3)
    tpl = np.uint64(0)
    for a in range(us):
        for b in range(us):
            a0 += flat[pix] * zm[tpl]
            a1 += flat[pix + one] * zm[tpl + one]
            a2 += flat[pix + two] * zm[tpl + two]
            pix += three
            tpl += three
        pix += row_skip
    out[0], out[1], out[2] = a0, a1, a2


@_jit
def _eq3_four(flat, zm, ci, cj, z, rr, us, row_skip, out):
    """:func:`_eq3_one` of the candidates ``z`` .. ``z`` + 3 at once (rows of ``out``), each
    candidate's sums in the same order: the same values."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    a0 = a1 = a2 = b0 = b1 = b2 = c0 = c1 = c2 = d0 = d1 = d2 = 0.0
    pa = np.uint64((ci[z] * rr + cj[z]) * 3)
    pb = np.uint64((ci[z + 1] * rr + cj[z + 1]) * 3)
    pc = np.uint64((ci[z + 2] * rr + cj[z + 2]) * 3)
    pd = np.uint64((ci[z + 3] * rr + cj[z + 3]) * 3)
    tpl = np.uint64(0)
    for a in range(us):
        for b in range(us):
            w0, w1, w2 = zm[tpl], zm[tpl + one], zm[tpl + two]
            a0 += flat[pa] * w0
            a1 += flat[pa + one] * w1
            a2 += flat[pa + two] * w2
            b0 += flat[pb] * w0
            b1 += flat[pb + one] * w1
            b2 += flat[pb + two] * w2
            c0 += flat[pc] * w0
            c1 += flat[pc + one] * w1
            c2 += flat[pc + two] * w2
            d0 += flat[pd] * w0
            d1 += flat[pd + one] * w1
            d2 += flat[pd + two] * w2
            pa += three
            pb += three
            pc += three
            pd += three
            tpl += three
        pa += row_skip
        pb += row_skip
        pc += row_skip
        pd += row_skip
    out[z, 0], out[z, 1], out[z, 2] = a0, a1, a2
    out[z + 1, 0], out[z + 1, 1], out[z + 1, 2] = b0, b1, b2
    out[z + 2, 0], out[z + 2, 1], out[z + 2, 2] = c0, c1, c2
    out[z + 3, 0], out[z + 3, 1], out[z + 3, 2] = d0, d1, d2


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
    # scratch for the largest window, allocated once per call
    rr = 2 * (rmax + th) + 1
    flat = np.empty(rr * rr * 3, np.float32)       # the region, also read flat by eq. 3
    region = flat.reshape((rr, rr, 3))
    cmax = 2 * rmax + 1
    match = np.zeros((cmax + 2, cmax + 2))
    prior = np.empty((cmax, cmax))
    lo = np.empty(cmax, np.int64)
    lean = np.empty(cmax + 2)                       # a row's chromaticity toward the dot ...
    expo = np.empty(cmax + 2)                       # ... its exponent off the axis ...
    leaning = np.empty(cmax + 2, np.int64)          # ... and the columns leaning toward it
    hi = np.empty(cmax, np.int64)
    pre = np.empty(cmax * cmax)
    fval = np.empty(cmax * cmax)
    fidx = np.empty(cmax * cmax, np.int64)
    scratch = np.empty(cmax * cmax)
    picked = np.empty(cmax * cmax, np.int64)
    counts = np.empty(SELECT_BINS + 1, np.int64)
    cand = np.empty(cmax * cmax, np.int64)
    ci = np.empty(cmax * cmax, np.int64)
    cj = np.empty(cmax * cmax, np.int64)
    total = np.empty(cmax * cmax)
    eq3 = np.empty(cmax * cmax)
    dots = np.empty((cmax * cmax, 3))               # eq. 3's template products per candidate
    sums = np.empty((3, rr + 1, rr + 1))
    squares = np.empty((3, rr + 1, rr + 1))
    zm = np.empty(npx * 3, np.float32)
    hr = centroid_half + BACKGROUND_RING_PX
    cw = 2 * hr + 1
    ring = np.empty((cw, cw, 3), np.float32)
    wbuf = np.empty((2 * centroid_half + 1, 2 * centroid_half + 1))
    tally = np.zeros(MEDIAN_BINS, np.int64)
    sink = np.zeros(1, np.int64)                    # _gather's touches
    scale = 1 if field < 0 else 2                   # pixel x scale is an integer
    # 1 / max(r + g + b, 1) for every pixel sum (x scale: an integer up to 3 x 255 x scale), the
    # colour prior's first division as a look-up
    reciprocal = np.empty(3 * 255 * scale + 1)
    for q in range(reciprocal.shape[0]):
        reciprocal[q] = 1.0 / max(np.float32(q / scale), 1.0)
    # flat unsigned offsets for eq. 3's loop (no negative-index fix-up, no strides per pixel)
    us = np.uint64(s)
    row_skip = np.uint64((rr - s) * 3)
    sep2 = exclusion_px * exclusion_px
    n_ex = exclude.shape[1]
    top = colour_weight + distance_weight           # the priors lie in [0, top]
    for t in range(k):
        if not (np.isfinite(centres[t, 0]) and np.isfinite(centres[t, 1])
                and np.isfinite(gate[t]) and gate[t] > 0):
            continue
        g = gate[t]
        r = max(int(np.ceil(g)), 1)
        c = 2 * r + 1
        size = 2 * (r + th) + 1
        cx = int(np.rint(centres[t, 0]))
        cy = int(np.rint(centres[t, 1]))
        # [part] gather
        sink[0] += _gather(img, cx, cy, r + th, field, region)
        # [part] disc
        g2 = g * g
        # the gate's disc: window row i holds the columns lo[i]..hi[i]
        for i in range(c):
            dy = cy + i - r - centres[t, 1]
            lo[i] = c
            hi[i] = -1
            for j in range(c):
                dx = cx + j - r - centres[t, 0]
                if dx * dx + dy * dy <= g2:
                    if lo[i] == c:
                        lo[i] = j
                    hi[i] = j
        # [part] colour
        # the colour match (chromaticity toward the dot's) at the pixels whose 3 x 3 means the
        # disc reads: match row a serves window rows a - 2 .. a
        cb0, cb1, cb2, u0, u1, u2, dn = _chroma_unit(dot[t], bg[t])
        for a in range(c + 2):
            b0 = c + 2
            b1 = -1
            for i in range(max(a - 2, 0), min(a, c - 1) + 1):
                if hi[i] >= lo[i]:
                    b0 = min(b0, lo[i])
                    b1 = max(b1, hi[i] + 2)
            # the arithmetic for the whole row first (no branch, no call), then the
            # exponential at the pixels that lean toward the dot's chromaticity
            ra = region[th - 1 + a]
            n_lean = 0
            for b in range(b0, b1 + 1):
                p0, p1, p2 = ra[th - 1 + b, 0], ra[th - 1 + b, 1], ra[th - 1 + b, 2]
                inv = reciprocal[int((p0 + p1 + p2) * scale)]
                q0, q1, q2 = p0 * inv - cb0, p1 * inv - cb1, p2 * inv - cb2
                along = q0 * u0 + q1 * u1 + q2 * u2
                perp2 = max(q0 * q0 + q1 * q1 + q2 * q2 - along * along, 0.0)
                lean[b] = along
                expo[b] = -perp2 / max(CHROMA_OFF_AXIS * along, 1e-9) ** 2
                match[a, b] = 0.0
                leaning[n_lean] = b
                n_lean += along > 0
            for z in range(n_lean):
                b = leaning[z]
                match[a, b] = min(lean[b] * np.exp(expo[b]) / dn, 1.0)
        # [part] priors
        # the priors in the disc (colour: 3x3 mean of the match; motion: distance to the
        # centre); the finite ones listed in index order
        n_fin = 0
        for i in range(c):
            for j in range(c):
                pre[i * c + j] = np.inf
            dy = cy + i - r - centres[t, 1]
            for j in range(lo[i], hi[i] + 1):
                m3 = 0.0
                for a in range(3):
                    for b in range(3):
                        m3 += match[i + a, j + b]
                f = min(max(m3 / 9.0 / dotness[t], 0.0), 1.0)
                prior[i, j] = colour_weight * (1.0 - f)
                dx = cx + j - r - centres[t, 0]
                v = prior[i, j] + distance_weight * (dx * dx + dy * dy) / g2
                for e in range(n_ex):
                    ex = exclude[t, e, 0] - cx
                    ey = exclude[t, e, 1] - cy
                    if (i - r - ey) ** 2 + (j - r - ex) ** 2 < sep2:
                        v = np.inf
                        break
                if v < np.inf:
                    pre[i * c + j] = v
                    fval[n_fin] = v
                    fidx[n_fin] = i * c + j
                    n_fin += 1
        # [part] select
        # eq. 3 only at the n_best candidates by the priors plus the 3x3 around the centre
        m = 0
        if 0 < n_best < c * c - 9 and n_fin > n_best:
            m = _smallest_binned(fval, n_fin, n_best, top, counts, scratch, picked)
            for z in range(m):
                cand[z] = fidx[picked[z]]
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
            for z in range(n_fin):
                cand[z] = fidx[z]
            m = n_fin
        if m == 0:
            continue
        i0 = j0 = c
        i1 = j1 = 0
        for z in range(m):
            ci[z] = cand[z] // c
            cj[z] = cand[z] - ci[z] * c
            i0 = min(i0, ci[z])
            i1 = max(i1, ci[z])
            j0 = min(j0, cj[z])
            j1 = max(j1, cj[z])
        # [part] integrals
        # eq. 3: channel-weighted NCC of the zero-mean template with each candidate patch;
        # the patch sums and energies from integral images of the candidates' bounding box
        # (exact: the pixels are integers, or halves of integers on a line-doubled field)
        _integrals(region, i0, j0, i1 - i0 + s, j1 - j0 + s, sums, squares)
        # [part] eq3
        for a in range(s):
            for b in range(s):
                for ch in range(3):
                    zm[(a * s + b) * 3 + ch] = zero_mean[t, a, b, ch]
        # the sums of four candidates at a time: each candidate's three sums run in raster
        # order as one at a time would (the same values), twelve independent chains sharing
        # each template pixel's loads
        for z in range(0, m - 3, 4):
            _eq3_four(flat, zm, ci, cj, z, rr, us, row_skip, dots)
        for z in range(m - m % 4, m):
            _eq3_one(flat, zm, ci[z], cj[z], rr, us, row_skip, dots[z])
        ib = -1
        s1 = np.inf
        for z in range(m):
            i, j = ci[z], cj[z]
            a0, a1, a2 = dots[z, 0], dots[z, 1], dots[z, 2]
            v0 = _window_variance(sums, squares, 0, i - i0, j - j0, s)
            v1 = _window_variance(sums, squares, 1, i - i0, j - j0, s)
            v2 = _window_variance(sums, squares, 2, i - i0, j - j0, s)
            r0 = a0 / (norm[t, 0] * np.sqrt(v0 + noise))
            r1 = a1 / (norm[t, 1] * np.sqrt(v1 + noise))
            r2 = a2 / (norm[t, 2] * np.sqrt(v2 + noise))
            eq3[z] = 1.0 - (weight[t, 0] * r0 + weight[t, 1] * r1 + weight[t, 2] * r2)
            total[z] = pre[cand[z]] + eq3[z]
            if total[z] < s1:
                s1 = total[z]
                ib = z
        if ib < 0:
            continue
        # [part] margin
        bi, bj = ci[ib], cj[ib]
        s2 = np.inf
        for z in range(m):
            if (ci[z] - bi) ** 2 + (cj[z] - bj) ** 2 > unique_radius_px * unique_radius_px:
                s2 = min(s2, total[z])
        margin[t] = s2 - s1
        cost[t] = eq3[ib] + prior[bi, bj]
        best[t, 0] = cx + bj - r
        best[t, 1] = cy + bi - r
        dx = cx + bj - r - centres[t, 0]
        dy = cy + bi - r - centres[t, 1]
        rim[t] = (np.sqrt(dx * dx + dy * dy) > g - rim_margin_px) and (g < search_window_px)
        # [part] centroid
        # the centroid: its window read from the region when inside (the same reading), else
        # gathered
        oy = th + bi - hr
        ox = th + bj - hr
        if oy >= 0 and ox >= 0 and oy + cw <= size and ox + cw <= size:
            sub[t, 0], sub[t, 1] = _centroid(region, oy, ox, best[t, 0], best[t, 1],
                                             centroid_half, scale, wbuf, tally)
        else:
            _gather(img, best[t, 0], best[t, 1], hr, field, ring)
            sub[t, 0], sub[t, 1] = _centroid(ring, 0, 0, best[t, 0], best[t, 1],
                                             centroid_half, scale, wbuf, tally)
        # [part] end
    return best, sub, cost, margin, rim


@_jit
def exclusive(view, z, cost, accept, was_measured, pred, gate, min_separation_px):
    """(k,) False for a track whose match ``z`` (k, 2) lies within ``min_separation_px`` of an
    accepted match of the same ``view`` (k,) with priority, as
    :meth:`.tracker.MarkerTracker._exclusive` decides (the same sums in the same order: equal
    results). Each view's matches sorted by x and only the pairs within ``min_separation_px``
    along x compared (a sweep: O(k log k), no (k, k) matrix; which pairs clash does not depend
    on the order they are visited in); a NaN match clashes with none, as the NumPy path's inf
    distance."""
    k = z.shape[0]
    prio = np.empty(k)
    for i in range(k):
        if accept[i]:
            near = ((z[i, 0] - pred[i, 0]) ** 2 + (z[i, 1] - pred[i, 1]) ** 2) / gate[i] ** 2
            prio[i] = near + cost[i] + (0.0 if was_measured[i] else 10.0)
        else:
            prio[i] = np.inf
    free = np.ones(k, np.bool_)
    # a pair whose x differ by more than this is farther apart than min_separation_px also
    # after rounding (d >= |dx| (1 - 2^-52))
    reach = min_separation_px * (1.0 + SWEEP_SLACK)
    start, members = view_members(view)
    placed = np.empty(k, np.int64)
    xs = np.empty(k)
    for v in range(start.shape[0] - 1):
        # the view's matches sorted by x (NaN ones clash with none: left out), each compared
        # with those within reach along x
        m = 0
        for q in range(start[v], start[v + 1]):
            j = members[q]
            if np.isfinite(z[j, 0]) and np.isfinite(z[j, 1]):
                placed[m] = j
                m += 1
        for q in range(m):
            xs[q] = z[placed[q], 0]
        order = np.argsort(xs[:m])
        for q in range(m):
            xs[q] = z[placed[order[q]], 0]
        for p in range(m):
            i = placed[order[p]]
            for step in (-1, 1):
                q = p + step
                while 0 <= q < m and abs(xs[q] - xs[p]) <= reach and free[i]:
                    j = placed[order[q]]
                    if prio[j] < prio[i]:
                        d = np.sqrt((z[i, 0] - z[j, 0]) ** 2 + (z[i, 1] - z[j, 1]) ** 2)
                        if d < min_separation_px:
                            free[i] = False
                    q += step
    return free


@_jit
def view_members(view):
    """The tracks of each view: ``members[start[v]:start[v + 1]]`` are the indices i (in
    increasing order) with ``view[i] == v`` (a counting sort of ``view`` (k,), values >= 0), so
    that pairwise tests visit only the pairs of a view."""
    k = view.shape[0]
    n_views = 1
    for i in range(k):
        n_views = max(n_views, view[i] + 1)
    start = np.zeros(n_views + 1, np.int64)
    for i in range(k):
        start[view[i] + 1] += 1
    for v in range(n_views):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    members = np.empty(k, np.int64)
    for i in range(k):
        members[fill[view[i]]] = i
        fill[view[i]] += 1
    return start, members


@_jit
def neighbour_mean(act, values, valid, neighbours, n_tracks):
    """Mean of ``values`` (k, 2) of tracks ``act`` (k,) over each one's ``neighbours`` (T, K)
    that are among ``act``, ``valid`` (k,) and finite, itself excluded, as
    :meth:`.tracker.MarkerTracker._neighbour_mean` computes it (the same sums in the same
    order); (k, 2) means (0 where none) and (k,) whether any counted."""
    k = act.shape[0]
    slot = np.full(n_tracks, -1, np.int64)
    for a in range(k):
        if valid[a] and np.isfinite(values[a, 0]) and np.isfinite(values[a, 1]):
            slot[act[a]] = a
    mean = np.zeros((k, 2))
    has = np.zeros(k, np.bool_)
    for a in range(k):
        sx = 0.0
        sy = 0.0
        count = 0
        for q in range(neighbours.shape[1]):
            nb = neighbours[act[a], q]
            b = slot[nb]
            if b < 0 or nb == act[a]:
                continue
            sx += values[b, 0]
            sy += values[b, 1]
            count += 1
        c = max(count, 1)
        mean[a, 0] = sx / c
        mean[a, 1] = sy / c
        has[a] = count > 0
    return mean, has


@_jit
def taken_elsewhere(view, z, pred, accept, back):
    """(b,) True where the dot ``z[back[i]]`` of a re-acquired track lies nearer to another
    track of its view (that track's accepted match, else its prediction) than to its own
    prediction (the ownership test of :meth:`.tracker.MarkerTracker._step`, the same
    distances: equal results)."""
    out = np.zeros(back.shape[0], np.bool_)
    start, members = view_members(view)
    for i in range(back.shape[0]):
        p = back[i]
        own = np.sqrt((z[p, 0] - pred[p, 0]) ** 2 + (z[p, 1] - pred[p, 1]) ** 2)
        for q in range(start[view[p]], start[view[p] + 1]):
            j = members[q]
            if j == p:
                continue
            ox, oy = (z[j, 0], z[j, 1]) if accept[j] else (pred[j, 0], pred[j, 1])
            if np.sqrt((z[p, 0] - ox) ** 2 + (z[p, 1] - oy) ** 2) < own:
                out[i] = True
                break
    return out


@_jit
def inside_views(points, views, edges, has_polygon):
    """(m,) even-odd rule of ``points`` (m, 2) against the polygon of each one's view
    (``edges`` (P, K, 4) of :func:`.tracker.polygon_edges`; False where the view has none or
    the point is not finite), as :func:`.tracker._inside_edges` computes it."""
    out = np.zeros(points.shape[0], np.bool_)
    for a in range(points.shape[0]):
        x, y, v = points[a, 0], points[a, 1], views[a]
        if not (has_polygon[v] and np.isfinite(x) and np.isfinite(y)):
            continue
        crossings = 0
        for e in range(edges.shape[1]):
            x0, y0, x1, y1 = edges[v, e, 0], edges[v, e, 1], edges[v, e, 2], edges[v, e, 3]
            if (y0 > y) != (y1 > y) and x < (x1 - x0) * (y - y0) / (y1 - y0) + x0:
                crossings += 1
        out[a] = crossings % 2 == 1
    return out


def compile_now() -> None:
    """Compile (or load from numba's on-disk cache) :func:`search` for the argument types the
    tracker passes (a writable or a read-only frame), so that the first frame of a run does not
    pay the ~10-20 s compilation (`make venv` calls it once after installing)."""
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
    yes = np.ones(1, bool)
    exclusive(np.zeros(1, np.int64), np.zeros((1, 2)), one, yes, yes, np.zeros((1, 2)), one,
              1.5)
    neighbour_mean(np.zeros(1, np.int64), np.zeros((1, 2)), yes, np.zeros((1, 1), np.int64), 1)
    taken_elsewhere(np.zeros(1, np.int64), np.zeros((1, 2)), np.zeros((1, 2)), yes,
                    np.zeros(1, np.int64))
    inside_views(np.zeros((1, 2)), np.zeros(1, np.int64), np.zeros((1, 3, 4)), yes)
    # the rest of a step (they import this module)
    from . import confirm_kernel, line_kernel, step_kernel

    step_kernel.compile_now()
    line_kernel.compile_now()
    confirm_kernel.compile_now()


if __name__ == "__main__":
    compile_now()
