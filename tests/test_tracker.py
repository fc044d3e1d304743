"""The marker tracker core (paper section 3.2 and beyond): cost, sub-pixel refinement, gating,
occlusion without ID switches, initialisation snapping and interlace, against the synthetic
rig's ground truth (short captures rendered once per module) and synthetic dot images."""
import copy
from dataclasses import replace

import numpy as np
import pytest

from facecap_common.session import TrackerConfig, parse_session
from facecap_common.stages import MarkerStatus
from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import ArtefactConfig, SimConfig
from facecap_tracker.subpixel import intensity_centroid, quadratic_vertex
from facecap_tracker.templates import PackedImage, Templates, extract
from facecap_tracker.tracker import (MarkerTracker, TrackerError, points_in_polygon,
                                     polygon_edges)

SKIN_BGR = (120, 150, 200)
RED_BGR = (30, 30, 220)
W, H = 200, 160


# ---------------------------------------------------------------------------- synthetic dots
def dots_image(centres, colours, radius=2.0, noise=0.0, seed=0, size=(H, W)):
    """Anti-aliased discs (8x8 supersampled) of ``colours`` (M, 3) BGR at sub-pixel ``centres``
    (M, 2) on skin, with Gaussian noise (DN)."""
    h, w = size
    img = np.empty((h, w, 3), np.float64)
    img[:] = SKIN_BGR
    sub = (np.arange(8) + 0.5) / 8 - 0.5
    for (cx, cy), col in zip(np.asarray(centres, float), colours):
        x0, y0 = int(cx) - 4, int(cy) - 4
        ys, xs = np.mgrid[y0:y0 + 10, x0:x0 + 10]
        sx = xs[..., None, None] + sub[None, None, None, :]
        sy = ys[..., None, None] + sub[None, None, :, None]
        cover = ((sx - cx) ** 2 + (sy - cy) ** 2 <= radius ** 2).mean(axis=(2, 3))[..., None]
        img[y0:y0 + 10, x0:x0 + 10] = img[y0:y0 + 10, x0:x0 + 10] * (1 - cover) \
            + cover * np.asarray(col, float)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def dots_session(initial, colour="#dc1e1e", polygon=None, **tracker):
    """A front-only-plus-one-mirror session on a W x H camera with markers at ``initial``
    (M, 2) in the front view."""
    poly = polygon or [[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]]
    markers = [{"name": f"m{i}", "region": "forehead", "colour": colour,
                "initial": {"front": [float(x), float(y)]}} for i, (x, y) in enumerate(initial)]
    return parse_session({
        "facecap_session": 1,
        "camera": {"width": W, "height": H, "fx": 300.0, "fy": 300.0, "cx": W / 2, "cy": H / 2},
        "views": {"front": {"polygon": poly},
                  "mirror_left": {"polygon": [[0, 0], [5, 0], [5, 5], [0, 5]]}},
        "markers": markers + [{"name": f"r{i}", "region": "ear", "colour": "#1ebe28",
                               "initial": {"front": [20.0 + 10 * i, 140.0]}} for i in range(3)],
        "head": {"rigid_markers": ["r0", "r1", "r2"]},
        "tracker": tracker})


def test_cost_is_zero_at_the_template_higher_off_it_and_gain_offset_invariant():
    img = dots_image([(50.3, 40.6)], [RED_BGR], noise=0.0)
    tm = Templates(1, 3)
    tm.set([0], extract(img, np.array([[50, 41]]), 3))
    surf = tm.cost_surface([0], extract(img, np.array([[50, 41]]), 3 + 3))[0]   # r = 3
    assert surf[3, 3] == pytest.approx(0.0, abs=0.01)     # NOISE_DN regularisation only
    ring1 = surf[[2, 4, 3, 3], [3, 3, 2, 4]]
    ring2 = surf[[1, 5, 3, 3], [3, 3, 1, 5]]
    assert np.all(ring1 > 0.1) and np.all(ring2 > ring1)
    assert surf.argmin() == 3 * 7 + 3
    assert 0.0 <= surf.min() and surf.max() <= 2.0
    # per-channel gain and offset of the image (white balance, mirror reflectance, shading)
    gain = np.array([0.8, 1.1, 0.9]), np.array([12.0, -8.0, 5.0])
    img2 = np.clip(img * gain[0] + gain[1], 0, 255).astype(np.uint8)
    surf2 = tm.cost_surface([0], extract(img2, np.array([[50, 41]]), 6))[0]
    assert np.abs(surf2 - surf).max() < 0.03
    # an unrelated patch (skin only) costs about 1
    skin = tm.cost_surface([0], extract(img, np.array([[150, 120]]), 6))[0]
    assert skin.min() > 0.6


@pytest.fixture(scope="module")
def synthetic_dots():
    rng = np.random.default_rng(1)
    centres = np.stack([np.linspace(20, 180, 9).repeat(7), np.tile(np.linspace(20, 140, 7), 9)],
                       1) + rng.uniform(-0.5, 0.5, (63, 2))
    return centres, dots_image(centres, [RED_BGR] * len(centres), noise=2.5, seed=2)


def test_subpixel_refinement_on_synthetic_dots(synthetic_dots):
    """Known sub-pixel centres, 2.5 DN noise: both refinements are well under 0.1 px RMS on
    isolated dots (on the rig, neighbours decide: docs/tracking.md)."""
    centres, img = synthetic_dots
    start = np.rint(centres).astype(np.int64)
    pos, _ = intensity_centroid(img, start, 2)
    rms_centroid = np.sqrt(np.mean(np.sum((pos - centres) ** 2, axis=1)))
    # quadratic vertex of the cost surface of a template cut at a dot of known centre
    ref = dots_image([(100.0, 80.0)], [RED_BGR], size=(H, W))
    tm = Templates(len(centres), 3)
    tm.set(slice(None), np.repeat(extract(ref, np.array([[100, 80]]), 3), len(centres), 0))
    surf = tm.cost_surface(np.arange(len(centres)), extract(img, start, 3 + 2))
    ij = np.stack(np.unravel_index(surf.reshape(len(surf), -1).argmin(1), surf.shape[1:]), 1)
    q = start + ij[:, ::-1] - 2 + quadratic_vertex(surf, ij)
    rms_quadratic = np.sqrt(np.mean(np.sum((q - centres) ** 2, axis=1)))
    assert rms_centroid < 0.1, rms_centroid
    assert rms_quadratic < 0.1, rms_quadratic


def test_points_in_polygon():
    poly = np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]])
    pts = np.array([[5, 5], [11, 5], [-1, 5], [5, 12], [np.nan, 1], [9.9, 0.1]])
    np.testing.assert_array_equal(points_in_polygon(pts, poly), [1, 0, 0, 0, 0, 1])


def test_polygons_of_different_sizes_are_tested_at_once():
    """The tracker tests all views' polygons in one pass (edges padded to the longest); a view
    without a polygon contains nothing."""
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]])
    triangle = np.array([[20, 0], [30, 0], [25, 10.0]])
    edges, given = polygon_edges([square, None, triangle])
    assert edges.shape == (3, 4, 4) and given.tolist() == [True, False, True]
    pts = np.array([[5, 5], [25, 2], [25, 2], [5, 5], [29, 9]])
    owner = np.array([0, 2, 0, 2, 2])
    from facecap_tracker.tracker import _inside_edges
    inside = _inside_edges(pts, edges[owner]) & given[owner]
    np.testing.assert_array_equal(inside, [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(points_in_polygon(pts, triangle), [0, 1, 1, 0, 0])


@pytest.mark.parametrize("field", [None, 0, 1])
def test_patches_of_a_packed_frame_equal_the_image_s(field):
    """The per-frame BGRA packing (fast gathers) gives exactly the patches of the image, at
    the borders (edge repeated) and in either interlaced field, packed or not yet packed (a
    small gather reads the BGR rows)."""
    img = np.random.default_rng(3).integers(0, 256, (H, W, 3), np.uint8)
    centres = np.array([[0, 0], [W - 1, H - 1], [100, 80], [3, 150], [199, 2]])
    packed = PackedImage(img)
    assert packed.pixels.shape == (H * W,)          # packed now: every gather reads it
    for half in (0, 3, 7):
        a = extract(img, centres, half, field)
        for b in (extract(packed, centres, half, field),
                  extract(PackedImage(img), centres, half, field)):
            assert a.dtype == b.dtype == np.float32 and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
    assert extract(PackedImage(img), centres[:0], 3, field).shape == (0, 7, 7, 3)


def _run(session, frames, **kw):
    tr = MarkerTracker(session, **kw)
    return tr, [tr.update(f, i) for i, f in enumerate(frames)]


def test_a_jump_past_the_gate_is_rejected_and_the_window_follows_the_covariance():
    """A dot that stays put for 10 frames has a small gate; when it jumps 8 px it is not
    followed (PREDICTED), and a same-coloured dot 9 px away is never taken."""
    p = np.array([100.0, 80.0])
    other = p + [9.0, 0.0]
    frames = [dots_image([p, other], [RED_BGR] * 2, noise=2.0, seed=i) for i in range(12)]
    session = dots_session([p, other])
    tr, out = _run(session, frames)
    assert all(o.status[0, 0] == MarkerStatus.MEASURED for o in out)
    assert max(np.linalg.norm(o.uv[0, 0] - p) for o in out) < 0.3
    gate = tr.search_window_px[0, 0]                       # gate_sigmas x predicted sigma
    kf = copy.deepcopy(tr.kf)
    kf.predict()
    sigma = kf.innovation_sigma(session.tracker.sigma_base_px ** 2)[0].max()
    assert 2 <= gate < session.tracker.search_window_px / 2
    assert gate == pytest.approx(session.tracker.gate_sigmas * sigma, rel=0.3)
    jumped = dots_image([p + [0, 8.0], other], [RED_BGR] * 2, noise=2.0, seed=99)
    m = tr.update(jumped, 12)
    assert m.status[0, 0] == MarkerStatus.PREDICTED
    assert np.linalg.norm(m.uv[0, 0] - p) < 1.0
    assert m.status[0, 1] == MarkerStatus.MEASURED and np.linalg.norm(m.uv[0, 1] - other) < 0.3


def test_a_marker_leaving_its_view_polygon_is_predicted_then_lost():
    poly = [[0, 0], [120, 0], [120, H - 1], [0, H - 1]]
    session = dots_session([(100.0, 80.0)], polygon=poly, predicted_frames=3)
    frames = [dots_image([(100.0 + 4 * i, 80.0)], [RED_BGR], noise=1.0, seed=i)
              for i in range(12)]
    _, out = _run(session, frames)
    xs = [o.uv[0, 0, 0] for o in out]
    st = [int(o.status[0, 0]) for o in out]
    inside = [i for i in range(12) if 100 + 4 * i <= 118]
    assert all(st[i] == MarkerStatus.MEASURED for i in inside)
    assert st[-1] == MarkerStatus.LOST and np.isnan(xs[-1])
    assert MarkerStatus.PREDICTED in st
    # never placed: LOST everywhere else
    assert all(o.status[1, 0] == MarkerStatus.LOST for o in out)


def test_reinitialise_and_refusals():
    p = np.array([100.0, 80.0])
    frames = [dots_image([p], [RED_BGR], noise=1.0, seed=i) for i in range(4)]
    session = dots_session([p + [1.5, -1.0]])               # a click 1.8 px off
    tr = MarkerTracker(session)
    m0 = tr.update(frames[0], 0)
    assert np.linalg.norm(m0.uv[0, 0] - p) < 0.3           # snapped
    tr.reinitialise(0, 0, [np.nan, np.nan])
    assert tr.update(frames[1], 1).status[0, 0] == MarkerStatus.LOST
    tr.reinitialise(0, 0, p + [1.0, 1.0])
    m = tr.update(frames[2], 2)
    assert m.status[0, 0] == MarkerStatus.MEASURED and np.linalg.norm(m.uv[0, 0] - p) < 0.3
    assert tr.frame == 3
    with pytest.raises(TrackerError, match="200x160"):
        tr.update(np.zeros((10, 10, 3), np.uint8), 3)
    with pytest.raises(TrackerError, match="interlace"):
        MarkerTracker(session, replace(session.tracker, interlace=3))
    with pytest.raises(TrackerError, match="no marker"):
        tr.reinitialise(99, 0, p)


# ------------------------------------------------------------------------- the synthetic rig
RIG_FRAMES = 28
OCCLUSION_START_S = 0.4          # frames 12..19 occluded by the finger


def _session(sim, truth0):
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, truth0, None)
    return parse_session(sd)


@pytest.fixture(scope="module")
def rig_capture():
    """Every artefact on (noise, interlace, JPEG, glare, occlusion), rendered once."""
    cfg = SimConfig(frames=RIG_FRAMES, artefacts=ArtefactConfig(
        occlusion_start_s=OCCLUSION_START_S))
    sim = Simulator(cfg)
    truths = [sim.truth(i) for i in range(RIG_FRAMES)]
    images = [sim.image(i) for i in range(RIG_FRAMES)]
    return {"images": images, "uv": np.stack([t.uv for t in truths]),
            "visible": np.stack([t.visible for t in truths]),
            "occluded": np.stack([t.occluded for t in truths]),
            "session": _session(sim, truths[0])}


@pytest.fixture(scope="module")
def rig_tracks(rig_capture):
    session = rig_capture["session"]
    out = {}
    for mode in (0, 1, 2):
        _, res = _run(session, rig_capture["images"],
                      config=replace(session.tracker, interlace=mode))
        out[mode] = (np.stack([m.uv for m in res]), np.stack([m.status for m in res]))
    return out


def test_initialisation_snaps_the_clicks_to_the_dots(rig_capture, rig_tracks):
    uv_t, vis = rig_capture["uv"][0], rig_capture["visible"][0]
    clicks = rig_capture["session"].initial_positions()
    uv, status = rig_tracks[1][0][0], rig_tracks[1][1][0]
    measured = vis & (status == MarkerStatus.MEASURED)
    e_click = np.linalg.norm(clicks - uv_t, axis=-1)[measured]
    e_snap = np.linalg.norm(uv - uv_t, axis=-1)[measured]
    assert measured.sum() > 0.92 * vis.sum()      # 0.94 (faint round dots found too)
    assert np.median(e_snap) < 0.5 * np.median(e_click)
    assert np.median(e_snap) < 0.25               # 0.16 px
    # a click with no dot under it is not reported as measured
    assert np.all(status[np.isfinite(clicks[..., 0])] != MarkerStatus.LOST)


def test_the_ruler_is_measured_in_every_view(rig_capture, rig_tracks):
    """The ruler's dots fix the scale of the reconstruction, which needs them MEASURED in the
    mirrors: its green centre dot is a faint blob there (dark ruler body, dim mirror), and must
    be snapped and tracked, not left PREDICTED from frame 0."""
    session = rig_capture["session"]
    names = [m.name for m in session.markers]
    ruler = [names.index(n) for r in session.rulers for n in r.markers]
    uv, status = rig_tracks[1]
    vis = rig_capture["visible"][:, :, ruler]
    meas = (status[:, :, ruler] == MarkerStatus.MEASURED) & vis
    assert np.all(meas[0] == vis[0])
    assert meas.sum() >= 0.9 * vis.sum()
    err = np.linalg.norm(uv[:, :, ruler] - rig_capture["uv"][:, :, ruler], axis=-1)
    assert np.all(err[meas] < 1.5)


def test_rig_accuracy_every_artefact_on(rig_capture, rig_tracks):
    """Per-frame mode on the rig with every artefact on: measured positions within bounds of
    what the tracker achieves (RMS 0.88 px, 1.4 % gross, coverage 0.86 on these 28 frames;
    docs/tracking.md has the 150-frame bench)."""
    uv, status = rig_tracks[1]
    meas = (status == MarkerStatus.MEASURED) & rig_capture["visible"]
    err = np.linalg.norm(uv - rig_capture["uv"], axis=-1)[meas]
    assert np.sqrt(np.mean(err ** 2)) < 1.3
    assert (err > 3.0).mean() < 0.025
    assert meas.sum() > 0.8 * rig_capture["visible"].sum()


def _id_switches(uv, status, uv_true, visible):
    """(frame, view, marker, other) where a MEASURED position of marker sits on the true dot
    of another (within 1.5 px) and not on its own (> 3 px)."""
    out = []
    for f in range(uv.shape[0]):
        for v in range(uv.shape[1]):
            m = status[f, v] == MarkerStatus.MEASURED
            d = np.linalg.norm(uv[f, v][:, None] - uv_true[f, v][None], axis=2)  # (N, N)
            d[:, ~visible[f, v]] = np.inf
            own = np.diag(d).copy()
            np.fill_diagonal(d, np.inf)
            bad = m & (d.min(axis=1) < 1.5) & ~(own <= 3.0)
            out += [(f, v, int(i), int(d[i].argmin())) for i in np.flatnonzero(bad)]
    return out


@pytest.mark.parametrize("mode", [1, 2])
def test_occlusion_no_swaps_and_reacquisition(rig_capture, rig_tracks, mode):
    """The finger passes in front of the lips: occluded markers are not measured on anything
    else, no marker takes a neighbour's dot, and they are measured again afterwards."""
    uv, status = rig_tracks[mode]
    uv_t, vis, occ = rig_capture["uv"], rig_capture["visible"], rig_capture["occluded"]
    hidden = occ.any(axis=0)                                   # (V, N) ever occluded
    assert hidden.sum() >= 5
    # no switch involving a marker of the occlusion event (as the track or the dot's owner)
    event = [s for s in _id_switches(uv, status, uv_t, vis)
             if hidden[s[1], s[2]] or hidden[s[1], s[3]]]
    assert event == []
    err = np.linalg.norm(uv - uv_t, axis=-1)
    meas = status == MarkerStatus.MEASURED
    # while hidden: never measured far from the truth
    assert not np.any(meas & occ & (err > 3.0))
    # afterwards: re-acquired on their own dots
    end = np.flatnonzero(occ.any(axis=(1, 2))).max()
    after = slice(end + 4, None)
    back = meas[after] & vis[after] & hidden[None]
    assert back.sum() >= 0.7 * (vis[after] & hidden[None]).sum()
    assert np.all(err[after][back] < 3.0)


def test_a_reacquired_track_is_reported_measured_once_confirmed(rig_capture, rig_tracks):
    """Step 7: with confirm_frames 3 the tracking is the same as with 1 (positions bit for
    bit), only the first two frames of each re-acquired run are reported PREDICTED (no cost,
    no sigma), and with the layout check (the default) some more; the tracks snapped at frame
    0 and a user's placement count at once."""
    session = rig_capture["session"]
    cfg = replace(session.tracker, interlace=1)
    assert cfg.confirm_frames == 3 and cfg.confirm_layout_px > 0     # the defaults
    # without step 8 (the epipolar check, which withholds more: test_epipolar.py) and twins
    # (a re-acquisition beside a missing twin waits for its epipolar pair: test_twins.py)
    cfg = replace(cfg, epipolar_px=0.0, twin_px=0.0)
    _, every = _run(session, rig_capture["images"], config=replace(cfg, confirm_frames=1))
    _, runs = _run(session, rig_capture["images"], config=replace(cfg, confirm_layout_px=0))
    _, confirmed = _run(session, rig_capture["images"], config=cfg)
    uv = np.stack([m.uv for m in confirmed])
    status = np.stack([m.status for m in confirmed])
    raw = np.stack([m.status for m in every]) == MarkerStatus.MEASURED
    np.testing.assert_array_equal(uv, np.stack([m.uv for m in every]))
    np.testing.assert_array_equal(uv, np.stack([m.uv for m in runs]))
    reported = status == MarkerStatus.MEASURED
    assert np.array_equal(reported[0], raw[0])                # the snapped clicks
    hidden = raw & ~reported
    assert not (reported & ~raw).any()
    assert (status[hidden] == MarkerStatus.PREDICTED).all()
    # without the layout check: exactly the first confirm_frames - 1 frames of each measured
    # run after frame 0
    hidden_runs = raw & (np.stack([m.status for m in runs]) != MarkerStatus.MEASURED)
    assert hidden_runs.sum() > 0
    run = np.zeros(raw.shape[1:], int)
    from_start = np.ones(raw.shape[1:], bool)
    for f in range(len(raw)):
        run = np.where(raw[f], run + 1, 0)
        from_start &= raw[f]
        np.testing.assert_array_equal(hidden_runs[f], raw[f] & ~from_start & (run < 3))
    assert (hidden >= hidden_runs).all()                      # the layout only withholds more
    # a user's placement (facecap label / process --corrections) needs no confirmation
    v, n = 0, int(np.flatnonzero(reported[:5, 0].all(axis=0))[0])   # a front marker
    tr = MarkerTracker(session, cfg)
    for i in range(4):
        if i == 2:
            tr.reinitialise(n, v, (np.nan, np.nan))          # the user: hidden from here
        assert (tr.update(rig_capture["images"][i], i).status[v, n]
                == (MarkerStatus.MEASURED if i < 2 else MarkerStatus.LOST))
    tr.reinitialise(n, v, rig_capture["uv"][4, v, n])         # ... and placed again
    assert tr.update(rig_capture["images"][4], 4).status[v, n] == MarkerStatus.MEASURED


def test_the_line_search_adds_dots_on_their_epipolar_lines_and_changes_nothing_else(
        rig_capture, rig_tracks):
    """Step 9 (facecap_tracker.line_search): with it (the default) every track the tracker
    reports measured without it is reported the same, bit for bit (report only), and some
    more are measured, each where its marker is measured in the other view of a front/mirror
    pair, near its true position."""
    session = rig_capture["session"]
    cfg = replace(session.tracker, interlace=1)
    assert cfg.line_search_px > 0                                       # the default
    tr_off = MarkerTracker(session, replace(cfg, line_search_px=0.0))
    res, withheld_off = [], []
    for i, image in enumerate(rig_capture["images"]):
        res.append(tr_off.update(image, i))
        withheld_off.append(tr_off.withheld_epipolar + tr_off.withheld_unconfirmed)
    off_uv, off = np.stack([m.uv for m in res]), np.stack([m.status for m in res])
    tr = MarkerTracker(session, cfg)
    on, counts, withheld = [], [], []
    for i, image in enumerate(rig_capture["images"]):
        on.append(tr.update(image, i))
        counts.append(tr.line_measured)
        withheld.append(tr.withheld_epipolar + tr.withheld_unconfirmed)
    uv, status = np.stack([m.uv for m in on]), np.stack([m.status for m in on])
    np.testing.assert_array_equal(uv, rig_tracks[1][0])
    before = off == MarkerStatus.MEASURED
    after = status == MarkerStatus.MEASURED
    np.testing.assert_array_equal(uv[before], off_uv[before])
    assert (after >= before).all()
    added = after & ~before
    assert added.sum(axis=(1, 2)).tolist() == counts
    # the withheld tracks the diagnostics count (step 7's and 8's, the same with and without
    # step 9) are among the predicted: a withheld track step 9 finds is no longer counted
    fewer = np.array(withheld_off) - np.array(withheld)
    assert sum(withheld) > 0 and (fewer >= 0).all() and (fewer <= added.sum(axis=(1, 2))).all()
    assert fewer.sum() > 0
    vis = rig_capture["visible"]
    assert added.sum() >= 0.02 * vis.sum()          # 3.6 % of the marker-views (0.54 px median)
    partner = np.zeros_like(added)
    partner[:, 0] = after[:, 1] | after[:, 2]
    partner[:, 1:] = after[:, :1]
    assert partner[added].all()
    err = np.linalg.norm(uv - rig_capture["uv"], axis=-1)[added & vis]
    assert np.median(err) < 1.0 and (err > 3.0).mean() < 0.05
    # no eq. 3 match: no cost; the sigma of the loosest match a search accepts
    assert np.isnan(np.stack([m.cost for m in on])[added]).all()
    np.testing.assert_allclose(np.stack([m.sigma_px for m in on])[added], np.sqrt(
        cfg.sigma_base_px ** 2 + cfg.alpha * cfg.paired_lost_cost))


@pytest.mark.parametrize("mode", [1, 2])
def test_the_compiled_line_search_finds_what_the_numpy_line_search_finds(rig_capture, mode):
    """Step 9 compiled (facecap_tracker.line_kernel.search_tracks) against its NumPy path on
    the reports of a tracking run: the same tracks found, at the same places, and the same
    schedule of retries after misses."""
    from facecap_tracker import search_kernel
    if not search_kernel.available():
        pytest.skip("numba is not installed")
    session = rig_capture["session"]
    tr = MarkerTracker(session, replace(session.tracker, interlace=mode))
    checked = found = 0
    original = tr._search_lines

    def both(image, m):
        nonlocal checked, found
        before = tr._line_misses.copy(), tr._line_retry.copy()
        tr.compiled = False
        want = original(image, m)
        after = tr._line_misses.copy(), tr._line_retry.copy()
        tr._line_misses[:], tr._line_retry[:] = before
        tr.compiled = True
        got = original(image, m)
        np.testing.assert_array_equal(tr._line_misses, after[0])      # the retry schedule
        np.testing.assert_array_equal(tr._line_retry, after[1])
        np.testing.assert_array_equal(got.status, want.status)
        np.testing.assert_allclose(got.uv, want.uv, atol=1e-6)
        np.testing.assert_array_equal(np.isnan(got.cost), np.isnan(want.cost))
        checked += 1
        found += tr.line_measured
        return got

    tr._search_lines = both
    for i, image in enumerate(rig_capture["images"]):
        tr.update(image, i)
    assert checked == len(rig_capture["images"]) - 1 and found > 50
    # markers that keep missing (hidden in that view) are searched again at most
    # RETRY_MAX_FRAMES frames later
    from facecap_tracker.line_search import RETRY_MAX_FRAMES
    assert tr._line_misses.max() >= 3
    assert (tr._line_retry - (tr.frame - 1)).max() <= RETRY_MAX_FRAMES


def test_a_predicted_track_follows_neighbours_that_move_as_it_does(rig_capture):
    """The rulers are fixed to the world, the face moves with the head: a predicted track's
    neighbours (whose motion it follows) are of its own motion group, in every view."""
    from facecap_tracker.tracker import motion_groups
    session = rig_capture["session"]
    tr = MarkerTracker(session, replace(session.tracker, interlace=1))
    tr.update(rig_capture["images"][0], 0)
    group = np.tile(motion_groups(session), 3)
    ruler = {n for r in session.rulers for n in r.markers}
    assert [session.markers[i].name for i in np.flatnonzero(motion_groups(session))] \
        == [m.name for m in session.markers if m.name in ruler]
    nb = tr._neighbours
    assert (group[nb] == group[:, None]).all()
    rulers = np.flatnonzero(tr._active & (group == 1))
    assert len(rulers) >= 6 and (nb[rulers] != rulers[:, None]).any(axis=1).all()


def test_interlace_is_neither_derailing_nor_biased(rig_capture, rig_tracks):
    """On interlaced frames, the measured positions carry no motion bias along the velocity
    in per-frame mode (1) or per-field mode (2), while the uncorrected mode (0) lags a quarter
    frame of motion behind; all three keep most markers."""
    uv_t, vis = rig_capture["uv"], rig_capture["visible"]
    vel = np.gradient(uv_t, axis=0)                             # (F, V, N, 2) px/frame
    speed = np.linalg.norm(vel, axis=-1)
    bias = {}
    for mode, (uv, status) in rig_tracks.items():
        meas = (status == MarkerStatus.MEASURED) & vis & (speed > 1.0)
        err = uv - uv_t
        ok = meas & (np.linalg.norm(err, axis=-1) < 3.0)
        along = np.einsum("...i,...i->...", err, vel / np.maximum(speed, 1e-9)[..., None])
        bias[mode] = float(np.mean(along[ok]))
        cover = ((status == MarkerStatus.MEASURED) & vis).sum() / vis.sum()
        # 0.81-0.85 without the epipolar check (step 8), which withholds ~1.5 points more
        assert cover > 0.78, (mode, cover)
    assert abs(bias[1]) < 0.25, bias
    assert abs(bias[2]) < 0.25, bias
    assert bias[0] > abs(bias[1]), bias


def test_tracker_config_defaults_are_documented_in_the_session_example():
    text = (__import__("pathlib").Path(__file__).parents[1] / "docs" /
            "session.example.yaml").read_text()
    for name, value in vars(TrackerConfig()).items():
        assert f"  {name}: {value}" in text, name
