"""Model fitting (paper section 5.1): deform the generic model onto one subject.

Two sources of the subject's shape:

- **a scanned head** (OBJ/PLY) with the user's landmarks on it (a JSON ``{name: [x, y, z]}``
  naming some of the model's landmarks: mouth corners, nose tip, eye corners, ...): the scan is
  brought into the model's frame by the rigid transform (Umeyama, no scale: the subject keeps
  their size) of those landmarks, then the displacements u_i = p_i - p0_i at the landmarks
  deform every vertex by eq. 17 ("scatter data interpolation"). Optionally
  (``surface_samples``) a second pass adds evenly spread face vertices, each displaced to the
  nearest scan vertex, as further constraints, so the face follows the scan between landmarks.
- **no scan**: the subject's own neutral marker cloud (head frame): the markers are attached to
  the model (similarity), the offsets between the aligned markers and their attachment points
  deform the model (eq. 17, with the model's fixed points held), and the result is taken back
  through the similarity into the subject's head frame, so the avatar has the subject's size and
  proportions and the markers lie on its skin.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from facecap_common.errors import FacecapError

from .attach import Attachment, Similarity, attach_markers, umeyama
from .face_model import FaceModel
from .rbf import RBFInterpolator

__all__ = ["FitError", "fit_to_scan", "fit_to_markers", "FIT_SCALE_MM"]

#: r0 of eq. 17 for fitting: the paper's 64 (mm)
FIT_SCALE_MM = 64.0
MIN_LANDMARKS = 4
SNAP_MAX_MM = 15.0              # a face vertex farther than this from the scan is not snapped
MIN_SPACING_MM = 3.0            # surface samples this close to a landmark are left out
MM_TO_M = 1e-3


class FitError(FacecapError):
    """The model cannot be fitted (too few landmarks, unknown landmark names, empty scan)."""


def _spaced(points: np.ndarray, spacing: float) -> np.ndarray:
    """(M,) bool: a subset of points (M, 3) at least ``spacing`` apart (greedy, in order); the
    slit's duplicate vertices and close neighbours would make eq. 17 ill-conditioned."""
    keep = np.zeros(len(points), bool)
    kept = np.empty((0, 3))
    for i, p in enumerate(points):
        if not len(kept) or np.min(np.linalg.norm(kept - p, axis=1)) >= spacing:
            keep[i] = True
            kept = np.vstack([kept, p])
    return keep


def _deform(model: FaceModel, controls_m: np.ndarray, displacements: np.ndarray,
            scale_mm: float) -> np.ndarray:
    """Every vertex displaced by eq. 17 through the control points (n, 3)."""
    return model.vertices + RBFInterpolator(controls_m, scale_mm)(model.vertices, displacements)


def fit_to_scan(model: FaceModel, scan_vertices: np.ndarray, landmarks: dict, *,
                scan_scale: float = 1.0, surface_samples: int = 0,
                scale_mm: float = FIT_SCALE_MM, name: str = "fitted") -> tuple[FaceModel, dict]:
    """Fit ``model`` to a scan: vertices (S, 3) in the scan's units (times ``scan_scale`` gives
    metres), ``landmarks`` {model landmark name: (3,) scan coordinates}. Returns the fitted model
    (model frame, metres) and a report (landmark residuals before/after, mm)."""
    unknown = [n for n in landmarks if n not in model.landmarks]
    if unknown:
        raise FitError(f"landmark {unknown[0]!r} is not a landmark of model {model.name!r} "
                       f"(has: {', '.join(sorted(model.landmarks))})")
    if len(landmarks) < MIN_LANDMARKS:
        raise FitError(f"need at least {MIN_LANDMARKS} landmarks on the scan, got "
                       f"{len(landmarks)}")
    names = sorted(landmarks)
    P_scan = np.array([landmarks[n] for n in names], float).reshape(-1, 3) * scan_scale
    P0 = np.array([model.landmark(n) for n in names])
    rigid = umeyama(P_scan, P0, with_scale=False)
    P = rigid.apply(P_scan)
    S = np.asarray(scan_vertices, float).reshape(-1, 3) * scan_scale
    if not len(S):
        raise FitError("the scan has no vertices")
    S = rigid.apply(S)
    controls, disp = P0, P - P0
    V = _deform(model, controls, disp, scale_mm)
    if surface_samples > 0:
        skin = np.flatnonzero((model.mobility > 0.5) & ~np.isin(np.arange(model.n_vertices),
                                                                model.eyeball_vertices))
        pick = skin[np.linspace(0, len(skin) - 1, min(surface_samples, len(skin))).astype(int)]
        d, j = cKDTree(S).query(V[pick])
        # not on top of a landmark (eq. 17 needs distinct control points)
        near_lm = cKDTree(P0).query(model.vertices[pick])[0] < MIN_SPACING_MM * MM_TO_M
        ok = (d < SNAP_MAX_MM * MM_TO_M) & ~near_lm & _spaced(model.vertices[pick],
                                                               MIN_SPACING_MM * MM_TO_M)
        controls = np.vstack([P0, model.vertices[pick[ok]]])
        disp = np.vstack([P - P0, S[j[ok]] - model.vertices[pick[ok]]])
        V = _deform(model, controls, disp, scale_mm)
    fitted = model.with_vertices(V, name=name)
    after = np.linalg.norm(np.array([fitted.landmark(n) for n in names]) - P, axis=1)
    report = {"landmarks": len(names), "residual_before_mm": float(
        np.linalg.norm(P0 - P, axis=1).max() * 1e3), "residual_after_mm": float(after.max() * 1e3),
        "scan_to_model": Similarity(1.0, rigid.R, rigid.t).to_dict()}
    return fitted, report


def fit_to_markers(model: FaceModel, neutral_m: np.ndarray, regions, names, *,
                   attachment: Attachment | None = None, scale_mm: float = FIT_SCALE_MM,
                   name: str = "fitted") -> tuple[FaceModel, Attachment, dict]:
    """Fit ``model`` to the subject's neutral markers (N, 3) (head frame, m, NaN allowed) with
    their regions and names. Returns the fitted model in the subject's head frame, the markers'
    attachment to it and a report (marker-to-skin distances before/after, mm).

    The automatic attachment puts each marker at the nearest skin point, so the fit makes the
    skin pass through the markers and gives the avatar the subject's size, but it cannot tell
    where *along* the skin a marker sits. An ``attachment`` that says which model point each
    marker is (the automatic one, edited) makes those points the correspondences, and the
    avatar then also takes the subject's proportions along the face (mouth width, face height).
    """
    att0 = attachment if attachment is not None else attach_markers(model, neutral_m, regions,
                                                                    names)
    sim = att0.similarity
    face = att0.attached
    X = np.asarray(neutral_m, float)
    target = sim.apply(X[face])                          # the markers in the model frame
    on_skin = att0.points_m(model)[face]
    fixed = model.vertices[model.fixed_points]
    controls = np.vstack([on_skin, fixed])
    disp = np.vstack([target - on_skin, np.zeros_like(fixed)])
    V_model = _deform(model, controls, disp, scale_mm)
    V = sim.inverse_apply(V_model)                       # back into the subject's head frame
    fitted = model.with_vertices(V, name=name)
    att = attach_markers(fitted, X, regions, names)
    before = np.linalg.norm(target - on_skin, axis=1)
    report = {"markers": int(face.sum()), "scale": sim.scale,
              "distance_before_mm": float(before.max() * 1e3),
              "distance_after_mm": float(np.nanmax(att.distance_m) * 1e3)}
    return fitted, att, report
