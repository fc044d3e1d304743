"""Marker templates and the RGB correlation cost of the search window (paper section 3.2, eq. 3).

A template is the (2h+1, 2h+1, 3) colour patch around a marker, taken at initialisation. The
cost of a candidate position is eq. 3's sum over the colour channels of a correlation cost,

    Cost = sum_c w_c (1 - rho_c),      w_c = var(T_c) / sum_c' var(T_c'),

where rho_c is the normalised cross-correlation (zero-mean, unit-norm) of template channel c with
the image patch at the candidate. Cost is 0 for a perfect match, about 1 for an unrelated
patch and 2 for an inverted one (range [0, 2]). The paper sums the three channel costs with
equal weight; here each channel counts by its contrast in the template, because a saturated
dot often has one channel equal to the skin's (a red dot's R on skin): that channel's rho is
pure noise, and an equal weight would add up to 1/3 of noise to every cost. With w_c the cost
stays exactly eq. 3 for dots that contrast in every channel, and it is invariant to any gain
and offset per channel of the image (white balance, shading, the mirrors' reflectance).

Templates adapt slowly to the marker's changing appearance (foreshortening, shading, the
mirror's angle): after a good match (cost below ``adapt_cost``) the template moves a fraction
``template_rate`` toward the current patch and a fraction ``template_anchor`` back toward the
initial template. The patch is cut centred on the *measured* dot centre, which the sub-pixel
step finds from the dot itself (:mod:`.subpixel`), not from the template, so template errors
cannot accumulate into a drift of the position; the anchor keeps the template within a fixed
distance of the initial appearance, so it cannot drift onto something else either.
"""
from __future__ import annotations

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: Image noise (DN, 8-bit; sensor noise and JPEG) added to both variances of the NCC: a
#: regularised correlation, so a template or patch with little more contrast than the noise
#: cannot correlate well (rho stays well below 1 and its cost high) and noise patterns do not
#: produce confident matches; for a dot of normal contrast rho is unchanged to ~1 %.
NOISE_DN = 3.0
#: A template whose noise alone would cost more than this (a sliver barely above the noise) is
#: judged as if it cost this: its matches are not trusted more loosely than a dim dot's.
MAX_NOISE_COST = 0.5


def patch_offsets(half: int) -> np.ndarray:
    """(2h+1,) integer offsets -h..h."""
    return np.arange(-half, half + 1)


class PackedImage:
    """An (H, W, 3) uint8 BGR image packed, on first need, as one uint32 per pixel (BGRA), so
    that the patches of all tracks are gathered as 4-byte items: numpy gathers those ~10x
    faster than 3-byte rows (measured: 60 vs 650 us for 123 windows of 21 x 21 px). Packing a
    720x480 frame costs ~0.25 ms, so a gather of fewer than ``PACKED_GATHER_MIN_PIXELS``
    pixels reads the BGR rows instead (the compiled search, :mod:`.search_kernel`, reads
    ``bgr`` itself and leaves only small gathers). Every function here that takes an image
    takes either."""

    __slots__ = ("bgr", "shape", "_pixels")

    def __init__(self, image: np.ndarray):
        self.shape = image.shape
        self.bgr = np.ascontiguousarray(image)                            # (H, W, 3) uint8
        self._pixels = None

    @property
    def pixels(self) -> np.ndarray:
        """(H W,) uint32 BGRA pixels."""
        if self._pixels is None:
            bgra = cv2.cvtColor(self.bgr, cv2.COLOR_BGR2BGRA)
            self._pixels = bgra.view(np.uint32).reshape(-1)
        return self._pixels


#: Below this many pixels a gather reads 3-byte BGR rows rather than packing the frame.
PACKED_GATHER_MIN_PIXELS = 20000


def _gather(image, index: np.ndarray) -> np.ndarray:
    """(..., 3) float32 BGR of the pixels at flat ``index`` (M, S, S) of ``image`` (an (H, W, 3)
    uint8 array or a :class:`PackedImage`)."""
    if isinstance(image, PackedImage) and image._pixels is None \
            and index.size < PACKED_GATHER_MIN_PIXELS:
        image = image.bgr
    if not isinstance(image, PackedImage):
        return image.reshape(-1, image.shape[2])[index].astype(np.float32)
    if index.size == 0:
        return np.zeros(index.shape + (3,), np.float32)
    m, s = index.shape[0], index.shape[1]
    bgra = image.pixels[index].view(np.uint8).reshape(m * s, -1, 4)
    return cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR).reshape(index.shape + (3,)).astype(np.float32)


def extract(image, centres: np.ndarray, half: int, field: int | None = None) -> np.ndarray:
    """Square patches (M, 2h+1, 2h+1, 3) float32 of ``image`` (H, W, 3) (or its
    :class:`PackedImage`) around the integer pixel ``centres`` (M, 2) (x, y); pixels past the
    border repeat the edge.

    ``field`` 0 or 1 reads one interlaced field only (even or odd rows), line-doubled: rows of
    the other parity are the mean of the rows above and below ("bob" de-interlacing), so the
    patch is an image of that field's instant at full resolution.
    """
    h, w = image.shape[:2]
    off = patch_offsets(half)
    xs = np.clip(centres[:, 0, None] + off, 0, w - 1)                  # (M, S)
    ys = centres[:, 1, None] + off
    if field is None:
        ys = np.clip(ys, 0, h - 1)
        return _gather(image, ys[:, :, None] * w + xs[:, None, :])
    other = (ys - field) % 2 == 1
    ya = np.clip(np.where(other, ys - 1, ys), 0, h - 1)
    yb = np.clip(np.where(other, ys + 1, ys), 0, h - 1)
    # clipping may land on the wrong parity at the image edge: use the in-field neighbour
    ya = np.where((ya - field) % 2 == 1, np.clip(ya + 1, 0, h - 1), ya)
    yb = np.where((yb - field) % 2 == 1, np.clip(yb - 1, 0, h - 1), yb)
    a = _gather(image, ya[:, :, None] * w + xs[:, None, :])
    b = _gather(image, yb[:, :, None] * w + xs[:, None, :])
    return 0.5 * (a + b)


class Templates:
    """The templates of all tracks: ``initial`` and ``current`` (M, S, S, 3) float32 BGR.

    ``cost_surface`` evaluates eq. 3 for every candidate of every search window at once.
    """

    def __init__(self, n: int, half: int):
        s = 2 * half + 1
        self.half = half
        self.initial = np.zeros((n, s, s, 3), np.float32)
        self.current = np.zeros_like(self.initial)
        self._zero_mean = np.zeros_like(self.initial)   # current minus its channel means
        self._norm = np.ones((n, 3), np.float32)        # |T_c - mean| per channel
        self._weight = np.full((n, 3), 1 / 3, np.float32)
        # eq. 3 of a perfect match in independent noise of NOISE_DN, from the initial template:
        # rho_c = (E_c - n N^2) / (E_c + n N^2) for a channel of zero-mean energy E_c (which
        # holds the noise once)
        self._noise_cost = np.zeros(n)
        # eq. 3 as one batched matmul per search: a candidate's patch (S^2 pixels x 3 channels,
        # the image's own memory order) times this (3 S^2, 6) block matrix gives its 3 channel
        # correlations with the zero-mean template and its 3 channel sums
        self._block = np.zeros((n, 3 * s * s, 6), np.float32)
        # built when eq. 3 is next evaluated in NumPy (cost_of), not at every adaptation: the
        # compiled search reads the zero-mean templates instead
        self._block_stale = np.zeros(n, bool)
        self._ones = np.zeros((3 * s * s, 3), np.float32)
        for c in range(3):
            self._block[:, c::3, 3 + c] = 1.0
            self._ones[c::3, c] = 1.0

    def set(self, index, patches: np.ndarray) -> None:
        """Take ``patches`` (k, S, S, 3) as the initial and current templates of ``index``."""
        self.initial[index] = patches
        self.current[index] = patches
        self._derive(index)
        # the noise cost is the marker's at initialisation: adaptation toward a fainter patch
        # must not loosen the tracker's acceptance of it (that would feed a drift)
        z = self._zero_mean[index]
        var = np.einsum("mijc,mijc->mc", z, z)
        nn = z.shape[1] * z.shape[2] * NOISE_DN ** 2
        rho = np.maximum(var - nn, 0.0) / (var + nn)
        self._noise_cost[index] = np.minimum(
            np.einsum("kc,kc->k", self._weight[index], 1.0 - rho), MAX_NOISE_COST)

    def adapt(self, index, patches: np.ndarray, rate: float, anchor: float) -> None:
        """Blend the templates ``index`` toward ``patches`` (k, S, S, 3) by ``rate`` and back
        toward the initial templates by ``anchor``."""
        t = self.current[index]
        t += rate * (patches - t) + anchor * (self.initial[index] - t)
        self.current[index] = t
        self._derive(index)

    def adapt_compiled(self, bgr: np.ndarray, field: int, index: np.ndarray,
                       centres: np.ndarray, rate: float, anchor: float) -> None:
        """:meth:`adapt` toward the patches of the (H, W, 3) uint8 frame ``bgr`` around the
        integer pixels ``centres`` (k, 2) of tracks ``index`` (k,) (``field`` -1: whole frames),
        compiled (:func:`.step_kernel.adapt_templates`: the same float32 arithmetic, the same
        templates bit for bit)."""
        from .step_kernel import adapt_templates

        adapt_templates(bgr, field, index, np.ascontiguousarray(centres, np.int64),
                        self.current, self.initial, self._zero_mean, self._norm, self._weight,
                        float(rate), float(anchor))
        self._block_stale[index] = True

    def _derive(self, index) -> None:
        t = self.current[index]
        z = t - t.mean(axis=(1, 2), keepdims=True)
        var = np.einsum("mijc,mijc->mc", z, z)
        self._zero_mean[index] = z
        self._block_stale[index] = True
        self._norm[index] = np.sqrt(var + z.shape[1] * z.shape[2] * NOISE_DN ** 2)
        self._weight[index] = var / np.maximum(var.sum(axis=1, keepdims=True), 1e-12)

    def _block_of(self, index) -> np.ndarray:
        """The block matrices (k, 3 S^2, 6) of tracks ``index``, those of templates changed
        since they were last built rebuilt from the zero-mean templates."""
        every = np.atleast_1d(np.arange(len(self._block))[index])
        stale = every[self._block_stale[every]]
        if len(stale):
            z = self._zero_mean[stale]
            k, n = z.shape[0], z.shape[1] * z.shape[2]
            tz = z.transpose(0, 3, 1, 2).reshape(k, 3, n)
            block = self._block[stale]
            for c in range(3):
                block[:, c::3, c] = tz[:, c]
            self._block[stale] = block
            self._block_stale[stale] = False
        return self._block[index]

    def noise_cost(self, index) -> np.ndarray:
        """(k,) eq. 3 expected of a perfect match of the templates ``index`` in image noise of
        ``NOISE_DN`` (capped at ``MAX_NOISE_COST``): ~0 for a dot of normal contrast, ~0.5 for
        a dim dot in a mirror. The tracker judges ``(Cost - c0) / (1 - c0)``, the cost beyond
        what the noise explains, so faint dots are not rejected for being faint."""
        return self._noise_cost[index]

    def correlation_terms(self, index) -> tuple:
        """What eq. 3 needs of the templates ``index``: the zero-mean templates (k, S, S, 3)
        float32, their regularised channel norms (k, 3) and the channel weights w_c (k, 3)
        (:mod:`.search_kernel` evaluates eq. 3 from them)."""
        return self._zero_mean[index], self._norm[index], self._weight[index]

    def weights(self, index) -> np.ndarray:
        """(k, 3) channel weights w_c of eq. 3 (sum 1)."""
        return self._weight[index]

    def cost_at(self, index, patches: np.ndarray) -> np.ndarray:
        """Eq. 3 (k, M) of M candidate patches (k, M, 3, S, S) (channel first, as
        ``sliding_window_view`` of a region gives them) for the templates of tracks ``index``
        (see :meth:`cost_of`)."""
        k, m = patches.shape[:2]
        n = patches.shape[-1] * patches.shape[-2]
        # pixel-major, channel-minor: the memory order of windows cut from an image (a view)
        return self.cost_of(index, patches.transpose(0, 1, 3, 4, 2).reshape(k, m, 3 * n))

    def cost_of(self, index, patches: np.ndarray) -> np.ndarray:
        """Eq. 3 (k, M) of M candidate patches (k, M, 3 S^2), pixel-major and channel-minor
        (a patch cut from an (H, W, 3) image, flattened), for the templates of tracks ``index``.

        Two batched matmuls: the patches times the block matrix of the zero-mean templates and
        ones (channel correlations, channel sums), and their squares times ones (channel
        energies); the patch variance is energy - sum^2 / n. The patches may carry any offset
        per track and channel (NCC ignores it); a small one keeps float32 exact."""
        n = patches.shape[-1] // 3
        p = patches
        a = np.matmul(p, self._block_of(index))                             # (k, M, 6)
        energy = np.matmul(p * p, np.broadcast_to(self._ones, (p.shape[0],) + self._ones.shape))
        pvar = np.maximum(energy - a[..., 3:] ** 2 / n, 0.0) + n * NOISE_DN ** 2
        rho = a[..., :3] / (self._norm[index][:, None, :] * np.sqrt(pvar))
        return 1.0 - np.einsum("kc,kmc->km", self._weight[index], rho)

    def candidates(self, regions: np.ndarray, rows: np.ndarray, cols: np.ndarray
                   ) -> np.ndarray:
        """The candidate patches (k, M, 3 S^2) of :meth:`cost_of` whose top-left pixels are
        ``rows``, ``cols`` (k, M) of ``regions`` (k, R, R, 3) (C-contiguous): one gather of
        S rows of 3 S contiguous values each."""
        k, r = regions.shape[0], regions.shape[1]
        s = 2 * self.half + 1
        lines = sliding_window_view(regions.reshape(k, r, 3 * r), (s, 3 * s),
                                    axis=(1, 2))[:, :, ::3]                # (k, C, C, S, 3S)
        return lines[np.arange(k)[:, None], rows, cols].reshape(rows.shape + (3 * s * s,))

    def cost_surface(self, index, regions: np.ndarray) -> np.ndarray:
        """Eq. 3 at every candidate: (k, C, C) for ``regions`` (k, C + S - 1, C + S - 1, 3) cut
        around the search centres of tracks ``index``; candidate (i, j) is the template centred
        at region pixel (i + h, j + h), i.e. offset (j - r, i - r) from the centre, r = C // 2."""
        k = len(regions)
        s = 2 * self.half + 1
        c = regions.shape[1] - s + 1
        win = sliding_window_view(regions, (s, s), axis=(1, 2))            # (k, C, C, 3, S, S)
        return self.cost_at(index, win.reshape(k, c * c, 3, s, s)).reshape(k, c, c)
