"""The synthetic mirror rig (`facecap sim`): renders agree with the ground truth.

Tolerances:
    CENTROID_PX      colour-blob centroid vs projected truth, artefacts off           0.5 px
    REFLECT_PX       GT mirror 2D vs projection of H (X - Theta) + Theta (test-side)  1e-6 px
    RAY_MM           reflected back-projected mirror ray vs the 3D truth             0.1 mm
    CLICK_PX         session initial positions vs the truth (simulated click error)  4 px
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from facecap_sim.capture import Simulator
from facecap_sim.config import ArtefactConfig, SimConfig
from facecap_sim.selftest import CENTROID_TOLERANCE_PX, check_centroids
from facecap_common.session import VIEWS

CENTROID_PX = CENTROID_TOLERANCE_PX  # 0.5 px, the bound
REFLECT_PX = 1e-6
RAY_MM = 0.1
CLICK_PX = 4.0
MOVING_FRAME = 40   # a frame with head motion and facial motion well under way


def _clean(frames=60, seed=0, distortion=False, **art) -> SimConfig:
    return SimConfig(frames=frames, seed=seed, distortion=distortion,
                     artefacts=replace(ArtefactConfig().clean(), **art))


@pytest.fixture(scope="module")
def sim():
    return Simulator(_clean())


@pytest.fixture(scope="module")
def sim_distorted():
    return Simulator(_clean(distortion=True))


@pytest.mark.parametrize("distortion", [False, True], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("frame", [0, MOVING_FRAME])
def test_centroids_match_truth(distortion, frame):
    report = check_centroids(_clean(distortion=distortion), frame)
    names = Simulator(_clean()).rig.marker_names
    assert not np.isnan(report.error_px).any(), [
        f"{names[m]} not drawn in {VIEWS[v]}"
        for m, v in zip(report.marker[np.isnan(report.error_px)],
                        report.view[np.isnan(report.error_px)])]
    bad = report.error_px >= CENTROID_PX
    assert not bad.any(), [f"{names[m]} in {VIEWS[v]}: {e:.3f} px" for m, v, e in
                           zip(report.marker[bad], report.view[bad], report.error_px[bad])]
    assert report.error_px.size >= 0.6 * report.visible, (report.error_px.size, report.visible)
    assert report.ok
    print(f"frame {frame}: {report.error_px.size} dots, worst {report.worst_px:.3f} px")


def test_self_test_catches_a_misplaced_dot():
    """The check can fail: shift the truth by a pixel and every dot is off by about that."""
    from facecap_sim.selftest import dot_centroids

    s = Simulator(_clean())
    img = s.image(0)
    bare = Simulator(replace(s.cfg, rig=replace(s.cfg.rig, marker_radius_mm=1e-9))).image(0)
    uv = s.truth(0).uv[0][s.truth(0).visible[0]]
    err = np.linalg.norm(dot_centroids(img, bare, uv + [1.0, 0.0]) - (uv + [1.0, 0.0]), axis=1)
    assert np.nanmedian(err) > 0.7


def test_frame0_neutral_and_visible(sim):
    tr = sim.truth(0)
    rig = sim.rig
    assert rig.n_markers == 57
    np.testing.assert_allclose(tr.R, np.eye(3))
    ears = np.array([r == "ear" for r in rig.marker_regions])
    np.testing.assert_allclose(tr.X[ears].mean(axis=0), tr.t, atol=1e-9)
    assert np.all(tr.displacement == 0)
    head = ~np.array([r == "ruler" for r in rig.marker_regions])
    assert tr.visible[0, head].all(), "every face and ear marker is visible in front"
    assert (tr.visible[1, head] | tr.visible[2, head]).all(), "and in at least one mirror"
    groups = rig.head.groups
    assert [groups.count(g) for g in ("lip_contour", "lip_surface", "mouth", "cheek",
                                      "forehead", "ear")] == [10, 12, 10, 8, 10, 4]
    ruler = [rig.marker_names.index(n) for n in ("ruler_left", "ruler_centre", "ruler_right")]
    assert tr.visible[0, ruler].all()
    assert tr.visible[1, ruler[0]] and tr.visible[2, ruler[2]]
    np.testing.assert_allclose(np.linalg.norm(np.diff(tr.X[ruler], axis=0), axis=1), 40.0)


def test_mirror_views_are_reflections_of_the_truth(sim_distorted):
    s = sim_distorted
    rig = s.rig
    tr = s.truth(MOVING_FRAME)
    K, D = rig.camera.K, rig.camera.D
    for v in (1, 2):
        m = rig.mirrors[v - 1]
        u, d = m.u, m.d
        assert u[2] < 0 and abs(np.linalg.norm(u) - 1) < 1e-12
        H = np.eye(3) - 2 * np.outer(u, u)
        theta = np.array([0.0, 0.0, d / u[2]])
        Xv = (tr.X - theta) @ H.T + theta
        uv, _ = cv2.projectPoints(Xv, np.zeros(3), np.zeros(3), K, D)
        np.testing.assert_allclose(tr.uv[v], uv.reshape(-1, 2), atol=REFLECT_PX)
        # back-project the GT mirror position, reflect the ray at the plane: it meets X
        vis = tr.visible[v]
        xy = cv2.undistortPoints(tr.uv[v, vis].reshape(-1, 1, 2), K, D,
                                 criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                                           100, 1e-14)).reshape(-1, 2)
        r = np.hstack([xy, np.ones((len(xy), 1))])
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        P = (d / (r @ u))[:, None] * r                       # hit point on the mirror plane
        r2 = r - 2 * (r @ u)[:, None] * u                    # reflected direction
        q = tr.X[vis] - P
        dist = np.linalg.norm(q - (q * r2).sum(1, keepdims=True) * r2, axis=1)
        assert dist.max() < RAY_MM, dist.max()
        # and the front ray meets it too: front and mirror rays intersect at X (paper eq. 6)
        assert np.all((q * r2).sum(1) > 0)


def test_mirror_images_are_flipped_and_far_side_hidden(sim):
    tr = sim.truth(0)
    names = sim.rig.marker_names
    regions = sim.rig.marker_regions
    for v, side in ((1, "right_cheek"), (2, "left_cheek")):
        both = tr.visible[0] & tr.visible[v]
        assert np.corrcoef(tr.uv[0, both, 0], tr.uv[v, both, 0])[0, 1] < -0.5
        other = "left_cheek" if side == "right_cheek" else "right_cheek"
        sel = np.array([r == other for r in regions])
        assert not tr.visible[v, sel].any(), f"far cheek seen in {VIEWS[v]}"
        assert tr.visible[v, np.array([r == side for r in regions])].all()
    # not only back-facing: the rays to the far cheek's dots run into the head first
    from facecap_sim.scene import trace
    sc = sim.scene(0)
    for v, far in ((1, "left_cheek"), (2, "right_cheek")):
        c, _ = sc.marker_discs(v, sim.rig.mirrors)
        sel = np.array([r == far for r in regions])
        length = np.linalg.norm(c[sel], axis=1)
        tr_far = trace(c[sel] / length[:, None], sc, sim.rig)
        assert np.all(tr_far.occ_depth < length - 10.0)
    # ear markers are named for the subject's sides: the left ear is on the image right
    assert tr.uv[0, names.index("ear_l_upper"), 0] > tr.uv[0, names.index("ear_r_upper"), 0]


def test_motion_magnitude_and_rigid_ears(sim):
    w = np.array([sim.motion.weights(t) for t in np.arange(150) / 30.0])
    disp = np.array([sim.motion.displacement(t) for t in np.arange(150) / 30.0])
    size = np.linalg.norm(disp, axis=2)
    assert 6.0 < size.max() <= 11.0
    assert np.all(size[:, sim.rig.head.rigid] == 0)
    assert w.min() >= 0 and w.max() <= 1 and w[0].max() == 0
    yaw = [np.degrees(np.arctan2(sim.motion.pose(t)[0][0, 2], sim.motion.pose(t)[0][2, 2]))
           for t in np.arange(150) / 30.0]
    assert 2.0 < np.max(np.abs(yaw)) <= 8.0


def test_deterministic_for_a_seed():
    a, b = Simulator(_clean(seed=3)), Simulator(_clean(seed=3))
    assert np.array_equal(a.image(7), b.image(7))
    np.testing.assert_array_equal(a.truth(20).X, b.truth(20).X)
    c = Simulator(_clean(seed=4))
    assert np.abs(c.truth(20).X - a.truth(20).X).max() > 0.5
    noisy = SimConfig(frames=60, seed=3)
    assert np.array_equal(Simulator(noisy).image(3), Simulator(noisy).image(3))


def test_artefact_switches_change_the_image(sim):
    base = sim.image(MOVING_FRAME)
    noisy = Simulator(_clean(noise=True)).image(MOVING_FRAME)
    assert np.abs(noisy.astype(int) - base).mean() > 1.0
    inter = Simulator(_clean(interlace=True)).image(MOVING_FRAME)
    assert np.array_equal(inter[0::2], base[0::2])             # even field at the frame time
    assert np.abs(inter[1::2].astype(int) - base[1::2]).max() > 50  # odd field later
    jpeg = Simulator(_clean(jpeg=True)).image(MOVING_FRAME)
    assert not np.array_equal(jpeg, base)
    glare_sim = Simulator(_clean(glare=True))
    assert (glare_sim.image(MOVING_FRAME) == 255).all(axis=2).sum() > 50


def test_occlusion_hides_markers_in_truth_and_image():
    cfg = _clean(occlusion=True)
    s = Simulator(cfg)
    start = int(round(cfg.artefacts.occlusion_start_s * s.fps))
    hidden_frames = 0
    for f in (start - 1, start + 3, start + cfg.artefacts.occlusion_frames):
        tr = s.truth(f)
        inside = start <= f < start + cfg.artefacts.occlusion_frames
        assert tr.occluded.any() == inside
        if not inside:
            continue
        hidden_frames += 1
        img = s.image(f)
        clean = Simulator(_clean()).image(f)
        lips = [i for i in np.flatnonzero(tr.occluded[0])]
        assert lips and all(s.rig.marker_regions[i] in ("upper_lip", "lower_lip", "lower_mouth",
                                                        "upper_mouth", "jaw") for i in lips)
        assert not tr.visible[0, lips].any()
        covered = 0
        for i in lips:
            x, y = np.round(tr.uv[0, i]).astype(int)
            colour = s.rig.marker_colours[i].astype(int)
            win = np.s_[y - 4:y + 5, x - 4:x + 5]
            assert not np.array_equal(img[win], clean[win])       # the finger is drawn there
            covered += np.abs(clean[y, x].astype(int) - colour).sum() + 30 < \
                np.abs(img[y, x].astype(int) - colour).sum()
        assert covered >= len(lips) / 2, (covered, len(lips))      # and covers the dots
    assert hidden_frames == 1


def test_verb_writes_every_file(tmp_path, capsys):
    from facecap_bringup.cli import main
    from facecap_common.bag import BagReader
    from facecap_common.session import load_session

    out = tmp_path / "sim"
    bag = tmp_path / "sim.mcap"
    assert main(["sim", "--out", str(out), "--frames", "3", "--seed", "5", "--bag", str(bag),
                 "--frames-dir", str(tmp_path / "png"), "--self-test"]) == 0
    report = capsys.readouterr().out
    assert "self-test frame 0:" in report and "self-test frame 2:" in report
    assert "FAILED" not in report
    for name in ("capture.mkv", "session.yaml", "camera_info.yaml", "ground_truth.npz",
                 "markers_3d.csv"):
        assert (out / name).stat().st_size > 0, name
    assert len(list((tmp_path / "png").glob("*.png"))) == 3
    gt = np.load(out / "ground_truth.npz")
    n = len(gt["marker_names"])
    assert gt["markers_3d_m"].shape == (3, n, 3) and gt["uv"].shape == (3, 3, n, 2)
    assert gt["visible"].shape == (3, 3, n) and gt["head_R"].shape == (3, 3, 3)
    assert gt["mirror_planes"].shape == (2, 4) and np.all(gt["mirror_planes"][:, 2] < 0)
    from facecap_sim.capture import GROUND_TRUTH_ARRAYS
    assert set(gt.files) == set(GROUND_TRUTH_ARRAYS), "every array documented, none missing"
    assert str(gt["rig_name"]) == "triple24" and gt["view_angle_deg"].shape == (3, 3, n)
    assert list(gt["actions"]) == ["jaw_open", "lip_round", "smile", "brow_raise"]
    assert gt["facial_weights"].shape == (3, 4)
    front = gt["view_angle_deg"][:, 0][gt["visible"][:, 0]]
    assert 0 <= front.min() and front.max() < 90
    lines = (out / "markers_3d.csv").read_text().splitlines()
    assert lines[0] == "frame,stamp_ns,marker,x_mm,y_mm,z_mm" and len(lines) == 1 + 3 * n
    last = lines[-1].split(",")
    assert last[:3] == ["2", str(gt["stamps_ns"][2]), str(gt["marker_names"][-1])]
    np.testing.assert_allclose([float(v) for v in last[3:]], gt["markers_3d_m"][2, -1] * 1000,
                               atol=1e-4)
    # the lossless video holds exactly the rendered frames (artefacts included)
    cap = cv2.VideoCapture(str(out / "capture.mkv"))
    ok, first = cap.read()
    cap.release()
    s = Simulator(replace(SimConfig(), frames=3, seed=5))
    assert ok and np.array_equal(first, s.image(0))
    session = load_session(out / "session.yaml")
    assert session.marker_names == tuple(gt["marker_names"])
    assert set(session.rigid_markers) == {"ear_l_upper", "ear_l_lower", "ear_r_upper",
                                          "ear_r_lower"}
    init = session.initial_positions()
    vis0 = gt["visible"][0]
    assert np.array_equal(~np.isnan(init[..., 0]), vis0)
    err = np.linalg.norm(init[vis0] - gt["uv"][0][vis0], axis=1)
    assert 0.1 < err.mean() < CLICK_PX and err.max() < CLICK_PX
    # the bag carries its session (camera inline, the bag as source), also written beside it
    from facecap_common.bag.session import session_from_bag
    carried = session_from_bag(bag)
    beside = load_session(tmp_path / "sim.session.yaml")
    for s_ in (carried, beside):
        assert s_.marker_names == session.marker_names and s_.camera_info_path is None
        assert np.array_equal(s_.camera.K, session.camera.K)
        assert np.array_equal(s_.initial_positions(), init, equal_nan=True)
        assert s_.source.uri == str(bag)
    counts = BagReader(bag).message_counts()
    for topic in ("/facecap/image_raw/compressed", "/facecap/camera_info",
                  "/facecap/ground_truth/markers_3d", "/facecap/ground_truth/head_pose",
                  "/facecap/ground_truth/markers_2d"):
        assert counts.get(topic) == 3, (topic, counts)
    # same arguments, same bytes
    out2 = tmp_path / "again"
    assert main(["sim", "--out", str(out2), "--frames", "3", "--seed", "5"]) == 0
    assert (out2 / "ground_truth.npz").read_bytes() == (out / "ground_truth.npz").read_bytes()


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    from facecap_bringup.cli import main
    assert main(["sim", "--out", str(tmp_path), "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_the_rig_core_does_not_need_ros():
    """The rig is a pure core: facecap_sim imports no ROS (its bag is facecap_bringup.sim_bag)."""
    import subprocess
    import sys

    code = ("import sys, facecap_sim.capture, facecap_sim.selftest; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'sensor_msgs', 'std_msgs', 'geometry_msgs')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_unwritable_frames_dir_is_one_line(tmp_path, capsys):
    from facecap_bringup.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc = main(["sim", "--out", str(tmp_path / "o"), "--frames", "1", "--clean",
               "--frames-dir", str(blocker / "frames")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err
    assert err.startswith("facecap sim: error:") and "cannot create frames directory" in err
