"""Initialisation on the current frame: the session's first-frame layout registered to its dots.

The paper initialises the tracker semi-automatically (section 3.1 / 3.2 step 1): the user
designates every marker h_i(0) in every view of the first frame, and tracking starts there. A
tracker that starts later (restarted after a crash, started on a live camera some time after the
session was made, ``facecap process --start-frame N``) sees the head moved and turned and the
face in another expression, so those seed positions land on the wrong dots or on skin. Beyond the
paper, :func:`register_layout` finds the seed layout again in the current frame, per view:

1. the dots of the frame are detected (:func:`facecap_tracker.dots.detect_dots`);
2. the head's motion since the reference frame is, to first order, a 2D similarity in each
   view: every (seed, same-coloured dot) pair votes for the translation that would move the
   seed onto the dot; the translations most seeds agree with (within ``VOTE_TOL_PX``), and the
   identity, each start an ICP (iterative closest point): a one-to-one gated assignment of
   seeds to dots of their colour (``scipy.optimize.linear_sum_assignment``), a similarity fit
   (Umeyama), then affine fits, with a shrinking gate; a map outside ``SCALE_RANGE`` or
   mirrored is dropped, the start matching most seeds wins;
3. the expression is what remains: coarse to fine (``COHERENT_SCHEDULE``), the seeds are
   matched again around their predictions and every prediction moves by the Gaussian-weighted
   mean residual of the matched seeds near it in the layout (a smooth deformation field, the
   jaw's opening found from the chin and lips that match first); with the frame's image, the
   last rounds (``SNAP_SCHEDULE``) snap the predictions to their colour as the tracker does at
   frame 0 (the detector misses the dots of edge-on lips and dim mirrors);
4. ruler markers (static in the world while the head moves) keep their seed positions.

``Registration.uv`` is a marker's matched dot or its predicted position; the tracker snaps
there (:meth:`.tracker.MarkerTracker._register`) and starts a marker whose dot the snapping does
not find LOST: its re-acquisition picks it up near its neighbours' motion.

Pure numpy/scipy (no rclpy); positions are raw image pixels, views as
:data:`facecap_common.session.VIEWS`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from facecap_common.session import VIEWS, Session

from .dots import Dots

#: A translation vote agrees with a seed when a dot of its colour lies this close to the moved
#: seed: loose, since the head also turns and the face deforms (the sample's residual spread
#: after the mean motion is 4-7 px at frames 20-60).
VOTE_TOL_PX = 8.0
#: ICP starts from the best this many translation votes (distinct by ``VOTE_TOL_PX``).
ICP_STARTS = 6
#: ICP gates (px), one iteration each: the first fits the similarity, the rest the affine.
ICP_GATES_PX = (10.0, 7.0, 5.0, 4.0, 3.5)
#: Plausible singular values of the head's 2D map since the reference frame (the face moving
#: nearer or further, turning: the sample's and the rigs' 0.9-1.1).
SCALE_RANGE = (0.7, 1.4)
#: Fewest matched seeds for an affine fit (below: the similarity only).
MIN_AFFINE = 6
#: Non-rigid rounds (gate px, smoothing scale px in the seed layout): coarse to fine, the
#: expression's deformation field is found from the well-matched markers out.
COHERENT_SCHEDULE = ((8.0, 60.0), (8.0, 40.0), (8.0, 25.0), (8.0, 15.0), (6.0, 10.0),
                     (5.0, 10.0), (4.0, 8.0), (3.0, 8.0))
#: Rounds on snapped dots after those (with the frame's image): (gate = snap radius px, scale).
SNAP_SCHEDULE = ((4.0, 12.0), (3.0, 8.0), (3.0, 6.0))
#: Weight of 'no deformation' in the field's weighted mean: a seed with matched neighbours of
#: total weight ~1 moves half their mean residual.
COHERENT_PRIOR = 0.3
#: Gate (px) of the final assignment around each seed's predicted position: below half the
#: spacing of same-coloured dots (the lips' are ~8 px apart in the front view).
ASSIGN_GATE_PX = 3.0
#: A match is confident only when the nearest other dot of its colour is at least this much
#: further from the prediction than the matched dot (px).
AMBIGUITY_PX = 0.5
#: A dot scoring less (``ViewDots.score``: silhouette fragments mostly < 0.3) never votes.
MIN_VOTE_SCORE = 0.3
_FORBIDDEN = 1e6


@dataclass(frozen=True)
class Registration:
    """The seed layout found in one frame; V = len(VIEWS), N markers.

    uv (V, N, 2): the matched dot centre, else the predicted position (NaN where the marker has no
    seed in that view); matched (V, N) bool: a confident dot was found; transform (V, 2, 3): the
    affine map from the seeds to this frame (identity where a view has too few matches); inliers
    (V,) int: seeds matched by the global fit.
    """

    uv: np.ndarray
    matched: np.ndarray
    transform: np.ndarray
    inliers: np.ndarray


def register_layout(dots: Dots, session: Session, seeds: np.ndarray | None = None,
                    image: np.ndarray | None = None) -> Registration:
    """Register the session's seed layout ``seeds`` (V, N, 2) px, NaN where none (default
    ``session.initial_positions()``, the first-frame positions of section 3.1) to the dots of one
    frame ``dots`` (:func:`~.dots.detect_dots`). With that frame's ``image`` (H, W, 3) uint8 BGR,
    the last rounds also look for the dots the detector missed (a dim mirror image, lips close
    together) by snapping each prediction to its colour (:func:`.tracker.snap`). Deterministic."""
    seeds = session.initial_positions() if seeds is None else np.asarray(seeds, float)
    n = len(session.markers)
    ruler = np.array([m.region == "ruler" for m in session.markers], bool)
    uv = np.full((len(VIEWS), n, 2), np.nan)
    matched = np.zeros((len(VIEWS), n), bool)
    transform = np.tile(np.eye(2, 3), (len(VIEWS), 1, 1))
    inliers = np.zeros(len(VIEWS), int)
    for v, view in enumerate(VIEWS):
        have = np.isfinite(seeds[v, :, 0])
        uv[v, have] = seeds[v, have]
        if view not in dots.views or not len(dots[view]) or not have.any():
            continue
        vd = dots[view]
        colour = dots.marker_colour
        nominal = session.marker_colours()[:, ::-1].astype(np.float32)
        face = np.flatnonzero(have & ~ruler)
        if len(face):
            A, k = _global_fit(seeds[v, face], colour[face], vd.uv, vd.colour, vd.score)
            transform[v], inliers[v] = A, k
            pred = _coherent(seeds[v, face], colour[face], _apply(A, seeds[v, face]),
                             vd.uv, vd.colour)
            if image is not None:
                pred = _coherent_snapped(image, seeds[v, face], nominal[face], pred,
                                         session.tracker)
            uv[v, face] = pred
        idx = np.flatnonzero(have)
        rows, cols = _assign(uv[v, idx], colour[idx], vd.uv, vd.colour)
        uv[v, idx[rows]] = vd.uv[cols]
        matched[v, idx[rows]] = True
    return Registration(uv, matched, transform, inliers)


# ---------------------------------------------------------------------------------- helpers
def _apply(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(k, 2) image of the points ``p`` (k, 2) under the affine ``A`` (2, 3)."""
    return p @ A[:, :2].T + A[:, 2]


def _nearest_same_colour(p, pcol, d, dcol, k=1):
    """Distances (n, k) and indices (n, k) of the ``k`` nearest dots ``d`` (m, 2) of each point's
    colour (inf / -1 where fewer)."""
    dist = np.full((len(p), k), np.inf)
    ind = np.full((len(p), k), -1)
    for c in np.unique(pcol):
        mine, theirs = np.flatnonzero(pcol == c), np.flatnonzero(dcol == c)
        if not len(theirs) or not len(mine):
            continue
        dd, ii = cKDTree(d[theirs]).query(p[mine], k=k)
        dd, ii = dd.reshape(len(mine), k), ii.reshape(len(mine), k)
        ok = np.isfinite(dd)
        dist[mine] = dd
        ind[mine] = np.where(ok, theirs[np.minimum(ii, len(theirs) - 1)], -1)
    return dist, ind


def _votes(s, scol, d, dcol, dscore) -> np.ndarray:
    """The translations (H, 2) that seeds ``s`` agree with most, best first: every (seed,
    same-coloured dot) pair proposes d - s, scored by the seeds with a dot of their colour within
    ``VOTE_TOL_PX`` after that translation."""
    good = dscore >= MIN_VOTE_SCORE
    same = (scol[:, None] == dcol[None]) & good[None]                   # (n, m)
    si, di = np.nonzero(same)
    t = d[di] - s[si]                                                   # (H, 2)
    if not len(t):
        return np.zeros((1, 2))
    moved = s[None] + t[:, None]                                        # (H, n, 2)
    dist, _ = _nearest_same_colour(moved.reshape(-1, 2), np.tile(scol, len(t)), d[good],
                                   dcol[good])
    dist = dist.reshape(len(t), len(s))
    score = np.clip(1.0 - dist / VOTE_TOL_PX, 0.0, None).sum(axis=1)
    order = np.lexsort((t[:, 1], t[:, 0], -score))                      # deterministic ties
    picked: list = []
    for h in order:
        if all(np.linalg.norm(t[h] - t[q]) > VOTE_TOL_PX for q in picked):
            picked.append(h)
            if len(picked) == ICP_STARTS:
                break
    return np.concatenate([t[picked], np.zeros((1, 2))])                # and the identity


def _similarity(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The least-squares similarity (2, 3) taking ``p`` (k, 2) to ``q`` (k, 2) (Umeyama)."""
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    a, b = p - mp, q - mq
    u, s, vt = np.linalg.svd(b.T @ a)
    sign = np.diag([1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    R = u @ sign @ vt
    scale = np.trace(np.diag(s) @ sign) / max(np.sum(a ** 2), 1e-12)
    return np.hstack([scale * R, (mq - scale * R @ mp)[:, None]])


def _affine(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The least-squares affine map (2, 3) taking ``p`` (k, 2) to ``q`` (k, 2)."""
    X = np.hstack([p, np.ones((len(p), 1))])
    sol, *_ = np.linalg.lstsq(X, q, rcond=None)
    return sol.T


def _icp(s, scol, d, dcol, t0) -> tuple:
    """ICP from the translation ``t0``: (affine (2, 3), matched count, mean residual px); one
    to one (:func:`_assign`), an implausible map (``SCALE_RANGE``, a mirror flip) ends it with
    no match."""
    A = np.hstack([np.eye(2), t0[:, None]])
    k, resid = 0, np.inf
    for it, gate in enumerate(ICP_GATES_PX):
        rows, cols = _assign(_apply(A, s), scol, d, dcol, gate)
        if len(rows) < 2:
            return A, 0, np.inf
        p, q = s[rows], d[cols]
        A = _affine(p, q) if it and len(rows) >= MIN_AFFINE else _similarity(p, q)
        sv = np.linalg.svd(A[:, :2], compute_uv=False)
        if sv.min() < SCALE_RANGE[0] or sv.max() > SCALE_RANGE[1] \
                or np.linalg.det(A[:, :2]) <= 0:
            return A, 0, np.inf
        k, resid = len(rows), float(np.linalg.norm(_apply(A, p) - q, axis=1).mean())
    return A, k, resid


def _global_fit(s, scol, d, dcol, dscore) -> tuple:
    """The best ICP over the translation votes: (affine (2, 3), matched seeds)."""
    best = (np.eye(2, 3), 0, np.inf)
    for t0 in _votes(s, scol, d, dcol, dscore):
        A, k, r = _icp(s, scol, d, dcol, t0)
        if (k, -r) > (best[1], -best[2]):
            best = (A, k, r)
    return best[0], best[1]


def _coherent(s, scol, pred, d, dcol) -> np.ndarray:
    """Non-rigid refinement of the predictions ``pred`` (k, 2) of seeds ``s`` (k, 2): per round of
    ``COHERENT_SCHEDULE`` (gate px, smoothing px), match to the same-coloured dots ``d`` (m, 2)
    (:func:`_assign` at that gate) and move every prediction by the Gaussian-weighted mean
    residual of the matched seeds around it in the seed layout (a smooth deformation field: the
    expression moves neighbouring markers together), shrunk toward zero where few are near."""
    for gate, scale in COHERENT_SCHEDULE:
        rows, cols = _assign(pred, scol, d, dcol, gate)
        if not len(rows):
            break
        resid = d[cols] - pred[rows]                                   # (r, 2)
        d2 = np.sum((s[:, None] - s[rows][None]) ** 2, axis=2)         # (k, r)
        w = np.exp(-0.5 * d2 / scale ** 2)
        pred = pred + (w @ resid) / (w.sum(axis=1) + COHERENT_PRIOR)[:, None]
    return pred


def _coherent_snapped(image, s, nominal, pred, config) -> np.ndarray:
    """:func:`_coherent`'s last rounds (``SNAP_SCHEDULE``) on the dots snapped near each
    prediction ``pred`` (k, 2) of seeds ``s`` (k, 2) with their nominal colours (k, 3) BGR
    (:func:`.tracker.snap`, the tracker's own initial snapping) instead of the detected ones; a
    dot two predictions snap to is neither's."""
    from .tracker import snap                    # tracker imports this module
    for gate, scale in SNAP_SCHEDULE:
        ok = np.isfinite(pred).all(axis=1)
        q, found = snap(image, np.where(ok[:, None], pred, 0.0), nominal, int(np.ceil(gate)),
                        int(config.centroid_px))
        found &= ok & (np.linalg.norm(q - pred, axis=1) <= gate)
        dd = np.linalg.norm(q[:, None] - q[None], axis=2)
        np.fill_diagonal(dd, np.inf)
        found &= ~((dd < config.min_separation_px) & found[None]).any(axis=1)
        rows = np.flatnonzero(found)
        if not len(rows):
            break
        resid = q[rows] - pred[rows]
        d2 = np.sum((s[:, None] - s[rows][None]) ** 2, axis=2)
        w = np.exp(-0.5 * d2 / scale ** 2)
        pred = pred + (w @ resid) / (w.sum(axis=1) + COHERENT_PRIOR)[:, None]
    return pred


def _assign(p, pcol, d, dcol, gate: float = None) -> tuple:
    """Confident pairs (rows, cols) of points ``p`` (k, 2) and same-coloured dots ``d`` (m, 2):
    one global assignment on the distances gated at ``gate`` (default ``ASSIGN_GATE_PX``), a
    point whose runner-up dot of its colour lies within ``AMBIGUITY_PX`` of the matched one's
    distance dropped."""
    gate = ASSIGN_GATE_PX if gate is None else gate
    ok = np.isfinite(p).all(axis=1)
    if not ok.any() or not len(d):
        return np.zeros(0, int), np.zeros(0, int)
    dist = np.linalg.norm(p[:, None] - d[None], axis=2)
    dist = np.where((pcol[:, None] == dcol[None]) & ok[:, None], dist, np.inf)
    cost = np.where(dist <= gate, dist, _FORBIDDEN)
    rows, cols = linear_sum_assignment(cost)
    keep = cost[rows, cols] <= gate
    rows, cols = rows[keep], cols[keep]
    second = np.partition(dist[rows], 1, axis=1)[:, 1] if dist.shape[1] > 1 \
        else np.full(len(rows), np.inf)
    clear = second - dist[rows, cols] >= AMBIGUITY_PX
    return rows[clear], cols[clear]
