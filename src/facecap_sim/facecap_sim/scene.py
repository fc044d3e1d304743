"""The scene at one instant and the one-bounce tracing rule shared by renderer and ground truth.

A camera ray first meets the nearest of: the head (union of ellipsoids), an occluder (the finger
artefact), the ruler plate, a mirror. A ray that reaches a mirror's glass first continues as the
reflected ray (H = I - 2 u u^T, paper eq. 12), traced here against the reflected scene
X' = H (X - Theta) + Theta with the same origin, so path lengths stay comparable. One bounce.

Markers are flat discs lying on the skin. Facial motion moves them a few mm off the rigid skin
ellipsoids, so a disc hit counts when it is no deeper than ``skin_tolerance_mm`` behind the skin
hit along the same ray; occluders (finger) and mirrors hide discs strictly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import Rectangle, intersect_rectangle, intersect_union

BACKGROUND_BGR = (0.30, 0.26, 0.22)        # the wall behind the subject
MIRROR_BACKGROUND_BGR = (0.42, 0.40, 0.36)  # what the mirrors show behind the head
MIRROR_FRAME_BGR = (0.12, 0.12, 0.12)
MIRROR_REFLECTANCE = 0.92
LIGHT_DIR = np.array([-0.35, -0.55, -0.76]) / np.linalg.norm([-0.35, -0.55, -0.76])
AMBIENT = 0.38                              # Lambert + ambient shading weights
DIFFUSE = 0.62


@dataclass
class Scene:
    """Everything visible at one instant, camera frame (mm).

    head: ellipsoids after the head pose; occluders: extra ellipsoids (may be empty);
    ruler_plate: the world-fixed bar; markers (N, 3) disc centres and normals (N, 3) unit
    (head markers then ruler dots); R, t: the head pose (head frame -> camera frame); beads
    (N,) bool markers that are spheres (their disc faces each view, see :meth:`marker_discs`).
    """

    head: tuple
    occluders: tuple
    ruler_plate: Rectangle
    markers: np.ndarray
    normals: np.ndarray
    R: np.ndarray
    t: np.ndarray
    beads: np.ndarray | None = None

    def reflected(self, mirror) -> "Scene":
        """The virtual scene seen in a mirror."""
        return Scene(tuple(e.reflected(mirror) for e in self.head),
                     tuple(e.reflected(mirror) for e in self.occluders),
                     self.ruler_plate.reflected(mirror), mirror.reflect(self.markers),
                     self.normals @ mirror.H, self.R, self.t, self.beads)

    def marker_discs(self, view: int, mirrors) -> tuple[np.ndarray, np.ndarray]:
        """Disc centres and normals (N, 3) as seen in ``view`` (virtual for a mirror view). A
        bead (sphere) shows the view its silhouette: a disc facing that (virtual) camera."""
        if view == 0:
            centres, normals = self.markers, self.normals
        else:
            m = mirrors[view - 1]
            centres, normals = m.reflect(self.markers), self.normals @ m.H
        if self.beads is not None and self.beads.any():
            normals = normals.copy()
            c = centres[self.beads]
            normals[self.beads] = -c / np.linalg.norm(c, axis=1, keepdims=True)
        return centres, normals


@dataclass
class Trace:
    """Per-ray result: view (P,) int8 (0 front, 1/2 mirror views, -1 mirror frame or nothing
    a marker could be seen through), occ_depth (P,) path length beyond which a marker disc is
    hidden, colour (P, 3) BGR in [0, 1] of the surface (only when shaded)."""

    view: np.ndarray
    occ_depth: np.ndarray
    colour: np.ndarray | None = None


def _lambert(cos_incidence: np.ndarray) -> np.ndarray:
    """Lambert + ambient shading factor for cosines of the light incidence angle."""
    return AMBIENT + DIFFUSE * np.clip(cos_incidence, 0, None)


def static_hits(dirs: np.ndarray, rig) -> dict:
    """Path lengths (P,) of origin rays to the world-fixed parts of the rig, which do not change
    from frame to frame: each mirror's frame and glass, the ruler plate and its two reflections.
    The renderer computes these once for the pixel grid."""
    out = {"plate": intersect_rectangle(dirs, rig.ruler_plate)}
    for k, mirror in enumerate(rig.mirrors):
        out[f"frame{k}"] = intersect_rectangle(dirs, mirror.rect)
        out[f"glass{k}"] = intersect_rectangle(dirs, rig.mirror_glass(k))
        out[f"plate{k}"] = intersect_rectangle(dirs, rig.ruler_plate.reflected(mirror))
    return out


def _solid(dirs: np.ndarray, scene: Scene, tol: float, light: np.ndarray, shade: bool,
           t_plate: np.ndarray):
    """Nearest solid surface of a (real or virtual) scene: hit t, marker occlusion depth, colour."""
    t_head, which, n_head = intersect_union(dirs, scene.head)
    t_occ, which_occ, n_occ = (intersect_union(dirs, scene.occluders) if scene.occluders
                               else (np.full(len(dirs), np.inf, dirs.dtype), None, None))
    t = np.minimum(np.minimum(t_head, t_occ), t_plate)
    occ = np.minimum(np.minimum(t_head + tol, t_occ), t_plate + tol)
    colour = None
    if shade:
        colour = np.empty((len(dirs), 3), dirs.dtype)
        colour[:] = BACKGROUND_BGR
        L = light.astype(dirs.dtype)
        i = np.flatnonzero(np.isfinite(t_head) & (t_head <= t))
        albedo = np.array([e.colour for e in scene.head], dirs.dtype)
        colour[i] = albedo[which[i]] * _lambert(n_head[i] @ L)[:, None]
        if which_occ is not None:
            i = np.flatnonzero(np.isfinite(t_occ) & (t_occ <= t))
            albedo = np.array([e.colour for e in scene.occluders], dirs.dtype)
            colour[i] = albedo[which_occ[i]] * _lambert(n_occ[i] @ L)[:, None]
        i = np.flatnonzero(np.isfinite(t_plate) & (t_plate <= t))
        colour[i] = np.array(scene.ruler_plate.colour, dirs.dtype) \
            * _lambert(np.array([scene.ruler_plate.normal @ light]))
    return t, occ, colour


def trace(dirs: np.ndarray, scene: Scene, rig, shade: bool = False,
          static: dict | None = None) -> Trace:
    """Trace origin rays (P, 3) through the rig with one mirror bounce.

    ``static``: :func:`static_hits` of the same rays, if already known.
    """
    tol = rig.cfg.skin_tolerance_mm
    if static is None:
        static = static_hits(dirs, rig)
    t, occ, colour = _solid(dirs, scene, tol, LIGHT_DIR, shade, static["plate"])
    view = np.zeros(len(dirs), np.int8)
    for k, mirror in enumerate(rig.mirrors):
        t_frame, t_glass = static[f"frame{k}"], static[f"glass{k}"]
        on_glass = np.isfinite(t_glass) & (t_glass < t)
        on_frame = np.isfinite(t_frame) & (t_frame < t) & ~on_glass
        if on_frame.any():
            view[on_frame] = -1
            occ[on_frame] = t_frame[on_frame]
            if shade:
                colour[on_frame] = MIRROR_FRAME_BGR
        if not on_glass.any():
            continue
        idx = np.flatnonzero(on_glass)
        virtual = scene.reflected(mirror)
        t_v, occ_v, col_v = _solid(dirs[idx], virtual, tol, mirror.H @ LIGHT_DIR, shade,
                                   static[f"plate{k}"][idx])
        view[idx] = k + 1
        occ[idx] = occ_v
        if shade:
            col_v[~np.isfinite(t_v)] = MIRROR_BACKGROUND_BGR
            colour[idx] = col_v * MIRROR_REFLECTANCE
    return Trace(view, occ, colour)


def make_scene(rig, R: np.ndarray, t: np.ndarray, displacement: np.ndarray,
               occluders: tuple = ()) -> Scene:
    """The scene for head pose (R (3, 3), t (3,) mm) and facial displacement (N_head, 3) in the
    head frame; the ruler stays fixed in the world."""
    head = rig.head
    X = head.neutral + displacement
    normals = head.skin_normals(X)
    markers = np.vstack([X @ R.T + t, rig.ruler_points])
    nrm = np.vstack([normals @ R.T, np.tile(rig.ruler_normal, (len(rig.ruler_points), 1))])
    return Scene(tuple(e.moved(R, t) for e in head.ellipsoids), tuple(occluders),
                 rig.ruler_plate, markers, nrm, R, t, rig.beads)
