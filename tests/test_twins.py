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


@pytest.fixture(scope="module")
def rig_frame():
    """A rig session (the lip pair are twins in it) and its first frame."""
    from facecap_common.session import parse_session
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import SimConfig

    sim = Simulator(SimConfig(frames=1))
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, sim.truth(0), None)
    return parse_session(sd), sim.image(0)


def _reported(session, image, compiled, twin_px=16.0, twin_lost=True):
    """Reports of lip_surface_06 in the front view, driven through MarkerTracker._confirm: a
    static face; frames 1-3 it is predicted and lost in the mirrors, then measured again at
    its place; its twin lip_contour_06 lost from frame 1 (``twin_lost``); from frame 10 its
    mirror images are measured again (a checked pair, on its line)."""
    from facecap_common.stages import Markers2D, MarkerStatus

    tracker = MarkerTracker(session, replace(session.tracker, twin_px=twin_px))
    tracker.compiled_step = compiled
    m0 = tracker.update(image, 0)
    a, b = session.marker_index("lip_surface_06"), session.marker_index("lip_contour_06")
    assert (m0.status[:, a] == MarkerStatus.MEASURED).sum() >= 2
    got = []
    for f in range(1, 13):
        status = m0.status.copy()
        if twin_lost:
            status[0, b] = MarkerStatus.LOST
        if f < 10:
            status[1:, a] = np.where(status[1:, a] == MarkerStatus.MEASURED, MarkerStatus.LOST,
                                     status[1:, a])
        if f <= 3:
            status[0, a] = MarkerStatus.PREDICTED
        m = Markers2D(f, f, m0.uv, status, np.where(status == 0, 0.1, np.nan),
                      np.where(status == 0, 0.6, np.nan))
        tracker.frame = f
        got.append(MarkerStatus(int(tracker._confirm(m, np.zeros(tracker._n, bool),
                                                     None).status[0, a])).name[0])
    return "".join(got)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_a_reacquisition_beside_a_missing_twin_waits_for_its_epipolar_pair(rig_frame, compiled):
    """A track measured again while its twin is lost may hold the twin's dot (profile90's lip
    pair, docs/tracking.md): it is reported PREDICTED until a checked epipolar pair puts it on
    its line, however long its layout has confirmed it; with the twin measured, or twins off,
    the layout's confirmation alone decides (its third frame)."""
    session, image = rig_frame
    if compiled and not MarkerTracker(session).compiled:
        pytest.skip("numba is not installed")
    #           frame 1 ... 12: P P P, measured again at 4, its pair measured again at 10
    assert _reported(session, image, compiled) == "PPPPPPPPPMMM"
    assert _reported(session, image, compiled, twin_lost=False) == "PPPPPMMMMMMM"
    assert _reported(session, image, compiled, twin_px=0.0) == "PPPPPMMMMMMM"
