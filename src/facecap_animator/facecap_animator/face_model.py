"""The generic face model (paper section 5.1, fig. 7a) with its 11 regions (fig. 8).

A :class:`FaceModel` is a triangle mesh in the *head frame* of facecap (metres; origin at the
ear-marker centroid, axes of the camera at the neutral frame: x right, y down, z away from the
camera, so the face looks toward -z) plus what the animation needs:

- ``region`` (V,) the region of each vertex, an index into
  :data:`facecap_common.session.FACE_REGIONS`;
- ``landmarks`` named vertices (nose tip, mouth corners, eye corners, jaw hinges, ...): the
  correspondences of model fitting (section 5.1) and of the marker attachment;
- a topology that separates the upper and the lower lip (the mouth slit) and the upper and the
  lower eyelid of each eye, so the mouth can open and the lids close over the eyeballs;
- ``lid_angle`` (V,) the angle (rad) by which each eyelid vertex of the open eye is rotated about
  its eyeball's horizontal axis away from the closed lid (section 5.2: "the vertices on the eyelid
  move downward along the model of the eyeballs");
- ``mobility`` (V,) in [0, 1]: 0 on the back of the head, the crown, the bottom of the neck and
  the eyeballs (the area the paper holds still with fixed points), 1 on the face;
- ``fixed_points`` / ``jaw_points``: vertices used as the paper's fixed and (jaw) hypothetical
  control points (section 5.2).

:func:`generic_model` builds the shipped model procedurally (cached): a radial grid over a smooth
union of the ellipsoids of the synthetic rig's head (``facecap_sim/head.py``: same sizes, so the
rig's markers land on the skin) with a brow ridge, eye sockets, cheekbones, lips and a chin added,
a neck, and two eyeballs. :func:`save_model` / :func:`load_model` write and read any model as an
OBJ (or PLY) mesh plus a JSON sidecar of the same stem (regions, landmarks, lids, ...): any head
mesh with such a sidecar can replace the generic one.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.outputs import write_atomic
from facecap_common.session import FACE_REGIONS

__all__ = ["FACE_REGIONS", "ModelError", "Eye", "FaceModel", "generic_model",
           "build_generic_model", "save_model", "load_model", "read_mesh"]

SIDECAR_FORMAT = 1
MM = 1e-3                       # the builder works in millimetres; the model is in metres


class ModelError(FacecapError):
    """A face model file (mesh or sidecar) is missing or malformed."""


@dataclass(frozen=True)
class Eye:
    """One eye: eyeball sphere (centre_m (3,), radius_m) and its vertex sets (int arrays):
    ``eyeball`` (rigid), ``upper_lid`` and ``lower_lid`` (skin vertices that rotate about the
    eyeball's x axis through ``centre_m`` when the eye closes)."""

    side: str                   # 'left' or 'right' (the subject's; left is +x)
    centre_m: np.ndarray
    radius_m: float
    eyeball: np.ndarray
    upper_lid: np.ndarray
    lower_lid: np.ndarray

    @property
    def region(self) -> str:
        return f"{self.side}_eye"


@dataclass(frozen=True)
class FaceModel:
    """A face mesh with regions and landmarks, head frame, metres (see the module docstring).

    vertices (V, 3) float64; triangles (T, 3) int64 (counter-clockwise seen from outside);
    region (V,) int8 index into FACE_REGIONS; mobility (V,) float64; lid_angle (V,) float64 rad;
    colours (V, 3) float64 RGB in [0, 1] (rendering only); landmarks name -> vertex index;
    lip_upper / lip_lower (K,) the vertices of the mouth slit on the upper / lower lip (the
    corners are in both); eyes (left, right); fixed_points, jaw_points vertex indices.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    region: np.ndarray
    landmarks: dict
    lip_upper: np.ndarray
    lip_lower: np.ndarray
    eyes: tuple
    lid_angle: np.ndarray
    mobility: np.ndarray
    fixed_points: np.ndarray
    jaw_points: np.ndarray
    colours: np.ndarray
    meta: dict = field(default_factory=dict)

    # ---- sizes and regions ---------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @property
    def region_names(self) -> tuple:
        """(V,) the region name of every vertex."""
        return tuple(FACE_REGIONS[i] for i in self.region)

    def region_index(self, name: str) -> int:
        try:
            return FACE_REGIONS.index(name)
        except ValueError:
            raise ModelError(f"unknown face region {name!r} (one of {', '.join(FACE_REGIONS)})") \
                from None

    def region_mask(self, name: str) -> np.ndarray:
        """(V,) bool: the vertices of region ``name``."""
        return self.region == self.region_index(name)

    def triangle_in_region(self, name: str) -> np.ndarray:
        """(T,) bool: triangles with at least one vertex in region ``name``."""
        return self.region_mask(name)[self.triangles].any(axis=1)

    def landmark(self, name: str) -> np.ndarray:
        """(3,) position (m) of a named landmark."""
        try:
            return self.vertices[self.landmarks[name]]
        except KeyError:
            raise ModelError(f"model {self.name!r} has no landmark {name!r} "
                             f"(has: {', '.join(sorted(self.landmarks))})") from None

    def landmark_positions(self, names=None) -> tuple[tuple, np.ndarray]:
        """(names, (L, 3) positions) of the given (default: all) landmarks."""
        names = tuple(sorted(self.landmarks)) if names is None else tuple(names)
        return names, np.array([self.landmark(n) for n in names]).reshape(-1, 3)

    @property
    def eyeball_vertices(self) -> np.ndarray:
        return np.concatenate([e.eyeball for e in self.eyes]) if self.eyes else \
            np.zeros(0, int)

    def with_vertices(self, vertices: np.ndarray, name: str | None = None) -> "FaceModel":
        """The same topology and labels on new vertex positions (V, 3) m (model fitting); the
        eyeball centres follow their eyeball vertices."""
        vertices = np.asarray(vertices, float)
        if vertices.shape != self.vertices.shape:
            raise ValueError(f"expected vertices of shape {self.vertices.shape}, "
                             f"got {vertices.shape}")
        eyes = []
        for e in self.eyes:
            old = self.vertices[e.eyeball]
            new = vertices[e.eyeball]
            scale = float(np.sqrt(((new - new.mean(0)) ** 2).sum(1).mean()
                                  / max(((old - old.mean(0)) ** 2).sum(1).mean(), 1e-30)))
            eyes.append(replace(e, centre_m=e.centre_m - old.mean(0) + new.mean(0),
                                radius_m=e.radius_m * scale))
        return replace(self, vertices=vertices, eyes=tuple(eyes),
                       name=self.name if name is None else name)


# ============================================================================ the generic head
# Sizes of the synthetic rig's head (facecap_sim/head.py, model frame = head frame before the
# origin moves to the ear-marker centroid), mm: (centre, semi-axes). The rig's 50 feature markers
# lie on the cranium and jaw; the model's skin follows the same surfaces.
_CRANIUM = ((0.0, -15.0, 10.0), (74.0, 108.0, 100.0))
_JAW = ((0.0, 40.0, -12.0), (58.0, 56.0, 82.0))
_NOSE = ((0.0, 2.0, -88.0), (10.0, 22.0, 17.0))
_NECK = ((0.0, 140.0, 25.0), (52.0, 80.0, 52.0))
# The rig's ear markers (ear ellipsoids at (+-77, -2, 12), semi-axes (7, 28, 14), marker
# directions (+-0.55, -+0.45, -0.70)): their centroid is the head-frame origin.
_EAR_CENTRE, _EAR_SEMI, _EAR_DIR = (77.0, -2.0, 12.0), (7.0, 28.0, 14.0), (0.55, 0.45, -0.70)

_RAY_ORIGIN = np.array([0.0, 10.0, 5.0])  # inside the head; the grid is radial about it
_SMOOTH_UNION_MM = 10.0         # fillet radius of the smooth union of the ellipsoids
_RAY_STEP_MM = 0.5
_RAY_MAX_MM = 200.0
N_COLUMNS = 112                 # grid columns around the head (longitude)
N_ROWS = 64                     # grid rows from the crown to below the jaw (latitude)
N_NECK_ROWS = 6                 # rows of the neck below the jaw
_LAT_TOP, _LAT_BOTTOM = np.radians(-86.0), np.radians(70.0)
_GRID_DENSITY = 0.28            # column spacing at the front relative to the mean (denser face)
_ROW_DENSITY = 0.45
NECK_RADIUS_MM = (47.0, 45.0)   # the neck: a vertical elliptic cylinder below the jaw (x, z)
NECK_BOTTOM_MM = 178.0          # y of the neck's open bottom rim (model frame)

# Facial features: Gaussian bumps along the ray (mm): (x, y, sigma_x, sigma_y, height, mirror).
_FEATURES = (
    (0.0, -36.0, 30.0, 5.0, 3.0, False),     # brow ridge
    (32.0, -24.0, 12.0, 9.0, -5.0, True),    # eye sockets
    (45.0, -4.0, 12.0, 10.0, 3.0, True),     # cheekbones
    (0.0, 41.0, 20.0, 4.5, 3.5, False),      # upper lip
    (0.0, 53.0, 18.0, 4.5, 3.5, False),      # lower lip
    (29.0, 47.0, 4.0, 4.0, -2.0, True),      # mouth corners
    (0.0, 73.0, 14.0, 7.0, 3.0, False),      # chin
    (0.0, 31.0, 4.0, 4.0, 1.0, False),       # philtrum
)
MOUTH_LINE_Y_MM = 47.0          # the rig's mouth corners lie at y = 46.5
MOUTH_HALF_WIDTH_MM = 28.0
EYE_CENTRE_MM = (32.0, -24.0)   # (|x|, y) of each eye on the face
EYEBALL_RADIUS_MM = 12.0
LID_RADIUS_MM = 13.2            # the lids lie on a sphere just outside the eyeball
EYE_HALF_WIDTH_MM = 11.0        # half the palpebral fissure
LID_OPEN_UP_DEG = 24.0          # the open upper lid margin, above the closed position
LID_OPEN_DOWN_DEG = 12.0        # the open lower lid margin, below it
LID_EXTENT_DEG = 40.0           # lid skin (on the lid sphere) this far around the eye's axis
LID_BLEND_DEG = 18.0            # then blended into the face over this angle
EYEBALL_SEGMENTS = (18, 12)     # (around, pole to pole) of each eyeball sphere
IRIS_DEG, PUPIL_DEG = 28.0, 11.0

SKIN_RGB = (0.86, 0.67, 0.55)
LIP_RGB = (0.72, 0.42, 0.40)
SCLERA_RGB = (0.95, 0.95, 0.92)
IRIS_RGB = (0.30, 0.45, 0.62)
PUPIL_RGB = (0.05, 0.05, 0.07)


def _ear_origin_mm() -> np.ndarray:
    """The head-frame origin in the model frame: the centroid of the rig's four ear markers."""
    d = np.array(_EAR_DIR) / np.linalg.norm(_EAR_DIR)
    c, s = np.array(_EAR_CENTRE), np.array(_EAR_SEMI)
    pts = [c * (sx, 1, 1) + s * d * (sx, sy, 1) for sx in (1, -1) for sy in (1, -1)]
    return np.mean(pts, axis=0)


def _ellipsoid_sdf(p: np.ndarray, centre, semi) -> np.ndarray:
    """Approximate signed distance (mm) of points (..., 3) to an axis-aligned ellipsoid."""
    rel = p - np.asarray(centre)
    k = np.linalg.norm(rel / np.asarray(semi), axis=-1)
    # exact along the ray from the centre: |p - c| (1 - 1/k)
    return np.linalg.norm(rel, axis=-1) * (1.0 - 1.0 / np.maximum(k, 1e-9))


def _smin(a, b, k):
    """Polynomial smooth minimum (fillet of radius ~k)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _head_sdf(p: np.ndarray) -> np.ndarray:
    d = _ellipsoid_sdf(p, *_CRANIUM)
    d = _smin(d, _ellipsoid_sdf(p, *_JAW), _SMOOTH_UNION_MM)
    return _smin(d, _ellipsoid_sdf(p, *_NOSE), 0.5 * _SMOOTH_UNION_MM)


def _directions(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Unit ray directions (..., 3): longitude about y (0 = toward -z, the face), latitude
    positive downward (+y)."""
    cl = np.cos(lat)
    return np.stack([np.sin(lon) * cl, np.sin(lat), -np.cos(lon) * cl], axis=-1)


def _cast(dirs: np.ndarray) -> np.ndarray:
    """Distances (...) from the ray origin to the outermost skin crossing along ``dirs``."""
    flat = dirs.reshape(-1, 3)
    t = np.arange(0.0, _RAY_MAX_MM, _RAY_STEP_MM)
    out = np.empty(len(flat))
    for s in range(0, len(flat), 512):
        d = flat[s:s + 512]
        f = _head_sdf(_RAY_ORIGIN + d[:, None, :] * t[None, :, None])      # (B, S)
        inside = f < 0
        last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)   # last inside sample
        last = np.minimum(last, len(t) - 2)
        rows = np.arange(len(d))
        f0, f1 = f[rows, last], f[rows, last + 1]
        out[s:s + 512] = t[last] + _RAY_STEP_MM * -f0 / np.where(f1 == f0, 1.0, f1 - f0)
    return out.reshape(dirs.shape[:-1])


def _bumps(p: np.ndarray) -> np.ndarray:
    """Radial offsets (mm) of the facial features at skin points (..., 3), front only."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    front = np.clip((-z - 30.0) / 30.0, 0.0, 1.0)
    out = np.zeros(x.shape)
    for fx, fy, sx, sy, h, mirror in _FEATURES:
        for sgn in ((1, -1) if mirror else (1,)):
            out += h * np.exp(-0.5 * (((x - sgn * fx) / sx) ** 2 + ((y - fy) / sy) ** 2))
    return out * front


def _warp(s: np.ndarray, density: float) -> np.ndarray:
    """Monotonic map of [-1, 1] onto itself, slope ``density`` at 0 (denser sampling there)."""
    return s * (density + (1.0 - density) * s * s)


def _solve_direction(target_xy, lon0, lat0, iters=8) -> tuple[float, float]:
    """(lon, lat) of the grid ray whose skin point has (x, y) = target_xy (model frame, mm)."""
    lon, lat = lon0, lat0
    for _ in range(iters):
        d = _directions(np.array(lon), np.array(lat))
        p = _RAY_ORIGIN + d * _cast(d[None])[0]
        p = p + d * _bumps(p[None])[0]
        rel = np.array([target_xy[0], target_xy[1], p[2]]) - _RAY_ORIGIN
        lon = float(np.arctan2(rel[0], -rel[2]))
        lat = float(np.arcsin(rel[1] / np.linalg.norm(rel)))
    return lon, lat


def rotate_about_x(p: np.ndarray, centre: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Points (M, 3) rotated about the x axis through ``centre`` (3,) by ``angle`` (M,) rad; a
    positive angle moves a point in front of the centre (toward -z) downward (+y)."""
    q = p - centre
    c, s = np.cos(angle), np.sin(angle)
    y = c * q[:, 1] - s * q[:, 2]
    z = s * q[:, 1] + c * q[:, 2]
    return np.stack([q[:, 0], y, z], 1) + centre


def _sphere_exit(dirs: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Distance along rays from the ray origin to the far intersection with a sphere (NaN if
    missed)."""
    oc = _RAY_ORIGIN - centre
    b = dirs @ oc
    disc = b * b - (oc @ oc - radius * radius)
    return np.where(disc >= 0, -b + np.sqrt(np.maximum(disc, 0)), np.nan)


def _uv_sphere(centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (M, 3), triangles (K, 3) (outward) and forward angle (M,) deg of a UV sphere whose
    poles lie on its forward axis (-z) so that the iris is a ring of rows."""
    n_around, n_rings = EYEBALL_SEGMENTS
    theta = np.linspace(0, np.pi, n_rings + 1)[1:-1]          # angle from the forward pole
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), -np.cos(T)], -1).reshape(-1, 3)
    verts = np.vstack([[0, 0, -1.0], ring, [0, 0, 1.0]]) * radius + centre
    ang = np.degrees(np.concatenate([[0.0], T.ravel(), [180.0]]))
    tris = []
    idx = lambda r, a: 1 + r * n_around + (a % n_around)  # noqa: E731
    for a in range(n_around):
        tris.append((0, idx(0, a + 1), idx(0, a)))
        for r in range(n_rings - 2):
            tris += [(idx(r, a), idx(r, a + 1), idx(r + 1, a + 1)),
                     (idx(r, a), idx(r + 1, a + 1), idx(r + 1, a))]
        last = len(verts) - 1
        tris.append((idx(n_rings - 2, a), idx(n_rings - 2, a + 1), last))
    tris = np.array(tris)
    # orient outward
    n = np.cross(verts[tris[:, 1]] - verts[tris[:, 0]], verts[tris[:, 2]] - verts[tris[:, 0]])
    if np.einsum("ij,ij->", n, verts[tris].mean(1) - centre) < 0:
        tris = tris[:, ::-1]
    return verts, tris, ang


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def build_generic_model() -> FaceModel:
    """Build the generic face model (uncached; :func:`generic_model` caches it)."""
    # ---- the grid of rays, with exact rows through the mouth line and the eyes -------------
    lon = np.pi * _warp(np.linspace(-1, 1, N_COLUMNS, endpoint=False), _GRID_DENSITY)
    mid, half = (_LAT_TOP + _LAT_BOTTOM) / 2, (_LAT_BOTTOM - _LAT_TOP) / 2
    lat = mid + half * _warp(np.linspace(-1, 1, N_ROWS), _ROW_DENSITY)
    # the mouth line and the eye row become grid rows
    _, lat_mouth = _solve_direction((0.0, MOUTH_LINE_Y_MM), 0.0, 0.3)
    lon_eye, lat_eye = _solve_direction(EYE_CENTRE_MM, 0.3, -0.3)
    row_mouth = int(np.argmin(np.abs(lat - lat_mouth)))
    row_eye = int(np.argmin(np.abs(lat - lat_eye)))
    lat[row_mouth], lat[row_eye] = lat_mouth, lat_eye
    # the eye columns: the column nearest each eye's centre is put exactly on it
    col_eye_l = int(np.argmin(np.abs(lon - lon_eye)))
    col_eye_r = int(np.argmin(np.abs(lon + lon_eye)))
    lon[col_eye_l], lon[col_eye_r] = lon_eye, -lon_eye
    assert np.all(np.diff(lat) > 0) and np.all(np.diff(lon) > 0)

    LON, LAT = np.meshgrid(lon, lat)                       # (R, C)
    dirs = _directions(LON, LAT)
    r = _cast(dirs)
    skin = _RAY_ORIGIN + dirs * r[..., None]
    r = r + _bumps(skin)

    # ---- eyes: eyeball centres behind the sockets, lids on a sphere around them ------------
    eye_centres = []
    for col in (col_eye_l, col_eye_r):
        d = dirs[row_eye, col]
        front = r[row_eye, col]
        # straight behind the lid's front point, so that the closed slit is at the eyeball's
        # equator and the pupil looks forward (-z)
        eye_centres.append(_RAY_ORIGIN + d * front + np.array([0, 0, LID_RADIUS_MM - 0.4]))
    eye_centres = np.array(eye_centres)
    lid_weight = np.zeros(r.shape)
    for c in eye_centres:
        t_exit = _sphere_exit(dirs, c, LID_RADIUS_MM)
        p = _RAY_ORIGIN + dirs * np.nan_to_num(t_exit)[..., None]
        q = p - c
        ang = np.degrees(np.arccos(np.clip(-q[..., 2] / LID_RADIUS_MM, -1, 1)))
        w = np.where(np.isfinite(t_exit), _smoothstep((LID_EXTENT_DEG + LID_BLEND_DEG - ang)
                                                       / LID_BLEND_DEG), 0.0)
        w = np.where(dirs[..., 2] < 0, w, 0.0)
        r = np.where(w > 0, (1 - w) * r + w * np.nan_to_num(t_exit), r)
        lid_weight = np.maximum(lid_weight, w)
    grid = _RAY_ORIGIN + dirs * r[..., None]             # (R, C, 3) mm, model frame

    # ---- the neck: rows from the jaw's rim down to the neck's bottom ring ------------------
    rim = grid[-1]
    neck_c = np.array(_NECK[0])
    phi = np.arctan2(rim[:, 0] - neck_c[0], -(rim[:, 2] - neck_c[2]))
    neck_rows = []
    for k in range(1, N_NECK_ROWS + 1):
        a = k / N_NECK_ROWS
        y = rim[:, 1] + a * (NECK_BOTTOM_MM - rim[:, 1])
        ring = np.stack([neck_c[0] + NECK_RADIUS_MM[0] * np.sin(phi), y,
                         neck_c[2] - NECK_RADIUS_MM[1] * np.cos(phi)], 1)
        blend = _smoothstep(a * 2.0)
        neck_rows.append((1 - blend) * rim * (1, 0, 1) + blend * ring * (1, 0, 1)
                         + np.outer(y, (0, 1, 0)))
    grid = np.concatenate([grid, np.array(neck_rows)], axis=0)
    R, C = grid.shape[:2]
    lid_weight = np.concatenate([lid_weight, np.zeros((N_NECK_ROWS, C))], 0)

    # ---- vertices: grid, crown pole, slit duplicates --------------------------------------
    verts = [grid.reshape(-1, 3)]
    vid = np.arange(R * C).reshape(R, C)
    pole = R * C
    verts.append((_RAY_ORIGIN + np.array([0, -1.0, 0]) * _cast(np.array([[0, -1.0, 0]]))[0])[None])
    n_v = R * C + 1

    def slit_columns(row, lo_x, hi_x):
        """Columns of a slit along ``row`` between x = lo_x and hi_x (inclusive corners)."""
        x = grid[row, :, 0]
        front = grid[row, :, 2] < 0
        inside = front & (x >= lo_x) & (x <= hi_x)
        cols = np.flatnonzero(inside)
        return cols[np.argsort(x[cols])]

    lower_copy = {}                                       # (row, col) -> duplicate vertex id
    slits = {}
    mouth_cols = slit_columns(row_mouth, -MOUTH_HALF_WIDTH_MM, MOUTH_HALF_WIDTH_MM)
    slits["mouth"] = (row_mouth, mouth_cols)
    for side, c in (("left", eye_centres[0]), ("right", eye_centres[1])):
        cols = slit_columns(row_eye, c[0] - EYE_HALF_WIDTH_MM, c[0] + EYE_HALF_WIDTH_MM)
        slits[side] = (row_eye, cols)
    extra = []
    for name, (row, cols) in slits.items():
        for col in cols[1:-1]:                             # the corners are shared
            lower_copy[(row, col)] = n_v + len(extra)
            extra.append(grid[row, col])
    verts.append(np.array(extra).reshape(-1, 3))
    n_v += len(extra)

    def below(row, col):
        """Vertex id used by triangles *below* grid row ``row`` at ``col``."""
        return lower_copy.get((row, col), vid[row, col])

    tris = []
    for a in range(C):
        b = (a + 1) % C
        tris.append((pole, vid[0, b], vid[0, a]))
        for k in range(R - 1):
            p00, p01 = below(k, a), below(k, b)
            p10, p11 = vid[k + 1, a], vid[k + 1, b]
            tris += [(p00, p01, p11), (p00, p11, p10)]
    tris = np.array(tris, dtype=np.int64)
    V = np.vstack(verts)
    nrm = np.cross(V[tris[:, 1]] - V[tris[:, 0]], V[tris[:, 2]] - V[tris[:, 0]])
    if np.einsum("ij,ij->", nrm, V[tris].mean(1) - _RAY_ORIGIN) < 0:
        tris = tris[:, ::-1].copy()

    # which vertices lie below a slit (lower lip / lower lid side)
    grid_row = np.concatenate([np.repeat(np.arange(R), C), [-1], np.zeros(len(extra), int)])
    grid_col = np.concatenate([np.tile(np.arange(C), R), [-1], np.zeros(len(extra), int)])
    is_copy = np.zeros(n_v, bool)
    for (row, col), i in lower_copy.items():
        grid_row[i], grid_col[i] = row, col
        is_copy[i] = True
    lid_w = np.concatenate([lid_weight.ravel(), [0.0], np.zeros(len(extra))])
    for (row, col), i in lower_copy.items():
        lid_w[i] = lid_weight[row, col]

    # ---- eyelids: open the eyes (rotate the lid vertices off the closed slit) --------------
    lid_angle = np.zeros(n_v)
    eye_sets = []
    for e_i, (side, c) in enumerate((("left", eye_centres[0]), ("right", eye_centres[1]))):
        q = V - c
        dist = np.linalg.norm(q, axis=1)
        on_lid = (lid_w > 0.999) & (np.abs(dist - LID_RADIUS_MM) < 0.5) & (q[:, 2] < 0)
        elev = np.degrees(np.arctan2(-q[:, 1], -q[:, 2]))       # up positive
        azim = np.arctan2(q[:, 0], -q[:, 2])
        half_az = np.arcsin(EYE_HALF_WIDTH_MM / LID_RADIUS_MM)
        prof = np.clip(1 - (azim / half_az) ** 2, 0, 1) ** 0.6
        upper_side = (grid_row <= row_eye) & ~is_copy
        lower_side = ~upper_side
        ext = LID_EXTENT_DEG
        up = on_lid & upper_side & (elev > -1.0) & (elev < ext)
        lo = on_lid & lower_side & (elev < 1.0) & (elev > -ext)
        a_up = np.radians(LID_OPEN_UP_DEG) * prof * (1 - np.clip(elev, 0, ext) / ext)
        a_lo = np.radians(LID_OPEN_DOWN_DEG) * prof * (1 - np.clip(-elev, 0, ext) / ext)
        # opening moves the upper lid up (negative angle) and the lower lid down (positive)
        lid_angle[up] = -a_up[up]
        lid_angle[lo] = a_lo[lo]
        moving = (up | lo) & (lid_angle != 0)
        V[moving] = rotate_about_x(V[moving], c, lid_angle[moving])
        eye_sets.append((side, c, np.flatnonzero(up & (lid_angle != 0)),
                         np.flatnonzero(lo & (lid_angle != 0))))

    # ---- eyeballs ------------------------------------------------------------------------
    colours = np.tile(SKIN_RGB, (n_v, 1))
    eyes_out = []
    all_tris = [tris]
    ball_colours = []
    for side, c, up_ids, lo_ids in eye_sets:
        bv, bt, ang = _uv_sphere(c, EYEBALL_RADIUS_MM)
        base = len(V)
        V = np.vstack([V, bv])
        all_tris.append(bt + base)
        col = np.where(ang[:, None] < PUPIL_DEG, PUPIL_RGB,
                       np.where(ang[:, None] < IRIS_DEG, IRIS_RGB, SCLERA_RGB))
        ball_colours.append(col)
        eyes_out.append((side, c, np.arange(base, base + len(bv)), up_ids, lo_ids))
    colours = np.vstack([colours] + ball_colours)
    tris = np.vstack(all_tris)
    n_all = len(V)
    lid_angle = np.concatenate([lid_angle, np.zeros(n_all - n_v)])

    # ---- regions (paper fig. 8) ----------------------------------------------------------
    upper_of_mouth = np.concatenate([(grid_row[:n_v] <= row_mouth) & ~is_copy,
                                     np.zeros(n_all - n_v, bool)])
    in_neck = np.concatenate([grid_row[:n_v] >= R - N_NECK_ROWS, np.zeros(n_all - n_v, bool)])
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    ax = np.abs(x)
    front = z < -30.0
    region = np.full(n_all, -1, int)

    def assign(mask, name):
        sel = (region < 0) & mask
        region[sel] = FACE_REGIONS.index(name)

    for side, c, ids, _, _ in eyes_out:
        m = np.zeros(n_all, bool)
        m[ids] = True
        assign(m, f"{side}_eye")
    lips = front & ((x / 30.0) ** 2 + ((y - MOUTH_LINE_Y_MM) / 14.0) ** 2 < 1)
    assign(lips & upper_of_mouth, "upper_lip")
    assign(lips & ~upper_of_mouth, "lower_lip")
    assign(front & upper_of_mouth & ((x / 22.0) ** 2 + ((y - 29.0) / 7.0) ** 2 < 1),
           "upper_mouth")
    assign(front & (((x / 17.0) ** 2 + ((y - 2.0) / 23.0) ** 2 < 1)
                    | ((ax < 13.0) & (y > -34.0) & (y < 10.0))), "nose")
    for side, sgn in (("left", 1), ("right", -1)):
        assign(front & (((x - sgn * EYE_CENTRE_MM[0]) / 21.0) ** 2
                        + ((y - EYE_CENTRE_MM[1] + 2.0) / 17.0) ** 2 < 1), f"{side}_eye")
    assign(front & ((x / 46.0) ** 2 + ((y - 50.0) / 21.0) ** 2 < 1), "lower_mouth")
    assign(y < -30.0, "forehead")
    assign(in_neck | (y > 55.0) | ((y > 40.0) & (z < 0) & (ax > 44.0)), "jaw")
    assign(x >= 0, "left_cheek")
    assign(x < 0, "right_cheek")
    lip_line_up = np.array([vid[row_mouth, c] for c in mouth_cols])
    lip_line_lo = np.array([below(row_mouth, c) for c in mouth_cols])
    region[lip_line_up] = FACE_REGIONS.index("upper_lip")
    region[lip_line_lo[1:-1]] = FACE_REGIONS.index("lower_lip")
    lip_mask = np.isin(region, [FACE_REGIONS.index("upper_lip"), FACE_REGIONS.index("lower_lip")])
    colours[:n_v][lip_mask[:n_v]] = LIP_RGB

    # ---- mobility: the back of the head, the crown and the neck's bottom stay still ------
    mobility = _smoothstep((20.0 - z) / 30.0) * _smoothstep((y + 118.0) / 30.0) \
        * _smoothstep((NECK_BOTTOM_MM - 8.0 - y) / 30.0)
    for _, _, ids, _, _ in eyes_out:
        mobility[ids] = 0.0

    # ---- landmarks, fixed and hypothetical points ----------------------------------------
    skin = np.zeros(n_all, bool)
    skin[:n_v] = True
    skin[pole] = False

    def nearest(target, region_name=None, mask=None):
        m = skin.copy() if mask is None else mask.copy()
        if region_name is not None:
            m &= region == FACE_REGIONS.index(region_name)
        ids = np.flatnonzero(m)
        return int(ids[np.argmin(np.linalg.norm(V[ids] - np.asarray(target), axis=1))])

    def front_point(xv, yv, region_name=None):
        """The skin vertex nearest (x, y) seen from the front."""
        m = skin & (z < 0)
        if region_name is not None:
            m &= region == FACE_REGIONS.index(region_name)
        ids = np.flatnonzero(m)
        d = np.hypot(V[ids, 0] - xv, V[ids, 1] - yv) + 1e-3 * V[ids, 2]
        return int(ids[np.argmin(d)])

    lm = {}
    lm["nose_tip"] = int(np.flatnonzero(skin)[np.argmin(np.where(
        region[skin] == FACE_REGIONS.index("nose"), z[skin], np.inf))])
    lm["nose_bridge"] = front_point(0.0, -28.0)
    lm["subnasale"] = front_point(0.0, 25.0)
    lm["mouth_corner_left"] = int(lip_line_up[-1])
    lm["mouth_corner_right"] = int(lip_line_up[0])
    mid_col = len(mouth_cols) // 2
    lm["upper_lip_centre"] = int(lip_line_up[mid_col])
    lm["lower_lip_centre"] = int(lip_line_lo[mid_col])
    lm["upper_lip_top"] = front_point(0.0, 35.0, "upper_lip")
    lm["lower_lip_bottom"] = front_point(0.0, 59.0, "lower_lip")
    lm["chin"] = front_point(0.0, 78.0, "jaw")
    lm["forehead_centre"] = front_point(0.0, -62.0)
    for side, sgn in (("left", 1), ("right", -1)):
        row, cols = slits[side]
        corner_a, corner_b = vid[row, cols[0]], vid[row, cols[-1]]
        inner, outer = (corner_a, corner_b) if abs(V[corner_a, 0]) < abs(V[corner_b, 0]) \
            else (corner_b, corner_a)
        lm[f"eye_inner_{side}"] = int(inner)
        lm[f"eye_outer_{side}"] = int(outer)
        lm[f"brow_{side}"] = front_point(sgn * 30.0, -40.0)
        lm[f"cheek_{side}"] = front_point(sgn * 48.0, 10.0)
        lm[f"jaw_angle_{side}"] = nearest((sgn * 56.0, 70.0, 0.0))
        lm[f"jaw_hinge_{side}"] = nearest((sgn * 74.0, 6.0, 8.0))
        lm[f"ear_{side}"] = nearest((sgn * _EAR_CENTRE[0], _EAR_CENTRE[1], 2.2))
    lm["crown"] = pole
    lm["neck_front"] = nearest((0.0, NECK_BOTTOM_MM, -30.0))
    lm["neck_back"] = nearest((0.0, NECK_BOTTOM_MM, 80.0))

    fixed_targets = (
        ("forehead", (0.0, -123.0, 10.0)), ("forehead", (0.0, -60.0, 110.0)),
        ("forehead", (70.0, -50.0, 20.0)), ("forehead", (-70.0, -50.0, 20.0)),
        ("left_cheek", (74.0, -15.0, 10.0)), ("left_cheek", (72.0, 25.0, 12.0)),
        ("left_cheek", (50.0, 0.0, 90.0)),
        ("right_cheek", (-74.0, -15.0, 10.0)), ("right_cheek", (-72.0, 25.0, 12.0)),
        ("right_cheek", (-50.0, 0.0, 90.0)),
        ("jaw", (0.0, NECK_BOTTOM_MM, -30.0)), ("jaw", (40.0, NECK_BOTTOM_MM, 30.0)),
        ("jaw", (-40.0, NECK_BOTTOM_MM, 30.0)), ("jaw", (0.0, NECK_BOTTOM_MM, 80.0)),
        ("jaw", (0.0, 110.0, 75.0)),
        ("nose", (0.0, -28.0, -95.0)), ("nose", (0.0, 0.0, -110.0)),
        ("nose", (12.0, 15.0, -95.0)), ("nose", (-12.0, 15.0, -95.0)),
        ("left_eye", (52.0, -26.0, -70.0)), ("left_eye", (18.0, -26.0, -90.0)),
        ("left_eye", (32.0, -7.0, -90.0)),
        ("right_eye", (-52.0, -26.0, -70.0)), ("right_eye", (-18.0, -26.0, -90.0)),
        ("right_eye", (-32.0, -7.0, -90.0)),
    )
    fixed = np.array(sorted({nearest(t, reg) for reg, t in fixed_targets}), dtype=np.int64)
    jaw_targets = [(s * 66.0, 35.0, 0.0) for s in (1, -1)] \
        + [(s * 58.0, 62.0, -20.0) for s in (1, -1)] \
        + [(s * 42.0, 82.0, -55.0) for s in (1, -1)] \
        + [(s * 20.0, 90.0, -72.0) for s in (1, -1)] + [(0.0, 95.0, -45.0)]
    jaw_pts = np.array([nearest(t, "jaw") for t in jaw_targets], dtype=np.int64)

    origin = _ear_origin_mm()
    Vh = (V - origin) * MM
    eyes = tuple(Eye(side, (c - origin) * MM, EYEBALL_RADIUS_MM * MM, ids.astype(np.int64),
                     up.astype(np.int64), lo.astype(np.int64))
                 for side, c, ids, up, lo in eyes_out)
    return FaceModel(
        name="generic", vertices=Vh, triangles=tris.astype(np.int64), region=region.astype(np.int8),
        landmarks=lm, lip_upper=lip_line_up.astype(np.int64),
        lip_lower=lip_line_lo.astype(np.int64),
        eyes=eyes, lid_angle=lid_angle, mobility=mobility, fixed_points=fixed,
        jaw_points=jaw_pts, colours=colours,
        meta={"source": "facecap_animator.face_model.build_generic_model"})


#: Folder of the built generic model (``FACECAP_CACHE``, else ``$XDG_CACHE_HOME/facecap``,
#: else ``~/.cache/facecap``); ``FACECAP_CACHE=off`` builds it in every process.
CACHE_ENV = "FACECAP_CACHE"


def _cache_file() -> Path | None:
    import hashlib
    import os
    where = os.environ.get(CACHE_ENV, "")
    if where.lower() == "off":
        return None
    base = Path(where) if where else Path(os.environ.get("XDG_CACHE_HOME", "")
                                           or Path.home() / ".cache") / "facecap"
    # keyed by this module's source, the regions it indexes and numpy's version: a changed
    # builder never reads an old model
    key = hashlib.sha256(Path(__file__).read_bytes() + repr(FACE_REGIONS).encode()
                         + np.__version__.encode()).hexdigest()
    return base / f"generic_model-{key[:16]}.pkl"


@lru_cache(maxsize=1)
def _cached() -> FaceModel:
    """The generic model, built once per machine (~0.9 s) and then read from the cache (~20
    ms); a cache that cannot be read or written is rebuilt or skipped, never an error."""
    import pickle
    path = _cache_file()
    if path is not None and path.exists():
        try:
            with open(path, "rb") as f:
                model = pickle.load(f)
            if isinstance(model, FaceModel):
                return model
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError):
            pass
    model = build_generic_model()
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # atomic: a concurrent reader sees all or nothing
            write_atomic(path, pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:
            pass
    return model


def generic_model() -> FaceModel:
    """The shipped generic face model (built once per machine: :func:`_cached`)."""
    return _cached()


# ================================================================================== files
def _write_obj(path: Path, V: np.ndarray, T: np.ndarray, header: str = "") -> None:
    lines = [f"# {header}"] if header else []
    lines += ["v %.7f %.7f %.7f" % tuple(v) for v in V]
    lines += ["f %d %d %d" % tuple(t + 1) for t in T]
    path.write_text("\n".join(lines) + "\n")


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    V, T = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                V.append([float(a) for a in parts[1:4]])
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                idx = [i - 1 if i > 0 else len(V) + i for i in idx]
                T += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
        except (ValueError, IndexError):
            raise ModelError(f"{path}:{n}: malformed OBJ line {line.strip()[:60]!r}") from None
    return np.array(V, float).reshape(-1, 3), np.array(T, np.int64).reshape(-1, 3)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and (triangulated) faces of an ASCII or binary little/big-endian PLY."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ModelError(f"{path}: not a PLY file (no 'ply' ... 'end_header')")
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt, elements = "ascii", []
    for line in header:
        p = line.split()
        if not p:
            continue
        if p[0] == "format":
            fmt = p[1]
        elif p[0] == "element":
            elements.append([p[1], int(p[2]), []])
        elif p[0] == "property" and elements:
            elements[-1][2].append(p[1:])
    V = F = None
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = []
                for pr in props:
                    if pr[0] == "list":
                        k = int(tokens[pos]); pos += 1
                        row.append([float(t) for t in tokens[pos:pos + k]]); pos += k
                    else:
                        row.append(float(tokens[pos])); pos += 1
                rows.append(row)
            if name == "vertex":
                names = [pr[-1] for pr in props]
                V = np.array([[r[names.index(a)] for a in "xyz"] for r in rows], float)
            elif name == "face":
                F = [list(map(int, r[0])) for r in rows]
    else:
        endian = "<" if "little" in fmt else ">"
        pos = 0
        for name, count, props in elements:
            if all(pr[0] != "list" for pr in props):
                dt = np.dtype([(pr[-1], endian + _PLY_TYPES[pr[0]]) for pr in props])
                arr = np.frombuffer(body, dt, count=count, offset=pos)
                pos += dt.itemsize * count
                if name == "vertex":
                    V = np.stack([arr[a].astype(float) for a in "xyz"], 1)
            else:
                rows = []
                for _ in range(count):
                    row = []
                    for pr in props:
                        if pr[0] == "list":
                            ct = np.dtype(endian + _PLY_TYPES[pr[1]])
                            it = np.dtype(endian + _PLY_TYPES[pr[2]])
                            k = int(np.frombuffer(body, ct, 1, pos)[0]); pos += ct.itemsize
                            row.append(np.frombuffer(body, it, k, pos).tolist())
                            pos += it.itemsize * k
                        else:
                            t = np.dtype(endian + _PLY_TYPES[pr[0]])
                            pos += t.itemsize
                    rows.append(row)
                if name == "face":
                    F = [r[0] for r in rows]
    if V is None:
        raise ModelError(f"{path}: PLY has no vertex element with x, y, z")
    T = [(f[0], f[k], f[k + 1]) for f in (F or []) for k in range(1, len(f) - 1)]
    return V, np.array(T, np.int64).reshape(-1, 3)


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (T, 3)) of an OBJ or PLY file (faces triangulated)."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: mesh file not found")
    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            return _read_obj(path)
        if suffix == ".ply":
            return _read_ply(path)
    except (UnicodeDecodeError, ValueError, IndexError) as e:
        raise ModelError(f"{path}: malformed {suffix[1:].upper()} file ({e})") from None
    raise ModelError(f"{path}: unsupported mesh format {suffix!r} (use .obj or .ply)")


def sidecar_path(mesh_path) -> Path:
    return Path(mesh_path).with_suffix(".json")


def save_model(model: FaceModel, path) -> Path:
    """Write ``path`` (.obj, head frame, metres) and its JSON sidecar; returns the sidecar path."""
    path = Path(path)
    _write_obj(path, model.vertices, model.triangles,
               f"facecap face model {model.name!r}: head frame (facecap_head), metres")
    side = {
        "facecap_face_model": SIDECAR_FORMAT,
        "name": model.name,
        "units": "m",
        "frame": "facecap_head (x right, y down, z away from the camera; origin: ear markers)",
        "regions": list(FACE_REGIONS),
        "vertex_region": model.region.astype(int).tolist(),
        "landmarks": {k: int(v) for k, v in sorted(model.landmarks.items())},
        "lips": {"upper": model.lip_upper.tolist(), "lower": model.lip_lower.tolist()},
        "eyes": [{"side": e.side, "centre_m": e.centre_m.tolist(), "radius_m": e.radius_m,
                  "eyeball": e.eyeball.tolist(), "upper_lid": e.upper_lid.tolist(),
                  "lower_lid": e.lower_lid.tolist()} for e in model.eyes],
        "lid_angle_rad": {str(i): round(float(a), 6) for i, a in enumerate(model.lid_angle) if a},
        "mobility": [round(float(m), 4) for m in model.mobility],
        "fixed_points": model.fixed_points.tolist(),
        "jaw_points": model.jaw_points.tolist(),
        "colours": np.round(model.colours, 3).tolist(),
        "meta": model.meta,
    }
    out = sidecar_path(path)
    out.write_text(json.dumps(side, indent=None, separators=(",", ":")))
    return out


def load_model(path) -> FaceModel:
    """Read a face model: an OBJ/PLY mesh (head frame, metres) and its JSON sidecar."""
    path = Path(path)
    V, T = read_mesh(path)
    sc = sidecar_path(path)
    if not sc.exists():
        raise ModelError(f"{path}: no sidecar {sc.name} beside the mesh (regions and landmarks; "
                         f"write one with `facecap fit-model` or save_model)")
    try:
        d = json.loads(sc.read_text())
    except (OSError, ValueError) as e:
        raise ModelError(f"{sc}: cannot read the JSON sidecar ({e})") from None
    where = str(sc)

    def get(key, default=None, required=True):
        if key not in d:
            if required:
                raise ModelError(f"{where}: {key}: missing (required)")
            return default
        return d[key]

    n = len(V)

    def ids(value, key):
        a = np.asarray(value, dtype=np.int64).reshape(-1)
        if a.size and (a.min() < 0 or a.max() >= n):
            raise ModelError(f"{where}: {key}: vertex index out of range 0..{n - 1}")
        return a

    if get("facecap_face_model") != SIDECAR_FORMAT:
        raise ModelError(f"{where}: facecap_face_model: unsupported version "
                         f"{d.get('facecap_face_model')!r} (this facecap reads {SIDECAR_FORMAT})")
    names = get("regions")
    table = []
    for k, r in enumerate(names):
        if r not in FACE_REGIONS:
            raise ModelError(f"{where}: regions[{k}]: unknown region {r!r} "
                             f"(one of {', '.join(FACE_REGIONS)})")
        table.append(FACE_REGIONS.index(r))
    vr = np.asarray(get("vertex_region"), int)
    if vr.shape != (n,):
        raise ModelError(f"{where}: vertex_region: expected {n} entries (one per vertex of "
                         f"{path.name}), got {vr.size}")
    if vr.min() < 0 or vr.max() >= len(table):
        raise ModelError(f"{where}: vertex_region: index outside regions[]")
    region = np.asarray(table, np.int8)[vr]
    lms = {str(k): int(ids([v], f"landmarks.{k}")[0]) for k, v in get("landmarks").items()}
    lips = get("lips", {"upper": [], "lower": []}, required=False)
    eyes = tuple(Eye(str(e["side"]), np.asarray(e["centre_m"], float), float(e["radius_m"]),
                     ids(e["eyeball"], "eyes.eyeball"), ids(e["upper_lid"], "eyes.upper_lid"),
                     ids(e["lower_lid"], "eyes.lower_lid"))
                 for e in get("eyes", [], required=False))
    lid = np.zeros(n)
    for k, a in get("lid_angle_rad", {}, required=False).items():
        lid[ids([int(k)], "lid_angle_rad")[0]] = float(a)
    mob = np.asarray(get("mobility", [1.0] * n, required=False), float)
    if mob.shape != (n,):
        raise ModelError(f"{where}: mobility: expected {n} entries, got {mob.size}")
    col = np.asarray(get("colours", [list(SKIN_RGB)] * n, required=False), float)
    if col.shape != (n, 3):
        col = np.tile(SKIN_RGB, (n, 1))
    return FaceModel(
        name=str(get("name", path.stem, required=False)), vertices=V, triangles=T,
        region=region, landmarks=lms, lip_upper=ids(lips.get("upper", []), "lips.upper"),
        lip_lower=ids(lips.get("lower", []), "lips.lower"), eyes=eyes, lid_angle=lid,
        mobility=mob, fixed_points=ids(get("fixed_points", [], required=False), "fixed_points"),
        jaw_points=ids(get("jaw_points", [], required=False), "jaw_points"), colours=col,
        meta=dict(get("meta", {}, required=False), path=str(path)))
