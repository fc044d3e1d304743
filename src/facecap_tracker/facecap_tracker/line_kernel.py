"""The line search's dot finding (step 9, :mod:`.line_search`), compiled: one loop over the
tracks; and the epipolar check's blame (step 8, :func:`inconsistent`).

:func:`.line_search.find_dots` in NumPy is the reference: the most dot-coloured 3x3 near each
start (:func:`.subpixel.locate_dot`) and the colour-coverage centroid around it, taken twice
(:func:`.subpixel.dot_centroid`). Some twenty tracks a frame make ~40 small NumPy passes
cost ~1 ms; the same arithmetic as one compiled loop costs a few microseconds a track. Sums are
float64 here (float32 in NumPy), the medians are exact (counted, as the search kernel's ring
median: :func:`.search_kernel._ring_median`), so the two agree to rounding
(tests/test_line_search.py compares them on rig frames).
"""
from __future__ import annotations

import numpy as np

from .search_kernel import (MEDIAN_BINS, _chroma_unit, _gather, _jit, _ring_median,
                            inside_views, numba)
from .subpixel import (BACKGROUND_RING_PX, CHROMA_OFF_AXIS, COVERAGE_FLOOR,
                       OFF_AXIS_TOLERANCE)

#: OpenCV's undistortion iteration as :data:`facecap_geometry.projection.UNDISTORT_CRITERIA`
#: runs it: at most this many steps, until the reprojection is this close (px).
UNDISTORT_STEPS = 30
UNDISTORT_EPS = 1e-10


@_jit
def _shift(patch, a, b, cb0, cb1, cb2, u0, u1, u2):
    """:func:`.subpixel.chroma_shift` of pixel (a, b) of ``patch``: its chromaticity's shift
    from the background's (cb) along the unit direction u toward the dot's, discounted off it."""
    p0, p1, p2 = patch[a, b, 0], patch[a, b, 1], patch[a, b, 2]
    t = max(p0 + p1 + p2, 1.0)
    q0, q1, q2 = p0 / t - cb0, p1 / t - cb1, p2 / t - cb2
    along = q0 * u0 + q1 * u1 + q2 * u2
    if along <= 0.0:
        return along
    perp2 = max(q0 * q0 + q1 * q1 + q2 * q2 - along * along, 0.0)
    return along * np.exp(-perp2 / max(CHROMA_OFF_AXIS * along, 1e-9) ** 2)


def lens_coefficients(camera) -> np.ndarray:
    """(5,) the plumb_bob coefficients (k1, k2, p1, p2, k3) of ``camera`` as the kernels read
    them, zeros where the camera gives fewer."""
    D = np.zeros(5)
    D[:min(5, len(camera.D))] = np.asarray(camera.D, float)[:5]
    return D


@_jit
def _undistort(u, v, K, D):
    """Normalised undistorted coordinates of raw pixel (u, v): OpenCV's iteration
    (cv2.undistortPoints with :data:`facecap_geometry.projection.UNDISTORT_CRITERIA`: at
    most 30 steps, until the reprojection is within 1e-10 px)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x0, y0 = (u - cx) / fx, (v - cy) / fy
    x, y = x0, y0
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    if k1 == 0.0 and k2 == 0.0 and p1 == 0.0 and p2 == 0.0 and k3 == 0.0:
        return x, y
    for _ in range(UNDISTORT_STEPS):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x, y = (x0 - dx) * icdist, (y0 - dy) * icdist
        pu, pv = _to_pixel(x, y, K, D)
        if np.sqrt((pu - u) ** 2 + (pv - v) ** 2) < UNDISTORT_EPS:
            break
    return x, y


@_jit
def _to_pixel(x, y, K, D):
    """Raw pixel of normalised undistorted (x, y): the plumb_bob model
    (:func:`facecap_geometry.projection.distort_normalised`), then K."""
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]


@_jit
def _epipolar_line(x, y, u0, u1, u2):
    """:func:`.epipolar.epipolar_lines` of one normalised point (x, y) for the mirror normal
    (u0, u1, u2): the line p x u, scaled to a unit normal (a, b)."""
    a, b, c = y * u2 - u1, u0 - x * u2, x * u1 - y * u0
    norm = 1.0 / np.sqrt(a * a + b * b)
    return a * norm, b * norm, c * norm


@_jit
def inconsistent(uv, measured, runs, normals, K, D, limit, out):
    """:meth:`.epipolar.EpipolarCheck.inconsistent` (its NumPy reference) in one loop over the
    markers: ``out`` (V, N) bool set True where a ``measured`` (V, N) track at raw pixels ``uv``
    (V, N, 2) is blamed for a front/mirror pair further than ``limit`` (normalised units: px /
    focal length) from its epipolar line; ``normals`` (V, 3) the checked mirrors' normals (NaN
    rows: not checked, row 0 the front view's); ``runs`` (V, N) the measured runs that break
    the ties. The points are undistorted by OpenCV's iteration (:func:`_undistort`)."""
    n_views, n = measured.shape
    bad = np.zeros(n_views, np.bool_)
    for i in range(n):
        for v in range(n_views):
            out[v, i] = False
        if not measured[0, i]:
            continue
        x, y = _undistort(uv[0, i, 0], uv[0, i, 1], K, D)
        good = False
        any_bad = False
        for v in range(1, n_views):
            bad[v] = False
            u0, u1, u2 = normals[v, 0], normals[v, 1], normals[v, 2]
            if not measured[v, i] or not np.isfinite(u0):
                continue
            a, b, c = _epipolar_line(x, y, u0, u1, u2)         # the front point's line
            xm, ym = _undistort(uv[v, i, 0], uv[v, i, 1], K, D)
            d = abs(a * xm + b * ym + c)
            if d > limit:
                bad[v] = True
                any_bad = True
            elif d <= limit:                # NaN (a degenerate line): neither, as in NumPy
                good = True
        if not any_bad:
            continue
        for v in range(1, n_views):
            if bad[v]:
                if not good and runs[0, i] <= runs[v, i]:
                    out[0, i] = True        # a front on another mirror's line is right
                if good or runs[v, i] <= runs[0, i]:
                    out[v, i] = True


@_jit
def search_lines(img, field, partners, normals, predictions, nominal, K, D, radius, half,
                 steps, min_coverage, max_line_px, uv_out, found_out):
    """:func:`.line_search.search_along_lines` for every track in one loop: the epipolar line
    of each of ``partners`` (M, 2) raw pixels for its mirror normal in ``normals`` (M, 3), the
    foot of ``predictions`` (M, 2) on it, the dot of colour ``nominal`` (M, 3) near that foot
    (:func:`find_dots`), its distance from the line and its place on it. Writes the positions
    (M, 2) and (M,) found. ``D``: (5,) plumb_bob coefficients."""
    m = partners.shape[0]
    start = np.empty((m, 2))
    lines = np.empty((m, 3))
    for k in range(m):
        px, py = _undistort(partners[k, 0], partners[k, 1], K, D)
        a, b, c = _epipolar_line(px, py, normals[k, 0], normals[k, 1], normals[k, 2])
        lines[k, 0], lines[k, 1], lines[k, 2] = a, b, c
        qx, qy = _undistort(predictions[k, 0], predictions[k, 1], K, D)
        d = a * qx + b * qy + c
        start[k, 0], start[k, 1] = _to_pixel(qx - d * a, qy - d * b, K, D)
    area = np.empty(m)
    find_dots(img, field, start, nominal, radius, half, steps, uv_out, area)
    for k in range(m):
        a, b, c = lines[k, 0], lines[k, 1], lines[k, 2]
        x, y = _undistort(uv_out[k, 0], uv_out[k, 1], K, D)
        off = a * x + b * y + c
        found_out[k] = area[k] >= min_coverage and abs(off) * K[0, 0] <= max_line_px
        found_out[k] = found_out[k] and np.isfinite(uv_out[k, 0]) and np.isfinite(uv_out[k, 1])


@_jit
def find_dots(img, field, points, nominal, radius, half, steps, pos_out, area_out):
    """For each of ``points`` (M, 2) pixels: the pixel within ``radius`` whose 3x3 mean
    chromaticity shift toward ``nominal`` (M, 3) BGR is largest, discounted by a Gaussian of
    its distance (sigma ``radius``), against the median of the (2 (radius + 3) + 1)^2 region;
    then ``steps`` times the colour-coverage centroid (:func:`.subpixel.coverage`) in the
    (2 half + 1)^2 window around the rounded position, against the median of the ring
    ``BACKGROUND_RING_PX`` wide around it. Writes the positions (M, 2) (the located pixel
    where a centroid finds nothing) and the last centroid's covered area (M,) (0: nothing)."""
    scale = 1.0 if field < 0 else 2.0
    h_loc = radius + 1
    s_loc = 2 * (h_loc + 2) + 1
    region = np.empty((s_loc, s_loc, 3), np.float32)
    shift = np.empty((s_loc, s_loc))
    r = BACKGROUND_RING_PX
    s_cen = 2 * (half + r) + 1
    window = np.empty((s_cen, s_cen, 3), np.float32)
    counts = np.zeros(MEDIAN_BINS, np.int64)
    bg = np.empty(3, np.float32)
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        cx, cy = int(np.rint(px)), int(np.rint(py))
        # locate (subpixel.locate_dot)
        _gather(img, cx, cy, h_loc + 2, field, region)
        for ch in range(3):
            bg[ch] = _ring_median(region, 0, 0, ch, s_loc, s_loc, scale, counts)
        cb0, cb1, cb2, u0, u1, u2, dn = _chroma_unit(nominal[k], bg)
        # the shifts the 3x3 means of the candidates (the disc of ``radius`` about the point,
        # itself within half a pixel of c in each axis) read
        reach = (radius + 2.2) ** 2       # a candidate within radius reads its 3x3 around it
        for a in range(1, s_loc - 1):
            for b in range(1, s_loc - 1):
                if (a - h_loc - 2) ** 2 + (b - h_loc - 2) ** 2 <= reach:
                    shift[a, b] = max(_shift(region, a, b, cb0, cb1, cb2, u0, u1, u2), 0.0)
        best = -np.inf
        bi, bj = 0, 0
        for i in range(2 * h_loc + 1):
            dy = cy + i - h_loc - py
            for j in range(2 * h_loc + 1):
                dx = cx + j - h_loc - px
                d2 = dx * dx + dy * dy
                if d2 > radius * radius:
                    continue
                box = 0.0
                for a in range(3):
                    for b in range(3):
                        box += shift[i + 1 + a, j + 1 + b]
                score = box / 9.0 * np.exp(-d2 / (2.0 * radius * radius))
                if score > best:
                    best, bi, bj = score, i, j
        x, y = float(cx + bj - h_loc), float(cy + bi - h_loc)
        # the colour-coverage centroid, re-centred (subpixel.dot_centroid)
        tot = 0.0
        for _ in range(steps):
            ix, iy = int(np.rint(x)), int(np.rint(y))
            _gather(img, ix, iy, half + r, field, window)
            for ch in range(3):
                bg[ch] = _ring_median(window, 0, 0, ch, s_cen, r, scale, counts)
            d0, d1, d2 = nominal[k, 0] - bg[0], nominal[k, 1] - bg[1], nominal[k, 2] - bg[2]
            dd = max(d0 * d0 + d1 * d1 + d2 * d2, 1.0)
            tot, sx, sy = 0.0, 0.0, 0.0
            for a in range(2 * half + 1):
                for b in range(2 * half + 1):
                    q0 = window[a + r, b + r, 0] - bg[0]
                    q1 = window[a + r, b + r, 1] - bg[1]
                    q2 = window[a + r, b + r, 2] - bg[2]
                    f = (q0 * d0 + q1 * d1 + q2 * d2) / dd
                    res2 = max((q0 * q0 + q1 * q1 + q2 * q2) / dd - f * f, 0.0)
                    w = min(max((f - COVERAGE_FLOOR) / (1.0 - COVERAGE_FLOOR), 0.0), 1.0)
                    w *= np.exp(-res2 / OFF_AXIS_TOLERANCE ** 2)
                    tot += w
                    sx += w * (b - half)
                    sy += w * (a - half)
            if tot > 0.0:
                x, y = ix + sx / tot, iy + sy / tot
        pos_out[k, 0], pos_out[k, 1] = x, y
        area_out[k] = tot


@_jit
def search_tracks(img, field, uv, measured, normals, active, last, nominal, state, delay, K, D,
                  radius, half, steps, min_coverage, max_line_px, exclusion_px, edges,
                  has_polygon, sigma, frame, retry_max, misses, retry_at, uv_out, status_out,
                  cost_out, sigma_out):
    """Step 9 of the tracker (:meth:`.tracker.MarkerTracker._search_lines`, whose NumPy path
    is the reference) in one call: the tracks (T = V x N, view-major) not ``measured`` (V, N)
    in the report ``uv`` (V, N, 2), ``active`` (T,) with a finite ``last`` (T, 2) position,
    whose marker is measured in the other view of a pair (a mirror's: the front view, where
    ``normals`` (V, 3) of the mirror is finite; the front's: the first such mirror), searched
    on that line (:func:`search_lines`); each dot moved back by ``delay`` frames of its
    track's velocity (``state`` (T, 2, 2) of the filter), kept inside its view's polygon
    (:func:`.search_kernel.inside_views`) and further than ``exclusion_px`` from every
    measured track of its view. A track that missed ``misses`` (T,) times in a row is searched
    again from frame ``retry_at`` (T,) on, 2^(misses - 1) frames later (at most
    ``retry_max``): both updated here, reset where a track is measured or found. Each dot
    found is written into the report's flat copies:
    ``uv_out`` (T, 2), ``status_out`` (T,) MEASURED, ``cost_out`` (T,) NaN, ``sigma_out``
    (T,) ``sigma``; returns the number found."""
    n_views, n = measured.shape
    pick = np.empty(n_views * n, np.int64)
    partner = np.empty(n_views * n, np.int64)
    k = 0
    for v in range(n_views):
        for i in range(n):
            t = v * n + i
            if measured[v, i]:
                misses[t], retry_at[t] = 0, 0
                continue
            if not active[t] or not np.isfinite(last[t, 0]) or frame < retry_at[t]:
                continue
            w = -1
            if v > 0:
                if np.isfinite(normals[v, 0]) and measured[0, i]:
                    w = v
            else:
                for mirror in range(1, n_views):
                    if np.isfinite(normals[mirror, 0]) and measured[mirror, i]:
                        w = mirror
                        break
            if w < 0:
                continue
            pick[k], partner[k] = t, w
            k += 1
    if k == 0:
        return 0
    partners = np.empty((k, 2))
    mirror_normals = np.empty((k, 3))
    predictions = np.empty((k, 2))
    colours = np.empty((k, 3), np.float32)
    views = np.empty(k, np.int64)
    for j in range(k):
        t, w = pick[j], partner[j]
        v, i = t // n, t % n
        other = 0 if v > 0 else w                  # the partner's view
        partners[j, 0], partners[j, 1] = uv[other, i, 0], uv[other, i, 1]
        for c in range(3):
            mirror_normals[j, c] = normals[w, c]
            colours[j, c] = nominal[t, c]
        predictions[j, 0], predictions[j, 1] = last[t, 0], last[t, 1]
        views[j] = v
    pos = np.empty((k, 2))
    found = np.empty(k, np.bool_)
    search_lines(img, field, partners, mirror_normals, predictions, colours, K, D, radius,
                 half, steps, min_coverage, max_line_px, pos, found)
    for j in range(k):
        t = pick[j]
        pos[j, 0] -= delay * state[t, 0, 1]
        pos[j, 1] -= delay * state[t, 1, 1]
    inside = inside_views(pos, views, edges, has_polygon)
    count = 0
    limit = exclusion_px * exclusion_px
    for j in range(k):
        t = pick[j]
        v = views[j]
        clear = found[j] and inside[j]
        for i in range(n):
            if clear and measured[v, i]:
                dx, dy = uv[v, i, 0] - pos[j, 0], uv[v, i, 1] - pos[j, 1]
                if dx * dx + dy * dy <= limit:
                    clear = False
        if not clear:
            misses[t] += 1
            retry_at[t] = frame + min(1 << min(misses[t] - 1, 30), retry_max)
        else:
            misses[t], retry_at[t] = 0, 0
            uv_out[t, 0], uv_out[t, 1] = pos[j, 0], pos[j, 1]
            status_out[t] = 0                               # MarkerStatus.MEASURED
            cost_out[t] = np.nan
            sigma_out[t] = sigma
            count += 1
    return count


def compile_now() -> None:
    """Compile (or load from numba's cache) :func:`inconsistent`, and :func:`search_lines` and
    :func:`search_tracks` for the frames the tracker passes (writable or read-only: numba types
    them apart)."""
    if numba is None:
        return
    two = np.ones((2, 1), np.bool_)
    inconsistent(np.full((2, 1, 2), 4.0), two, np.zeros((2, 1), np.int64), np.ones((2, 3)),
                 np.eye(3), np.zeros(5), 1e-3, np.zeros((2, 1), np.bool_))
    frozen = np.zeros((8, 8, 3), np.uint8)
    frozen.flags.writeable = False
    one = np.full((1, 2), 4.0)
    for img in (np.zeros((8, 8, 3), np.uint8), frozen):
        search_lines(img, -1, one, np.array([[1.0, 0.0, 0.0]]), one,
                     np.ones((1, 3), np.float32), np.eye(3), np.zeros(5), 4, 2, 2, 0.5, 2.0,
                     np.empty((1, 2)), np.empty(1, np.bool_))
        yes = np.ones((2, 1), np.bool_)
        search_tracks(img, -1, np.full((2, 1, 2), 4.0), yes, np.ones((2, 3)), np.ones(2, np.bool_),
                      np.full((2, 2), 4.0), np.ones((2, 3), np.float32), np.zeros((2, 2, 2)),
                      0.25, np.eye(3), np.zeros(5), 4, 2, 2, 0.5, 2.0, 3.0,
                      np.zeros((2, 1, 4)), np.ones(2, np.bool_), 1.0, 1, 4,
                      np.zeros(2, np.int64), np.zeros(2, np.int64), np.empty((2, 2)),
                      np.zeros(2, np.uint8), np.empty(2), np.empty(2))
