"""Vectorised ray-casting renderer of the mirror rig (no per-pixel Python loops).

The background image (skin, ruler, mirrors, wall) is traced once per pixel centre with
:func:`~.scene.trace`. Marker discs are then rasterised only inside small boxes around their
projections in each view, vectorised over markers: each box pixel is supersampled
(``SUPERSAMPLE`` x ``SUPERSAMPLE`` rays through the raw pixel area, undistorted), each sub-ray is
intersected with the disc (the virtual disc for a mirror view); the sub-rays that meet a disc
are traced exactly (right view, not hidden: the rule the ground truth uses), the nearest disc
wins, and the pixel is blended with the coverage fraction. Edges are thus anti-aliased and blob centroids are
sub-pixel accurate.
"""
from __future__ import annotations

import numpy as np

from .raycast import intersect_discs
from .scene import AMBIENT, DIFFUSE, LIGHT_DIR, MIRROR_REFLECTANCE, Scene, static_hits, trace

SUPERSAMPLE = 4          # sub-rays per pixel along each axis inside marker boxes
BOX_HALF_PX = 4          # marker boxes are (2 * BOX_HALF_PX + 1)^2 pixels around the projection


def render(scene: Scene, rig, rows: slice = slice(None)) -> np.ndarray:
    """Render the camera image (H, W, 3) float32 BGR in [0, 1] of ``scene``.

    ``rows`` renders only those image rows (the others stay 0): interlaced fields are two
    half renders at different instants.
    """
    h, w = rig.camera.height, rig.camera.width
    row_idx = np.arange(h)[rows]
    grid = rig.ray_grid[row_idx].reshape(-1, 3)
    static = _static_grid(rig)
    tr = trace(grid, scene, rig, shade=True,
               static={k: v[row_idx].ravel() for k, v in static.items()})
    image = np.zeros((h, w, 3), np.float32)
    image[row_idx] = tr.colour.reshape(len(row_idx), w, 3)
    _draw_markers(image, scene, rig, rows)
    return image


def _static_grid(rig) -> dict:
    """:func:`~.scene.static_hits` of the pixel grid, (H, W) arrays, computed once per rig."""
    cache = rig.__dict__.setdefault("_render_cache", {})
    if "static" not in cache:
        h, w = rig.camera.height, rig.camera.width
        hits = static_hits(rig.ray_grid.reshape(-1, 3), rig)
        cache["static"] = {k: v.reshape(h, w) for k, v in hits.items()}
    return cache["static"]


def _draw_markers(image, scene: Scene, rig, rows: slice) -> None:
    """Composite the marker discs of every view into the ``rows`` of ``image`` (in place)."""
    h, w = image.shape[:2]
    row_ok = np.zeros(h, bool)
    row_ok[rows] = True
    s, b = SUPERSAMPLE, BOX_HALF_PX
    colours = rig.marker_colours.astype(np.float32) / 255.0           # (N, 3)
    offs = np.arange(-b, b + 1)
    sub = (np.arange(s) + 0.5) / s - 0.5                              # sub-pixel offsets
    # box pixel offsets (B, 2) and sub-ray offsets (S, 2)
    by, bx = np.meshgrid(offs, offs, indexing="ij")
    box = np.stack([bx.ravel(), by.ravel()], 1)
    sy, sx = np.meshgrid(sub, sub, indexing="ij")
    subs = np.stack([sx.ravel(), sy.ravel()], 1)
    all_pix, all_t, all_col, all_sub = [], [], [], []
    for view in range(3):
        centres, normals = scene.marker_discs(view, rig.mirrors)
        uv = rig.project(centres)                                       # (N, 2)
        facing = np.einsum("ij,ij->i", normals, centres) < 0
        ok = facing & np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > -b) & (uv[:, 0] < w + b) \
            & (uv[:, 1] > -b) & (uv[:, 1] < h + b)
        idx = np.flatnonzero(ok)
        if not len(idx):
            continue
        pix = np.round(uv[idx])[:, None, :] + box[None]                 # (M, B, 2)
        inside = (pix[..., 0] >= 0) & (pix[..., 0] < w) & (pix[..., 1] >= 0) & (pix[..., 1] < h)
        pi = pix.astype(np.int64)
        pi[~inside] = 0
        inside &= row_ok[pi[..., 1]]
        m_idx, b_idx = np.nonzero(inside)
        if not len(m_idx):
            continue
        p = pi[m_idx, b_idx]                                             # (Q, 2)
        rays = rig.pixel_rays((p[:, None, :] + subs[None]).reshape(-1, 2))  # (Q*S, 3)
        mk = np.repeat(idx[m_idx], len(subs))
        flat = np.repeat(p[:, 1] * w + p[:, 0], len(subs))
        subi = np.tile(np.arange(len(subs)), len(p))
        t = intersect_discs(rays, centres[mk], normals[mk], rig.cfg.marker_radius_mm)
        hit = np.flatnonzero(np.isfinite(t))
        # the sub-rays that meet a disc are traced exactly: right view, not hidden
        tr = trace(rays[hit], scene, rig)
        hit = hit[(tr.view == view) & (t[hit] < tr.occ_depth)]
        if not len(hit):
            continue
        lam = AMBIENT + DIFFUSE * np.clip(normals[mk[hit]] @ (
            LIGHT_DIR if view == 0 else rig.mirrors[view - 1].H @ LIGHT_DIR), 0, None)
        col = colours[mk[hit]] * lam[:, None] * (1.0 if view == 0 else MIRROR_REFLECTANCE)
        all_pix.append(flat[hit])
        all_sub.append(subi[hit])
        all_t.append(t[hit])
        all_col.append(col)
    if not all_pix:
        return
    pix = np.concatenate(all_pix)
    subi = np.concatenate(all_sub)
    t = np.concatenate(all_t)
    col = np.concatenate(all_col).astype(np.float32)
    # nearest disc per sub-ray: sort by (pixel, sub-ray, depth) and keep the first of each
    key = pix * (s * s) + subi
    order = np.lexsort((t, key))
    key, pix, col = key[order], pix[order], col[order]
    first = np.ones(len(key), bool)
    first[1:] = key[1:] != key[:-1]
    pix, col = pix[first], col[first]
    cover = np.bincount(pix, minlength=h * w).astype(np.float32) / (s * s)
    acc = np.stack([np.bincount(pix, col[:, c], minlength=h * w) for c in range(3)], 1)
    flat_img = image.reshape(-1, 3)
    touched = np.flatnonzero(cover)
    flat_img[touched] = flat_img[touched] * (1.0 - cover[touched, None]) \
        + acc[touched].astype(np.float32) / (s * s)
