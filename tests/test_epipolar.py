"""The mirrors' epipolar check of the tracks (facecap_tracker.epipolar, tracker step 8)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from facecap_common.camera import CameraIntrinsics
from facecap_common.stages import MarkerStatus
from facecap_geometry.projection import undistort_normalised
from facecap_sim.config import RIG_PRESETS
from facecap_tracker.epipolar import EpipolarCheck, epipolar_distance
from facecap_tracker.tracker import MarkerTracker

from geometry_support import session_for, simulator


@pytest.fixture(scope="module", params=["default", "profile90"])
def rig(request):
    """Truth pixels of the first frame (distorted lens) of each rig geometry."""
    if request.param == "default":
        sim = simulator("default", distortion=True)
    else:
        from facecap_sim.capture import Simulator
        from facecap_sim.config import SimConfig
        sim = Simulator(SimConfig(frames=2, rig=RIG_PRESETS["profile90"], distortion=True))
    t = sim.truth(0)
    return sim, session_for(sim).camera, np.where(t.visible[..., None], t.uv, np.nan), t.visible


def test_the_fitted_normals_are_the_mirrors_and_true_pairs_lie_on_their_lines(rig):
    sim, camera, uv, seen = rig
    check = EpipolarCheck(camera, 2.0, 3)
    check.fit(uv, seen)
    xy = undistort_normalised(uv, camera)
    for v, mirror in enumerate(sim.rig.mirrors, start=1):
        u = check.normals[v]
        assert u is not None, check.skipped
        assert np.degrees(np.arccos(min(1.0, abs(u @ mirror.u)))) < 0.05
        both = seen[0] & seen[v]
        d = epipolar_distance(xy[0, both], xy[v, both], u) * camera.K[0, 0]
        assert both.sum() >= 10 and d.max() < 0.05                     # exact pixels: ~0
        assert check.residual_px[v] < 0.05
    runs = np.full(seen.shape, 10)
    assert not check.inconsistent(uv, seen, runs).any()


def _swap(check, camera, uv, seen, v, pool):
    """Markers a, b of ``pool`` whose images in mirror ``v`` are nearest while b's is off a's
    epipolar line; and the views with a's track in ``v`` on b's dot (b not measured there)."""
    xy = undistort_normalised(uv, camera)
    a, b = min(((i, j) for i in pool for j in np.flatnonzero(seen[0] & seen[v]) if i != j
                and epipolar_distance(xy[0, i], xy[v, j], check.normals[v]) * camera.K[0, 0]
                > 4.0),
               key=lambda p: np.linalg.norm(uv[v, p[0]] - uv[v, p[1]]))
    wrong = uv.copy()
    wrong[v, a] = uv[v, b]
    measured = seen.copy()
    measured[v, b] = False
    return a, wrong, measured


def test_a_swapped_identity_is_blamed_on_the_view_of_the_shorter_run(rig):
    sim, camera, uv, seen = rig
    check = EpipolarCheck(camera, 2.0, 3)
    check.fit(uv, seen)
    v = 1
    # a marker seen in the front view and this mirror only: the runs decide
    a, wrong, measured = _swap(check, camera, uv, seen, v,
                               np.flatnonzero(seen[0] & seen[v] & ~seen[2]))
    runs = np.full(seen.shape, 10)
    runs[v, a] = 2                              # a re-acquisition two frames ago
    assert np.argwhere(check.inconsistent(wrong, measured, runs)).tolist() == [[v, a]]
    runs[v, a] = 10                             # no way to tell: both views withheld
    assert np.argwhere(check.inconsistent(wrong, measured, runs)).tolist() == [[0, a], [v, a]]
    runs[v, a], runs[0, a] = 10, 2              # the front is newer: the front withheld
    assert np.argwhere(check.inconsistent(wrong, measured, runs)).tolist() == [[0, a]]


def test_a_front_view_on_its_other_mirror_s_line_is_not_blamed():
    """A marker seen in all three views: the other mirror's pair corroborates the front
    view, so the wrong mirror is blamed whatever the runs say."""
    sim = simulator("default", distortion=True)
    t = sim.truth(0)
    camera = session_for(sim).camera
    uv, seen = np.where(t.visible[..., None], t.uv, np.nan), t.visible
    check = EpipolarCheck(camera, 2.0, 3)
    check.fit(uv, seen)
    all3 = np.flatnonzero(seen.all(axis=0))
    assert len(all3) >= 3
    a, wrong, measured = _swap(check, camera, uv, seen, 1, all3)
    runs = np.full(seen.shape, 10)
    runs[0, a] = 2                              # even with the front the newer track
    assert np.argwhere(check.inconsistent(wrong, measured, runs)).tolist() == [[1, a]]


def test_a_mirror_without_enough_pairs_or_with_scattered_clicks_is_not_checked(rig):
    sim, camera, uv, seen = rig
    few = seen.copy()
    few[2, np.flatnonzero(few[2])[5:]] = False               # 5 markers left in mirror 2
    check = EpipolarCheck(camera, 2.0, 3)
    check.fit(uv, few)
    assert check.normals[1] is not None and check.normals[2] is None
    assert "6 needed" in check.skipped[2]
    # the relation is projective: a focal length 15 % off and the principal point 40 px off
    # change nothing (median 0.03 px from the lines)
    K = camera.K * [[1.15], [1.15], [1]] + [[0, 0, 40], [0, 0, 30], [0, 0, 0]]
    other = EpipolarCheck(CameraIntrinsics(camera.width, camera.height, K, camera.D), 2.0, 3)
    other.fit(uv, seen)
    assert other.active and max(other.residual_px.values()) < 0.1, other.residual_px
    # clicks scattered by 3 px: no line to check against
    scattered = uv + np.random.default_rng(0).normal(0.0, 3.0, uv.shape)
    wrong = EpipolarCheck(camera, 2.0, 3)
    wrong.fit(scattered, seen)
    assert not wrong.active and len(wrong.skipped) == 2
    assert all("from their epipolar lines" in line for line in wrong.skipped.values())
    off = EpipolarCheck(camera, 0.0, 3)                       # epipolar_px: 0
    off.fit(uv, seen)
    assert not off.active and not off.inconsistent(uv, seen, np.zeros(seen.shape, int)).any()


@pytest.fixture(scope="module")
def capture():
    """40 frames of a profile90 capture with every artefact on, its session and truth."""
    from facecap_sim.capture import Simulator
    from facecap_sim.config import ArtefactConfig, SimConfig
    sim = Simulator(SimConfig(frames=40, rig=RIG_PRESETS["profile90"],
                              artefacts=ArtefactConfig(), seed=3))
    return (sim, session_for(sim), [sim.image(i) for i in range(40)],
            np.stack([sim.truth(i).uv for i in range(40)]),
            np.stack([sim.truth(i).visible for i in range(40)]))


def test_a_mirror_short_of_pairs_at_the_start_is_fitted_later(capture):
    sim, session, images, truth, visible = capture
    tracker = MarkerTracker(session, replace(session.tracker, interlace=1))
    first = tracker.update(images[0], 0)
    check = tracker.epipolar
    fitted = check.normals[2].copy()
    few = first.measured.copy()
    few[2, np.flatnonzero(few[2])[5:]] = False          # as if mirror_right had 5 at the start
    check.fit(first.uv, few, [2])
    assert check.unfitted == [2] and "6 needed" in check.skipped[2]
    for i in range(1, 11):
        tracker.update(images[i], i)
        assert (check.normals[2] is None) == (i < 10)    # refitted at frame 10, confirmed tracks
    assert check.unfitted == [] and 2 not in check.skipped
    assert np.degrees(np.arccos(min(1.0, abs(check.normals[2] @ fitted)))) < 0.2


def test_the_normals_of_a_mirrors_file_are_used(capture, tmp_path):
    from facecap_common.stages import Mirror
    from facecap_geometry.mirrors_file import save_mirrors
    from facecap_tracker.tracker import TrackerError
    sim, session, images, truth, visible = capture
    path = tmp_path / "mirrors.yaml"
    save_mirrors(path, [Mirror(v, m.u, m.d / 1000.0) for v, m in
                        zip(("mirror_left", "mirror_right"), sim.rig.mirrors)], "file", 0)
    with_file = replace(session, reconstruction=replace(session.reconstruction,
                                                        mirrors_file=str(path)))
    tracker = MarkerTracker(with_file, replace(session.tracker, interlace=1))
    for v, mirror in enumerate(sim.rig.mirrors, start=1):          # before any frame
        np.testing.assert_allclose(tracker.epipolar.normals[v], mirror.u, atol=1e-8)
    tracker.update(images[0], 0)
    np.testing.assert_allclose(tracker.epipolar.normals[1], sim.rig.mirrors[0].u, atol=1e-8)
    path.write_text("facecap_mirrors: 1\nmirrors: {mirror_left: {u: [1, 1, 1], d_mm: 3}}\n")
    with pytest.raises(TrackerError, match=r"^tracker: .*mirrors.mirror_left.u: expected a unit"):
        MarkerTracker(with_file)


def test_the_tracker_reports_no_measured_pair_off_its_epipolar_line(capture):
    """Tracker step 8 (the epipolar check) on a rendered capture with every artefact on: every
    marker reported measured in the front view and a mirror lies within epipolar_px of its line
    (except the snapped clicks of frame 0, trusted), and there are fewer gross errors than without;
    the looser costs of paired markers (paired_lost_cost, paired_reacquire_cost) then keep more
    markers (measured: coverage 0.729 without the check, 0.718 with it and strict costs, 0.766 with
    the paired costs; gross errors 27, 2, 3)."""
    sim, session, images, truth, visible = capture
    gross, coverage = {}, {}
    strict = {"paired_lost_cost": session.tracker.lost_cost,
              "paired_reacquire_cost": session.tracker.reacquire_cost}
    for name, px, costs in (("off", 0.0, {}), ("strict", 2.0, strict), ("paired", 2.0, {})):
        tracker = MarkerTracker(session, replace(session.tracker, interlace=1, epipolar_px=px,
                                                 **costs))
        out = [tracker.update(im, i) for i, im in enumerate(images)]
        uv = np.stack([m.uv for m in out])
        measured = np.stack([m.status == MarkerStatus.MEASURED for m in out])
        err = np.linalg.norm(uv - truth, axis=-1)[measured & visible]
        gross[name] = int((err > 3.0).sum())
        coverage[name] = (measured & visible).sum() / visible.sum()
        if px:
            check = tracker.epipolar
            assert check.active
            xy = undistort_normalised(uv, session.camera)
            for v, u in check.normals.items():
                both = measured[1:, 0] & measured[1:, v]
                d = epipolar_distance(xy[1:, 0][both], xy[1:, v][both], u)
                assert both.sum() > 300 and d.max() * session.camera.K[0, 0] <= px
    assert 2 * max(gross["strict"], gross["paired"]) < gross["off"], gross
    assert coverage["paired"] > coverage["strict"] + 0.02, coverage


def test_a_session_with_one_mirror_checks_that_mirror_only(capture):
    sim, session, images, truth, visible = capture
    one = replace(session, views={k: p for k, p in session.views.items() if k != "mirror_right"})
    tracker = MarkerTracker(one, replace(session.tracker, interlace=1))
    tracker.update(images[0], 0)
    assert tracker.epipolar.views == [1] and tracker.epipolar.unfitted == []
    assert tracker.epipolar.skipped == {} and tracker.epipolar.normals[1] is not None


def test_a_blamed_track_stays_withheld_until_a_pair_or_a_loss_clears_it(capture):
    """Step 8's doubt: a mirror track blamed once is not reported when its front partner then
    goes (no pair to check it), however long it holds; LOST clears the doubt, and a new run on
    its own dot is confirmed as any re-acquisition is (without the doubt the wrong track was
    reported from its third frame alone)."""
    from facecap_common.stages import Markers2D
    sim, session, images, truth, visible = capture
    # without the layout check of step 7, which would withhold a's wrong dot by itself
    tracker = MarkerTracker(session, replace(session.tracker, interlace=1,
                                             confirm_layout_px=0.0))
    first = tracker.update(images[0], 0)
    check = tracker.epipolar
    v = 1
    a, wrong, measured = _swap(check, session.camera, first.uv, first.measured, v,
                               np.flatnonzero(first.measured[0] & first.measured[v]))
    none = np.zeros(tracker._n, bool)

    def report(uv, meas, frame):
        status = np.where(meas, MarkerStatus.MEASURED, MarkerStatus.LOST).astype(np.uint8)
        cost = np.where(meas, 0.1, np.nan)
        tracker.frame = frame
        return tracker._confirm(Markers2D(frame, frame, uv, status, cost, cost), none).status

    mirror_only = measured.copy()
    mirror_only[0, a] = False                          # the front partner goes
    got = [report(wrong, measured, 1)[v, a]]           # blamed: a front-view run is older
    assert tracker.withheld_epipolar >= 1              # counted for the node's diagnostics
    got += [report(wrong, mirror_only, f)[v, a] for f in range(2, 8)]
    assert got == [MarkerStatus.PREDICTED] * 7         # no pair, still doubted
    gone = mirror_only.copy()
    gone[v, a] = False
    assert report(wrong, gone, 8)[v, a] == MarkerStatus.LOST
    # re-acquired on its own dot: confirmed after confirm_frames, as any re-acquisition
    back, unconfirmed = [], []
    for f in range(9, 12):
        back.append(report(first.uv, mirror_only, f)[v, a])
        unconfirmed.append(tracker.withheld_unconfirmed)
    assert back == [MarkerStatus.PREDICTED] * 2 + [MarkerStatus.MEASURED]
    assert unconfirmed[0] >= 1 and unconfirmed[1] >= 1 and unconfirmed[2] == unconfirmed[1] - 1


def test_the_compiled_blame_is_the_numpy_one(rig):
    """line_kernel.inconsistent (the tracker's step 8 where the search is compiled) blames the
    same tracks as EpipolarCheck.inconsistent: on the rig's pairs moved off their lines by up to
    6 px, with runs that tie and that differ, one mirror unchecked, tracks not measured."""
    line_kernel = pytest.importorskip("facecap_tracker.line_kernel")
    from facecap_tracker import search_kernel
    if not search_kernel.available():
        pytest.skip("numba is not installed")
    sim, camera, uv, seen = rig
    both, left_only = EpipolarCheck(camera, 2.0, 3), EpipolarCheck(camera, 2.0, 3, views=[1])
    for check in (both, left_only):
        check.fit(uv, seen)
    assert np.isnan(left_only.normal_rows[2]).all()
    rng = np.random.default_rng(5)
    D = line_kernel.lens_coefficients(camera)
    blamed_total = 0
    for trial in range(40):
        check = left_only if trial % 5 == 4 else both
        moved = uv + rng.normal(0.0, 2.0, uv.shape) * (rng.random(uv.shape[:2]) < 0.3)[..., None]
        measured = seen & (rng.random(seen.shape) < 0.9)
        runs = rng.integers(0, 4, seen.shape)
        want = check.inconsistent(moved, measured, runs)
        got = np.empty(seen.shape, bool)
        line_kernel.inconsistent(np.ascontiguousarray(moved), measured, runs, check.normal_rows,
                                 camera.K, D, check.max_px / check.focal, got)
        assert (got == want).all(), trial
        blamed_total += int(want.sum())
    assert blamed_total > 100                      # the moves do put pairs off their lines
