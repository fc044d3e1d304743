"""Step 7 of the tracker (facecap_tracker.confirm): re-acquired tracks are confirmed after a run
of measurements that keeps the layout of their neighbours."""
import numpy as np
import pytest

from facecap_tracker.confirm import TrackConfirmation, layout_neighbours, row_median

#: One view: a marker (0) with four neighbours 10 px around it.
LAYOUT = np.array([[[100.0, 100.0], [110.0, 100.0], [90.0, 100.0], [100.0, 110.0],
                    [100.0, 90.0]]])


def _frames(shift_px: float, n: int = 12):
    """uv and measured per frame: marker 0 missing in frames 1-2, then back ``shift_px`` off
    its place; the whole face moves 2 px a frame meanwhile (the layout is relative)."""
    out = []
    for f in range(n):
        uv = LAYOUT + [2.0 * f, 0.0]
        measured = np.ones(LAYOUT.shape[:2], bool)
        if f in (1, 2):
            measured[0, 0] = False
        elif f > 2:
            uv[0, 0] += [shift_px, 0.0]
        out.append((uv, measured))
    return out


def _confirmed(shift_px: float, layout_px: float = 4.0) -> list[bool]:
    c = TrackConfirmation(frames=3, layout_px=layout_px, neighbours=4)
    trusted = np.zeros(LAYOUT.shape[:2], bool)
    got = []
    for f, (uv, measured) in enumerate(_frames(shift_px)):
        got.append(bool(c.update(uv, measured, trusted | (f == 0))[0, 0]))
    return got


def test_a_reacquisition_that_keeps_the_layout_is_confirmed_on_its_third_frame():
    assert _confirmed(1.0) == [True, False, False, False, False] + [True] * 7


def test_one_off_the_layout_stays_tentative_unless_the_check_is_off():
    assert _confirmed(6.0) == [True] + [False] * 11
    assert _confirmed(6.0, layout_px=0) == [True, False, False, False, False] + [True] * 7


def test_the_neighbours_and_the_median():
    uv = np.concatenate([LAYOUT, [[[np.nan, np.nan]]]], axis=1)        # a 6th marker, lost
    nb = layout_neighbours(uv, 4)
    assert nb.shape == (1, 6, 4)
    assert set(nb[0, 0]) == {1, 2, 3, 4} and 5 not in nb[0, :5]
    rng = np.random.default_rng(0)
    v = rng.normal(size=(300, 6))
    v[rng.random(v.shape) < 0.4] = np.nan
    v = v[np.isfinite(v).any(axis=1)]
    np.testing.assert_array_equal(row_median(v), np.nanmedian(v, axis=1))


@pytest.mark.parametrize("frames", [0, 1])
def test_confirm_frames_0_or_1_reports_every_measurement(frames):
    c = TrackConfirmation(frames=frames, layout_px=4.0, neighbours=4)
    trusted = np.zeros(LAYOUT.shape[:2], bool)
    for uv, measured in _frames(6.0):                 # even 6 px off the layout
        np.testing.assert_array_equal(c.update(uv, measured, trusted), measured)


def test_a_world_fixed_marker_is_judged_by_its_own_group_only():
    """Markers of another motion group (a ruler fixed to the world beside a moving face) are
    no layout neighbours: a re-acquired ruler dot that kept its place while the face moved is
    confirmed against the other ruler dots, and the face's markers are not judged by it."""
    ruler = np.array([[[60.0, 100.0], [60.0, 120.0], [60.0, 140.0]]])
    groups = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    nb = layout_neighbours(np.concatenate([LAYOUT, ruler], axis=1), 4, groups)
    assert set(nb[0, 5, :2]) == {6, 7} and set(nb[0, 0]) == {1, 2, 3, 4}
    got = {}
    for grouped in (False, True):
        c = TrackConfirmation(frames=3, layout_px=4.0, neighbours=4,
                              groups=groups if grouped else None)
        trusted = np.zeros((1, 8), bool)
        states = []
        for f, (uv, measured) in enumerate(_frames(0.0)):
            uv = np.concatenate([uv, ruler], axis=1)                # the ruler stays
            measured = np.concatenate([np.ones((1, 5), bool), measured[:, :3]], axis=1)
            measured[0, 5] = f not in (1, 2)                          # ruler dot 5 re-acquired
            states.append(bool(c.update(uv, measured, trusted | (f == 0))[0, 5]))
        got[grouped] = states
    assert got[True] == [True, False, False, False, False] + [True] * 7
    assert got[False] == [True] + [False] * 11     # judged against the moving face: never


def test_the_compiled_report_is_the_numpy_report_bit_for_bit():
    """Steps 7 and 8's report compiled (facecap_tracker.confirm_kernel.report) against its
    NumPy form (MarkerTracker._report and TrackConfirmation.update), driven through
    MarkerTracker._confirm with random reports of a rig session: statuses that change, jitter
    that breaks the layout and the epipolar lines, placements, loose costs, twins missing; the
    same reports, counts and state every frame."""
    from dataclasses import replace

    from facecap_common.session import parse_session
    from facecap_common.stages import Markers2D, MarkerStatus
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import SimConfig
    from facecap_tracker import search_kernel
    from facecap_tracker.tracker import MarkerTracker

    if not search_kernel.available():
        pytest.skip("numba is not installed")
    sim = Simulator(SimConfig(frames=1))
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, sim.truth(0), None)
    session = parse_session(sd)
    session = replace(session, tracker=replace(session.tracker, confirm_layout_px=1.5))
    image = sim.image(0)
    trackers = [MarkerTracker(session), MarkerTracker(session)]
    trackers[1].compiled_step = False
    first = [t.update(image, 0) for t in trackers]
    assert trackers[0].epipolar.active
    rng = np.random.default_rng(3)
    shape = first[0].status.shape
    status = first[0].status.copy()
    uv = first[0].uv.copy()
    seen = {"tentative": 0, "doubted": 0, "blamed": 0, "unverified": 0}
    for f in range(1, 80):
        change = rng.random(shape) < 0.15
        status = np.where(change, rng.choice([MarkerStatus.MEASURED, MarkerStatus.PREDICTED,
                                              MarkerStatus.LOST], size=shape), status)
        status = status.astype(np.uint8)
        uv = uv + rng.normal(0.0, 1.2, uv.shape) * (rng.random(shape) < 0.3)[..., None]
        cost = np.where(status == MarkerStatus.MEASURED, rng.random(shape), np.nan)
        m = Markers2D(f, f, np.where((status == MarkerStatus.LOST)[..., None], np.nan, uv),
                      status, cost, np.sqrt(0.25 + cost))
        trusted = rng.random(trackers[0]._n) < 0.02
        strict = rng.random(trackers[0]._n) if f % 2 else None
        outs = []
        for t in trackers:
            t.frame = f
            outs.append(t._confirm(m, trusted, strict))
        a, b = trackers
        for key in ("uv", "status", "cost", "sigma_px"):
            np.testing.assert_array_equal(getattr(outs[0], key), getattr(outs[1], key))
        for key in ("_runs", "_doubted", "_unverified", "_tentative", "withheld_epipolar",
                    "withheld_unconfirmed"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
        for key in ("confirmed", "_offset", "_run"):
            np.testing.assert_array_equal(getattr(a._confirmation, key),
                                          getattr(b._confirmation, key), err_msg=key)
        seen["tentative"] += int(a._tentative.sum())
        seen["doubted"] += int(a._doubted.sum())
        seen["blamed"] += a.withheld_epipolar
        seen["unverified"] += int(a._unverified.sum())
    assert min(seen.values()) > 0, seen          # every branch was taken
