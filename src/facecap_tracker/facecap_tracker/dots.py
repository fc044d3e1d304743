"""Coloured-dot detection: sub-pixel centres of the marker dots in each view of one frame.

Beyond the paper (section 3.2, step 1 has the user click every marker): the dots of a frame are
found automatically, so that the clicked positions can be snapped (:mod:`.detect`) and a new
rig's mirror layout proposed. Pure numpy/OpenCV, no rclpy.

Model. A pixel ``p`` (RGB) near a dot is a mix of the dot's colour, a marker colour ``c`` of the
session scaled by the local shading, and the surface behind it, estimated by a median filter
``b`` wider than a dot (a dot covers far less than half of the filter window, so the median is
the skin, the wall or the mirror around it)::

    p = x c + (1 - a) b          a: coverage of the pixel by the dot, s = x / a: its shading

Solving this 2x2 least-squares problem per pixel and per palette colour (vectorised over both,
and only over the pixels that differ from their surround at all) gives the coverage ``a``, the
shading ``s`` and the residual of the fit. A pixel belongs to colour ``c`` when the fit explains
it (small residual relative to ``|p - b|``), the coverage is plausible (about 0.3 to 1) and the
shading is that of a lit or mirrored dot. Artefacts this rejects by construction: a specular
highlight is white, i.e. brighter than the skin in every channel, which no positive mix of a
saturated colour and the skin explains (a < 0 or a big residual); shading gradients mix two
shades of one surface, not a marker colour; sensor noise stays below the contrast floor. Dots
are the connected components of each colour's pixels, kept when their area and extent fit a
dot, and centred at the coverage-weighted centroid over the component and its one-pixel rim:
the coverage is linear in the covered area of a pixel, so this centroid is the centroid of the
dot's image to sub-pixel accuracy (an anti-aliased edge pixel half covered weighs a half).

What the model does not reject by itself, silhouettes (JPEG colour fringes along them, thin
structures where the median picks the other surface), it scores low: a dot is a closed blob,
whose image gradients cancel over a window holding it, while a fragment of an edge carries the
edge's net gradient (:func:`_closure`). The dot size is measured rather than assumed: a first
pass with a size prior from the focal length, a second with the median size of its good blobs.

Coordinates are raw image pixels, pixel centres at integers (OpenCV's convention).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from facecap_common.session import VIEWS, Session

# --------------------------------------------------------------------------------- constants
#: Smallest blob kept (pixels of coverage >= MIN_COVERAGE). A dot seen nearly edge-on in a mirror
#: is ~1 x 3 px; fewer pixels than this are noise or JPEG ringing and cannot be centred.
MIN_AREA_PX = 2
#: Coverage a pixel needs to seed a blob. Half-covered edge pixels of a 1.5 px wide oblique dot
#: still pass; the centroid then also weighs the rim below this (see module docstring).
MIN_COVERAGE = 0.3
#: Coverage above 1 is noise on a fully covered pixel; far above 1 is a pixel darker or brighter
#: than any mix of the dot colour and its surround (a shadow edge, another dot).
MAX_COVERAGE = 1.35
#: Shading s = x / a of a dot relative to its nominal colour: from a dot on the shadow side seen
#: in a mirror (ambient light times the mirror's reflectance, ~0.2) to a dot lit head-on with a
#: brighter camera gain than the nominal colour (1.6).
SHADE_RANGE = (0.15, 1.6)
#: Largest residual of the two-colour fit relative to |p - b|: a pixel of the right colour is
#: explained to within noise (~0.1); a pixel of another marker colour or of glare leaves > 0.5.
MAX_RESIDUAL = 0.35
#: Smallest contrast |p - b| (digital numbers, 8-bit) of a seed pixel: six sigma of the sensor
#: noise of a typical webcam (~2.5 DN), so noise alone never seeds a blob.
MIN_CONTRAST_DN = 15.0
#: Pixels closer to their surround than this (DN) are not fitted at all (they weigh nothing in
#: a centroid: a rim pixel of a 100 DN dot at 4 DN is 4 % covered); ~1.5 sigma of sensor noise.
RIM_CONTRAST_DN = 4.0
#: sin^2 of the smallest angle between a marker colour and the surround for the fit to be
#: conditioned: a blue dot on a blue-grey wall is not measurable there (sin 15 deg).
MIN_SIN2 = 0.067
#: Size prior of the first pass, from the session's focal length: dots of at most MAX_DOT_MM
#: (the paper's dots are ~3 mm) on a face at least NEAREST_FACE_MM from the camera (closer, a
#: head does not fit between two mirrors in the image). At f = 800 px: 16 px.
MAX_DOT_MM = 6.0
NEAREST_FACE_MM = 300.0
#: The second pass uses the dots' own size: the median diameter of the first pass's good blobs
#: (score >= SIZE_SCORE, at least SIZE_SAMPLES of them), since a rig's dots have one physical
#: size at about one distance. Blobs up to DOT_SIZE_RANGE times that diameter are kept.
SIZE_SCORE = 0.6
SIZE_SAMPLES = 5
DOT_SIZE_RANGE = 2.0
#: The background median filter is BACKGROUND_PER_DOT dot diameters wide: a dot then covers
#: under a fifth of the window (pi / 4 / 2^2), so the median is the surround; a wider window
#: would erase thin structures (an ear seen edge-on) that then read as dots.
BACKGROUND_PER_DOT = 2.0
MIN_BACKGROUND_KERNEL = 5
#: Net-to-total gradient ratio over a window holding a blob (see :func:`_closure`): up to the
#: first value the blob is a closed dot (the rig's isolated dots: < 0.3), from the second on it
#: is an edge (no dot on the rig reaches 0.6; silhouette fragments: 0.35-0.55). Between, the
#: score falls linearly: a dot on a silhouette (an ear's rim) keeps a lower score.
EDGE_RATIO = (0.3, 0.6)
#: Smallest fill ratio (area / bounding box) of a dot blob: a disc fills pi/4, an oblique ellipse
#: along a diagonal ~0.4; a streak of an edge or a ring fills less.
MIN_FILL = 0.3


# ------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ViewDots:
    """The dots found in one view; M dots.

    uv (M, 2) float64 sub-pixel centres (raw image pixels); colour (M,) int index into
    :attr:`Dots.palette_rgb`; rgb (M, 3) uint8 measured colour (the most covered pixel); area
    (M,) float64 summed coverage in pixels (the dot's image area); score (M,) float64 in [0, 1]
    (how well the blob fits a dot: peak coverage x colour fit x closure, see :func:`_closure`;
    silhouette fragments mostly score < 0.3).
    """

    uv: np.ndarray
    colour: np.ndarray
    rgb: np.ndarray
    area: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)

    @staticmethod
    def empty() -> "ViewDots":
        return ViewDots(np.zeros((0, 2)), np.zeros(0, int), np.zeros((0, 3), np.uint8),
                        np.zeros(0), np.zeros(0))

    def to_json(self) -> list[dict]:
        """The dots as a JSON-ready list (for the browser set-up page)."""
        return [{"uv": [float(u), float(v)], "colour": int(c), "rgb": [int(x) for x in rgb],
                 "area": float(a), "score": float(s)}
                for (u, v), c, rgb, a, s in zip(self.uv, self.colour, self.rgb, self.area,
                                                self.score)]


@dataclass(frozen=True)
class Dots:
    """The dots of one frame in every view of the session.

    palette_rgb (K, 3) uint8: the session's distinct marker colours (first-appearance order);
    marker_colour (N,) int: each session marker's index into it; views: view name -> ViewDots
    (only the session's views); diameter_px the dots' typical diameter (the size the blob
    filters used).
    """

    palette_rgb: np.ndarray
    marker_colour: np.ndarray
    views: dict
    diameter_px: float = float("nan")   #: typical dot diameter measured in this frame

    def __getitem__(self, view: str) -> ViewDots:
        return self.views[view]

    @property
    def counts(self) -> dict:
        return {v: len(d) for v, d in self.views.items()}

    def to_json(self) -> dict:
        """The dots as a JSON-ready mapping (for the browser set-up page): palette (K lists of
        RGB), marker_colour (N), diameter_px, views {name: [dot, ...]}."""
        return {"palette": self.palette_rgb.tolist(),
                "marker_colour": self.marker_colour.tolist(),
                "diameter_px": float(self.diameter_px),
                "views": {v: d.to_json() for v, d in self.views.items()}}


# -------------------------------------------------------------------------------- palette
def session_palette(session: Session) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) uint8 distinct RGB marker colours in first-appearance order, and (N,) int the index
    of each marker's colour."""
    rgb = session.marker_colours()
    _, first, inverse = np.unique(rgb, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)                    # palette in first-appearance order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rgb[first[order]], rank[inverse.ravel()]


def dot_limits(diameter_px: float) -> tuple[int, float, int]:
    """(background kernel (odd px), largest dot area (px), largest dot extent (px)) for dots of
    typical diameter ``diameter_px`` (see the constants)."""
    kernel = int(np.ceil(BACKGROUND_PER_DOT * diameter_px)) | 1
    extent = int(np.ceil(DOT_SIZE_RANGE * diameter_px))
    return max(MIN_BACKGROUND_KERNEL, kernel), np.pi / 4.0 * extent ** 2, extent


# ------------------------------------------------------------------------------- detection
def detect_dots(image_bgr: np.ndarray, session: Session) -> Dots:
    """The coloured dots of ``image_bgr`` (H, W, 3) uint8 BGR inside each view polygon of
    ``session`` (``session.views[name]`` (K, 2) px), classified by the session's marker colours.
    Pure and deterministic."""
    image = np.asarray(image_bgr)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {image.shape} "
                         f"{image.dtype}")
    palette, marker_colour = session_palette(session)
    # first pass: the size prior from the focal length; second: the dots' measured size
    prior = float(session.camera.K[0, 0]) * MAX_DOT_MM / NEAREST_FACE_MM / DOT_SIZE_RANGE
    views = _detect_views(image, session, palette, prior)
    good = np.concatenate([d.area[d.score >= SIZE_SCORE] for d in views.values()])
    diameter = prior
    if len(good) >= SIZE_SAMPLES:
        diameter = 2.0 * np.sqrt(np.median(good) / np.pi)
        views = _detect_views(image, session, palette, diameter)
    return Dots(palette, marker_colour, views, float(diameter))


def _detect_views(image, session, palette, diameter) -> dict:
    return {v: _detect_view(image, session.views[v], palette, diameter)
            for v in VIEWS if v in session.views}


def _detect_view(image: np.ndarray, polygon: np.ndarray, palette: np.ndarray,
                 diameter: float) -> ViewDots:
    kernel, max_area, max_extent = dot_limits(diameter)
    h, w = image.shape[:2]
    pad = kernel // 2 + 1
    x0 = max(int(np.floor(polygon[:, 0].min())) - pad, 0)
    y0 = max(int(np.floor(polygon[:, 1].min())) - pad, 0)
    x1 = min(int(np.ceil(polygon[:, 0].max())) + pad + 1, w)
    y1 = min(int(np.ceil(polygon[:, 1].max())) + pad + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return ViewDots.empty()
    crop = image[y0:y1, x0:x1]
    inside = np.zeros(crop.shape[:2], np.uint8)
    cv2.fillPoly(inside, [np.round(polygon - (x0, y0)).astype(np.int32)], 1)
    # RGB float32; the fit only where the pixel differs from its surround at all
    p = crop[..., ::-1].astype(np.float32)
    b = cv2.medianBlur(crop, kernel)[..., ::-1].astype(np.float32)
    contrast = np.sqrt(np.sum((p - b) ** 2, axis=2))
    at = np.flatnonzero((contrast >= RIM_CONTRAST_DN) & inside.astype(bool))
    if not len(at):
        return ViewDots.empty()
    cov_s, res_s = _unmix(p.reshape(-1, 3)[at], b.reshape(-1, 3)[at],
                          palette.astype(np.float32))                # (K, n) each
    ok = (cov_s >= MIN_COVERAGE) & (cov_s <= MAX_COVERAGE) & (res_s <= MAX_RESIDUAL) \
        & (contrast.ravel()[at] >= MIN_CONTRAST_DN)[None]
    best = np.argmin(np.where(ok, res_s, np.inf), axis=0)           # the colour that fits best
    seed = ok.any(axis=0)
    shape = crop.shape[:2]
    out = []
    for k in range(len(palette)):              # a handful of palette colours, not markers
        mine = at[seed & (best == k)]
        if not len(mine):
            continue
        mask = np.zeros(shape, np.uint8)
        mask.ravel()[mine] = 1
        cov = np.full(shape, np.nan, np.float32)
        cov.ravel()[at] = cov_s[k]
        res = np.full(shape, np.nan, np.float32)
        res.ravel()[at] = res_s[k]
        out.append(_blobs(mask, cov, res, p, k, max_area, max_extent))
    if not out:
        return ViewDots.empty()
    uv = np.concatenate([o[0] for o in out])
    cols = np.concatenate([o[1] for o in out])
    rgb = np.concatenate([o[2] for o in out])
    area = np.concatenate([o[3] for o in out])
    score = np.concatenate([o[4] for o in out]) * _closure(p, uv, diameter)
    uv = uv + (x0, y0)
    order = np.lexsort((uv[:, 0], uv[:, 1]))     # deterministic: top to bottom
    return ViewDots(uv[order], cols[order], rgb[order], area[order], score[order])


def _unmix(p: np.ndarray, b: np.ndarray, palette: np.ndarray):
    """Per palette colour c (K, 3) and pixel: the least-squares fit p = x c + z b of the pixel
    colours p (n, 3) from the colour and the surround b (n, 3). Returns the coverage a = 1 - z and
    the relative residual |p - x c - z b| / |p - b|, both (K, n) float32, NaN where the fit is
    ill-conditioned or the shading s = x / a implausible."""
    cc = np.sum(palette * palette, axis=1)[:, None]                  # (K, 1)
    cb = palette @ b.T                                               # (K, n)
    cp = palette @ p.T
    bb = np.sum(b * b, axis=1)[None]                                 # (1, n)
    bp = np.sum(b * p, axis=1)[None]
    pp = np.sum(p * p, axis=1)[None]
    det = cc * bb - cb * cb
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (bb * cp - cb * bp) / det
        z = (cc * bp - cb * cp) / det
        a = 1.0 - z
        res = np.sqrt(np.maximum(pp - x * cp - z * bp, 0.0)) \
            / np.sqrt(np.sum((p - b) ** 2, axis=1))[None]
        shade = x / a
    bad = ~(det > MIN_SIN2 * cc * bb) | ~(shade >= SHADE_RANGE[0]) \
        | ~(shade <= SHADE_RANGE[1]) | ~np.isfinite(res)
    return np.where(bad, np.nan, a).astype(np.float32), \
        np.where(bad, np.nan, res).astype(np.float32)


def _closure(p: np.ndarray, uv: np.ndarray, diameter: float) -> np.ndarray:
    """(M,) in [0, 1]: how closed each blob at uv (M, 2) (crop pixels) of the image p (H, W, 3)
    is. Around a dot the image gradients cancel (a closed blob: what darkens on one side
    brightens on the other), so the net gradient over a window just holding it is a small
    fraction of the summed gradient magnitudes; on a silhouette, where JPEG colour fringes and
    thin structures mimic dots, the edge's gradient does not cancel. The ratio maps to a factor
    1 below EDGE_RATIO[0] (every isolated dot on the rig), 0 above EDGE_RATIO[1]."""
    if not len(uv):
        return np.zeros(0)
    r = int(np.ceil(diameter / 2.0)) + 1
    gx = cv2.Sobel(p, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(p, cv2.CV_32F, 0, 1, ksize=3)
    h, w = p.shape[:2]
    d = np.arange(-r, r + 1)
    c = np.round(uv).astype(int)
    ys = np.clip(c[:, 1, None, None] + d[None, :, None], 0, h - 1)
    xs = np.clip(c[:, 0, None, None] + d[None, None, :], 0, w - 1)
    X, Y = gx[ys, xs], gy[ys, xs]                                    # (M, 2r+1, 2r+1, 3)
    net = np.sqrt(np.sum(X.sum(axis=(1, 2)) ** 2 + Y.sum(axis=(1, 2)) ** 2, axis=1))
    total = np.sqrt(X ** 2 + Y ** 2).sum(axis=3).sum(axis=(1, 2))
    ratio = net / np.maximum(total, 1e-6)
    return np.clip((EDGE_RATIO[1] - ratio) / (EDGE_RATIO[1] - EDGE_RATIO[0]), 0.0, 1.0)


def _blobs(mask: np.ndarray, cov: np.ndarray, res: np.ndarray, p: np.ndarray, k: int,
           max_area: float, max_extent: int):
    """Connected components of one colour's ``mask`` (H, W) uint8 that fit a dot, centred by the
    coverage ``cov`` (H, W) over the component and its rim. Returns (uv (M, 2) crop pixels,
    colour (M,), rgb (M, 3), area (M,), score (M,))."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2)), np.zeros(0, int), np.zeros((0, 3), np.uint8), np.zeros(0), \
            np.zeros(0)
    area_px = stats[1:, cv2.CC_STAT_AREA].astype(float)
    bw, bh = stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]
    keep = (area_px >= MIN_AREA_PX) & (area_px <= max_area) & (bw <= max_extent) \
        & (bh <= max_extent) & (area_px >= MIN_FILL * bw * bh)
    # a component's rim: the pixels next to it that belong to no other component
    rim = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    lab = np.where(labels > 0, labels, rim)
    at = np.flatnonzero(lab)                         # the few pixels of blobs and rims
    li, lo = lab.ravel()[at], labels.ravel()[at]
    c = np.nan_to_num(cov.ravel()[at], nan=0.0).astype(np.float64)
    r = np.nan_to_num(res.ravel()[at], nan=np.inf)
    # centroid weights: coverage, on the rim only where the colour still explains the pixel
    wgt = np.clip(c, 0.0, 1.0)
    wgt[(lo == 0) & ~(r <= 2 * MAX_RESIDUAL)] = 0.0
    ys, xs = np.divmod(at, lab.shape[1])
    sw = np.bincount(li, wgt, minlength=n)
    sx = np.bincount(li, wgt * xs, minlength=n)
    sy = np.bincount(li, wgt * ys, minlength=n)
    # colour fit and peak coverage over the component proper
    inner = lo > 0
    lin, cin = lo[inner], c[inner]
    fit = np.bincount(lin, np.minimum(r[inner], 1.0), minlength=n) \
        / np.maximum(np.bincount(lin, minlength=n), 1)
    # measured colour: the most covered pixel of each component
    order = np.lexsort((-cin, lin))
    first = order[np.r_[0, np.flatnonzero(np.diff(lin[order])) + 1]]
    peak_cov = np.zeros(n)
    peak_cov[lin[first]] = cin[first]
    rgb = np.zeros((n, 3), np.uint8)
    rgb[lin[first]] = np.clip(p.reshape(-1, 3)[at[inner][first]], 0, 255).astype(np.uint8)
    idx = np.flatnonzero(keep) + 1
    uv = np.stack([sx[idx] / sw[idx], sy[idx] / sw[idx]], 1)
    score = np.clip(peak_cov[idx], 0.0, 1.0) * np.clip(1.0 - fit[idx] / MAX_RESIDUAL, 0.0, 1.0)
    return uv, np.full(len(idx), k), rgb[idx], sw[idx], score
