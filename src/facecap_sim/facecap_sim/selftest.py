"""Self-test of the rig: do the rendered dots sit where the ground truth says they are?

For every marker that is visible and well separated from its neighbours in a view, the centroid
of the dot in the rendered image (weights: colour difference to the same frame rendered without
dots, so skin shading and silhouettes do not bias it) is compared with the ground-truth 2D
position (the distorted projection of the marker, or of its mirror image for a mirror view).
Artefacts are switched off; the rig, motion and distortion are the configuration's own.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .capture import Simulator
from .config import SimConfig

CENTROID_TOLERANCE_PX = 0.5   #: the issue's bound on centroid vs projected truth
WINDOW_PX = 4                 #: half size of the centroid window around the truth
MIN_CONTRAST = 10.0           #: a dot must differ from the bare frame by this much (DN)
WEIGHT_FLOOR = 0.05           #: weights below this fraction of the window's peak are dropped


@dataclass(frozen=True)
class CentroidReport:
    frame: int
    view: np.ndarray      #: (M,) view index of each checked dot
    marker: np.ndarray    #: (M,) marker index
    error_px: np.ndarray  #: (M,) centroid distance to the truth; NaN where no dot was found
    visible: int          #: visible markers summed over the views

    @property
    def worst_px(self) -> float:
        return float(np.nanmax(self.error_px)) if self.error_px.size else float("nan")

    @property
    def ok(self) -> bool:
        return bool(self.error_px.size) and bool(np.all(self.error_px < CENTROID_TOLERANCE_PX))


def isolated(uv: np.ndarray, visible: np.ndarray, min_px: float = 2 * WINDOW_PX + 2):
    """(N,) visible markers whose nearest visible neighbour in the view is over ``min_px``."""
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    d[:, ~visible] = np.inf
    np.fill_diagonal(d, np.inf)
    return visible & (d.min(axis=1) > min_px)


def dot_centroids(img: np.ndarray, bare: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(M, 2) weighted centroids of the dots in windows around ``uv`` (M, 2); NaN where the
    window holds no dot. Vectorised over the windows."""
    r = WINDOW_PX
    c = np.round(uv).astype(int)
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    ys = np.clip(c[:, 1, None, None] + dy, 0, img.shape[0] - 1)
    xs = np.clip(c[:, 0, None, None] + dx, 0, img.shape[1] - 1)
    w = np.linalg.norm(img[ys, xs].astype(float) - bare[ys, xs].astype(float), axis=-1)
    peak = w.max(axis=(1, 2), keepdims=True)
    w = np.where(w < WEIGHT_FLOOR * peak, 0.0, w)
    total = w.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = c + np.stack([(w * dx).sum(axis=(1, 2)), (w * dy).sum(axis=(1, 2))], 1) \
            / total[:, None]
    out[peak[:, 0, 0] < MIN_CONTRAST] = np.nan
    return out


def check_centroids(cfg: SimConfig, frame: int) -> CentroidReport:
    """Render ``frame`` of ``cfg`` with artefacts off and compare its dots with the truth."""
    clean = replace(cfg, artefacts=cfg.artefacts.clean())
    sim = Simulator(clean)
    bare = Simulator(replace(clean, rig=replace(clean.rig, marker_radius_mm=1e-9)))
    img, plate, truth = sim.image(frame), bare.image(frame), sim.truth(frame)
    views, markers, uvs = [], [], []
    for v in range(truth.uv.shape[0]):
        idx = np.flatnonzero(isolated(truth.uv[v], truth.visible[v]))
        views.append(np.full(idx.size, v))
        markers.append(idx)
        uvs.append(truth.uv[v, idx])
    uv = np.concatenate(uvs)
    err = np.linalg.norm(dot_centroids(img, plate, uv) - uv, axis=1)
    return CentroidReport(frame, np.concatenate(views), np.concatenate(markers), err,
                          int(truth.visible.sum()))
