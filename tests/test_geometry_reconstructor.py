"""The reconstructor stage core on the synthetic rig: pending frames, both methods, mirrors file,
head pose, refused input."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facecap_common.stages import Markers2D, MarkerStatus
from facecap_geometry.mirrors_file import MirrorsFileError, load_mirrors, save_mirrors
from facecap_geometry.reconstructor import (ReconstructionInputError, Reconstructor,
                                            reconstruct_frames)

from geometry_support import markers_2d, observations, rms_mm, session_for, simulator, truths

FRAMES = list(range(16))


@pytest.fixture(scope="module")
def sim():
    return simulator()


def _truth_pose(sim, frames):
    T = truths(sim, tuple(frames))
    return [t.R for t in T], [t.t / 1000.0 for t in T]


@pytest.mark.parametrize("method", ["refined", "linear"])
def test_exact_correspondences_give_exact_points_pose_and_motion(sim, method):
    session = session_for(sim, plane_frames=8, method=method)
    res, rec = reconstruct_frames(session, markers_2d(sim, FRAMES))
    assert [r.frame for r in res] == FRAMES and not any(r.pending for r in res)
    _, X = observations(sim, FRAMES)
    got = np.stack([r.markers_3d.xyz_m for r in res])
    assert rms_mm(got, X) < 1e-4
    assert rec.report.method == method and len(rec.mirrors) == 2
    Rs, ts = _truth_pose(sim, FRAMES)
    for r, R, t in zip(res, Rs, ts):
        assert np.degrees(Rotation.from_matrix(r.head_pose.R.T @ R).magnitude()) < 1e-5
        assert np.abs(r.head_pose.t_m - t).max() < 1e-7
    # facial motion in the head frame = the rig's facial displacement
    T = truths(sim, tuple(FRAMES))
    n_head = T[0].displacement.shape[0]
    disp = np.stack([r.facial_motion.displacement_m[:n_head] for r in res]) * 1000.0
    want = np.stack([t.displacement for t in T])
    assert np.nanmax(np.abs(disp - want)) < 1e-3


def test_noisy_correspondences_stay_within_a_millimetre_and_residuals_are_reported(sim):
    session = session_for(sim, plane_frames=16)
    res, _ = reconstruct_frames(session, markers_2d(sim, FRAMES, sigma_px=0.5, seed=2))
    _, X = observations(sim, FRAMES)
    got = np.stack([r.markers_3d.xyz_m for r in res])
    assert rms_mm(got, X) < 1.5
    assert np.isfinite(got).all(-1).mean() > 0.95
    resid = np.concatenate([r.markers_3d.residual_px for r in res])
    assert 0.1 < np.nanmedian(resid) < 0.8


def test_positions_measured_without_a_cost_are_left_out_of_the_planes(sim):
    """The tracker's line search reports dots with no eq. 3 cost, accepted for lying on its own
    epipolar lines: the plane estimate leaves them out (it is the estimate without them) but
    still triangulates them; a capture whose positions all lack a cost is used whole."""
    session = session_for(sim, plane_frames=16)
    exact = markers_2d(sim, FRAMES, sigma_px=0.3, seed=4)
    rng = np.random.default_rng(5)

    def changed(m, cost, status=MarkerStatus.MEASURED):
        pick = (m.status == MarkerStatus.MEASURED) & (rng.random(m.status.shape) < 0.15)
        pick[0] = False                                   # mirror positions only
        uv = np.where(pick[..., None], m.uv + 3.0, m.uv)     # 3 px off
        return Markers2D(m.frame, m.stamp_ns, uv, np.where(pick, status, m.status),
                         np.where(pick, cost, m.cost), m.sigma_px), pick

    def planes(frames):
        _, rec = reconstruct_frames(session, frames)
        return np.array([np.r_[p.u, p.d_m] for p in rec.mirrors])

    rng = np.random.default_rng(5)
    no_cost = [changed(m, np.nan) for m in exact]
    rng = np.random.default_rng(5)
    dropped = [changed(m, np.nan, MarkerStatus.PREDICTED)[0] for m in exact]
    rng = np.random.default_rng(5)
    with_cost = [changed(m, 0.1)[0] for m in exact]
    np.testing.assert_allclose(planes([m for m, _ in no_cost]), planes(dropped), atol=1e-12)
    assert np.abs(planes(with_cost) - planes(dropped)).max() > 1e-6
    res, _ = reconstruct_frames(session, [m for m, _ in no_cost])
    assert any(np.isfinite(r.markers_3d.xyz_m[p.any(axis=0)]).any()
               for r, (_, p) in zip(res, no_cost))
    # no position with a cost anywhere (2D tracks from another tool): all of them count
    bare = [Markers2D(m.frame, m.stamp_ns, m.uv, m.status, np.full(m.cost.shape, np.nan),
                      m.sigma_px) for m in with_cost]
    np.testing.assert_allclose(planes(bare), planes(with_cost), atol=1e-12)


def test_frames_before_the_planes_are_pending_then_drained_in_order(sim):
    session = session_for(sim, plane_frames=5)
    rec = Reconstructor(session)
    frames = markers_2d(sim, range(8))
    first = [rec.update(m) for m in frames[:4]]
    assert all(r.pending and np.isnan(r.markers_3d.xyz_m).all() for r in first)
    assert rec.drain() == []
    fifth = rec.update(frames[4])
    assert not fifth.pending and fifth.frame == 4 and fifth.head_pose is not None
    late = rec.drain()
    assert [r.frame for r in late] == [0, 1, 2, 3] and not any(r.pending for r in late)
    assert all(np.isfinite(r.markers_3d.xyz_m).all(1).sum() > 50 for r in late)
    assert not rec.update(frames[5]).pending and rec.drain() == []


def test_frames_wait_for_a_neutral_frame_and_say_how_many(sim):
    """Section 4.2 needs three rigid markers in 3D for the neutral frame: until one comes, the
    frames are kept (counted by ``waiting_for_neutral``), then handed out in order."""
    session = session_for(sim, plane_frames=4)
    rec = Reconstructor(session)
    frames = markers_2d(sim, range(10))
    rigid = session.rigid_indices()
    hidden = [replace(m, uv=m.uv.copy(), status=m.status.copy()) for m in frames[:7]]
    for m in hidden:
        m.uv[:, rigid] = np.nan
        m.status[:, rigid] = MarkerStatus.LOST
    assert all(rec.update(m).pending for m in hidden)
    assert rec.drain() == [] and rec.waiting_for_neutral == 7     # the plane frames too
    assert not rec.update(frames[7]).pending
    assert [r.frame for r in rec.drain()] == list(range(7)) and rec.waiting_for_neutral == 0


def test_progressive_planes_start_early_and_end_as_the_whole_window(sim):
    """Live (``progressive``): the first planes after ``first_plane_frames``, again at twice as
    many up to the window; the last estimate is the offline one of the same frames, and the
    head stage is given the earlier frames again on it: from then on the output is offline's."""
    session = session_for(sim, plane_frames=20, first_plane_frames=5)
    frames = markers_2d(sim, range(26), sigma_px=0.5, seed=4)
    live = Reconstructor(session, progressive=True)
    sizes, outputs, announced = [], [], []
    for m in frames:
        announced.append(live.estimates_next)
        r = live.update(m)
        outputs += ([] if r.pending else [r]) + live.drain()
        sizes.append(live.report.frames if live.planes is not None else 0)
    assert sizes[3] == 0 and sizes[4] == 5 and sizes[9] == 10 and sizes[19] == 20
    assert sizes[8] == 5 and sizes[18] == 10 and sizes[25] == 20 and not live.calibrating
    # each estimate is announced by the update that makes it, with its number of frames
    assert {i: n for i, n in enumerate(announced) if n} == {4: 5, 9: 10, 19: 20}
    outputs.sort(key=lambda r: r.frame)
    assert [r.frame for r in outputs] == list(range(26))
    offline = Reconstructor(session)                     # holds every frame for the window
    assert all(offline.update(m).pending for m in frames[:19])
    assert not offline.update(frames[19]).pending and offline.report.frames == 20
    for a, b in zip(live.mirrors, offline.mirrors):
        assert a.view == b.view and np.allclose(a.u, b.u, atol=1e-12)
        assert a.d_m == pytest.approx(b.d_m, abs=1e-12)
    assert np.allclose(live.head.origin, offline.head.origin, atol=1e-12)
    after = [offline.update(m) for m in frames[20:]]
    # from the full window on, the head stage has seen every frame on the final planes, as the
    # offline run's has: the same poses and facial motion
    for r, o in zip(outputs[20:], after):
        assert np.allclose(r.markers_3d.xyz_m, o.markers_3d.xyz_m, equal_nan=True)
        assert np.allclose(r.head_pose.R, o.head_pose.R, atol=1e-12)
        assert np.allclose(r.head_pose.t_m, o.head_pose.t_m, atol=1e-12)
        assert np.allclose(r.facial_motion.xyz_m, o.facial_motion.xyz_m, atol=1e-12,
                           equal_nan=True)


def test_progressive_planes_with_exact_correspondences_stay_exact(sim):
    session = session_for(sim, plane_frames=12, first_plane_frames=3)
    live = Reconstructor(session, progressive=True)
    Rs, ts = _truth_pose(sim, FRAMES)
    for m, R, t in zip(markers_2d(sim, FRAMES), Rs, ts):
        r = live.update(m)
        for out in ([] if r.pending else [r]) + live.drain():
            R, t = Rs[out.frame], ts[out.frame]
            assert np.degrees(Rotation.from_matrix(out.head_pose.R.T @ R).magnitude()) < 1e-5
            assert np.abs(out.head_pose.t_m - t).max() < 1e-7
    assert live.report.frames == 12 and not live.calibrating


def test_a_failed_re_estimate_keeps_the_planes_and_ends_with_the_window(sim, monkeypatch):
    from facecap_geometry.planes import PlaneEstimationError

    session = session_for(sim, plane_frames=8, first_plane_frames=4)
    live = Reconstructor(session, progressive=True)
    frames = markers_2d(sim, range(12))
    for m in frames[:4]:
        live.update(m)
    mirrors, calls = live.mirrors, []

    def fail():
        calls.append(len(live._calib))
        raise PlaneEstimationError("no ruler")

    monkeypatch.setattr(live, "estimate_planes", fail)
    assert not any(live.update(m).pending for m in frames[4:])
    assert calls == [8] and not live.calibrating and live.mirrors is mirrors


def test_finish_estimates_from_a_short_capture(sim):
    session = session_for(sim, plane_frames=50)
    rec = Reconstructor(session)
    assert all(rec.update(m).pending for m in markers_2d(sim, range(6)))
    out = rec.finish()
    assert [r.frame for r in out] == list(range(6)) and rec.report.frames == 6


def test_mirrors_file_round_trips_and_skips_the_estimate(sim, tmp_path):
    session = session_for(sim, plane_frames=8)
    _, rec = reconstruct_frames(session, markers_2d(sim, range(8)))
    path = tmp_path / "mirrors.yaml"
    save_mirrors(path, rec.mirrors, rec.report.method, rec.report.frames)
    loaded = load_mirrors(path)
    for a, b in zip(loaded, rec.mirrors):
        assert a.view == b.view and np.allclose(a.u, b.u, atol=1e-8)
        assert abs(a.d_m - b.d_m) < 1e-8
    reuse = Reconstructor(session, config=replace(session.reconstruction,
                                                  mirrors_file=str(path)))
    r = reuse.update(markers_2d(sim, [20])[0])
    assert not r.pending and reuse.report.method == "file"
    path.write_text("facecap_mirrors: 1\nmirrors:\n  mirror_left: {u: [1, 1, 0], d_mm: 3}\n")
    with pytest.raises(MirrorsFileError, match=r"mirrors.mirror_left.u: expected a unit normal"):
        load_mirrors(path)


def test_single_view_and_rejected_markers_get_no_point(sim):
    session = session_for(sim, plane_frames=4, max_residual_px=2.0)
    rec = Reconstructor(session)
    for m in markers_2d(sim, range(4)):
        rec.update(m)
    m = markers_2d(sim, [5])[0]
    uv, status = m.uv.copy(), m.status.copy()
    status[1:, 0] = MarkerStatus.LOST            # marker 0: front view only
    status[1:, 1] = MarkerStatus.PREDICTED       # marker 1: predicted in the mirrors: not used
    uv[0, 2] += [12.0, 0.0]                      # marker 2: a 12 px outlier in the front view
    r = rec.update(Markers2D(m.frame, m.stamp_ns, uv, status, m.cost, m.sigma_px))
    assert r.single_view[0] and r.single_view[1] and np.isnan(r.markers_3d.xyz_m[:3]).all()
    assert r.rejected[2] and not r.rejected[3:].any()
    assert r.markers_3d.views_used[0] == 0 and r.markers_3d.views_used[3] > 0


def test_markers_2d_that_do_not_fit_the_session_are_refused(sim):
    rec = Reconstructor(session_for(sim))
    with pytest.raises(ReconstructionInputError, match=r"\(3, 57\)"):
        rec.update(Markers2D.empty(10, frame=3))


@pytest.mark.parametrize("key, value, message", [
    ("method", "cubic", "reconstruction.method: expected linear or refined, got 'cubic'"),
    ("rigid_weights", "yes", "reconstruction.rigid_weights: expected true or false"),
    ("mirrors_file", 3, "reconstruction.mirrors_file: expected a string"),
    ("neutral_frame", -1, "reconstruction.neutral_frame: must be >= 0"),
])
def test_reconstruction_section_is_validated_naming_the_key(sim, key, value, message):
    from facecap_common.errors import SessionError

    with pytest.raises(SessionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        session_for(sim, **{key: value})


def test_a_mirrors_file_path_is_relative_to_the_session(sim, tmp_path):
    session = session_for(sim, plane_frames=6)
    _, rec = reconstruct_frames(session, markers_2d(sim, range(6)))
    save_mirrors(tmp_path / "mirrors.yaml", rec.mirrors, "refined", 6)
    s = replace(session_for(sim, mirrors_file="mirrors.yaml"), path=tmp_path / "session.yaml")
    assert Reconstructor(s).report.method == "file"
    with pytest.raises(MirrorsFileError, match="not found"):
        Reconstructor(replace(s, path=tmp_path / "elsewhere" / "session.yaml"))
