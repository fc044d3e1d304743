"""The compiled rest of a tracking step (facecap_tracker.step_kernel, and confirm_kernel for the
report) against the NumPy step (MarkerTracker._step with the compiled search, the NumPy
report): on rig frames the two runs give the same
Markers2D and the same filter and template state bit for bit (whole frames, interlace
corrected, separate fields, the exhaustive search, user corrections, forced clashes), and each
kernel equals its NumPy reference on the same inputs."""
from dataclasses import replace

import numpy as np
import pytest

from facecap_common.session import parse_session
from facecap_common.stages import MarkerStatus
from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import SimConfig
from facecap_tracker import confirm_kernel, search_kernel, step_kernel
from facecap_tracker.templates import Templates, extract
from facecap_tracker.tracker import MarkerTracker

pytestmark = pytest.mark.skipif(not search_kernel.available(), reason="numba not installed")

FRAMES = 14
KERNELS = (step_kernel.gate, step_kernel.retry_centres, step_kernel.accept,
           step_kernel.finish, step_kernel.adapt_templates, step_kernel.update,
           step_kernel.result, step_kernel.track_terms, step_kernel.search_result,
           step_kernel.held_dots, confirm_kernel.report)


@pytest.fixture(scope="module")
def capture():
    sim = Simulator(SimConfig(frames=FRAMES))
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, sim.truth(0), None)
    return parse_session(sd), [sim.image(i) for i in range(FRAMES)]


def _run(session, images, compiled_step, seen=None):
    tracker = MarkerTracker(session)
    assert tracker.compiled
    tracker.compiled_step = compiled_step
    if seen is not None:
        search = tracker._search

        def counted(image, idx, centres, gate, field, exclude=None):
            seen["searches"] += 1
            seen["excluded"] += exclude is not None
            return search(image, idx, centres, gate, field, exclude)
        tracker._search = counted
    out = []
    for i, image in enumerate(images):
        if i == 5:         # a user correction: one track restarted, one hidden
            m = tracker.n_markers
            tracker.reinitialise(3, 0, tracker.kf.position[3] + 1.0)
            tracker.reinitialise(m // 2, 1, (np.nan, np.nan))
        out.append(tracker.update(image, i))
    return tracker, out


@pytest.mark.parametrize("settings", [{"interlace": 1}, {"interlace": 0}, {"interlace": 2},
                                      {"interlace": 1, "search_candidates": 0},
                                      {"interlace": 1, "min_separation_px": 12.0}],
                         ids=["frames", "progressive", "fields", "exhaustive", "clashes"])
def test_the_compiled_step_tracks_as_the_numpy_step_bit_for_bit(capture, settings):
    session, images = capture
    session = replace(session, tracker=replace(session.tracker, **settings))
    seen = {"searches": 0, "excluded": 0}
    a, out_a = _run(session, images, True, seen)
    b, out_b = _run(session, images, False)
    for ma, mb in zip(out_a, out_b):
        for key in ("uv", "status", "cost", "sigma_px"):
            np.testing.assert_array_equal(getattr(ma, key), getattr(mb, key), err_msg=key)
    for key in ("s", "cov"):
        np.testing.assert_array_equal(getattr(a.kf, key), getattr(b.kf, key))
    for key in ("current", "_zero_mean", "_norm", "_weight"):
        np.testing.assert_array_equal(getattr(a.templates, key), getattr(b.templates, key))
    for key in ("_status", "_missed", "_last", "_cost", "_gate", "_runs", "_doubted"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    for key in ("confirmed", "_offset", "_run"):
        np.testing.assert_array_equal(getattr(a._confirmation, key),
                                      getattr(b._confirmation, key))
    # the run is not vacuous: retries, re-acquisitions and templates that moved
    steps = (FRAMES - 1) * (2 if settings["interlace"] == 2 else 1)
    assert seen["searches"] > steps
    status = np.stack([m.status for m in out_a])
    assert ((status[:-1] != MarkerStatus.MEASURED) & (status[1:] == MarkerStatus.MEASURED)).any()
    assert (a.templates.current != a.templates.initial).any()
    if settings.get("min_separation_px"):
        assert seen["excluded"] > 0                   # pass 3: searches with held dots


def _held_dots_numpy(tracker, act, z, accept, lose, n_held):
    """The held dots of the third search as MarkerTracker._step builds them in NumPy."""
    held = np.where(accept[:, None], z, np.nan)
    d = tracker._same_view_distances(act, held)[lose]
    near = np.argsort(d, axis=1)[:, :n_held]
    return np.where(np.isfinite(np.take_along_axis(d, near, 1))[..., None], held[near], np.nan)


def test_the_compiled_held_dots_are_the_numpy_ones(capture):
    """step_kernel.held_dots against the NumPy (l, k) distances and argsort: the same dots
    nearest first, on random layouts with unaccepted and unmatched tracks, several tracks on
    one dot (equal distances: NumPy's argsort may order ties otherwise, so the rows are
    compared as the same points) and rows with fewer than n_held dots (NaN-padded: an
    excluded NaN dot excludes nothing)."""
    session, _ = capture
    tracker = MarkerTracker(session)
    rng = np.random.default_rng(12)
    compared = 0
    for trial in range(100):
        k = int(rng.integers(2, 60))
        act = np.sort(rng.choice(tracker._n, k, replace=False))
        z = rng.uniform(0, 40, (k, 2))
        twins = rng.random(k) < 0.3
        z[twins] = z[rng.integers(0, k, twins.sum())]      # tracks measuring one dot
        z[rng.random(k) < 0.1] = np.nan
        accept = rng.random(k) < 0.7
        lose = np.flatnonzero(accept & (rng.random(k) < 0.5))
        n_held = int(rng.choice([1, 3, 8]))
        got = step_kernel.held_dots(tracker._view[act], z, accept, lose, n_held)
        want = _held_dots_numpy(tracker, act, z, accept, lose, n_held)
        # NumPy's rows are at most k - 1 wide; the kernel pads with NaN (no dot: excludes none)
        assert np.isnan(got[:, want.shape[1]:]).all()
        got = got[:, :want.shape[1]]
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        for g, w in zip(got, want):          # nearest first; ties: the same points
            np.testing.assert_array_equal(g[np.lexsort(g.T[::-1])], w[np.lexsort(w.T[::-1])])
        d_got = np.linalg.norm(got - z[lose, None], axis=2)
        d_want = np.linalg.norm(want - z[lose, None], axis=2)
        np.testing.assert_array_equal(d_got, d_want)
        compared += int(np.isfinite(got[..., 0]).sum())
    assert compared > 500


@pytest.mark.parametrize("field", [search_kernel.NO_FIELD, 0, 1])
def test_the_compiled_adaptation_equals_templates_adapt_bit_for_bit(field):
    """adapt_templates (cut, blend, zero mean, norms, weights in float32) against
    Templates.adapt of extract's patches: equal bit for bit over repeated adaptations of
    batches of 1-40 templates, at the image's borders too."""
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (60, 80, 3), np.uint8)
    n, half = 50, 3
    first = extract(img, rng.integers(0, 80, (n, 2)), half)
    ref, new = Templates(n, half), Templates(n, half)
    ref.set(np.arange(n), first)
    new.set(np.arange(n), first)
    for trial in range(12):
        k = int(rng.choice([1, 2, 7, 40]))
        idx = np.sort(rng.choice(n, k, replace=False))
        centres = np.stack([rng.integers(-2, 82, k), rng.integers(-2, 62, k)], axis=1)
        ref.adapt(idx, extract(img, centres, half, None if field < 0 else field), 0.05, 0.01)
        new.adapt_compiled(img, field, idx, centres, 0.05, 0.01)
        for key in ("current", "_zero_mean", "_norm", "_weight", "_block_stale"):
            np.testing.assert_array_equal(getattr(new, key), getattr(ref, key), err_msg=key)
    assert (new.current != new.initial).any()


def test_compile_now_covers_the_step_kernels(capture):
    """Every step kernel is compiled by compile_now (`make venv`) for the argument types of a
    run: none compiles again on a first frame, writable or read-only."""
    session, images = capture
    search_kernel.compile_now()
    counts = [len(k.signatures) for k in KERNELS]
    for writeable in (True, False):
        for interlace in (1, 2):
            tracker = MarkerTracker(replace(session, tracker=replace(session.tracker,
                                                                     interlace=interlace)))
            for i, image in enumerate(images[:3]):
                frame = image.copy()
                frame.flags.writeable = writeable
                tracker.update(frame, i)
    assert [len(k.signatures) for k in KERNELS] == counts
