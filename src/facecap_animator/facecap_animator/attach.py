"""Markers onto the face model (paper section 5.2: the feature points are where the markers are).

:func:`attach_markers` places a session's markers on a :class:`~.face_model.FaceModel`
automatically: a similarity transform (scale, rotation, translation) from the neutral marker cloud
(head frame) onto the model, found ICP-like by region (each marker is matched to the nearest
surface point *of its own region*, then Umeyama's closed form on the matches, trimmed of outliers,
repeated), then each marker to the nearest surface point of its region. The result, an
:class:`Attachment`, holds per marker a triangle and barycentric coordinates, so any field over the
model's vertices can be sampled at the markers (:meth:`Attachment.sample`). It is saved as JSON
(:meth:`Attachment.save`) and can be edited: a marker's entry may give ``{"vertex": k}`` instead of
a triangle to pin it to a vertex.

Markers whose region is not a face region (``ear``, ``ruler``) are not attached (triangle -1; NaN
when sampled).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.session import FACE_REGIONS

from .face_model import FaceModel

__all__ = ["AttachmentError", "Similarity", "Attachment", "attach_markers", "fit_similarity",
           "closest_point_on_triangles", "load_attachment"]

ATTACHMENT_FORMAT = 1
ICP_ITERATIONS = 40
ICP_TOLERANCE_M = 1e-7          # stop when the transform moves the markers less than this
TRIM_FACTOR = 3.0               # matches farther than this times the median are outliers
CANDIDATE_TRIANGLES = 48       # exact closest-point tests per marker (nearest centroids)
SCALE_RANGE = (0.6, 1.6)        # a subject's head relative to the model (refuse beyond)


class AttachmentError(FacecapError):
    """Markers cannot be attached to the model (too few, wrong regions, bad attachment file)."""


@dataclass(frozen=True)
class Similarity:
    """x_model = scale * R @ x_markers + t (metres)."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    @classmethod
    def identity(cls) -> "Similarity":
        return cls(1.0, np.eye(3), np.zeros(3))

    def apply(self, X: np.ndarray) -> np.ndarray:
        """(..., 3) marker-frame points -> model frame."""
        return self.scale * np.asarray(X) @ self.R.T + self.t

    def inverse_apply(self, Y: np.ndarray) -> np.ndarray:
        """(..., 3) model-frame points -> marker (subject) frame."""
        return (np.asarray(Y) - self.t) @ self.R / self.scale

    def to_dict(self) -> dict:
        return {"scale": self.scale, "R": self.R.tolist(), "t_m": self.t.tolist()}


def umeyama(X: np.ndarray, Y: np.ndarray, with_scale: bool = True) -> Similarity:
    """Least-squares similarity Y ~ s R X + t of matched points (M, 3) (Umeyama 1991)."""
    mx, my = X.mean(0), Y.mean(0)
    A, B = X - mx, Y - my
    U, S, Vt = np.linalg.svd(B.T @ A / len(X))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = (A ** 2).sum() / len(X)
    s = float(np.trace(np.diag(S) @ D) / var) if with_scale and var > 0 else 1.0
    return Similarity(s, R, my - s * R @ mx)


def closest_point_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on triangles, element-wise: P, A, B, C (M, 3) -> (points (M, 3),
    barycentric (M, 3)) (Ericson, Real-Time Collision Detection, 5.1.5, vectorised)."""
    ab, ac, ap = B - A, C - A, P - A
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = P - B
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = P - C
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
    bary = np.stack([1 - v - w, v, w], 1)
    done = np.zeros(len(P), bool)

    def put(mask, b):
        nonlocal done
        m = mask & ~done
        bary[m] = b[m] if b.ndim == 2 else b
        done |= m

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), np.array([1.0, 0, 0]))
        put((d3 >= 0) & (d4 <= d3), np.array([0, 1.0, 0]))
        put((d6 >= 0) & (d5 <= d6), np.array([0, 0, 1.0]))
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t, t, 0 * t], 1))
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t, 0 * t, t], 1))
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([0 * t, 1 - t, t], 1))
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)
    pts = bary[:, :1] * A + bary[:, 1:2] * B + bary[:, 2:] * C
    return pts, bary


def _region_triangles(model: FaceModel) -> dict[str, np.ndarray]:
    """Triangle indices per region a marker may attach to (eyeball triangles excluded)."""
    rigid = np.zeros(model.n_vertices, bool)
    rigid[model.eyeball_vertices] = True
    skin = ~rigid[model.triangles].any(axis=1)
    return {r: np.flatnonzero(model.triangle_in_region(r) & skin) for r in FACE_REGIONS}


def _nearest_on_region(model: FaceModel, tris_of: dict, P: np.ndarray, regions
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points P (N, 3) (model frame) with region names (N,): nearest triangle (N,),
    barycentric (N, 3) and surface point (N, 3) within each point's own region."""
    n = len(P)
    tri = np.full(n, -1, np.int64)
    bary = np.full((n, 3), np.nan)
    pts = np.full((n, 3), np.nan)
    V, T = model.vertices, model.triangles
    regions = np.asarray(regions)
    for r in np.unique(regions):
        sel = np.flatnonzero(regions == r)
        cand = tris_of.get(str(r))
        if cand is None or not len(cand):
            continue
        M = len(sel)
        # candidates: the triangles with the nearest centroids (exact closest points among them)
        cen = V[T[cand]].mean(axis=1)
        dc = np.linalg.norm(P[sel][:, None] - cen[None], axis=2)          # (M, K_all)
        K = min(CANDIDATE_TRIANGLES, len(cand))
        near = np.argpartition(dc, K - 1, axis=1)[:, :K]
        Pm = np.repeat(P[sel], K, axis=0)
        tt = cand[near].ravel()
        q, b = closest_point_on_triangles(Pm, V[T[tt, 0]], V[T[tt, 1]], V[T[tt, 2]])
        d = np.linalg.norm(q - Pm, axis=1).reshape(M, K)
        best = d.argmin(axis=1)
        k = np.arange(M) * K + best
        tri[sel], bary[sel], pts[sel] = tt[k], b[k], q[k]
    return tri, bary, pts


def fit_similarity(model: FaceModel, neutral_m: np.ndarray, regions, *,
                   iterations: int = ICP_ITERATIONS) -> Similarity:
    """Similarity from the neutral markers (N, 3) (head frame, m; NaN rows ignored) onto the
    model: ICP-like, each marker matched to the nearest surface point of its own region."""
    regions = np.asarray(regions)
    X = np.asarray(neutral_m, float)
    use = np.isin(regions, FACE_REGIONS) & np.isfinite(X).all(axis=1)
    if use.sum() < 4:
        raise AttachmentError(f"need at least 4 face markers with a neutral position to attach "
                              f"to the model, got {int(use.sum())}")
    X, reg = X[use], regions[use]
    tris_of = _region_triangles(model)
    sim = Similarity.identity()
    prev = sim.apply(X)
    for _ in range(iterations):
        Y = sim.apply(X)
        _, _, Q = _nearest_on_region(model, tris_of, Y, reg)
        ok = np.isfinite(Q).all(axis=1)
        res = np.linalg.norm(Q - Y, axis=1)
        med = np.median(res[ok]) if ok.any() else 0.0
        keep = ok & (res <= TRIM_FACTOR * max(med, 1e-4))
        if keep.sum() < 4:
            break
        sim = umeyama(X[keep], Q[keep])
        cur = sim.apply(X)
        if np.abs(cur - prev).max() < ICP_TOLERANCE_M:
            break
        prev = cur
    if not SCALE_RANGE[0] <= sim.scale <= SCALE_RANGE[1]:
        raise AttachmentError(f"the markers fit the model only at scale {sim.scale:.2f} (outside "
                              f"{SCALE_RANGE}): are the neutral positions in metres, in the head "
                              f"frame?")
    return sim


@dataclass(frozen=True)
class Attachment:
    """Markers on the model: per marker (N, in session order) ``triangle`` (N,) int (-1: not
    attached), ``vertex_ids`` (N, 3) the triangle's vertices, ``barycentric`` (N, 3),
    ``distance_m`` (N,) from the aligned neutral marker to its surface point, and the
    ``similarity`` marker frame -> model frame."""

    model_name: str
    names: tuple
    regions: tuple
    triangle: np.ndarray
    vertex_ids: np.ndarray
    barycentric: np.ndarray
    distance_m: np.ndarray
    similarity: Similarity

    @property
    def n_markers(self) -> int:
        return len(self.names)

    @property
    def attached(self) -> np.ndarray:
        """(N,) bool: the marker is a feature point on the model."""
        return self.triangle >= 0

    def sample(self, vertex_field: np.ndarray) -> np.ndarray:
        """A field over the model's vertices (V, 3) (or (V, K), or (F, V, 3)) at the markers:
        (N, 3) (or (N, K), (F, N, 3)); NaN for markers that are not attached."""
        f = np.asarray(vertex_field, float)
        ids = np.where(self.attached[:, None], self.vertex_ids, 0)
        w = np.where(self.attached[:, None], self.barycentric, np.nan)
        if f.ndim == 3:
            return np.einsum("fnkc,nk->fnc", f[:, ids], w)
        return np.einsum("nk...,nk->n...", f[ids], w)

    def sample_matrix(self, n_vertices: int) -> np.ndarray:
        """(N, V) dense matrix S with S @ field = sample(field) (rows of zeros if not attached)."""
        S = np.zeros((self.n_markers, n_vertices))
        for k in range(3):
            np.add.at(S, (np.flatnonzero(self.attached), self.vertex_ids[self.attached, k]),
                      self.barycentric[self.attached, k])
        return S

    def points_m(self, model: FaceModel) -> np.ndarray:
        """(N, 3) the attachment points on ``model`` (NaN where not attached)."""
        return self.sample(model.vertices)

    # ---- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        markers = []
        for i, name in enumerate(self.names):
            e = {"name": name, "region": self.regions[i]}
            if self.attached[i]:
                e.update(triangle=int(self.triangle[i]),
                         barycentric=[round(float(b), 6) for b in self.barycentric[i]],
                         distance_mm=round(float(self.distance_m[i]) * 1e3, 3))
            markers.append(e)
        return {"facecap_attachment": ATTACHMENT_FORMAT, "model": self.model_name,
                "similarity": self.similarity.to_dict(), "markers": markers}

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path


def attach_markers(model: FaceModel, neutral_markers_m: np.ndarray, regions, names=None, *,
                   similarity: Similarity | None = None) -> Attachment:
    """Attach markers (neutral positions (N, 3), head frame, m, NaN allowed; regions (N,) names)
    to ``model``: similarity by region ICP (unless given), then each face marker to the nearest
    surface point of its own region. Returns an :class:`Attachment` in the markers' order."""
    X = np.asarray(neutral_markers_m, float)
    regions = tuple(str(r) for r in regions)
    if X.shape != (len(regions), 3):
        raise AttachmentError(f"expected neutral markers of shape ({len(regions)}, 3), "
                              f"got {X.shape}")
    names = tuple(names) if names is not None else tuple(f"marker_{i:02d}"
                                                         for i in range(len(regions)))
    sim = similarity if similarity is not None else fit_similarity(model, X, regions)
    face = np.isin(np.asarray(regions), FACE_REGIONS) & np.isfinite(X).all(axis=1)
    tri = np.full(len(X), -1, np.int64)
    bary = np.full((len(X), 3), np.nan)
    dist = np.full(len(X), np.nan)
    if face.any():
        Y = sim.apply(X[face])
        t, b, q = _nearest_on_region(model, _region_triangles(model), Y,
                                     np.asarray(regions)[face])
        tri[face], bary[face] = t, b
        dist[face] = np.linalg.norm(q - Y, axis=1)
        missing = face.copy()
        missing[face] = t < 0
        if missing.any():
            i = int(np.flatnonzero(missing)[0])
            raise AttachmentError(f"marker {names[i]!r}: the model has no surface in region "
                                  f"{regions[i]!r}")
    vids = np.where(tri[:, None] >= 0, model.triangles[np.maximum(tri, 0)], -1)
    return Attachment(model.name, names, regions, tri, vids, bary, dist, sim)


def load_attachment(path, model: FaceModel) -> Attachment:
    """Read an attachment JSON (as written by :meth:`Attachment.save`, possibly edited)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise AttachmentError(f"{path}: attachment file not found") from None
    except (OSError, ValueError) as e:
        raise AttachmentError(f"{path}: cannot read attachment JSON ({e})") from None
    if not isinstance(d, dict) or d.get("facecap_attachment") != ATTACHMENT_FORMAT:
        raise AttachmentError(f"{path}: facecap_attachment: expected format "
                              f"{ATTACHMENT_FORMAT}")
    try:
        s = d["similarity"]
        sim = Similarity(float(s["scale"]), np.asarray(s["R"], float).reshape(3, 3),
                         np.asarray(s["t_m"], float).reshape(3))
        markers = d["markers"]
    except (KeyError, TypeError, ValueError) as e:
        raise AttachmentError(f"{path}: similarity/markers: malformed ({e})") from None
    n = len(markers)
    tri = np.full(n, -1, np.int64)
    vids = np.full((n, 3), -1, np.int64)
    bary = np.full((n, 3), np.nan)
    names, regions = [], []
    for i, m in enumerate(markers):
        key = f"markers[{i}]"
        try:
            names.append(str(m["name"]))
            regions.append(str(m["region"]))
        except (KeyError, TypeError):
            raise AttachmentError(f"{path}: {key}: needs name and region") from None
        if "vertex" in m:
            v = int(m["vertex"])
            if not 0 <= v < model.n_vertices:
                raise AttachmentError(f"{path}: {key}.vertex: {v} outside "
                                      f"0..{model.n_vertices - 1}")
            hit = np.flatnonzero((model.triangles == v).any(axis=1))
            tri[i] = hit[0]
            vids[i] = model.triangles[hit[0]]
            bary[i] = (vids[i] == v).astype(float)
        elif "triangle" in m:
            t = int(m["triangle"])
            if not 0 <= t < model.n_triangles:
                raise AttachmentError(f"{path}: {key}.triangle: {t} outside "
                                      f"0..{model.n_triangles - 1}")
            b = np.asarray(m.get("barycentric", [1 / 3] * 3), float)
            if b.shape != (3,) or not np.isfinite(b).all() or abs(b.sum() - 1) > 1e-3:
                raise AttachmentError(f"{path}: {key}.barycentric: expected 3 numbers summing "
                                      f"to 1, got {m.get('barycentric')!r}")
            tri[i], vids[i], bary[i] = t, model.triangles[t], b / b.sum()
    dist = np.array([float(m.get("distance_mm", np.nan)) * 1e-3 for m in markers])
    return Attachment(str(d.get("model", model.name)), tuple(names), tuple(regions), tri, vids,
                      bary, dist, sim)
