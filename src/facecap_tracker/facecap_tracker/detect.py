"""Labelling the detected dots against a session's marker layout, or proposing a layout.

Beyond the paper (section 3.2, step 1: the user designates each marker h_i(0) in every view):

* :func:`label_dots` snaps the positions a user clicked (1-2 px off) to the dots
  :func:`~.dots.detect_dots` found: per view, one global assignment
  (``scipy.optimize.linear_sum_assignment``) of markers to dots on a cost of distance plus colour
  difference, gated so that a far dot is never taken. A marker whose dot was not found and a dot
  no marker claims are reported, not guessed.
* :func:`propose_mirrors` proposes the mirror-view positions of markers placed only in the front
  view (a new rig: the user clicks the front view only). A mirror view is the image of a virtual
  camera, the real camera reflected in the mirror plane (section 4.1). A point X and its
  reflection X' differ by a multiple of the plane normal n, so their images p and m lie on one
  line through the *mirror epipole* e = K n (the image of the normal's direction), and
  ``m - e = k (p - e)`` with k = z / z' > 0 the ratio of the point's depth to its reflection's.
  Every marker's front and mirror images are thus collinear with one point e (the mirror's
  epipolar pencil; for mirrors beside the head e is far to the side, which is why vertical
  order is nearly preserved and horizontal order reversed). e is found by RANSAC over pairs of
  same-coloured front markers and mirror dots; k varies smoothly over the face (it follows the
  depth) and is fitted as a cubic in the front position; each marker then takes the mirror
  dot of its colour nearest its predicted position (perpendicular distance to its epipolar line
  and along-line distance to the fitted k), again by a gated global assignment. Against
  confident wrong proposals (a marker the mirror sees edge-on or not at all, whose line meets
  another marker's dot): one physical dot (a dot and its JPEG colour fragments, a *site*) is
  one marker's; the first fit uses only unambiguous pairs; a paired marker's k is predicted
  leave-one-out with the cubic's own uncertainty, and a vague prediction (extrapolated) counts
  as weaker evidence (docs/detect.md).

Both are pure (no rclpy) and take/return plain arrays, for the ``facecap detect`` verb and the
browser set-up page (issue 11). Positions are raw image pixels; views are indexed as
:data:`facecap_common.session.VIEWS`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares, linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from facecap_common.session import VIEWS, Session

from .dots import Dots
from .epipolar import epipolar_distance

# ------------------------------------------------------------------------------- labelling
#: A clicked position is 1-2 px off its dot (issue 5); a dot further than this from it is
#: another marker's. The rig's densest dots (the lips) are ~8 px apart in the front view.
LABEL_GATE_PX = 5.0
#: Scale of the click error, for the labelling confidence (a posterior over the candidates).
CLICK_SIGMA_PX = 1.5
#: Chromaticity difference (r, g, b over their sum) that costs as much as the gate: two palette
#: colours further apart than this never stand in for each other (the rig's palette: >= 0.25).
COLOUR_TOLERANCE = 0.12
#: Cost of a forbidden pair in the assignment (never chosen when any allowed pair exists).
_FORBIDDEN = 1e6

# -------------------------------------------------------------------------------- proposals
#: Distance (px) of a mirror dot from a front marker's epipolar line that counts it as
#: consistent with a hypothesised epipole: detected centres are ~0.1 px accurate (docs/detect.md)
#: and the epipole itself is uncertain; lens distortion is removed first.
EPIPOLAR_TOL_PX = 1.5
#: Plausible range of k = z / z' (front depth over mirror-image depth). The mirror image of a face
#: beside a mirror is further from the camera than the face (k < 1; the rig: 0.8-1.0); the range
#: leaves room for other layouts and rejects hypotheses whose epipole lies among the points.
K_RANGE = (0.3, 1.6)
#: RANSAC hypotheses (pairs of candidate pairs). With ~60 markers, 5 colours and 60 % of the
#: markers seen in a mirror, a sample is all-correct with p ~ 0.008: 3000 samples miss with
#: probability < 1e-10.
RANSAC_HYPOTHESES = 3000
RANSAC_SEED = 0x6d6972               # deterministic ("mir")
#: Smallest along-line scale (px) of the k-model's prediction: the cubic cannot follow the
#: nose's and lips' relief better than a few pixels.
ALONG_SIGMA_MIN_PX = 2.5
#: Normalised cost (sigma units, perpendicular and along-line combined) beyond which a mirror dot
#: is not taken for a marker.
PROPOSAL_GATE = 3.0
#: Assignment / k-model refits after the RANSAC initialisation.
REFINE_ITERATIONS = 3
#: Confidence of a proposal that only its epipolar line supports (the along-line k-model does not
#: fit it): at most this, so a default review threshold of LINE_ONLY_CONFIDENCE keeps it out of a
#: written session and the user confirms it.
LINE_ONLY_CONFIDENCE = 0.5
#: Dots scoring less are never proposed (``ViewDots.score``). 0 by default: the score's
#: closure term also lowers real dots on a silhouette (an ear's rim, a cheek seen edge-on in a
#: near-profile mirror), and the epipolar and k-model gates already reject most fragments
#: (measured with 0.1: 1-3 markers of a profile90 mirror view lost, for one wrong proposal of
#: ~50 saved on bags/sample.mcap).
PROPOSAL_MIN_SCORE = 0.0
#: Dots closer than this share of the measured dot diameter are one physical dot (a site): JPEG's
#: 4:2:0 chroma splits a dot of one palette colour into blobs of two (blue and magenta, yellow
#: and red) whose centres lie <= 1.43 px apart on the rig, while two markers' dots are >= 1.82 px
#: apart even edge-on (measured over both rigs, seeds 0-1, frames 0/20/40; diameter 4.26 px).
SITE_FRACTION = 0.38
#: Largest leverage of a pair in the leave-one-out prediction of its k (a pair alone in its
#: corner of the face has leverage near 1; its own k then says nothing about the others').
MAX_LEVERAGE = 0.95
#: Fewest consistent pairs for a proposal at all (the cubic k-model has 10 coefficients).
MIN_PAIRS = 12


@dataclass(frozen=True)
class Labelling:
    """Markers matched to the dots of one frame; V = len(VIEWS), N markers.

    uv (V, N, 2): the labelled dot centre, NaN where the marker has no dot in that view;
    dot (V, N) int: index of that dot in ``dots[view]``, -1 if none;
    given (V, N, 2): the position the marker was matched from (clicked), NaN where none;
    moved_px (V, N): |uv - given|, NaN where either is missing;
    confidence (V, N) in [0, 1]: posterior that the dot is this marker's (against the other
    candidates and against no dot), NaN where no dot;
    proposed (V, N) bool: the position was proposed (no given position in that view).
    """

    uv: np.ndarray
    dot: np.ndarray
    given: np.ndarray
    moved_px: np.ndarray
    confidence: np.ndarray
    proposed: np.ndarray

    def unmatched_markers(self, view: str) -> np.ndarray:
        """Indices of markers with a given position in ``view`` but no dot."""
        v = VIEWS.index(view)
        return np.flatnonzero(np.isfinite(self.given[v, :, 0]) & (self.dot[v] < 0))

    def unmatched_dots(self, view: str, dots: Dots) -> np.ndarray:
        """Indices of the dots of ``view`` that no marker took."""
        taken = np.zeros(len(dots[view]), bool)
        d = self.dot[VIEWS.index(view)]
        taken[d[d >= 0]] = True
        return np.flatnonzero(~taken)

    def to_json(self, session: Session) -> list[dict]:
        """Per marker (session order) a JSON-ready mapping: name and, per view with a position,
        {uv, dot, given, moved_px, confidence, proposed} (None where missing)."""
        def num(x):
            return None if not np.isfinite(x) else round(float(x), 4)

        out = []
        for i, m in enumerate(session.markers):
            views = {}
            for v, view in enumerate(VIEWS):
                if self.dot[v, i] < 0 and not np.isfinite(self.given[v, i, 0]):
                    continue
                views[view] = {
                    "uv": None if self.dot[v, i] < 0 else [num(c) for c in self.uv[v, i]],
                    "dot": int(self.dot[v, i]),
                    "given": None if not np.isfinite(self.given[v, i, 0])
                    else [num(c) for c in self.given[v, i]],
                    "moved_px": num(self.moved_px[v, i]),
                    "confidence": num(self.confidence[v, i]),
                    "proposed": bool(self.proposed[v, i])}
            out.append({"name": m.name, "views": views})
        return out

    def summary(self, dots: Dots) -> dict:
        """Per view: dots found, markers labelled, proposed, unmatched markers and dots, the
        largest correction (px)."""
        out = {}
        for view in dots.views:
            v = VIEWS.index(view)
            moved = self.moved_px[v]
            out[view] = {
                "dots": len(dots[view]),
                "labelled": int((self.dot[v] >= 0).sum()),
                "proposed": int((self.proposed[v] & (self.dot[v] >= 0)).sum()),
                "unmatched_markers": int(len(self.unmatched_markers(view))),
                "unmatched_dots": int(len(self.unmatched_dots(view, dots))),
                "max_moved_px": float(np.nanmax(moved)) if np.isfinite(moved).any() else 0.0,
            }
        return out


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, float)
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1.0)


def _colour_cost(dots: Dots, view: str, markers: np.ndarray) -> np.ndarray:
    """(len(markers), M) chromaticity difference between each marker's colour and the palette
    colour of each dot of ``view``, in units of COLOUR_TOLERANCE."""
    chroma = _chromaticity(dots.palette_rgb)
    mc = chroma[dots.marker_colour[markers]]                       # (n, 3)
    dc = chroma[dots[view].colour]                                  # (M, 3)
    return np.linalg.norm(mc[:, None] - dc[None], axis=2) / COLOUR_TOLERANCE


def _posterior(cost: np.ndarray, rows: np.ndarray, cols: np.ndarray, gate: float,
               sigma: float) -> np.ndarray:
    """Confidence of each assigned (row, col) of ``cost`` (n, M): with likelihoods
    exp(-c^2 / 2 sigma^2) and 'nothing' at the gate's cost, the probability that the marker's dot
    is this one (against its other candidate dots) times the probability that the dot is this
    marker's (against the other markers that could claim it): a dot two markers compete for is
    not confidently either's."""
    lik = np.exp(-0.5 * (np.minimum(cost, 10 * gate) / sigma) ** 2)
    none = np.exp(-0.5 * (gate / sigma) ** 2)
    mine = lik[rows, cols]
    return mine / (lik[rows].sum(axis=1) + none) * mine / (lik[:, cols].sum(axis=0) + none)


def _assign(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Global assignment on ``cost`` (n, M); pairs above ``gate`` are dropped."""
    if cost.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    c = np.where(cost <= gate, cost, _FORBIDDEN)
    rows, cols = linear_sum_assignment(c)
    ok = c[rows, cols] <= gate
    return rows[ok], cols[ok]


def empty_labelling(n_markers: int) -> Labelling:
    V = len(VIEWS)
    nan2 = np.full((V, n_markers, 2), np.nan)
    return Labelling(nan2.copy(), np.full((V, n_markers), -1), nan2.copy(),
                     np.full((V, n_markers), np.nan), np.full((V, n_markers), np.nan),
                     np.zeros((V, n_markers), bool))


def label_dots(dots: Dots, session: Session, positions: np.ndarray | None = None, *,
               gate_px: float = LABEL_GATE_PX) -> Labelling:
    """Match each marker with a position in a view to the dot of its colour nearest it.

    positions (V, N, 2) px, NaN where a marker is not placed; default the session's initial
    positions (``session.initial_positions()``). One global assignment per view on the cost
    ``distance + gate_px * colour difference / COLOUR_TOLERANCE``, pairs above ``gate_px`` never
    taken."""
    given = session.initial_positions() if positions is None else np.asarray(positions, float)
    n = len(session.markers)
    if given.shape != (len(VIEWS), n, 2):
        raise ValueError(f"positions must be (V, N, 2) = ({len(VIEWS)}, {n}, 2), got "
                         f"{given.shape}")
    out = empty_labelling(n)
    out.given[:] = given
    for view in dots.views:
        v = VIEWS.index(view)
        markers = np.flatnonzero(np.isfinite(given[v, :, 0]))
        vd = dots[view]
        if not len(markers) or not len(vd):
            continue
        dist = np.linalg.norm(given[v, markers][:, None] - vd.uv[None], axis=2)
        cost = dist + gate_px * _colour_cost(dots, view, markers)
        rows, cols = _assign(cost, gate_px)
        i = markers[rows]
        out.uv[v, i] = vd.uv[cols]
        out.dot[v, i] = cols
        out.moved_px[v, i] = dist[rows, cols]
        out.confidence[v, i] = _posterior(cost, rows, cols, gate_px, CLICK_SIGMA_PX)
    return out


# -------------------------------------------------------------------------------- proposals
@dataclass(frozen=True)
class MirrorFit:
    """The epipolar model of one mirror view (undistorted pixels).

    epipole (3,) homogeneous; the k-model
    k(p) = [1, x, y, x^2, xy, y^2, x^3, x^2 y, x y^2, y^3] . k_coef with
    (x, y) = (p - k_centre) / k_scale; along_sigma_px its along-line scale; pairs: the
    correspondences it was fitted to; support: share of the front markers with a same-coloured
    mirror dot on their epipolar line (a quality figure: ~0.6-0.7 on the rig's clean frame, the
    share of markers a mirror sees)."""

    epipole: np.ndarray
    k_coef: np.ndarray
    k_centre: np.ndarray
    k_scale: float
    along_sigma_px: float
    pairs: int
    support: float

    def predict(self, session: Session, front_uv: np.ndarray) -> np.ndarray:
        """Predicted raw mirror positions (M, 2) of markers at raw front positions (M, 2):
        m = e + k(p) (p - e), distortion removed and re-applied (e.g. to show where to look
        for a marker's mirror image)."""
        p = _undistort(session, front_uv)
        k = _k_design(p, self.k_centre, self.k_scale) @ self.k_coef
        e = self.epipole
        if abs(e[2]) > 1e-12:
            m = e[:2] / e[2] + k[:, None] * (p - e[:2] / e[2])
        else:                                       # epipole at infinity: parallel lines
            m = p + (k[:, None] - 1.0) * e[:2]
        return _distort(session, m)


def _undistort(session: Session, uv: np.ndarray) -> np.ndarray:
    """Undistorted pixel positions (M, 2) of raw ones (M, 2) (pinhole with the same K)."""
    cam = session.camera
    uv = np.asarray(uv, float).reshape(-1, 2)
    if not len(uv) or not np.any(cam.D):
        return uv.copy()
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.D, P=cam.K).reshape(-1, 2)


def _distort(session: Session, uv: np.ndarray) -> np.ndarray:
    """Raw pixel positions (M, 2) of undistorted ones (M, 2): the inverse of :func:`_undistort`."""
    cam = session.camera
    uv = np.asarray(uv, float).reshape(-1, 2)
    if not len(uv) or not np.any(cam.D):
        return uv.copy()
    xy = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    pts = np.hstack([xy, np.ones((len(xy), 1))])
    out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
    return out.reshape(-1, 2)


def _h(uv: np.ndarray) -> np.ndarray:
    return np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)


def _line_geometry(e: np.ndarray, p: np.ndarray, m: np.ndarray):
    """Perpendicular distance of m from the line through e and p, and k with m - e = k (p - e)
    along it. e (..., 3) homogeneous, p (..., 2), m (..., 2), broadcast. An epipole at infinity
    (e[2] = 0) gives parallel lines and k = 1 + offset (no scaling)."""
    perp = epipolar_distance(p, m, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = e[..., 2]
        finite = np.abs(w) > 1e-12
        ef = e[..., :2] / np.where(finite, w, 1.0)[..., None]
        dp = p - ef
        k = np.einsum("...i,...i->...", m - ef, dp) / np.einsum("...i,...i->...", dp, dp)
        r = np.sqrt(np.einsum("...i,...i->...", dp, dp))
    k = np.where(finite, k, 1.0)
    r = np.where(finite, r, np.inf)
    return perp, k, r


def _k_design(p: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """(M, 10) cubic design matrix of front positions p (M, 2)."""
    x, y = ((p - centre) / scale).T
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y,
                     x ** 3, x * x * y, x * y * y, y ** 3], 1)


def _ransac_epipole(p: np.ndarray, pcol: np.ndarray, m: np.ndarray, mcol: np.ndarray,
                    rng: np.random.Generator):
    """Best epipole (3,) for front points p (N, 2) of colours pcol (N,) and mirror dots m (M, 2)
    of colours mcol (M,), and the share of front points with a consistent dot; None if no
    hypothesis is valid."""
    ci, cj = np.nonzero(pcol[:, None] == mcol[None])               # candidate pairs
    if len(ci) < 2:
        return None, 0.0
    s = rng.integers(0, len(ci), size=(RANSAC_HYPOTHESES, 2))
    a, b = s[:, 0], s[:, 1]
    ok = (ci[a] != ci[b]) & (cj[a] != cj[b])
    a, b = a[ok], b[ok]
    l1 = np.cross(_h(p[ci[a]]), _h(m[cj[a]]))
    l2 = np.cross(_h(p[ci[b]]), _h(m[cj[b]]))
    e = np.cross(l1, l2)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    _, k1, _ = _line_geometry(e, p[ci[a]], m[cj[a]])
    _, k2, _ = _line_geometry(e, p[ci[b]], m[cj[b]])
    valid = (k1 > K_RANGE[0]) & (k1 < K_RANGE[1]) & (k2 > K_RANGE[0]) & (k2 < K_RANGE[1])
    e = e[valid]
    if not len(e):
        return None, 0.0
    same = pcol[:, None] == mcol[None]                              # (N, M)
    best_cost, best_e, best_support = np.inf, None, 0.0
    for chunk in np.array_split(e, max(1, len(e) // 200)):
        perp, k, _ = _line_geometry(chunk[:, None, None, :], p[None, :, None, :],
                                    m[None, None, :, :])           # (H, N, M)
        good = same[None] & (k > K_RANGE[0]) & (k < K_RANGE[1])
        d = np.where(good, perp, np.inf).min(axis=2)                # (H, N)
        cost = np.minimum(d, EPIPOLAR_TOL_PX) ** 2                  # truncated (MSAC)
        total = cost.sum(axis=1)
        h = int(np.argmin(total))
        if total[h] < best_cost:
            best_cost, best_e = total[h], chunk[h]
            best_support = float((d[h] < EPIPOLAR_TOL_PX).mean())
    return best_e, best_support


def _refine_epipole(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Least-squares epipole (3,) of the lines through pairs p (K, 2) -> m (K, 2): the point
    nearest to all lines (smallest singular vector of the stacked unit lines)."""
    lines = np.cross(_h(p), _h(m))
    lines /= np.hypot(lines[:, 0], lines[:, 1])[:, None]
    _, _, vt = np.linalg.svd(lines)
    e = vt[-1]
    return e / np.linalg.norm(e)


@dataclass(frozen=True)
class _KModel:
    """The fitted k-model and what its uncertainty needs: coef (10,), centre (2,), scale; sigma
    (px) the along-line scale of a pair's residual; cov (10, 10) = (A^T W A)^-1 with W the
    fit's final weights (px^2 per unit k^2, robust weights included), so that the prediction
    at a front point with design row a and along-line scale r px has variance
    sigma^2 r^2 a^T cov a (px^2); k (K,) and w (K,) the pairs' k and weights."""

    coef: np.ndarray
    centre: np.ndarray
    scale: float
    sigma: float
    cov: np.ndarray
    k: np.ndarray
    w: np.ndarray


def _fit_k(p: np.ndarray, m: np.ndarray):
    """(epipole (3,), :class:`_KModel`) of corresponding undistorted points p, m (K, 2)."""
    e = _refine_epipole(p, m)
    _, k, r = _line_geometry(e, p, m)
    centre, scale = p.mean(axis=0), max(float(np.ptp(p, axis=0).max()), 1.0)
    A = _k_design(p, centre, scale)
    weight = np.where(np.isfinite(r), r, 1.0)                      # along-line px per unit k
    coef0 = np.linalg.lstsq(A * weight[:, None], k * weight, rcond=None)[0]
    fit = least_squares(lambda c: (A @ c - k) * weight, coef0, loss="soft_l1",
                        f_scale=ALONG_SIGMA_MIN_PX)
    resid = (A @ fit.x - k) * weight
    sigma = max(ALONG_SIGMA_MIN_PX, 1.4826 * float(np.median(np.abs(resid))))
    # soft-L1's effective weights at the solution (1 / sqrt(1 + (r / f)^2))
    w = weight ** 2 / np.sqrt(1.0 + (resid / ALONG_SIGMA_MIN_PX) ** 2)
    cov = np.linalg.pinv(A.T @ (A * w[:, None]))
    return e, _KModel(fit.x, centre, scale, sigma, cov, k, w)


def fit_mirror(p: np.ndarray, m: np.ndarray):
    """Fit the epipolar model to corresponding undistorted front points p (K, 2) and mirror
    points m (K, 2): the least-squares epipole, then the cubic k-model (robust, soft-L1).
    Returns (epipole (3,), (k_coef (10,), k_centre (2,), k_scale), along_sigma_px)."""
    e, km = _fit_k(p, m)
    return e, (km.coef, km.centre, km.scale), km.sigma


def _k_predict(km: _KModel, p: np.ndarray, r: np.ndarray, rows: np.ndarray):
    """k predicted at front points p (N, 2) with along-line scales r (N,) px, and the along-line
    sigma (N,) px of a dot against it. A marker among the fit's pairs (``rows`` (K,), in the
    fit's order) is predicted *without its own pair* (leave-one-out: k - (k - k_hat) / (1 - h),
    h its leverage), so that a wrong pair cannot pull the cubic onto itself and confirm itself;
    the sigma adds the fit's own uncertainty there, sigma^2 (1 + r^2 a^T cov a), which is large
    where the cubic extrapolates (beyond the markers the mirror sees: the far side of the face,
    whose markers face away from the mirror)."""
    A = _k_design(p, km.centre, km.scale)
    k_hat = A @ km.coef
    q = np.einsum("ni,ij,nj->n", A, km.cov, A)                      # a^T cov a
    r = np.where(np.isfinite(r), r, 1.0)
    g = r ** 2 * q
    h = np.minimum(km.w * q[rows], MAX_LEVERAGE)
    k_hat[rows] -= h * (km.k - k_hat[rows]) / (1.0 - h)
    g[rows] /= 1.0 - h
    return k_hat, km.sigma * np.sqrt(1.0 + g)


def _sites(uv: np.ndarray, radius: float) -> tuple[np.ndarray, int]:
    """Physical dots of one view: dots (M, 2) closer than ``radius`` are one site (a JPEG colour
    fragment beside its dot). Returns the site of each dot (M,) and the number of sites."""
    if not len(uv):
        return np.zeros(0, int), 0
    near = np.linalg.norm(uv[:, None] - uv[None], axis=2) < radius
    n, site = connected_components(csr_matrix(near), directed=False)
    return site, n


def _site_cost(cost: np.ndarray, site: np.ndarray, n_sites: int):
    """Per marker and site (N, S) the cheapest of the site's dots in ``cost`` (N, M), and that
    dot's index (N, S)."""
    n = cost.shape[0]
    cs = np.full((n, n_sites), np.inf)
    np.minimum.at(cs, (slice(None), site), cost)
    j = np.where(cost == cs[:, site], np.arange(cost.shape[1])[None], cost.shape[1])
    best = np.full((n, n_sites), cost.shape[1])
    np.minimum.at(best, (slice(None), site), j)
    return cs, best


def propose_mirrors(dots: Dots, session: Session, labelling: Labelling, *,
                    replace_given: bool = False,
                    min_score: float = PROPOSAL_MIN_SCORE) -> tuple[Labelling, dict]:
    """Propose mirror-view positions for markers labelled in the front view but not in a mirror.

    ``replace_given``: ignore the positions given in the mirror views (propose every marker),
    e.g. to check a hand-made layout; ``min_score``: dots scoring less are never proposed (see
    :class:`~.dots.ViewDots`). Returns the labelling with the proposals added (proposed
    True, confidence the posterior over the candidate dots) and, per mirror view, the
    :class:`MirrorFit` used (or None where no consistent layout was found)."""
    f = VIEWS.index("front")
    front = np.isfinite(labelling.uv[f, :, 0])
    out = Labelling(labelling.uv.copy(), labelling.dot.copy(), labelling.given.copy(),
                    labelling.moved_px.copy(), labelling.confidence.copy(),
                    labelling.proposed.copy())
    fits = {}
    rng = np.random.default_rng(RANSAC_SEED)
    for view in VIEWS[1:]:
        if view not in dots.views or not len(dots[view]) or front.sum() < MIN_PAIRS:
            fits[view] = None
            continue
        v = VIEWS.index(view)
        if replace_given:
            given = out.given[v].copy()
            out.uv[v], out.dot[v] = np.nan, -1
            out.moved_px[v], out.confidence[v] = np.nan, np.nan
            out.given[v] = np.nan
        vd = dots[view]
        fi = np.flatnonzero(front)
        p = _undistort(session, out.uv[f, fi])
        m = _undistort(session, vd.uv)
        pcol = dots.marker_colour[fi]
        known = out.dot[v, fi] >= 0                                 # labelled in both views
        usable = vd.score >= min_score                              # not a silhouette fragment
        if known.sum() >= MIN_PAIRS:
            e = _refine_epipole(p[known], m[out.dot[v, fi[known]]])
        else:
            e, _ = _ransac_epipole(p, pcol, m[usable], vd.colour[usable], rng)
        if e is None:
            fits[view] = None
            continue
        # one physical dot, one marker: a dot and its colour fragments form a site, which the
        # assignments give to one marker at most and over which the confidence is computed
        site, n_sites = _sites(vd.uv, SITE_FRACTION * dots.diameter_px)
        # initial pairs, from the epipolar lines alone: the unambiguous ones (a single
        # same-colour site near the marker's line, near no other marker's line), so that the
        # first k-model is not bent by a guess between two (an edge-on marker whose line meets
        # a neighbour's dot); a global assignment only if they are too few
        perp, k, r = _line_geometry(e[None, None], p[:, None], m[None])
        same = (pcol[:, None] == vd.colour[None]) & usable[None]
        allowed = same & (k > K_RANGE[0]) & (k < K_RANGE[1])
        d, best = _site_cost(np.where(allowed, perp, np.inf), site, n_sites)
        near = d < EPIPOLAR_TOL_PX
        rows, scols = np.nonzero(near & (near.sum(axis=1) == 1)[:, None]
                                 & (near.sum(axis=0) == 1)[None])
        if len(rows) < MIN_PAIRS:
            rows, scols = _assign(d, EPIPOLAR_TOL_PX)
        cols = best[rows, scols]
        if len(rows) < MIN_PAIRS:
            fits[view] = None
            continue
        target = ~known                                             # markers to propose
        free = np.ones(len(vd), bool)
        free[out.dot[v, fi[known]]] = False
        # a dot near a position the user gave in this view is accounted for by that click (its
        # marker's dot, or a JPEG colour fragment of it): never proposed for another marker
        clicks = out.given[v][np.isfinite(out.given[v, :, 0])]
        if len(clicks):
            free &= np.linalg.norm(vd.uv[:, None] - clicks[None], axis=2).min(axis=1) \
                > LABEL_GATE_PX
        free_site = np.ones(n_sites, bool)
        np.logical_and.at(free_site, site, free)
        free = free_site[site]
        known_site = site[out.dot[v, fi[known]]]
        for _ in range(REFINE_ITERATIONS):
            e, km = _fit_k(p[rows], m[cols])
            perp, k, r = _line_geometry(e[None, None], p[:, None], m[None])
            allowed = same & (k > K_RANGE[0]) & (k < K_RANGE[1])
            k_hat, along_sigma = _k_predict(km, p, r[:, 0], rows)
            along = (k - k_hat[:, None]) * np.where(np.isfinite(r), r, 1.0)
            # the Gaussian's normaliser, 2 ln(sigma_i / sigma): a vague prediction (the cubic
            # extrapolating) is weaker evidence than a sharp one at the same distance in sigmas,
            # so it loses a dot two markers could take and its confidence is lower
            vague = 2.0 * np.log(along_sigma / km.sigma)[:, None]
            cost = np.sqrt((perp / EPIPOLAR_TOL_PX) ** 2 + (along / along_sigma[:, None]) ** 2
                           + vague) + PROPOSAL_GATE * _colour_cost(dots, view, fi)
            cost = np.where(allowed, cost, _FORBIDDEN)
            cs, best = _site_cost(cost, site, n_sites)
            # all front markers against all sites: the known pairs keep their dots
            c = cs.copy()
            c[known] = _FORBIDDEN
            c[known, known_site] = 0.0
            rows, scols = _assign(c, PROPOSAL_GATE)
            cols = best[rows, scols]
            cols[known[rows]] = out.dot[v, fi[rows[known[rows]]]]
        coef, centre, scale, sigma = km.coef, km.centre, km.scale, km.sigma
        support = float(np.mean(np.where(allowed, perp, np.inf).min(axis=1) < EPIPOLAR_TOL_PX))
        fits[view] = MirrorFit(e, coef, centre, scale, sigma, len(rows), support)
        new = target[rows] & free[cols]
        ti, tj = rows[new], cols[new]
        idx = fi[ti]
        out.uv[v, idx] = vd.uv[tj]
        out.dot[v, idx] = tj
        out.proposed[v, idx] = True
        cand = np.where(free_site[None], cs, _FORBIDDEN)
        out.confidence[v, idx] = _posterior(cand, ti, site[tj], PROPOSAL_GATE, 1.0)
        # markers the k-model cannot follow (the world-fixed ruler, the nose's relief): a free
        # dot of the marker's colour alone on its epipolar line, and claimed by no other line,
        # is still proposed, with a confidence capped at LINE_ONLY_CONFIDENCE
        left = target.copy()
        left[ti] = False
        open_site = free_site.copy()
        open_site[site[cols]] = False
        open_dot = open_site[site]
        line = allowed & (perp < EPIPOLAR_TOL_PX) & left[:, None] & open_dot[None]
        line_site = np.zeros((len(fi), n_sites), bool)
        np.logical_or.at(line_site, (slice(None), site), line)
        line &= (line_site.sum(axis=1) == 1)[:, None] & (line_site.sum(axis=0) == 1)[site][None]
        pl = np.where(line, perp, np.inf)                           # the site's best dot
        line &= pl == pl.min(axis=1, keepdims=True)
        li, lj = np.nonzero(line)
        idx = fi[li]
        out.uv[v, idx] = vd.uv[lj]
        out.dot[v, idx] = lj
        out.proposed[v, idx] = True
        out.confidence[v, idx] = LINE_ONLY_CONFIDENCE * np.exp(
            -0.5 * (perp[li, lj] / EPIPOLAR_TOL_PX) ** 2)
        if replace_given:
            out.given[v] = given
            moved = np.linalg.norm(out.uv[v] - given, axis=1)
            out.moved_px[v] = moved
    return out, fits


# ------------------------------------------------------------------------- session writing
#: Decimals of the positions written to a session file (0.01 px: far below the detection error).
POSITION_DECIMALS = 2


def labelled_initial(session: Session, labelling: Labelling,
                     min_confidence: float = 0.0) -> list[dict]:
    """Per marker (session order) the ``initial`` mapping {view: [x, y]} to write: the labelled
    dot centre where there is one (a proposal only at ``min_confidence`` or above), else the
    given position (so a marker whose dot was not found keeps what the user clicked)."""
    out = []
    for i in range(len(session.markers)):
        init = {}
        for v, view in enumerate(VIEWS):
            if view not in session.views:
                continue
            uv = labelling.uv[v, i]
            keep = np.isfinite(uv[0]) and (not labelling.proposed[v, i]
                                           or labelling.confidence[v, i] >= min_confidence)
            if not keep:
                uv = labelling.given[v, i]
            if np.isfinite(uv[0]):
                init[view] = [round(float(uv[0]), POSITION_DECIMALS),
                              round(float(uv[1]), POSITION_DECIMALS)]
        out.append(init)
    return out
