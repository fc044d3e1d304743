"""The order of twins (tracker.twin_px): two same-coloured markers close in the session's layout
keep their order, so a track cannot take its twin's dot (the lip pair of docs/tracking.md)."""
from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import REPO
from facecap_common.session import VIEWS, load_session
from facecap_tracker import step_kernel
from facecap_tracker.tracker import MarkerTracker, twin_pairs

SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"


def _tracks(session):
    n = len(session.markers)
    initial = session.initial_positions().reshape(-1, 2)
    view = np.repeat(np.arange(len(VIEWS)), n)
    colour = np.tile(session.marker_colours().astype(float), (len(VIEWS), 1))
    return n, initial, view, colour


def test_the_sample_lip_pair_are_twins_and_distant_or_other_coloured_markers_are_not():
    session = load_session(SAMPLE_SESSION)
    n, initial, view, colour = _tracks(session)
    twins, axis, sep = twin_pairs(initial, view, colour, 16.0, 1.5)
    a, b = session.marker_index("lip_surface_06"), session.marker_index("lip_contour_06")
    assert b in twins[a] and a in twins[b]                     # front view
    e = list(twins[a]).index(b)
    assert 7.0 < sep[a, e] < 12.0 and np.isclose(np.linalg.norm(axis[a, e]), 1.0)
    assert np.allclose(axis[a, e] * sep[a, e], initial[b] - initial[a])
    pairs = [(i, j) for i in range(len(twins)) for j in twins[i] if j >= 0]
    assert pairs and all(view[i] == view[j] and (colour[i] == colour[j]).all()
                         and np.linalg.norm(initial[i] - initial[j]) < 16.0 for i, j in pairs)
    assert twin_pairs(initial, view, colour, 0.0, 1.5)[0].shape == (len(initial), 0)   # off
    # markers a fraction of a pixel apart (the speed bench's replicated layout) are not twins:
    # one dot per track keeps them apart
    close = np.array([[10.0, 10.0], [10.3, 10.0]])
    assert (twin_pairs(close, np.zeros(2, int), np.zeros((2, 3)), 16.0, 1.5)[0] < 0).all()


def _out_of_order_numpy(act, z, pred, accept, twins, axis, sep, n):
    """MarkerTracker._out_of_order's NumPy form, on its own."""
    fake = SimpleNamespace(compiled=False, _n=n, _twins=twins, _twin_axis=axis, _twin_sep=sep)
    return MarkerTracker._out_of_order(fake, act, z, pred, accept)


def test_a_match_past_the_midpoint_toward_its_twin_is_refused():
    # layout: A at (0, 0), its twin B 8 px below; B has no match, its prediction at its place
    twins = np.array([[1], [0]])
    axis = np.array([[[0.0, 1.0]], [[0.0, -1.0]]])
    sep = np.array([[8.0], [8.0]])
    act = np.array([0, 1])
    pred = np.array([[0.0, 0.5], [0.0, 8.5]])
    for za, refused in (((0.0, 8.2), True), ((0.3, 4.6), True), ((0.0, 3.0), False),
                        ((2.0, 1.0), False)):
        z = np.array([za, [np.nan, np.nan]])
        accept = np.array([True, False])
        for run in (step_kernel.out_of_order, _out_of_order_numpy):
            got = run(act, z, pred, accept, twins, axis, sep, 2)
            assert got.tolist() == [refused, False], (run, za)
    # both measured: each on its own dot, both kept; closer along the axis than half the
    # layout's distance, both refused (which of the two is on the wrong dot is not known)
    accept = np.array([True, True])
    z = np.array([[0.0, 0.2], [0.0, 8.1]])
    assert not step_kernel.out_of_order(act, z, pred, accept, twins, axis, sep, 2).any()
    z = np.array([[0.0, 5.0], [0.0, 8.1]])
    assert step_kernel.out_of_order(act, z, pred, accept, twins, axis, sep, 2).all()


def test_the_compiled_twin_order_test_equals_the_numpy_one():
    session = load_session(SAMPLE_SESSION)
    n, initial, view, colour = _tracks(session)
    twins, axis, sep = twin_pairs(initial, view, colour, 16.0, 1.5)
    rng = np.random.default_rng(11)
    known = np.flatnonzero(np.isfinite(initial[:, 0]))
    for trial in range(100):
        act = np.sort(rng.choice(known, size=int(rng.integers(5, len(known))), replace=False))
        pred = initial[act] + rng.normal(0, 3, (len(act), 2))
        z = pred + rng.normal(0, 4, (len(act), 2))
        pred[rng.random(len(act)) < 0.05] = np.nan
        accept = rng.random(len(act)) < 0.7
        np.testing.assert_array_equal(
            step_kernel.out_of_order(act, z, pred, accept, twins, axis, sep, len(initial)),
            _out_of_order_numpy(act, z, pred, accept, twins, axis, sep, len(initial)))


@pytest.mark.parametrize("twin_px", [0.0, 16.0])
def test_the_tracker_takes_its_twins_from_the_session(twin_px):
    session = load_session(SAMPLE_SESSION)
    tracker = MarkerTracker(session, replace(session.tracker, twin_px=twin_px))
    assert (tracker._twins.shape[1] > 0) == (twin_px > 0)
