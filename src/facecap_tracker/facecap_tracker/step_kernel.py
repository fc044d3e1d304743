"""The rest of a tracking step (paper section 3.2, steps 2, 4 and 5), compiled around the search.

:meth:`.tracker.MarkerTracker._step` in NumPy is the reference. With the compiled search
(:mod:`.search_kernel`) a step of 55 x 3 tracks spent ~0.7 ms outside it in ~60 small NumPy
calls of a few microseconds each (the filter, the gate, the acceptance, one dot per track, the
neighbours' motion, the status bookkeeping, the template adaptation); here each stretch of
``_step`` between two searches is one compiled loop over the tracks
(:meth:`.tracker.MarkerTracker._step_compiled` calls them in that order):

1. :func:`gate` -- the filter's prediction of every track (:meth:`.kalman.BatchedKalman.predict`),
   the covariance gate and the view polygons at the prediction, the faint dots' cost limit;
2. :func:`retry_centres` -- which first matches failed, and the prediction moved by the
   measured neighbours' mean innovation for the retry;
3. :func:`accept` -- the better of the two searches, the acceptance and one dot per track,
   and :func:`held_dots` -- the dots the third search excludes for a track that lost its dot;
4. :func:`finish` -- one dot per track again, the neighbours' consistency, the re-acquisition
   ownership test, the interlace correction, the filter's update
   (:meth:`.kalman.BatchedKalman.update`, Joseph form) and restarts, the rejected tracks'
   following of their neighbours, the status, and which templates adapt;
5. :func:`adapt_templates` -- the patch at the best pixel blended into the template and the
   zero-mean template, channel norms and weights of eq. 3 derived again
   (:meth:`.templates.Templates.adapt`);

and around each search :func:`track_terms` (the searched tracks' rows of the per-track
arrays) and :func:`search_result` (the matches' positions and flags), and :func:`result` (the
``Markers2D`` arrays).

Every function does its NumPy counterpart's arithmetic in the same order and precision
(float64 for the filter and the decisions; the templates in float32, their sums over the
pixels in raster order as NumPy's reductions over those axes do), so the compiled step gives
the same ``Markers2D`` bit for bit (tests/test_step_kernel.py compares the two runs and each
function with its reference; the one exception, :func:`held_dots`, may pick another of two
held dots at exactly the same distance at its last place, where NumPy's ``argsort`` order is
unspecified: the dots are the same points when the tracks hold one dot). The three searches
stay calls of :func:`.search_kernel.search` from Python (bench/search_kernel.py records them).
"""
from __future__ import annotations

import numpy as np

from facecap_common.stages import MarkerStatus

from .search_kernel import (_gather, _jit, exclusive, inside_views, neighbour_mean, numba,
                            taken_elsewhere, view_members)
from .templates import NOISE_DN

MEASURED = int(MarkerStatus.MEASURED)
PREDICTED = int(MarkerStatus.PREDICTED)
LOST = int(MarkerStatus.LOST)


@_jit
def _np_max(a, b):
    """np.maximum of two floats (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@_jit
def _np_min(a, b):
    """np.minimum of two floats (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a <= b else b


@_jit
def predict(s, cov, dt, q0, q1, q2):
    """:meth:`.kalman.BatchedKalman.predict` of every track in place: ``s`` (n, 2, 2) states
    [axis, (position, velocity)], ``cov`` (n, 2, 3) per-axis (p_pos, p_cross, p_vel), the
    process noise (q0, q1, q2) of that block (paper step 2: s = A s, P = A P A' + Q)."""
    for t in range(s.shape[0]):
        for a in range(2):
            s[t, a, 0] += dt * s[t, a, 1]
            p0, p1, p2 = cov[t, a, 0], cov[t, a, 1], cov[t, a, 2]
            cov[t, a, 0] = p0 + 2.0 * dt * p1 + dt * dt * p2 + q0
            cov[t, a, 1] = p1 + dt * p2 + q1
            cov[t, a, 2] = p2 + q2


@_jit
def update(s, cov, index, z, variance):
    """:meth:`.kalman.BatchedKalman.update` of tracks ``index`` (m,) in place with positions
    ``z`` (m, 2) of variance ``variance`` (m,) px^2 (Joseph form, the same expressions)."""
    for q in range(index.shape[0]):
        t = index[q]
        r = variance[q]
        for a in range(2):
            p0, p1, p2 = cov[t, a, 0], cov[t, a, 1], cov[t, a, 2]
            S = p0 + r
            k0 = p0 / S
            k1 = p1 / S
            y = z[q, a] - s[t, a, 0]
            s[t, a, 0] = s[t, a, 0] + k0 * y
            s[t, a, 1] = s[t, a, 1] + k1 * y
            c = 1.0 - k0
            cov[t, a, 0] = c * c * p0 + k0 * k0 * r
            cov[t, a, 1] = c * (p1 - k1 * p0) + k0 * k1 * r
            cov[t, a, 2] = p2 - 2.0 * k1 * p1 + k1 * k1 * p0 + k1 * k1 * r


@_jit
def gate(act, s, cov, dt, q0, q1, q2, status, faint, noise_cost, view, edges, has_polygon,
         gate_all, sigma_base2, gate_sigmas, min_search_px, search_window_px, reacquire_px,
         lost_cost):
    """Predict every track (:func:`predict`), then for the active tracks ``act`` (k,): the
    predictions (k, 2), (k,) whether each was measured, the gate (k,) (``gate_sigmas``
    innovation sigmas clipped to [``min_search_px``, ``search_window_px``], a predicted track's
    capped at ``reacquire_px``; also written into ``gate_all`` (n,), NaN elsewhere), (k,) the
    prediction inside its view's polygon, the noise cost c0 (k,) of faint dots and the cost
    limit c0 + (1 - c0) ``lost_cost`` (k,) (``lost_cost`` (n,): each track's)."""
    predict(s, cov, dt, q0, q1, q2)
    k = act.shape[0]
    pred = np.empty((k, 2))
    was = np.empty(k, np.bool_)
    g = np.empty(k)
    c0 = np.empty(k)
    limit = np.empty(k)
    views = np.empty(k, np.int64)
    gate_all[:] = np.nan
    for i in range(k):
        t = act[i]
        pred[i, 0] = s[t, 0, 0]
        pred[i, 1] = s[t, 1, 0]
        was[i] = status[t] == MEASURED
        sigma = _np_max(np.sqrt(cov[t, 0, 0] + sigma_base2), np.sqrt(cov[t, 1, 0] + sigma_base2))
        v = _np_min(_np_max(gate_sigmas * sigma, min_search_px), search_window_px)
        g[i] = v if was[i] else _np_min(v, reacquire_px)
        gate_all[t] = g[i]
        c0[i] = noise_cost[t] if faint[t] else 0.0
        limit[i] = c0[i] + (1.0 - c0[i]) * lost_cost[t]
        views[i] = view[t]
    inside = inside_views(pred, views, edges, has_polygon)
    return pred, was, g, inside, c0, limit


@_jit
def retry_centres(act, z, pred, cost, rim, inside, was, limit, neighbours, n_tracks):
    """After the first search: (k,) ``ok`` (inside, cost within ``limit``, not on the rim),
    and the tracks ``sel`` (m,) (indices into ``act``) that failed although measured before
    and have measured neighbours, with their retry centres (m, 2): the prediction moved by
    the neighbours' mean innovation (:func:`.search_kernel.neighbour_mean`)."""
    k = act.shape[0]
    ok = np.empty(k, np.bool_)
    n_retry = 0
    for i in range(k):
        ok[i] = inside[i] and cost[i] <= limit[i] and not rim[i]
        n_retry += inside[i] and not ok[i] and was[i]
    if n_retry == 0:
        return ok, np.empty(0, np.int64), np.empty((0, 2))
    innovation = np.empty((k, 2))
    for i in range(k):
        innovation[i, 0] = z[i, 0] - pred[i, 0]
        innovation[i, 1] = z[i, 1] - pred[i, 1]
    shift, has = neighbour_mean(act, innovation, ok, neighbours, n_tracks)
    m = 0
    for i in range(k):
        m += inside[i] and not ok[i] and was[i] and has[i]
    sel = np.empty(m, np.int64)
    centres = np.empty((m, 2))
    m = 0
    for i in range(k):
        if inside[i] and not ok[i] and was[i] and has[i]:
            sel[m] = i
            centres[m, 0] = pred[i, 0] + shift[i, 0]
            centres[m, 1] = pred[i, 1] + shift[i, 1]
            m += 1
    return ok, sel, centres


@_jit
def accept(views, z, cost, rim, best, sel, z2, c2, r2, b2, inside, was, pred, g, c0, limit,
           reacquire_cost, edges, has_polygon, min_separation_px):
    """The retry's matches ``z2, c2, r2, b2`` of tracks ``sel`` replace the first ones where
    they cost less (``z, cost, rim, best`` in place); then (k,) ``accept`` (inside, cost within
    the limit of a measured track, else c0 + (1 - c0) ``reacquire_cost`` (k,), not on the rim,
    the match inside the view), the limits used (k,), and the accepted tracks ``lose`` (l,) whose
    dot a neighbour holds with priority (:func:`.search_kernel.exclusive`)."""
    for q in range(sel.shape[0]):
        i = sel[q]
        if c2[q] < cost[i]:
            z[i, 0], z[i, 1] = z2[q, 0], z2[q, 1]
            cost[i] = c2[q]
            rim[i] = r2[q]
            best[i, 0], best[i, 1] = b2[q, 0], b2[q, 1]
    k = z.shape[0]
    lim = np.empty(k)
    for i in range(k):
        lim[i] = limit[i] if was[i] else c0[i] + (1.0 - c0[i]) * reacquire_cost[i]
    there = inside_views(z, views, edges, has_polygon)
    acc = np.empty(k, np.bool_)
    for i in range(k):
        acc[i] = inside[i] and cost[i] <= lim[i] and not rim[i] and there[i]
    free = exclusive(views, z, cost, acc, was, pred, g, min_separation_px)
    return acc, lim, np.flatnonzero(acc & ~free)


@_jit
def held_dots(views, z, acc, lose, n_held):
    """(l, ``n_held``, 2) the nearest accepted matches ``z`` of the same view to each track of
    ``lose`` (l,) (itself left out), nearest first, NaN past the last: the dots the third search
    of :meth:`.tracker.MarkerTracker._step` excludes (its ``argsort`` of the (l, k) distances;
    ties in index order)."""
    start, members = view_members(views)
    out = np.full((lose.shape[0], n_held, 2), np.nan)
    dist = np.empty(n_held)
    near = np.empty(n_held, np.int64)
    for r in range(lose.shape[0]):
        i = lose[r]
        m = 0
        for q in range(start[views[i]], start[views[i] + 1]):
            j = members[q]
            if j == i or not acc[j]:
                continue
            d = np.sqrt((z[i, 0] - z[j, 0]) ** 2 + (z[i, 1] - z[j, 1]) ** 2)
            if not np.isfinite(d) or (m == n_held and not d < dist[m - 1]):
                continue
            p = min(m, n_held - 1)            # insert after the entries not farther than d
            while p > 0 and dist[p - 1] > d:
                dist[p], near[p] = dist[p - 1], near[p - 1]
                p -= 1
            dist[p], near[p] = d, j
            m = min(m + 1, n_held)
        for e in range(m):
            out[r, e, 0] = z[near[e], 0]
            out[r, e, 1] = z[near[e], 1]
    return out


@_jit
def out_of_order(act, z, pred, acc, twins, twin_axis, twin_sep, n):
    """(k,) True where the accepted match ``z[i]`` of active track ``act[i]`` lies past the
    midpoint toward one of its twins (``twins`` (n, K) tracks, -1 padded; ``twin_axis`` (n, K,
    2) unit vectors toward them and ``twin_sep`` (n, K) their distances in the session's
    layout): along that axis, nearer to the twin's accepted match, else its prediction, than
    half the layout's distance (:meth:`.tracker.MarkerTracker._step`, the same arithmetic:
    equal results). All tested before any is refused: the result does not depend on the
    tracks' order."""
    k = act.shape[0]
    local = np.full(n, -1, np.int64)
    for i in range(k):
        local[act[i]] = i
    out = np.zeros(k, np.bool_)
    for i in range(k):
        if not acc[i]:
            continue
        t = act[i]
        for e in range(twins.shape[1]):
            j = local[twins[t, e]] if twins[t, e] >= 0 else -1
            if j < 0:
                continue
            ex, ey = (z[j, 0], z[j, 1]) if acc[j] else (pred[j, 0], pred[j, 1])
            along = (z[i, 0] - ex) * twin_axis[t, e, 0] + (z[i, 1] - ey) * twin_axis[t, e, 1]
            if along > -0.5 * twin_sep[t, e]:           # NaN (no estimate) compares False
                out[i] = True
                break
    return out


@_jit
def finish(act, views, z, cost, acc, was, pred, g, c0, s, cov, last, status, missed, cost_all,
           neighbours, field_delay, sigma_base2, alpha, min_separation_px, max_deviation_px,
           predicted_frames, adapt_cost, initial_velocity_var, twins, twin_axis, twin_sep):
    """The end of a step (:meth:`.tracker.MarkerTracker._step` from the second one-dot-per-
    track test on) for the active tracks ``act`` (k,), the filter's state ``s``, ``cov`` and
    the tracks' ``last``, ``status``, ``missed``, ``cost_all`` (n, ...) updated in place.
    ``acc`` (k,) is updated too; ``z`` is not (a copy is corrected by ``field_delay`` frames
    of the velocity: the interlace correction). Returns (k,) the tracks whose templates adapt
    and (n,) the tracks measured this step."""
    k = act.shape[0]
    n = s.shape[0]
    free = exclusive(views, z, cost, acc, was, pred, g, min_separation_px)
    for i in range(k):
        acc[i] = acc[i] and free[i]
    # local consistency: a marker moves (nearly) as its measured neighbours do
    disp = np.empty((k, 2))
    for i in range(k):
        disp[i, 0] = z[i, 0] - last[act[i], 0]
        disp[i, 1] = z[i, 1] - last[act[i], 1]
    med, has = neighbour_mean(act, disp, acc, neighbours, n)
    for i in range(k):
        dx = disp[i, 0] - med[i, 0]
        dy = disp[i, 1] - med[i, 1]
        acc[i] = acc[i] and (not has[i] or np.sqrt(dx * dx + dy * dy) <= max_deviation_px)
    # re-acquisition: a dot nearer to another track of the view is that track's
    back = np.flatnonzero(acc & ~was)
    n_back = len(back)
    if n_back:
        taken = taken_elsewhere(views, z, pred, acc, back)
        for m in range(n_back):
            if taken[m]:
                acc[back[m]] = False
    # the order of twins: no match past the midpoint toward a close same-coloured marker
    if twins.shape[1]:
        out = out_of_order(act, z, pred, acc, twins, twin_axis, twin_sep, n)
        for i in range(k):
            acc[i] = acc[i] and not out[i]
    # the filter: measured tracks updated, re-acquired ones restarted at the measurement
    zz = np.empty((k, 2))
    var = np.empty(k)
    n_meas = 0
    for i in range(k):
        for a in range(2):
            v = z[i, a] - field_delay * s[act[i], a, 1] if field_delay != 0.0 else z[i, a]
            zz[i, a] = v if np.isfinite(v) else 0.0
        var[i] = sigma_base2 + alpha * (cost[i] if np.isfinite(cost[i]) else 0.0)
        n_meas += acc[i] and was[i]
    index = np.empty(n_meas, np.int64)
    zm = np.empty((n_meas, 2))
    vm = np.empty(n_meas)
    m = 0
    for i in range(k):
        if acc[i] and was[i]:
            index[m] = act[i]
            zm[m, 0], zm[m, 1] = zz[i, 0], zz[i, 1]
            vm[m] = var[i]
            m += 1
    update(s, cov, index, zm, vm)
    # rejected and lost tracks follow their measured neighbours
    step = np.empty((k, 2))
    velocity = np.empty((k, 2))
    for i in range(k):
        t = act[i]
        for a in range(2):
            step[i, a] = s[t, a, 0] - last[t, a]
            velocity[i, a] = s[t, a, 1]
    motion, has = neighbour_mean(act, step, acc, neighbours, n)
    vel, _ = neighbour_mean(act, velocity, acc, neighbours, n)
    for i in range(k):
        t = act[i]
        if not acc[i] and has[i]:
            for a in range(2):
                s[t, a, 0] = last[t, a] + motion[i, a]
                s[t, a, 1] = vel[i, a]
        elif acc[i] and not was[i]:
            for a in range(2):
                s[t, a, 0] = zz[i, a]
                s[t, a, 1] = vel[i, a]
                cov[t, a, 0] = sigma_base2
                cov[t, a, 1] = 0.0
                cov[t, a, 2] = initial_velocity_var
    good = np.empty(k, np.bool_)
    measured = np.zeros(n, np.bool_)
    for i in range(k):
        t = act[i]
        if acc[i]:
            missed[t] = 0
            status[t] = MEASURED
            cost_all[t] = cost[i]
            measured[t] = True
        else:
            missed[t] += 1
            status[t] = LOST if missed[t] > predicted_frames else PREDICTED
            cost_all[t] = np.nan
        last[t, 0] = s[t, 0, 0]
        last[t, 1] = s[t, 1, 0]
        good[i] = acc[i] and cost[i] <= c0[i] + (1.0 - c0[i]) * adapt_cost
    return good, measured


@_jit
def adapt_templates(img, field, index, centres, current, initial, zero_mean, norm, weight,
                    rate, anchor):
    """:meth:`.templates.Templates.adapt` of the templates ``index`` (m,) toward the patches of
    ``img`` around the integer pixels ``centres`` (m, 2) (read as :func:`.templates.extract`
    reads them, ``field`` -1 for whole frames) by ``rate``, and back toward ``initial`` by
    ``anchor``, all in place in the (n, S, S, 3) float32 arrays; the zero-mean template, its
    regularised channel norms and channel weights (n, 3) derived again (float32, the sums in
    raster order as NumPy's)."""
    s = current.shape[1]
    half = s // 2
    npx = s * s
    rate32 = np.float32(rate)
    anchor32 = np.float32(anchor)
    noise = np.float32(npx * NOISE_DN ** 2)
    count = np.float32(npx)
    patch = np.empty((s, s, 3), np.float32)
    for q in range(index.shape[0]):
        t = index[q]
        _gather(img, centres[q, 0], centres[q, 1], half, field, patch)
        m0 = m1 = m2 = np.float32(0.0)
        for a in range(s):
            for b in range(s):
                for ch in range(3):
                    c = current[t, a, b, ch]
                    c = c + (rate32 * (patch[a, b, ch] - c)
                             + anchor32 * (initial[t, a, b, ch] - c))
                    current[t, a, b, ch] = c
                m0 += current[t, a, b, 0]
                m1 += current[t, a, b, 1]
                m2 += current[t, a, b, 2]
        m0, m1, m2 = m0 / count, m1 / count, m2 / count
        v0 = v1 = v2 = np.float32(0.0)
        for a in range(s):
            for b in range(s):
                z0 = current[t, a, b, 0] - m0
                z1 = current[t, a, b, 1] - m1
                z2 = current[t, a, b, 2] - m2
                zero_mean[t, a, b, 0] = z0
                zero_mean[t, a, b, 1] = z1
                zero_mean[t, a, b, 2] = z2
                v0 += z0 * z0
                v1 += z1 * z1
                v2 += z2 * z2
        norm[t, 0] = np.sqrt(v0 + noise)
        norm[t, 1] = np.sqrt(v1 + noise)
        norm[t, 2] = np.sqrt(v2 + noise)
        total = max(v0 + v1 + v2, np.float32(1e-12))
        weight[t, 0] = v0 / total
        weight[t, 1] = v1 / total
        weight[t, 2] = v2 / total


@_jit
def track_terms(index, dot, bg, dotness, zero_mean, norm, weight):
    """The rows ``index`` (k,) of the per-track arrays the search reads (copies, as
    ``array[index]``): the dot's and the skin's colours (k, 3), the dotness (k,), the
    zero-mean templates (k, S, S, 3) and their channel norms and weights (k, 3)."""
    k = index.shape[0]
    s = zero_mean.shape[1]
    d = np.empty((k, 3), dot.dtype)
    b = np.empty((k, 3), bg.dtype)
    f = np.empty(k, dotness.dtype)
    zm = np.empty((k, s, s, 3), zero_mean.dtype)
    nm = np.empty((k, 3), norm.dtype)
    w = np.empty((k, 3), weight.dtype)
    for q in range(k):
        t = index[q]
        f[q] = dotness[t]
        for ch in range(3):
            d[q, ch] = dot[t, ch]
            b[q, ch] = bg[t, ch]
            nm[q, ch] = norm[t, ch]
            w[q, ch] = weight[t, ch]
        zm[q] = zero_mean[t]
    return d, b, f, zm, nm, w


@_jit
def search_result(index, best, sub, cost, margin, rim, offset, ambiguity_margin):
    """The positions (k, 2) of a search's matches (the centroid, else the best pixel plus the
    dot's offset in the template (``offset`` (n, 2)); NaN where no candidate) and (k,) the flag
    of a match on the gate's rim or with a runner-up within ``ambiguity_margin``, as
    :meth:`.tracker.MarkerTracker._search` returns them."""
    k = index.shape[0]
    z = np.empty((k, 2))
    flag = np.empty(k, np.bool_)
    for q in range(k):
        for a in range(2):
            if not np.isfinite(cost[q]):
                z[q, a] = np.nan
            elif np.isfinite(sub[q, a]):
                z[q, a] = sub[q, a]
            else:
                z[q, a] = best[q, a] + offset[index[q], a]
        flag[q] = rim[q] or margin[q] < ambiguity_margin
    return z, flag


@_jit
def result(active, status, s, measured, cost_all, sigma_base2, alpha):
    """What :meth:`.tracker.MarkerTracker._result` reports of every track (n,): the position
    (n, 2) of a track not LOST (else NaN), its status (n,) uint8 (LOST when inactive), and
    where it was measured this step its cost and sigma_p = sqrt(sigma_base^2 + alpha Cost)
    (n,) (else NaN)."""
    n = active.shape[0]
    uv = np.empty((n, 2))
    st = np.empty(n, np.uint8)
    cost = np.empty(n)
    sigma = np.empty(n)
    for t in range(n):
        tracked = active[t] and status[t] != LOST
        uv[t, 0] = s[t, 0, 0] if tracked else np.nan
        uv[t, 1] = s[t, 1, 0] if tracked else np.nan
        st[t] = status[t] if active[t] else LOST
        cost[t] = cost_all[t] if measured[t] and status[t] == MEASURED else np.nan
        sigma[t] = np.sqrt(sigma_base2 + alpha * cost[t])
    return uv, st, cost, sigma


@_jit
def cost_limits(status, faint, noise_cost, normals, lost_cost, reacquire_cost,
                paired_lost_cost, paired_reacquire_cost):
    """:meth:`.tracker.MarkerTracker._cost_limits` compiled: per track (T,) of
    the (V, N) tracks flattened (``status`` (T,) after the last step), its ``lost_cost`` and
    ``reacquire_cost`` (the ``paired_`` ones for a track whose marker was measured in the other
    view of a pair the epipolar check checks: ``normals`` (V, 3), NaN rows not checked) and its
    strict limit (the limit of its next match without the ``paired_`` costs, beyond the noise
    cost ``noise_cost`` of a ``faint`` dot)."""
    n_tracks = status.shape[0]
    n_views = normals.shape[0]
    n_markers = n_tracks // n_views
    lost = np.empty(n_tracks)
    reacquire = np.empty(n_tracks)
    strict = np.empty(n_tracks)
    paired = np.zeros(n_tracks, np.bool_)
    for v in range(1, n_views):
        if np.isfinite(normals[v, 0]):
            for i in range(n_markers):
                paired[i] |= status[v * n_markers + i] == MEASURED
                paired[v * n_markers + i] |= status[i] == MEASURED
    for t in range(n_tracks):
        lost[t] = paired_lost_cost if paired[t] else lost_cost
        reacquire[t] = paired_reacquire_cost if paired[t] else reacquire_cost
        c0 = noise_cost[t] if faint[t] else 0.0
        strict[t] = c0 + (1.0 - c0) * (lost_cost if status[t] == MEASURED else reacquire_cost)
    return lost, reacquire, strict


def compile_now() -> None:
    """Compile (or load from numba's cache) the step's kernels for the tracker's argument types
    (:func:`.search_kernel.compile_now` calls it; the frame's writable and read-only kinds)."""
    if numba is None:
        return
    i1 = np.zeros(1, np.int64)
    yes = np.ones(1, bool)
    one = np.ones(1)
    p2 = np.zeros((1, 2))
    s, cov = np.zeros((1, 2, 2)), np.ones((1, 2, 3))
    status, missed = np.zeros(1, np.uint8), np.zeros(1, np.int64)
    edges = np.zeros((1, 3, 4))
    nb = np.zeros((1, 1), np.int64)
    update(s, cov, i1, p2, one)
    pred, was, g, inside, c0, limit = gate(i1, s, cov, 1.0, 1.0, 1.0, 1.0, status, yes, one,
                                           i1, edges, yes, one.copy(), 0.25, 3.0, 2.0, 15.0,
                                           4.0, one * 0.6)
    retry_centres(i1, p2, pred, one, yes, inside, was, limit, nb, 1)
    best = np.zeros((1, 2), np.int64)
    acc, lim, lose = accept(i1, p2.copy(), one.copy(), yes.copy(), best, i1, p2, one, yes,
                            best.copy(), inside, was, pred, g, c0, limit, one * 0.4, edges, yes,
                            1.5)
    held_dots(i1, p2, acc, lose, 8)
    finish(i1, i1, p2, one, acc, was, pred, g, c0, s, cov, p2.copy(), status, missed,
           one.copy(), nb, 0.25, 0.25, 4.0, 1.5, 4.0, 10, 0.3, 4.0,
           np.full((1, 1), -1, np.int64), np.zeros((1, 1, 2)), np.zeros((1, 1)))
    tpl = np.zeros((1, 3, 3, 3), np.float32)
    c3 = np.ones((1, 3), np.float32)
    result(yes, status, s, yes, one, 0.25, 4.0)
    cost_limits(status, yes, one, np.ones((1, 3)), 0.6, 0.4, 0.7, 0.5)
    track_terms(i1, c3, c3, one, tpl, c3, c3)
    search_result(i1, best, p2, one, one, yes, p2, 0.1)
    frozen = np.zeros((8, 8, 3), np.uint8)
    frozen.flags.writeable = False
    for img in (np.zeros((8, 8, 3), np.uint8), frozen):
        adapt_templates(img, -1, i1, np.full((1, 2), 4, np.int64), tpl, tpl.copy(),
                        tpl.copy(), c3, c3.copy(), 0.05, 0.01)
