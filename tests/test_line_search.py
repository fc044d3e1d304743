"""The epipolar line search (facecap_tracker.line_search, tracker step 9): a dot is found on
the epipolar line of its marker's image in the other view of a pair, near a prediction, on
rendered rig frames of both rig geometries (lens distortion on)."""
from __future__ import annotations

import numpy as np
import pytest

from facecap_geometry.projection import undistort_normalised
from facecap_sim.capture import Simulator
from facecap_sim.config import RIG_PRESETS, SimConfig
from facecap_tracker import search_kernel
from facecap_tracker.epipolar import (EpipolarCheck, epipolar_distance, epipolar_lines,
                                      line_distance)
from facecap_tracker.line_search import search_along_lines, search_on_lines
from facecap_tracker.subpixel import dot_centroid

from geometry_support import session_for, simulator

RADIUS_PX, MIN_COVERAGE, MAX_LINE_PX, CENTROID_PX = 4.0, 0.5, 2.0, 2


@pytest.fixture(scope="module", params=["default", "profile90"])
def frame(request):
    """Frame 0 of a rig (distorted lens): image, camera, truth pixels, visibility, angles,
    the mirrors' normals and the session's colours (BGR)."""
    if request.param == "default":
        sim = simulator("default", distortion=True)
    else:
        sim = Simulator(SimConfig(frames=2, rig=RIG_PRESETS["profile90"], distortion=True))
    t = sim.truth(0)
    session = session_for(sim)
    return {"image": sim.image(0), "camera": session.camera, "uv": t.uv,
            "visible": t.visible, "angle": t.view_angle,
            "normals": [m.u for m in sim.rig.mirrors],
            "bgr": session.marker_colours()[:, ::-1].astype(np.float32)}


def _mirror_lines(frame, v, offset_px=0.0):
    """The markers seen in the front view and mirror ``v`` whose dot in the mirror covers at
    least MIN_COVERAGE px at its true place (what the search measures,
    :func:`facecap_tracker.subpixel.dot_centroid`: a dim dot in the shaded mirror may not),
    their lines in the mirror from the true front images (moved ``offset_px`` across), and
    predictions 2 px along and 1 px across the line from the true mirror images."""
    cam, uv = frame["camera"], frame["uv"]
    both = np.flatnonzero(frame["visible"][0] & frame["visible"][v])
    area = dot_centroid(frame["image"], np.rint(uv[v, both]).astype(np.int64), CENTROID_PX,
                        frame["bgr"][both])[1]
    both = both[area >= MIN_COVERAGE]
    lines = epipolar_lines(undistort_normalised(uv[0, both], cam), frame["normals"][v - 1])
    lines[:, 2] -= offset_px / cam.K[0, 0]
    along = np.c_[-lines[:, 1], lines[:, 0]]
    pred = uv[v, both] + 2.0 * along + 1.0 * lines[:, :2]
    return both, lines, pred


def _search(frame, lines, pred, colours):
    return search_on_lines(frame["image"], frame["camera"], lines, pred, colours,
                           RADIUS_PX, MIN_COVERAGE, MAX_LINE_PX, CENTROID_PX)


def test_a_dot_on_its_epipolar_line_is_found_near_the_prediction(frame):
    found_all, err_all = [], []
    for v in (1, 2):
        both, lines, pred = _mirror_lines(frame, v)
        if not len(both):
            continue
        uv, found = _search(frame, lines, pred, frame["bgr"][both])
        found_all.append(found)
        err_all.append(np.linalg.norm(uv[found] - frame["uv"][v, both[found]], axis=1))
        on = line_distance(lines[found], undistort_normalised(uv[found], frame["camera"]))
        assert np.abs(on).max() * frame["camera"].K[0, 0] <= MAX_LINE_PX   # near the line
    found, err = np.concatenate(found_all), np.concatenate(err_all)
    assert len(found) >= 8 and found.mean() >= 0.8          # 0.86-1.0
    assert np.median(err) < 0.7 and err.max() < 2.0      # 0.3-0.55 px: oblique dots


def test_no_dot_is_found_off_the_line_of_another_colour_or_where_there_is_none(frame):
    off_line, cyan, elsewhere = [], [], []
    for v in (1, 2):
        both, lines, pred = _mirror_lines(frame, v)
        if not len(both):
            continue
        colours = frame["bgr"][both]
        seen = frame["visible"][v]
        # the line of a wrong identity in the other view, 3.5 px across, where no other dot
        # is near it: the marker's own dot is off the line, and nothing else is on it
        shifted = _mirror_lines(frame, v, offset_px=3.5)[1]
        start = pred + 2.5 * lines[:, :2]
        d = np.linalg.norm(frame["uv"][v][None] - start[:, None], axis=-1)
        d[np.arange(len(both)), both] = np.inf
        alone = np.nanmin(np.where(seen[None], d, np.inf), axis=1) > 8.0
        off_line.append(_search(frame, shifted[alone], start[alone], colours[alone])[1])
        # a colour no marker has (cyan on skin)
        cyan.append(_search(frame, lines, pred,
                            np.tile([[230.0, 230.0, 20.0]], (len(both), 1)))[1])
        # the same lines, 40 px along into skin away from the dots
        far = pred + 40.0 * np.c_[-lines[:, 1], lines[:, 0]]
        ok = ((far > 10) & (far < np.array(frame["image"].shape[1::-1]) - 10)).all(axis=1)
        d = np.linalg.norm(frame["uv"][v][None] - far[:, None], axis=-1)
        ok &= np.nanmin(np.where(seen[None], d, np.inf), axis=1) > 8
        elsewhere.append(_search(frame, lines[ok], far[ok], colours[ok])[1])
    off_line, cyan, elsewhere = (np.concatenate(x) for x in (off_line, cyan, elsewhere))
    assert len(off_line) >= 3 and not off_line.any()
    assert len(cyan) >= 8 and cyan.mean() <= 0.1
    assert len(elsewhere) >= 3 and elsewhere.mean() < 0.2


def test_the_partners_are_the_other_view_of_each_pair_and_give_the_same_search(frame):
    cam, uv, seen = frame["camera"], frame["uv"], frame["visible"]
    check = EpipolarCheck(cam, 2.0, 3)
    check.fit(np.where(seen[..., None], uv, np.nan), seen)
    view, normal = check.partners(seen)
    for v in (1, 2):                       # a mirror track's partner: the front image
        assert (view[v] == np.where(seen[0], 0, -1)).all()
        np.testing.assert_array_equal(normal[v, seen[0]], np.tile(check.normals[v],
                                                                  (seen[0].sum(), 1)))
    # a front track's: the first mirror that measured the marker
    assert (view[0] == np.where(seen[1], 1, np.where(seen[2], 2, -1))).all()
    assert np.isnan(normal[0, view[0] < 0]).all()
    # the search from the partners is the search on the partners' lines
    v = 1
    both, lines, pred = _mirror_lines(frame, v)
    colours = frame["bgr"][both]
    got = search_along_lines(frame["image"], cam, uv[0, both], normal[v, both], pred, colours,
                             RADIUS_PX, MIN_COVERAGE, MAX_LINE_PX, CENTROID_PX)
    lines = epipolar_lines(undistort_normalised(uv[0, both], cam), normal[v, both])
    want = _search(frame, lines, pred, colours)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_allclose(got[0], want[0], atol=1e-9)
    d = epipolar_distance(undistort_normalised(uv[0, both], cam),
                          undistort_normalised(uv[v, both], cam), check.normals[v])
    assert d.max() * cam.K[0, 0] < 0.05


@pytest.mark.parametrize("field", [None, 0, 1])
def test_the_compiled_search_finds_what_the_numpy_search_finds(frame, field):
    """From the partners' images (the lens is distorted: the compiled undistortion against
    OpenCV's), on each interlace field, from starts near and further off (where the located
    pixel and the centroids move more)."""
    if not search_kernel.available():
        pytest.skip("numba is not installed")
    cam = frame["camera"]
    assert np.any(cam.D)
    found_any = 0
    for v in (1, 2):
        both, lines, pred = _mirror_lines(frame, v)
        for shift in (0.0, 2.5):
            starts = pred + shift * np.c_[-lines[:, 1], lines[:, 0]]
            args = (frame["image"], cam, frame["uv"][0, both],
                    np.tile(frame["normals"][v - 1], (len(both), 1)), starts,
                    frame["bgr"][both], RADIUS_PX, MIN_COVERAGE, MAX_LINE_PX, CENTROID_PX,
                    field)
            ref, ref_found = search_along_lines(*args)
            got, got_found = search_along_lines(*args, compiled=True)
            np.testing.assert_array_equal(got_found, ref_found)
            np.testing.assert_allclose(got[ref_found], ref[ref_found], atol=1e-4)
            found_any += ref_found.sum()
    assert found_any > 10
