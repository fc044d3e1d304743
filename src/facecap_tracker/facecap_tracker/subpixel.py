"""Sub-pixel refinement of the best integer match (beyond the paper, section 3.2 step 3).

Three estimators, all vectorised over markers; docs/tracking.md compares them on synthetic dots
with known sub-pixel centres and on the rig, and the tracker uses the colour coverage centroid:

- :func:`quadratic_vertex`: the vertex of the parabolas through the cost surface's minimum
  and its neighbours along x and along y (template-relative: inherits any template offset);
- :func:`intensity_centroid`: the centroid of |patch - background| (grey-level contrast);
- :func:`coverage_centroid`: the centroid of the dot's *coverage fraction* per pixel. A pixel
  on an anti-aliased disc edge is the mix p = bg + f (dot - bg) of the marker colour and the
  skin behind it; f = (p - bg).(dot - bg) / |dot - bg|^2 clipped to [0, 1] recovers the
  covered fraction. Its centroid is the disc's centre, and a neighbour of another colour, whose
  colour difference is not along (dot - bg), contributes little (its off-axis residual is
  used to reject it).

And the colour tests that find a dot before it is refined: :func:`chroma_shift`,
:func:`colour_match`, :func:`locate_dot` (the snap's search, and the line search's).
"""
from __future__ import annotations

import numpy as np

from .templates import extract, patch_offsets

#: A pixel's colour may leave the (dot - background) line by this fraction of |dot - bg| and
#: still count fully; beyond, its coverage weight falls off (neighbours of another colour).
OFF_AXIS_TOLERANCE = 0.35
#: A chromaticity shift may leave the direction toward the dot's by this fraction of its
#: along-dot part and keep most of its weight (a dim dot in a mirror: ~0.4; grey background
#: past the face's silhouette, against skin: ~3).
CHROMA_OFF_AXIS = 1.0
#: Coverage below this is treated as background (noise and JPEG ringing around the dot).
COVERAGE_FLOOR = 0.1
#: Width of the ring around the centroid window whose median colour is the local background.
BACKGROUND_RING_PX = 2


def quadratic_vertex(surface: np.ndarray, ij: np.ndarray) -> np.ndarray:
    """(M, 2) offsets (dx, dy) in [-0.5, 0.5] of the parabola vertex through the minimum at
    integer index ``ij`` (M, 2) (row i, column j) of ``surface`` (M, C, C); 0 on the border."""
    m, c = surface.shape[0], surface.shape[1]
    i, j = ij[:, 0], ij[:, 1]
    k = np.arange(m)
    out = np.zeros((m, 2))
    for axis, (a, b) in enumerate(((i, j), (j, i))):
        inner = (b > 0) & (b < c - 1)
        bl, br = np.clip(b - 1, 0, c - 1), np.clip(b + 1, 0, c - 1)
        if axis == 0:   # along x: columns j-1, j, j+1 of row i
            lo, mid, hi = surface[k, a, bl], surface[k, a, b], surface[k, a, br]
        else:           # along y: rows i-1, i, i+1 of column j
            lo, mid, hi = surface[k, bl, a], surface[k, b, a], surface[k, br, a]
        den = lo - 2.0 * mid + hi
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(inner & (den > 0), 0.5 * (lo - hi) / den, 0.0)
        out[:, axis] = np.clip(d, -0.5, 0.5)
    return out


def dot_and_background(patches: np.ndarray, dot_rgb_bgr: np.ndarray) -> tuple:
    """The dot's seen colour and the skin around it from patches (M, S, S, 3) centred on the
    dots: background (M, 3) = median of the patch border, dot (M, 3) = mean of the pixels most
    like the nominal colour ``dot_rgb_bgr`` (M, 3) (its shaded, reflected appearance)."""
    m = patches.shape[0]
    border = np.concatenate([patches[:, 0], patches[:, -1], patches[:, 1:-1, 0],
                             patches[:, 1:-1, -1]], axis=1)               # (M, 4S-4, 3)
    bg = np.median(border, axis=1)
    d = dot_rgb_bgr.astype(np.float32) - bg
    f = np.einsum("mijc,mc->mij", patches - bg[:, None, None], d) \
        / np.maximum(np.einsum("mc,mc->m", d, d), 1.0)[:, None, None]
    flat = f.reshape(m, -1)
    top = np.argsort(flat, axis=1)[:, -4:]                                # the 4 most dot-like
    dot = np.take_along_axis(patches.reshape(m, -1, 3), top[..., None], axis=1).mean(axis=1)
    return dot, bg


def _chroma(c: np.ndarray) -> np.ndarray:
    total = c[..., :1] + c[..., 1:2] + c[..., 2:]          # faster than a sum over 3 values
    return c / np.maximum(total, 1.0)


def chroma_shift(patches: np.ndarray, dot: np.ndarray, background: np.ndarray) -> tuple:
    """The chromaticity shift of each pixel of ``patches`` (M, S, S, 3) from ``background``
    (M, 3) toward the chromaticity of ``dot`` (M, 3) (chroma(c) = c / (c_b + c_g + c_r)): (M, S,
    S) the shift along the unit direction toward the dot, in chromaticity units (a mirror's
    dim image of a dot shifts it by a few hundredths where the printed colour shifts it by
    ~0.5), discounted where the shift leaves that direction (a mix of dot and skin lies on the
    line between their chromaticities; the grey background past a silhouette, or a neighbour of
    another colour, leaves it: weight exp(-(perp / (CHROMA_OFF_AXIS * along))^2)); and (M,)
    the distance |chroma(dot) - chroma(bg)|. Shading and shadows scale a colour and keep its
    chromaticity, so a shadow or a dark silhouette edge scores ~0."""
    cb = _chroma(background.astype(np.float32))
    d = _chroma(dot.astype(np.float32)) - cb
    dn = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
    u = (d / dn[:, None]).astype(np.float32)
    q = _chroma(patches) - cb[:, None, None]
    shape = q.shape[:-1]
    flat = q.reshape(len(q), -1, 3)
    along = np.matmul(flat, u[:, :, None]).reshape(shape)               # batched: fast
    perp2 = np.maximum(np.matmul(flat * flat, np.ones((3, 1), np.float32)).reshape(shape)
                       - along ** 2, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        keep = np.exp(-perp2 / np.maximum(CHROMA_OFF_AXIS * along, 1e-9) ** 2)
    return np.where(along > 0, along * keep, along), dn


def chroma_match(patches: np.ndarray, dot: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(M, S, S) in [0, 1] how much each pixel of ``patches`` (M, S, S, 3) has the dot's
    chromaticity: :func:`chroma_shift` as a fraction of the dot's own shift."""
    along, dn = chroma_shift(patches, dot, background)
    return np.clip(along / dn[:, None, None], 0.0, 1.0)


def colour_match(patches: np.ndarray, dot: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(M, S-2, S-2) mean over each 3x3 neighbourhood of :func:`chroma_match` of ``patches``
    (M, S, S, 3): about the covered fraction of a dot of colour ``dot`` (M, 3) on
    ``background`` (M, 3) there."""
    f = chroma_match(patches, dot, background)
    s = f.shape[1]
    box = f[:, 0:s - 2, 0:s - 2] + f[:, 0:s - 2, 1:s - 1]      # the 3x3 sum, row by row
    for a in range(3):
        for b in range(3):
            if a or b > 1:
                box += f[:, a:s - 2 + a, b:s - 2 + b]
    return box / 9.0


def locate_dot(image, points: np.ndarray, nominal_bgr: np.ndarray, radius: int,
               field=None) -> tuple:
    """The most dot-coloured pixel within ``radius`` px of each of ``points`` (M, 2): the one
    whose 3x3 neighbourhood is most shifted toward the chromaticity of the nominal colour
    ``nominal_bgr`` (M, 3) (:func:`chroma_shift` against the surrounding skin),
    discounted by its distance to the point (a Gaussian of sigma ``radius``). Returns the
    pixels (M, 2) int, the 3x3 mean shift there (M,), the printed colour's shift (M,), and the
    shift map (M, S, S) with the pixels' rows and columns (M,) in it (for the snap's
    roundness test).
    """
    c = np.rint(points).astype(np.int64)
    half = radius + 1
    p = extract(image, c, half + 2, field)                      # (M, S, S, 3)
    bg = np.median(p.reshape(len(p), -1, 3), axis=1)            # the skin dominates
    f, dn = chroma_shift(p, nominal_bgr, bg)
    f = np.maximum(f, 0.0)                           # dot-coloured, not merely darker than skin
    s = p.shape[1]
    box = sum(f[:, a:s - 2 + a, b:s - 2 + b] for a in range(3) for b in range(3)) / 9.0
    box = box[:, 1:-1, 1:-1]                                     # (M, 2h+1, 2h+1) around c
    off = np.arange(-half, half + 1)
    dx = c[:, 0, None] + off - points[:, 0, None]
    dy = c[:, 1, None] + off - points[:, 1, None]
    d2 = dy[:, :, None] ** 2 + dx[:, None, :] ** 2
    score = np.where(d2 <= radius ** 2, box * np.exp(-d2 / (2.0 * radius ** 2)), -np.inf)
    flat = score.reshape(len(c), -1).argmax(axis=1)
    i, j = np.divmod(flat, 2 * half + 1)
    best = c + np.stack([off[j], off[i]], axis=1)
    shift = box.reshape(len(c), -1)[np.arange(len(c)), flat]
    return best, shift, dn, f, i + 2, j + 2


def coverage(patches: np.ndarray, dot: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Coverage fraction (M, S, S) in [0, 1] of each pixel by the dot (see module doc)."""
    d = (dot - background).astype(np.float32)
    dd = np.maximum(np.einsum("mc,mc->m", d, d), 1.0)[:, None, None]
    q = patches - background[:, None, None]
    f = np.einsum("mijc,mc->mij", q, d) / dd
    res2 = np.einsum("mijc,mijc->mij", q, q) / dd - f * f                # off-axis residual^2
    f = np.clip((f - COVERAGE_FLOOR) / (1.0 - COVERAGE_FLOOR), 0.0, 1.0)
    return f * np.exp(-np.maximum(res2, 0.0) / OFF_AXIS_TOLERANCE ** 2)


def coverage_centroid(image: np.ndarray, centres: np.ndarray, half: int, dot: np.ndarray,
                      background: np.ndarray, field: int | None = None) -> tuple:
    """Dot centres (M, 2) (x, y) from the coverage centroid in the (2h+1)^2 window around the
    integer ``centres`` (M, 2), and the covered area (M,) in pixels (0: no dot there)."""
    patches = extract(image, centres, half, field)
    return _centroid(centres, half, coverage(patches, dot, background))


def dot_centroid(image: np.ndarray, centres: np.ndarray, half: int, dot: np.ndarray,
                 field: int | None = None) -> tuple:
    """:func:`coverage_centroid` of a dot of colour ``dot`` (M, 3) against the skin right
    around it (the median of the ring just outside the window, :func:`ring_background`), not
    a background known beforehand: dot centres (M, 2) and covered areas (M,) in pixels."""
    ring = extract(image, centres, half + BACKGROUND_RING_PX, field)
    r = BACKGROUND_RING_PX
    return _centroid(centres, half, coverage(ring[:, r:-r, r:-r], dot, ring_background(ring)))


def ring_background(ring: np.ndarray) -> np.ndarray:
    """(M, 3) the median colour of the outer ``BACKGROUND_RING_PX`` pixels of ``ring`` (M, S,
    S, 3): the local background of the window inside it."""
    r = BACKGROUND_RING_PX
    border = np.concatenate([ring[:, :r].reshape(len(ring), -1, 3),
                             ring[:, -r:].reshape(len(ring), -1, 3),
                             ring[:, r:-r, :r].reshape(len(ring), -1, 3),
                             ring[:, r:-r, -r:].reshape(len(ring), -1, 3)], axis=1)
    # the median by one partition (np.median's own, without its generic checks)
    mid = border.shape[1] // 2
    if border.shape[1] % 2:
        return np.partition(border, mid, axis=1)[:, mid]
    part = np.partition(border, (mid - 1, mid), axis=1)
    return (part[:, mid - 1] + part[:, mid]) / 2


def intensity_centroid(image: np.ndarray, centres: np.ndarray, half: int,
                       field: int | None = None) -> tuple:
    """Centroid (M, 2) of the contrast |patch - background| in the (2h+1)^2 window around the
    integer ``centres`` (M, 2), the background being the median of the ring just outside the
    window (local, so shading and glare nearby do not bias it), and the summed weight (M,)."""
    ring = extract(image, centres, half + BACKGROUND_RING_PX, field)
    r = BACKGROUND_RING_PX
    background = ring_background(ring)
    patches = ring[:, r:-r, r:-r]
    w = np.linalg.norm(patches - background[:, None, None], axis=-1)
    w = np.maximum(w - COVERAGE_FLOOR * w.max(axis=(1, 2), keepdims=True), 0.0)
    return _centroid(centres, half, w)


def _centroid(centres: np.ndarray, half: int, w: np.ndarray) -> tuple:
    off = patch_offsets(half).astype(np.float64)
    total = w.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        dx = np.einsum("mij,j->m", w, off) / total
        dy = np.einsum("mij,i->m", w, off) / total
    out = centres + np.stack([dx, dy], axis=1)
    out[total <= 0] = np.nan
    return out, total
