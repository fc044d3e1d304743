"""The epipolar line search (step 9 of :mod:`.tracker`; docs/tracking.md "The line search").

A dot seen past ~60 degrees (a sliver at the face's silhouette in a mirror, a cheek dot at the
edge of the front view) looks too little like its frame-0 template for eq. 3 to accept it, so
its track is predicted or lost while the dot is plainly there (the floor of bench/tracker.py
measures it). Where its marker is measured in the other view of a checked epipolar pair
(:mod:`.epipolar`), its image lies on that measurement's epipolar line (paper section 4.1): the
pair fixes the identity across the line, and what is left to find is where along it. So the dot
is sought near the foot of the track's prediction on its line: the most dot-coloured 3x3 within
``radius`` px (the snap's colour test, :func:`.subpixel.locate_dot`), then its colour-coverage
centroid against the skin right around it (:func:`.subpixel.dot_centroid`, re-centred once),
accepted where the dot covers at least ``min_coverage`` pixels and the centroid lies within
``max_line_px`` of the line. The centroid is reported as it is, not moved onto the line: a
position put on the line of the tracker's own mirror normal would be no evidence of the mirror
plane (measured: moved onto the line, the sample's 3D RMS was 0.63 mm, as measured 0.57 mm;
the reconstruction also leaves these dots, reported with no eq. 3 cost, out of its plane
estimate: 0.46 mm).
"""
from __future__ import annotations

import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_geometry.projection import distort_normalised, to_pixels, undistort_normalised

from .epipolar import epipolar_lines, line_distance
from . import line_kernel
from .search_kernel import NO_FIELD
from .subpixel import dot_centroid, locate_dot
from .templates import PackedImage

#: A track whose search found nothing is searched again 1, 2, 4 ... frames later, at most this
#: many (most misses are markers hidden in that view: occluded, past the silhouette).
RETRY_MAX_FRAMES = 4
#: Centroids taken around the located pixel: the first from it, the next around the first's
#: result (a sliver's centre is often a pixel off the most dot-coloured 3x3).
CENTROID_STEPS = 2


def search_along_lines(image, camera: CameraIntrinsics, partners: np.ndarray,
                       normals: np.ndarray, predictions: np.ndarray, nominal_bgr: np.ndarray,
                       radius: float, min_coverage: float, max_line_px: float,
                       centroid_px: int, field: int | None = None,
                       compiled: bool = False) -> tuple:
    """Dots on epipolar lines: for each of ``partners`` (M, 2) (a marker's images in the other
    view of a pair, raw pixels) with its mirror's unit normal in ``normals`` (M, 3), the dot
    of colour ``nominal_bgr`` (M, 3) nearest the foot of ``predictions`` (M, 2) (raw pixels)
    on the partner's epipolar line, as the module docstring says (``compiled``:
    :func:`.line_kernel.search_lines`, else :func:`find_dots`). Returns the dots' raw pixel
    positions (M, 2) and (M,) True where a dot was found."""
    m = len(partners)
    if not m:
        return np.empty((0, 2)), np.empty(0, bool)
    if compiled:
        uv, found = np.empty((m, 2)), np.empty(m, bool)
        line_kernel.search_lines(
            image.bgr if isinstance(image, PackedImage) else image,
            NO_FIELD if field is None else int(field), np.ascontiguousarray(partners, float),
            np.ascontiguousarray(normals, float), np.ascontiguousarray(predictions, float),
            np.ascontiguousarray(nominal_bgr, np.float32), np.ascontiguousarray(camera.K, float),
            line_kernel.lens_coefficients(camera), max(int(round(radius)), 1),
            int(centroid_px), CENTROID_STEPS, float(min_coverage), float(max_line_px), uv, found)
        return uv, found
    xy = undistort_normalised(np.concatenate([partners, predictions]), camera)
    return _search(image, camera, epipolar_lines(xy[:m], normals), xy[m:], nominal_bgr,
                   radius, min_coverage, max_line_px, centroid_px, field)


def search_on_lines(image, camera: CameraIntrinsics, lines: np.ndarray,
                    predictions: np.ndarray, nominal_bgr: np.ndarray, radius: float,
                    min_coverage: float, max_line_px: float, centroid_px: int,
                    field: int | None = None) -> tuple:
    """:func:`search_along_lines` in NumPy on given ``lines`` (M, 3) (normalised undistorted
    coordinates, unit normals: :func:`.epipolar.epipolar_lines`)."""
    if not len(lines):
        return np.empty((0, 2)), np.empty(0, bool)
    return _search(image, camera, lines, undistort_normalised(predictions, camera),
                   nominal_bgr, radius, min_coverage, max_line_px, centroid_px, field)


def _search(image, camera, lines, q, nominal_bgr, radius, min_coverage, max_line_px,
            centroid_px, field) -> tuple:
    """The NumPy search of :func:`search_along_lines` from the predictions ``q`` (M, 2),
    normalised undistorted."""
    K, D = camera.K, camera.D
    foot = q - line_distance(lines, q)[:, None] * lines[:, :2]
    start = to_pixels(distort_normalised(foot, D), K)
    pos, area = find_dots(image, start, nominal_bgr, max(int(round(radius)), 1),
                          int(centroid_px), field)
    xy = undistort_normalised(pos, camera)
    off = line_distance(lines, xy)
    found = (area >= min_coverage) & (np.abs(off) * K[0, 0] <= max_line_px)
    return pos, found & np.isfinite(pos).all(axis=1)


def find_dots(image, points: np.ndarray, nominal_bgr: np.ndarray, radius: int,
              centroid_px: int, field: int | None = None) -> tuple:
    """The dot of colour ``nominal_bgr`` (M, 3) near each of ``points`` (M, 2): the most
    dot-coloured pixel within ``radius`` (:func:`.subpixel.locate_dot`), then
    ``CENTROID_STEPS`` colour-coverage centroids, each around the last
    (:func:`.subpixel.dot_centroid`). Returns the positions (M, 2) (the located pixel where a
    centroid finds nothing) and the last centroid's covered area (M,) in pixels."""
    pos = locate_dot(image, points, nominal_bgr, radius, field)[0].astype(float)
    area = np.zeros(len(pos))
    for _ in range(CENTROID_STEPS):
        c, area = dot_centroid(image, np.rint(pos).astype(np.int64), centroid_px, nominal_bgr,
                               field)
        pos = np.where(np.isfinite(c), c, pos)
    return pos, area
