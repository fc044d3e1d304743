"""A generic head (a union of ellipsoids) carrying the paper's marker set (section 3.1).

50 feature markers (10 lip contour, 12 lip surface, 10 mouth, 8 cheeks, 10 forehead) plus 4 ear
markers that move rigidly with the head (paper 4.2). Each marker belongs to one of the paper's
11 face regions (fig. 8) or to ``ear``. Optionally (``RigConfig.headband``) 6 more rigid dots
on a headband high on the forehead and temples (group ``headband``, region ``ear``: the
session's region of the rigid, non-face markers), as real facial-capture rigs stabilise on: the
ear markers are +-81 mm across but only +-12 mm vertically, a short lever arm for the pitch.

Coordinates are the *head frame* in millimetres: origin at the centroid of the rigid markers (the
four ear markers; with the headband, also its dots), axes parallel to the camera optical frame at
the neutral frame 0 (x toward the image right, y down, z away from the camera), so the face looks
toward -z.

Left and right in marker names and regions (``ear_l_*``, ``left_cheek``) are the *subject's*
(anatomical) left and right. Facing the camera, the subject's left is the image right (+x): the
left ear and cheek are seen in ``mirror_right`` and the right ones in ``mirror_left``. Marker
indices within a group (``_00``, ``_01``, ...) run row by row from top to bottom and, within a
row, from the image left to the image right.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import DEFAULT_PALETTE_BGR
from .raycast import Ellipsoid, ellipsoid_point_normal, intersect_union

SKIN_BGR = (0.55, 0.66, 0.86)          # skin tone (B, G, R in [0, 1])
EAR_BGR = (0.50, 0.60, 0.82)


# Model-frame ellipsoids: (name, centre, semi-axes, colour). Model frame = head frame before the
# origin is moved to the ear-marker centroid.
_ELLIPSOIDS = (
    ("cranium", (0.0, -15.0, 10.0), (74.0, 108.0, 100.0), SKIN_BGR),
    ("jaw", (0.0, 40.0, -12.0), (58.0, 56.0, 82.0), SKIN_BGR),
    ("nose", (0.0, 2.0, -88.0), (10.0, 22.0, 17.0), SKIN_BGR),
    ("ear_left", (77.0, -2.0, 12.0), (7.0, 28.0, 14.0), EAR_BGR),
    ("ear_right", (-77.0, -2.0, 12.0), (7.0, 28.0, 14.0), EAR_BGR),
    ("neck", (0.0, 140.0, 25.0), (52.0, 80.0, 52.0), SKIN_BGR),
)
FACE_ELLIPSOIDS = ("cranium", "jaw")   # the skin that carries the feature markers


def _row(group, region_of, pts):
    return [(group, region_of(x, y), x, y) for x, y in pts]


def _sym(*xy):
    """Points mirrored about x = 0, sorted by x (image left to right): (x, y) -> (-x, y), (x, y)."""
    out = []
    for x, y in xy:
        out += [(-x, y), (x, y)] if x else [(0.0, y)]
    return sorted(out)


def _side(x, left, right):
    """Region of the subject's left (image right, +x) or right side."""
    return left if x > 0 else right


# Feature marker layout: (group, region, x, y) on the front of the face (model frame, mm); z is
# found on the skin. Rows top to bottom, each row image left to right.
_FEATURES = (
    # lip contour (10): upper outline, corners, lower outline
    _row("lip_contour", lambda x, y: "upper_lip", _sym((7.0, 35.0), (18.0, 38.0)))
    + _row("lip_contour", lambda x, y: "upper_lip", _sym((28.0, 46.5)))
    + _row("lip_contour", lambda x, y: "lower_lip", _sym((7.0, 59.0), (18.0, 56.0)))
    # lip surface (12): two rows on each lip
    + _row("lip_surface", lambda x, y: "upper_lip", _sym((4.0, 41.0), (12.0, 42.0), (21.0, 43.5)))
    + _row("lip_surface", lambda x, y: "lower_lip", _sym((4.0, 52.0), (12.0, 51.5), (21.0, 50.0)))
    # mouth (10): above, beside and below the lips
    + _row("mouth", lambda x, y: "upper_mouth", _sym((0.0, 30.0), (13.0, 30.0)))
    + _row("mouth", lambda x, y: "lower_mouth", _sym((38.0, 42.0)))
    + _row("mouth", lambda x, y: "lower_mouth", _sym((38.0, 56.0)))
    + _row("mouth", lambda x, y: "lower_mouth", _sym((14.0, 67.0)))
    + _row("mouth", lambda x, y: "jaw", _sym((0.0, 72.0)))
    # cheeks (8): four on each side
    + _row("cheek", lambda x, y: _side(x, "left_cheek", "right_cheek"),
           _sym((40.0, 4.0), (56.0, 8.0)))
    + _row("cheek", lambda x, y: _side(x, "left_cheek", "right_cheek"),
           _sym((46.0, 24.0), (58.0, 32.0)))
    # forehead (10): two rows and the brows
    + _row("forehead", lambda x, y: "forehead", _sym((0.0, -72.0), (20.0, -70.0)))
    + _row("forehead", lambda x, y: "forehead", _sym((0.0, -57.0), (17.0, -56.0), (34.0, -53.0)))
    + _row("forehead", lambda x, y: _side(x, "left_eye", "right_eye"), _sym((30.0, -40.0)))
)

# Ear markers: (name, ellipsoid, local direction on the ear ellipsoid).
_EARS = (
    ("ear_l_upper", "ear_left", (0.55, -0.45, -0.70)),
    ("ear_l_lower", "ear_left", (0.55, 0.45, -0.70)),
    ("ear_r_upper", "ear_right", (-0.55, -0.45, -0.70)),
    ("ear_r_lower", "ear_right", (-0.55, 0.45, -0.70)),
)


#: Groups of the markers rigid with the skull (no facial motion; the session's rigid set).
RIGID_GROUPS = ("ear", "headband")
#: Headband dots (``RigConfig.headband``): on the cranium at this model-frame height, ~80 mm above
#: the ear markers' line (y ~ -2) and ~13 mm above the top forehead row (y = -72), a band being
#: worn just above the brows' muscles so that it stays rigid with the skull ...
HEADBAND_Y_MM = -85.0
#: ... at these azimuths (degrees from the frontal direction toward the subject's left, +x), image
#: left to right: four on the forehead, two on the temples, each seen by the front view and the
#: near mirror on both rig presets. Six, not four: four dots (+-20, +-60 deg) left the pose at
#: 0.35-0.38 deg RMS, these six at 0.25 (bench/geometry.py --only pose); dots nearer the middle
#: (+-14) leave profile90's mirrors, wider ones (+-65) the front view, and lose their 3D point.
HEADBAND_AZIMUTH_DEG = (-62.0, -42.0, -22.0, 22.0, 42.0, 62.0)


def _band_direction(y_mm: float, azimuth_deg: float, centre, semi) -> np.ndarray:
    """Unit direction (3,) in an ellipsoid's local frame of its surface point at model height
    ``y_mm`` and ``azimuth_deg`` from the frontal direction (-z) toward +x."""
    s = (y_mm - centre[1]) / semi[1]
    k = np.sqrt(max(1.0 - s * s, 0.0))
    a = np.radians(azimuth_deg)
    return np.array([k * np.sin(a), s, -k * np.cos(a)])


@dataclass(frozen=True)
class HeadModel:
    """The generic head in its head frame.

    ellipsoids: the skin surfaces; ``face``: indices of those carrying the feature markers;
    names (N,), regions (N,), groups (N,) per marker; neutral (N, 3) positions and normals (N, 3)
    unit skin normals at the neutral face; colours (N, 3) BGR uint8; rigid (N,) bool = ear (or
    headband) marker, :data:`RIGID_GROUPS`; surface (N,) the ellipsoid index each feature marker
    lies on (-1 for the rigid markers).
    """

    ellipsoids: tuple
    ellipsoid_names: tuple
    face: tuple
    names: tuple
    regions: tuple
    groups: tuple
    neutral: np.ndarray
    normals: np.ndarray
    colours: np.ndarray
    rigid: np.ndarray
    surface: np.ndarray   # (N,) index of the ellipsoid each marker lies on, -1 for rigid ones

    @property
    def n(self) -> int:
        return len(self.names)

    def skin_normals(self, points: np.ndarray) -> np.ndarray:
        """Skin normals (N, 3) for (possibly displaced) marker positions (N, 3): the normal of
        the face ellipsoid each marker lies on (rigid markers keep their neutral normal)."""
        out = self.normals.copy()
        for k in self.face:
            sel = self.surface == k
            if sel.any():
                out[sel] = ellipsoid_point_normal(points[sel], self.ellipsoids[k])
        return out


def _front_surface(x: float, y: float, ellipsoids) -> tuple[float, int, np.ndarray]:
    """z, ellipsoid index and normal of the skin seen from the front at (x, y)."""
    origin = np.array([x, y, -1000.0])
    moved = [e.moved(np.eye(3), -origin) for e in ellipsoids]
    t, which, normal = intersect_union(np.array([[0.0, 0.0, 1.0]]), moved)
    if not np.isfinite(t[0]):
        raise ValueError(f"marker layout point ({x}, {y}) misses the head")
    return float(origin[2] + t[0]), int(which[0]), normal[0]


def generic_head(palette_bgr: tuple = DEFAULT_PALETTE_BGR, headband: bool = False) -> HeadModel:
    """Build the generic head and its 54 markers (paper section 3.1), in the head frame; marker
    i has colour ``palette_bgr[i % len(palette_bgr)]`` (BGR 0..255). ``headband``: also the
    headband dots (after the ear markers; 60 markers)."""
    names_e = tuple(e[0] for e in _ELLIPSOIDS)
    model = [Ellipsoid(np.array(c, float), np.eye(3), np.array(s, float), col)
             for _, c, s, col in _ELLIPSOIDS]
    face = tuple(names_e.index(n) for n in FACE_ELLIPSOIDS)
    face_only = [model[k] for k in face]

    names, regions, groups, pts, nrm, on = [], [], [], [], [], []
    counters: dict[str, int] = {}
    for group, region, x, y in _FEATURES:
        i = counters.get(group, 0)
        counters[group] = i + 1
        z, which, n = _front_surface(x, y, face_only)
        names.append(f"{group}_{i:02d}")
        regions.append(region)
        groups.append(group)
        pts.append((x, y, z))
        nrm.append(n)
        on.append(face[which])
    rigid_dots = [(name, "ear", model[names_e.index(ear)], direction)
                  for name, ear, direction in _EARS]
    if headband:
        cranium = model[names_e.index("cranium")]
        rigid_dots += [(f"headband_{i:02d}", "headband", cranium,
                        _band_direction(HEADBAND_Y_MM, a, cranium.centre, cranium.semi))
                       for i, a in enumerate(HEADBAND_AZIMUTH_DEG)]
    for name, group, e, direction in rigid_dots:
        v = np.asarray(direction, float)
        v /= np.linalg.norm(v)
        p = e.centre + e.axes @ (e.semi * v)
        names.append(name)
        regions.append("ear")
        groups.append(group)
        pts.append(tuple(p))
        nrm.append(ellipsoid_point_normal(p[None], e)[0])
        on.append(-1)
    pts = np.array(pts, float)
    rigid = np.array([g in RIGID_GROUPS for g in groups])
    origin = pts[rigid].mean(axis=0)        # head frame origin: rigid-marker centroid
    ellipsoids = tuple(e.moved(np.eye(3), -origin) for e in model)
    colours = np.array([palette_bgr[i % len(palette_bgr)] for i in range(len(names))], np.uint8)
    return HeadModel(ellipsoids, names_e, face, tuple(names), tuple(regions), tuple(groups),
                     pts - origin, np.array(nrm, float), colours, rigid, np.array(on))
