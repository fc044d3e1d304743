"""The mirrors' epipolar constraint on the tracks (step 8 of :mod:`.tracker`; docs/tracking.md).

A marker's front image p and its image p' in a mirror are two views of one point: the virtual
camera behind the mirror sees it along the reflected ray, so p, p' and the mirror normal u are
coplanar, ``u . (p x p') = 0`` (paper section 4.1, eqs. 6-11, in normalised undistorted
coordinates). In the image, p' lies on the line through p and the epipole u. The tracker
estimates u per mirror from the first frame's tracks (the snapped clicks, or a registered
start: :func:`facecap_geometry.planes.plane_normal`, refitted without outliers) and then checks
every marker measured in the front view and a mirror each frame (a mirror with too few pairs, or
pairs off their lines, at the start is fitted later on the confirmed tracks; a previous run's
``mirrors.yaml`` given as ``reconstruction.mirrors_file`` supplies the normals instead): a pair
further than ``max_px`` from its epipolar line holds a wrong identity in one of its two views.
Blamed is the mirror when the front view is on its line with the other mirror; else the view
whose track has been measured for fewer frames in a row (the re-acquisition, or the slide onto a
neighbour's dot), both on a tie. Markers seen in one view only are not checked.
"""
from __future__ import annotations

import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_common.session import VIEWS
from facecap_geometry.planes import MIN_PLANE_POINTS, plane_normal
from facecap_geometry.projection import rays, undistort_normalised

#: Refits of a mirror normal without the correspondences further than ``OUTLIER_SCALE *
#: max_px`` from their epipolar line (a click on the wrong dot, an edge-on sliver).
REFITS = 3
OUTLIER_SCALE = 1.5
#: A mirror whose fitted correspondences are, in the median, further than this fraction of
#: ``max_px`` from their lines is not checked (clicks off their dots, an uncalibrated lens
#: distortion; K itself does not matter: p' on the line through p and the epipole is a
#: projective relation, it holds in pixels as in normalised coordinates).
MAX_MEDIAN_FRACTION = 0.5


def epipolar_lines(points: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(..., 3) the epipolar lines (a, b, c), a x + b y + c = 0 with a^2 + b^2 = 1, on which
    the other view's images of ``points`` (..., 2) (normalised undistorted coordinates, a front
    view's or a mirror's: the relation is symmetric) lie, for a mirror with unit normal ``u``
    (3,) or (..., 3): the line p x u through p = (x, y, 1) and the epipole u. NaN where a point
    is NaN."""
    x, y = points[..., 0], points[..., 1]
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    # np.cross, written out: ~10x faster on the few hundred points of a frame
    a, b, c = y * u2 - u1, u0 - x * u2, x * u1 - y * u0
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = 1.0 / np.sqrt(a * a + b * b)
    return np.stack([a * norm, b * norm, c * norm], axis=-1)


def line_distance(lines: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(...,) signed distance of ``points`` (..., 2) from ``lines`` (..., 3) (unit normals)."""
    return lines[..., 0] * points[..., 0] + lines[..., 1] * points[..., 1] + lines[..., 2]


def epipolar_distance(front: np.ndarray, mirror: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(...,) distance of the mirror points from the epipolar lines of the front points (both
    (..., 2) normalised undistorted coordinates) of a mirror with unit normal ``u`` (3,) or
    (..., 3), the epipole, in normalised units (times the focal length: pixels); NaN where
    either point is NaN. (The same holds in pixels with the epipole in pixels.)"""
    return np.abs(line_distance(epipolar_lines(front, u), mirror))


class EpipolarCheck:
    """Per mirror view, the epipolar consistency of the tracks with the front view's.

    Views are indices into :data:`facecap_common.session.VIEWS` (0 the front view, 1 ..
    ``n_views`` - 1 the mirrors); ``views``: the mirror views to check (default all, the
    tracker passes the session's). :meth:`fit` once on the first frame's tracks, then
    :meth:`inconsistent` each frame. ``max_px`` 0 disables the check."""

    def __init__(self, camera: CameraIntrinsics, max_px: float, n_views: int, views=None):
        self.camera = camera
        self.max_px = float(max_px)
        self.n_views = int(n_views)
        #: the mirror views to check (the session's; default every mirror view)
        self.views = list(range(1, self.n_views)) if views is None else list(views)
        self.focal = float(camera.K[0, 0])
        self._pairs: list[tuple[int, np.ndarray]] = []   # (mirror view, u) of checked mirrors
        #: unit normal (3,) of each mirror view (index 1..V-1), None where not checked
        self.normals: dict[int, np.ndarray | None] = {}
        #: median distance (px) of the fitted correspondences of each mirror from their lines
        self.residual_px: dict[int, float] = {}
        #: why a mirror is not checked, one line each
        self.skipped: dict[int, str] = {}
        #: (V, 3) the unit normal of each checked mirror view, NaN elsewhere (and in row 0,
        #: the front view)
        self.normal_rows = np.full((self.n_views, 3), np.nan)

    @property
    def active(self) -> bool:
        """At least one mirror is checked."""
        return bool(self._pairs)

    def _set_normal(self, v: int, u: np.ndarray | None) -> None:
        self.normals[v] = u
        self._pairs = [(w, n) for w, n in sorted(self.normals.items()) if n is not None]
        self.normal_rows[:] = np.nan
        for w, n in self._pairs:
            self.normal_rows[w] = n

    @property
    def unfitted(self) -> list[int]:
        """The mirror views that are to be checked and have no normal yet (too few pairs, or
        pairs off their lines, when last fitted)."""
        if self.max_px <= 0:
            return []
        return [v for v in self.views if self.normals.get(v) is None]

    def use_mirrors(self, mirrors) -> None:
        """Take the normals of a previous run's planes (``mirrors.yaml``:
        :func:`facecap_geometry.mirrors_file.load_mirrors`); views not among them are fitted
        as usual."""
        if self.max_px <= 0:
            return
        for m in mirrors:
            if VIEWS.index(m.view) in self.views:
                self._set_normal(VIEWS.index(m.view), np.asarray(m.u, float))

    def fit(self, uv: np.ndarray, measured: np.ndarray, views=None) -> None:
        """Estimate the normal of each mirror of ``views`` (default all checked) from the
        markers ``measured`` (V, N) in the front view and that mirror at raw pixels ``uv``
        (V, N, 2)."""
        if self.max_px <= 0:
            return
        xy = undistort_normalised(uv, self.camera)
        limit = OUTLIER_SCALE * self.max_px / self.focal
        for v in self.views if views is None else views:
            ok = measured[0] & measured[v]
            u = None
            sel = ok
            for _ in range(REFITS):
                if sel.sum() < MIN_PLANE_POINTS:
                    break
                u, _ = plane_normal(rays(xy[0, sel]), rays(xy[v, sel]))
                sel = ok & (epipolar_distance(xy[0], xy[v], u) <= limit)
            if u is None or sel.sum() < MIN_PLANE_POINTS:
                self._set_normal(v, None)
                self.skipped[v] = (f"{VIEWS[v]}: not checked yet: {int(sel.sum())} markers "
                                   f"measured in the front view and this mirror on their "
                                   f"epipolar lines, {MIN_PLANE_POINTS} needed")
                continue
            med = float(np.median(epipolar_distance(xy[0, sel], xy[v, sel], u))) * self.focal
            self.residual_px[v] = med
            if med > MAX_MEDIAN_FRACTION * self.max_px:
                self._set_normal(v, None)
                self.skipped[v] = (f"{VIEWS[v]}: not checked yet: the front/mirror pairs "
                                   f"lie {med:.2f} px (median) from their epipolar lines "
                                   f"(clicks off their dots? lens distortion missing from "
                                   f"the camera's calibration?)")
                continue
            self._set_normal(v, u)
            self.skipped.pop(v, None)

    def partnered(self, measured: np.ndarray) -> np.ndarray:
        """(V, N) True where a track's marker is ``measured`` (V, N) in the other view of a
        pair :meth:`inconsistent` checks (a mirror's for the front view, the front view's for
        a checked mirror), whether or not the track itself is measured."""
        out = np.zeros(measured.shape, bool)
        for v, _ in self._pairs:
            out[0] |= measured[v]
            out[v] |= measured[0]
        return out

    def partners(self, measured: np.ndarray) -> tuple:
        """For each track, its marker's image in the other view of a checked pair, where that
        image is ``measured`` (V, N): (V, N) the view of that image (a mirror track's: the
        front view; a front track's: the first checked mirror that measured the marker; -1:
        none) and (V, N, 3) the pair's mirror normal (NaN: none), for
        :func:`epipolar_lines`."""
        view = np.full(measured.shape, -1, np.int64)
        normal = np.full(measured.shape + (3,), np.nan)
        for v, u in reversed(self._pairs):          # the first mirror's pair last: it wins
            view[v, measured[0]] = 0
            normal[v, measured[0]] = u
            view[0, measured[v]] = v
            normal[0, measured[v]] = u
        return view, normal

    def checked(self, measured: np.ndarray) -> np.ndarray:
        """(V, N) True where a track ``measured`` (V, N) is in a pair :meth:`inconsistent`
        checks: the marker measured in the front view and a checked mirror."""
        return self.partnered(measured) & measured

    def inconsistent(self, uv: np.ndarray, measured: np.ndarray,
                     runs: np.ndarray) -> np.ndarray:
        """(V, N) True where a measured track is blamed for an inconsistent pair: a marker
        measured in the front view and a mirror further than ``max_px`` from its epipolar
        line. Blamed is the mirror view when the front view's other pair (the other mirror)
        is on its line (it corroborates the front); else the view of the shorter run of
        measured frames (``runs`` (V, N) before this frame), both views on a tie."""
        out = np.zeros(measured.shape, bool)
        if not self._pairs or not measured[0].any():
            return out
        xy = undistort_normalised(np.where(measured[..., None], uv, np.nan), self.camera)
        limit = self.max_px / self.focal
        bad, good = {}, np.zeros(measured.shape[1], bool)
        for v, u in self._pairs:
            with np.errstate(invalid="ignore"):
                d = epipolar_distance(xy[0], xy[v], u)                    # NaN: not a pair
            bad[v], good = d > limit, good | (d <= limit)
        for v, b in bad.items():
            front = b & ~good & (runs[0] <= runs[v])     # a front on another line is right
            out[0] |= front
            out[v] |= b & (good | (runs[v] <= runs[0]))
        return out
