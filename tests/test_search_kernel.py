"""The compiled search (facecap_tracker.search_kernel) against the NumPy reference
(MarkerTracker._search): on rig frames, every search of a tracking run (first pass, retries
around the neighbours' motion, searches with held dots excluded) is made by both, for whole
frames, for separate interlaced fields and exhaustively; they must choose the same pixel and
agree on the cost and sub-pixel position to float rounding."""
from dataclasses import replace

import numpy as np
import pytest

from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import SimConfig
from facecap_common.session import parse_session
from facecap_tracker import search_kernel
from facecap_tracker.tracker import MarkerTracker, TrackerError

pytestmark = pytest.mark.skipif(not search_kernel.available(), reason="numba not installed")

FRAMES = 12


@pytest.fixture(scope="module")
def capture():
    sim = Simulator(SimConfig(frames=FRAMES))
    truth0 = sim.truth(0)
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, truth0, None)
    return parse_session(sd), [sim.image(i) for i in range(FRAMES)]


@pytest.mark.parametrize("settings", [{"interlace": 1}, {"interlace": 2},
                                      {"interlace": 0, "search_candidates": 0}],
                         ids=["frames", "fields", "exhaustive"])
def test_the_compiled_search_makes_the_numpy_search_s_choices(capture, settings):
    session, images = capture
    session = replace(session, tracker=replace(session.tracker, kernel="numpy", **settings))
    tracker = MarkerTracker(session)
    assert not tracker.compiled
    reference = tracker._search
    seen = {"tracks": 0, "excluded": 0}

    def compare(image, idx, centres, gate, field, exclude):
        z, cost, flag, best = reference(image, idx, centres, gate, field, exclude)
        z2, cost2, flag2, best2 = tracker._search_compiled(image, idx, centres, gate, field,
                                                           exclude)
        found = np.isfinite(cost)
        np.testing.assert_array_equal(np.isfinite(cost2), found)
        np.testing.assert_array_equal(best2[found], best[found])
        np.testing.assert_allclose(cost2[found], cost[found], atol=2e-4)
        np.testing.assert_allclose(z2[found], z[found], atol=1e-5)
        np.testing.assert_array_equal(flag2[found], flag[found])
        seen["tracks"] += int(found.sum())
        seen["excluded"] += 0 if exclude is None else len(idx)
        return z, cost, flag, best

    def both(image, idx, centres, gate, field, exclude=None):
        out = compare(image, idx, centres, gate, field, exclude)
        if exclude is None:      # and as if the dots of the nearest matches (its own) were held
            z = out[0]
            d = np.linalg.norm(z[:, None] - z[None], axis=2)
            near = np.argsort(np.where(np.isnan(d), np.inf, d), axis=1)[:, :3]
            compare(image, idx, centres, gate, field, z[near])
        return out

    tracker._search = both
    for i, image in enumerate(images):
        tracker.update(image, i)
    assert seen["tracks"] > 2 * 100 * (FRAMES - 1)
    assert seen["excluded"] > 100 * (FRAMES - 1)    # the searches with held dots too


def test_auto_uses_the_compiled_search_and_its_run_tracks_as_the_numpy_one(capture):
    session, images = capture
    runs = {}
    for kernel in ("auto", "numpy"):
        tr = MarkerTracker(replace(session, tracker=replace(session.tracker, kernel=kernel)))
        runs[kernel] = np.stack([tr.update(im, i).uv for i, im in enumerate(images)])
        assert tr.compiled == (kernel == "auto")
    a, b = runs["auto"], runs["numpy"]
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) < 1e-3


def test_compiled_without_numba_is_refused_in_one_line(capture, monkeypatch):
    session, _ = capture
    monkeypatch.setattr(search_kernel, "numba", None)
    with pytest.raises(TrackerError, match="tracker.kernel: compiled needs numba"):
        MarkerTracker(replace(session, tracker=replace(session.tracker, kernel="compiled")))
    assert not MarkerTracker(session).compiled          # auto falls back to NumPy
    with pytest.raises(TrackerError, match="tracker.kernel: expected one of"):
        MarkerTracker(replace(session, tracker=replace(session.tracker, kernel="gpu")))


def test_selection_of_the_smallest_matches_numpy():
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 56, 289, 961):
        values = rng.integers(0, 20, n).astype(float)       # many ties
        values[rng.random(n) < 0.2] = np.inf
        for k in sorted({1, max(1, n // 3), n}):
            buf = values.copy()
            assert search_kernel._kth_smallest(buf, n, k - 1) == np.sort(values)[k - 1]
            out = np.zeros(n, np.int64)
            m = search_kernel._smallest(values, n, k, np.empty(n), out)
            # the k smallest, ties broken by the lower index (a stable sort's first k)
            np.testing.assert_array_equal(np.sort(out[:m]),
                                          np.sort(np.argsort(values, kind="stable")[:k]))


def test_the_binned_selection_picks_what_the_full_selection_picks():
    """The kernel narrows the selection to one histogram bin; the indices and their order must
    be those of the quickselect over all values (priors in [0, top], many ties, values at the
    top and past it)."""
    rng = np.random.default_rng(11)
    top = 1.0
    for n in (1, 2, 9, 41, 200, 289, 961):
        for values in (rng.random(n) * top, rng.integers(0, 5, n) / 4.0 * top,
                       np.minimum(rng.random(n) * 1.2, np.inf), np.full(n, top)):
            values = values.astype(float)
            values[rng.random(n) < 0.1] = np.inf if n > 2 else values[0]
            for k in sorted({1, max(1, n // 7), min(32, n), n}):
                a, b = np.zeros(n, np.int64), np.zeros(n, np.int64)
                m = search_kernel._smallest(values, n, k, np.empty(n), a)
                counts = np.empty(search_kernel.SELECT_BINS + 1, np.int64)
                m2 = search_kernel._smallest_binned(values, n, k, top, counts, np.empty(n), b)
                assert m2 == m
                np.testing.assert_array_equal(b[:m], a[:m])


@pytest.mark.parametrize("scale", [1, 2], ids=["frame", "field"])
def test_the_ring_median_by_counting_is_the_median(scale):
    """The centroid's background: the ring median counted over integer pixel values (halves on
    a line-doubled field) equals np.median of the ring, as float32."""
    rng = np.random.default_rng(3)
    ring, half = 2, 2
    sr = 2 * (half + ring) + 1
    inner = np.zeros((sr, sr), bool)
    inner[ring:-ring, ring:-ring] = True
    counts = np.zeros(search_kernel.MEDIAN_BINS, np.int64)
    for _ in range(200):
        centre = rng.integers(0, 256)
        patch = np.clip(rng.normal(centre, rng.choice([0.3, 3, 40]), (sr + 3, sr + 3, 3)),
                        0, 255).round(0 if scale == 1 else 1)
        patch = (np.round(patch * scale) / scale).astype(np.float32)
        oy, ox = rng.integers(0, 4, 2)
        window = patch[oy:oy + sr, ox:ox + sr]
        for ch in range(3):
            med = search_kernel._ring_median(patch, oy, ox, ch, sr, ring, scale, counts)
            assert med == np.float32(np.median(window[..., ch][~inner]))
        assert not counts.any()                     # left zero for the next call


def test_compile_now_covers_every_frame_the_tracker_is_given(capture):
    """`make venv` compiles the kernel once (compile_now); a frame decoded in place from a
    message is read-only, which numba types apart: neither kind may compile again on a first
    frame (a node would stall ~15 s)."""
    session, images = capture
    search_kernel.compile_now()
    compiled = len(search_kernel.search.signatures)
    for writeable in (True, False):
        tracker = MarkerTracker(session)
        for i, image in enumerate(images[:3]):
            frame = image.copy()
            frame.flags.writeable = writeable
            tracker.update(frame, i)
    assert len(search_kernel.search.signatures) == compiled


@pytest.mark.parametrize("field", [search_kernel.NO_FIELD, 0, 1])
def test_the_kernel_reads_patches_as_extract_does_at_the_borders(field):
    from facecap_tracker.templates import extract

    img = np.random.default_rng(7).integers(0, 256, (30, 40, 3), np.uint8)
    out = np.empty((9, 9, 3), np.float32)
    for cx, cy in ((0, 0), (39, 29), (1, 28), (20, 15), (38, 1)):
        search_kernel._gather(img, cx, cy, 4, field, out)
        ref = extract(img, np.array([[cx, cy]]), 4, None if field < 0 else field)[0]
        np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("field", [search_kernel.NO_FIELD, 0, 1])
def test_the_centroid_read_from_the_region_is_the_centroid_of_a_fresh_gather(field):
    """The kernel takes the centroid's window from the search region when it lies inside it:
    the same pixels as gathering that window anew, so the same centroid, bit for bit (image
    borders, either field)."""
    from facecap_tracker.subpixel import BACKGROUND_RING_PX

    rng = np.random.default_rng(9)
    img = rng.integers(0, 256, (30, 40, 3), np.uint8)
    img[10:14, 20:23] = (40, 200, 60)                       # a dot, so that there is contrast
    half, big = 2, 7
    hr = half + BACKGROUND_RING_PX
    sr = 2 * hr + 1
    scale = 1 if field < 0 else 2
    region = np.empty((2 * big + 1, 2 * big + 1, 3), np.float32)
    ring = np.empty((sr, sr, 3), np.float32)
    w = np.empty((2 * half + 1, 2 * half + 1))
    counts = np.zeros(search_kernel.MEDIAN_BINS, np.int64)
    compared = 0
    for cx, cy in ((21, 12), (2, 1), (38, 28), (20, 0)):
        search_kernel._gather(img, cx, cy, big, field, region)
        for dy in range(-big + hr, big - hr + 1):
            for dx in range(-big + hr, big - hr + 1):
                bx, by = cx + dx, cy + dy
                inside = search_kernel._centroid(region, big + dy - hr, big + dx - hr, bx, by,
                                                 half, scale, w, counts)
                search_kernel._gather(img, bx, by, hr, field, ring)
                fresh = search_kernel._centroid(ring, 0, 0, bx, by, half, scale, w, counts)
                np.testing.assert_array_equal(inside, fresh)
                compared += np.isfinite(fresh[0])
    assert compared > 50


def test_the_compiled_one_dot_per_track_test_equals_the_numpy_one(capture):
    """Every call of MarkerTracker._exclusive in a run (both passes of every frame) answered by
    the compiled pass over the pairs and by the NumPy (k, k) distances: equal, and clashes
    happen (the test is not vacuous)."""
    session, images = capture
    session = replace(session, tracker=replace(session.tracker, kernel="numpy", interlace=1))
    tracker = MarkerTracker(session)
    reference = tracker._exclusive
    seen = {"calls": 0, "held": 0}

    def both(act, z, cost, accept, was_measured, pred, gate):
        free = reference(act, z, cost, accept, was_measured, pred, gate)
        compiled = search_kernel.exclusive(tracker._view[act], z, cost, accept, was_measured,
                                           pred, gate,
                                           float(tracker.config.min_separation_px))
        np.testing.assert_array_equal(compiled, free)
        seen["calls"] += 1
        seen["held"] += int((~free).sum())
        return free

    tracker._exclusive = both
    for i, img in enumerate(images):
        tracker.update(img, i)
    assert seen["calls"] >= 2 * (FRAMES - 1)
    # a run of the sample's rig has few clashes: force some with a wide separation
    wide = MarkerTracker(replace(session, tracker=replace(session.tracker,
                                                          min_separation_px=12.0)))
    reference = wide._exclusive
    tracker = wide
    wide._exclusive = both
    for i, img in enumerate(images[:4]):
        wide.update(img, i)
    assert seen["held"] > 0


def test_the_compiled_one_dot_per_track_sweep_equals_the_numpy_test_on_crowded_views(capture):
    """search_kernel.exclusive (a sweep along x per view) against MarkerTracker._exclusive in
    NumPy on random crowded layouts: several tracks on one dot, pairs just inside and just
    outside min_separation_px along x, NaN matches, equal priorities; the same flags."""
    session, _ = capture
    tracker = MarkerTracker(replace(session, tracker=replace(session.tracker, kernel="numpy")))
    sep = float(tracker.config.min_separation_px)
    rng = np.random.default_rng(21)
    held = 0
    for trial in range(300):
        k = int(rng.integers(2, 120))
        act = np.sort(rng.choice(tracker._n, k, replace=False))
        z = rng.uniform(0, 3 * np.sqrt(k), (k, 2))
        twins = rng.random(k) < 0.2
        z[twins] = z[rng.integers(0, k, twins.sum())]
        edge = rng.random(k) < 0.2                       # a neighbour at about sep along x
        other = rng.integers(0, k, edge.sum())
        z[edge] = z[other] + np.stack([sep * (1 + rng.choice([-1e-12, 0, 1e-12], edge.sum())),
                                       np.zeros(edge.sum())], axis=1)
        z[rng.random(k) < 0.05] = np.nan
        cost = rng.choice([0.1, 0.2, 0.3], k)
        accept = rng.random(k) < 0.8
        was = rng.random(k) < 0.7
        pred = z + rng.choice([0.0, 0.5], (k, 1))
        gate = np.full(k, 4.0)
        numpy_free = tracker._exclusive(act, z, cost, accept, was, pred, gate)
        free = search_kernel.exclusive(tracker._view[act], z, cost, accept, was, pred, gate, sep)
        np.testing.assert_array_equal(free, numpy_free)
        held += int((~free).sum())
    assert held > 1000


def test_the_compiled_neighbour_mean_equals_the_numpy_one(capture):
    """Every neighbour mean of a run (the retry's shift, the consistency check, the motion a
    rejected track follows, its velocity) by both: equal means where any neighbour counted,
    the same flags."""
    session, images = capture
    session = replace(session, tracker=replace(session.tracker, kernel="numpy", interlace=1))
    tracker = MarkerTracker(session)
    reference = tracker._neighbour_mean
    seen = {"calls": 0, "partial": 0}

    def both(act, values, valid):
        mean, has = reference(act, values, valid)
        mean2, has2 = search_kernel.neighbour_mean(act, np.ascontiguousarray(values, float),
                                                   np.ascontiguousarray(valid, bool),
                                                   tracker._neighbours, tracker._n)
        np.testing.assert_array_equal(has2, has)
        np.testing.assert_array_equal(mean2[has], mean[has])
        seen["calls"] += 1
        seen["partial"] += int((has & ~valid).sum())
        return mean, has

    tracker._neighbour_mean = both
    for i, img in enumerate(images):
        tracker.update(img, i)
    assert seen["calls"] >= 3 * (FRAMES - 1) and seen["partial"] > 0


def _ownership_numpy(view, z, pred, accept, back):
    """The re-acquisition ownership test as MarkerTracker._step wrote it in NumPy."""
    owner = np.where(accept[:, None], z, pred)
    d = np.sqrt(((z[back][:, None] - owner[None]) ** 2).sum(axis=2))
    d[(view[back][:, None] != view[None]) | np.isnan(d)] = np.inf
    d[np.arange(len(back)), back] = np.inf
    own = np.linalg.norm(z[back] - pred[back], axis=1)
    return d.min(axis=1) < own


def test_the_compiled_ownership_test_equals_the_numpy_one():
    rng = np.random.default_rng(7)
    for trial in range(200):
        k = int(rng.integers(2, 40))
        view = rng.integers(0, 3, k)
        pred = rng.uniform(0, 60, (k, 2))
        z = pred + rng.normal(0, 4, (k, 2))
        z[rng.random(k) < 0.1] = np.nan
        accept = rng.random(k) < 0.7
        back = np.flatnonzero(accept & (rng.random(k) < 0.4))
        if not len(back):
            continue
        np.testing.assert_array_equal(
            search_kernel.taken_elsewhere(view, z, pred, accept, back),
            _ownership_numpy(view, z, pred, accept, back))


def test_the_compiled_polygon_test_equals_the_numpy_one(capture):
    from facecap_tracker.tracker import _inside_edges, polygon_edges

    session, _ = capture
    edges, has = polygon_edges([session.views.get(v) for v in ("front", "mirror_left",
                                                               "mirror_right")])
    rng = np.random.default_rng(3)
    points = rng.uniform(-20, 740, (5000, 2))
    points[::97] = np.nan
    views = rng.integers(0, 3, len(points))
    expected = _inside_edges(points, edges[views]) & has[views]
    assert 0 < expected.sum() < len(points)
    np.testing.assert_array_equal(search_kernel.inside_views(points, views, edges, has),
                                  expected)
    # a view without a polygon holds nothing
    none = (edges, np.array([True, False, True]))
    assert not search_kernel.inside_views(points, np.ones(len(points), np.int64), *none).any()
