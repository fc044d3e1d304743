"""Initialisation mid-take (beyond the paper's section 3.1): the session's first-frame layout
registered to the dots of the first frame the tracker sees, against the ground truth of
bags/sample.mcap and of a profile90 rig capture, beside the seeds-only start and a tracker
started at frame 0 (bench/initialise.py prints the full table, docs/tracking.md records it)."""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from facecap_common.errors import SessionError
from facecap_common.session import VIEWS, load_session, parse_session
from facecap_common.stages import MarkerStatus
from facecap_tracker.dots import Dots, ViewDots
from facecap_tracker.initialise import register_layout
from facecap_tracker.tracker import MarkerTracker, TrackerError

sys.path.insert(0, str(REPO / "bench"))
import initialise as bench  # noqa: E402  (bench/initialise.py: the captures and the measures)

SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
STARTS = (20, 40, 60)
#: Frames tracked on from each start (the sample has 75).
TRACK_FRAMES = 15
#: Share of the visible seeded marker-views of EVERY view measured within 1.5 px of the truth
#: in the first frame of a registered start. Measured (bench/initialise.py): sample 0.54-0.93,
#: profile90 0.53-0.93; the tracker started at frame 0 has 0.56-0.89 (sample) and 0.39-0.89
#: (profile90) at the same frames: the dots the snapping finds there, not the registration, set
#: the ceiling (edge-on lips, a dim mirror), so the issue's 90 % holds at frame 20 only.
INIT_SHARE = 0.45
#: The seeds-only start at those frames: measured 0.05-0.36 per view.
SEEDS_SHARE_MAX = 0.45
#: The registered start beats the seeds-only start by at least this in every view (measured
#: 0.25-0.87: the seeds work where the head is back near its first-frame pose).
GAIN = 0.15
#: Tracking on from a registered start against the tracker from frame 0 over the same frames:
#: RMS (px) within this factor, coverage within this (measured in the bench's table). Both
#: run without the confirmation and the epipolar check (tracker steps 7, 8; tested in
#: test_tracker.py, test_epipolar.py): the registration is what is compared here. With them,
#: the frame-0 tracker's RMS falls more than the registered start's (bench/initialise.py;
#: docs/tracking.md): what is left there is the registration's wrong placements in one view.
RMS_FACTOR = 1.3
COVERAGE_SLACK = 0.06


@pytest.fixture(scope="module")
def sample():
    images, uv, visible, session = bench.sample_capture()
    # every measurement reported (no confirmation of re-acquired tracks, tested in
    # test_tracker.py): a registered start reports what it placed at once, so the run from
    # frame 0 it is compared with must report its re-acquisitions at once too; and no epipolar
    # check (test_epipolar.py), which would withhold some of either's measurements
    session = replace(session, tracker=replace(session.tracker, confirm_frames=1,
                                               epipolar_px=0.0))
    ref, _ = bench.track(session, images[:max(STARTS) + TRACK_FRAMES], 0, "seeds")
    return images, uv, visible, session, ref


@pytest.fixture(scope="module")
def profile90():
    """The profile90 rig: the session from frame 0's truth, images of the start frames only."""
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import RIG_PRESETS, SimConfig

    sim = Simulator(SimConfig(frames=max(STARTS) + 1, rig=RIG_PRESETS["profile90"]))
    # the camera inline (the rig's intrinsics, no lens distortion)
    sd = session_dict(sim, sim.truth(0), None)
    return {s: (sim.image(s), sim.truth(s)) for s in STARTS}, parse_session(sd)


def _first(session, image, mode, frame=0):
    return MarkerTracker(session, replace(session.tracker, initialise=mode),
                         at_reference=False).update(image, frame)


def _shares(m, uv, visible, session):
    seeded = np.isfinite(session.initial_positions()[..., 0])
    return bench.initial_share(m, uv, visible, seeded)[0]


# --------------------------------------------------------------------------- the registration
def _layout_session(seeds, colours):
    w, h = 400, 300
    poly = [[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]]
    return parse_session({
        "facecap_session": 1,
        "camera": {"width": w, "height": h, "fx": 500.0, "fy": 500.0, "cx": w / 2, "cy": h / 2},
        "views": {"front": {"polygon": poly},
                  "mirror_left": {"polygon": [[0, 0], [5, 0], [5, 5], [0, 5]]}},
        "markers": [{"name": f"m{i}", "region": "forehead", "colour": c,
                     "initial": {"front": [float(x), float(y)]}}
                    for i, ((x, y), c) in enumerate(zip(seeds, colours))],
        "head": {"rigid_markers": ["m0", "m1", "m2"]}})


def test_register_layout_recovers_a_moved_turned_deformed_layout():
    """Seeds on a jittered grid of random colours; the frame's dots are the layout rotated
    8 deg, scaled, moved 30 px, with a smooth 'jaw' deformation of the lower rows, three dots
    missing and distractor dots: every present marker takes its own dot, the missing ones are
    not matched."""
    rng = np.random.default_rng(3)
    gy, gx = np.mgrid[0:8, 0:10]
    seeds = np.stack([100 + 20 * gx, 80 + 18 * gy], -1).reshape(-1, 2).astype(float)
    seeds += rng.uniform(-3, 3, seeds.shape)
    palette = ["#dc1e1e", "#1ebe28", "#1e3cdc", "#dcdc1e"]
    colour = rng.integers(0, len(palette), len(seeds))
    session = _layout_session(seeds, [palette[c] for c in colour])
    a = np.deg2rad(8.0)
    R = 1.05 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    moved = (seeds - seeds.mean(0)) @ R.T + seeds.mean(0) + (30.0, -12.0)
    moved[:, 1] += 10.0 * np.clip((seeds[:, 1] - 150) / 60, 0, None) ** 2    # the jaw opens
    present = np.ones(len(seeds), bool)
    present[[5, 41, 77]] = False
    clutter = rng.uniform((60, 40), (360, 260), (15, 2))
    uv = np.concatenate([moved[present], clutter])
    cols = np.concatenate([colour[present], rng.integers(0, len(palette), len(clutter))])
    # clutter closer than 4 px to a real dot of its colour would be a second dot there
    far = np.ones(len(uv), bool)
    for i in range(present.sum(), len(uv)):
        same = cols[:present.sum()] == cols[i]
        far[i] = np.linalg.norm(moved[present][same] - uv[i], axis=1).min() > 6.0
    uv, cols = uv[far], cols[far]
    vd = ViewDots(uv, cols, np.zeros((len(uv), 3), np.uint8), np.full(len(uv), 10.0),
                  np.ones(len(uv)))
    dots = Dots(np.zeros((len(palette), 3), np.uint8), colour, {"front": vd}, 4.0)
    reg = register_layout(dots, session)
    front = VIEWS.index("front")
    assert reg.matched[front, present].all()
    assert not reg.matched[front, ~present].any()
    err = np.linalg.norm(reg.uv[front, present] - moved[present], axis=1)
    assert err.max() < 1e-9
    # the missing markers are predicted near their place from their neighbours' motion
    assert np.linalg.norm(reg.uv[front, ~present] - moved[~present], axis=1).max() < 4.0
    assert np.isnan(reg.uv[VIEWS.index("mirror_left")]).all()


# ------------------------------------------------------------------------------ the sample bag
@pytest.mark.parametrize("start", STARTS)
def test_sample_registered_start_finds_the_markers_the_seeds_miss(sample, start):
    images, uv, visible, session, _ = sample
    reg = _shares(_first(session, images[start], "register", start), uv[start], visible[start],
                  session)
    seeds = _shares(_first(session, images[start], "seeds", start), uv[start], visible[start],
                    session)
    assert reg.min() >= INIT_SHARE, reg
    assert seeds.max() <= SEEDS_SHARE_MAX, seeds
    assert (reg - seeds).min() >= GAIN, (reg, seeds)


@pytest.mark.parametrize("start", STARTS)
def test_sample_tracking_from_a_registered_start_matches_a_start_at_frame_0(sample, start):
    images, uv, visible, session, ref = sample
    end = start + TRACK_FRAMES
    got, _ = bench.track(session, images[:end], start, "register")
    rms, cov = bench.accuracy(got, uv, visible, start)
    rms0, cov0 = bench.accuracy(ref[start:end], uv, visible, start)
    assert rms <= RMS_FACTOR * rms0, (rms, rms0)
    assert cov >= cov0 - COVERAGE_SLACK, (cov, cov0)


# ---------------------------------------------------------------------------- the profile rig
@pytest.mark.parametrize("start", STARTS)
def test_profile90_registered_start_finds_the_markers(profile90, start):
    frames, session = profile90
    image, truth = frames[start]
    reg = _shares(_first(session, image, "register", start), truth.uv, truth.visible, session)
    seeds = _shares(_first(session, image, "seeds", start), truth.uv, truth.visible, session)
    assert reg.min() >= INIT_SHARE, reg
    assert (reg - seeds).min() >= GAIN, (reg, seeds)


# ------------------------------------------------------------------------ which start, and when
def test_auto_uses_the_seeds_at_the_reference_frame_and_registers_elsewhere(sample):
    images, uv, visible, session, ref = sample
    assert session.tracker.initialise == "auto"
    at_ref = MarkerTracker(session)
    assert not at_ref.registers
    first = at_ref.update(images[0], 0)
    np.testing.assert_array_equal(first.uv, ref[0].uv)            # today's start, bit for bit
    seeds = MarkerTracker(session, replace(session.tracker, initialise="seeds"),
                          at_reference=False)
    assert not seeds.registers
    later = MarkerTracker(session, at_reference=False)
    assert later.registers
    m = later.update(images[40], 40)
    # a marker the registration did not place confidently starts LOST, not at a guess
    assert set(np.unique(m.status)) <= {MarkerStatus.MEASURED, MarkerStatus.LOST}
    assert np.isnan(m.uv[m.status == MarkerStatus.LOST]).all()
    # registering at the reference frame finds nearly the seeds' dots (the clicks themselves
    # are the better start there: measured 0-0.08 fewer within 1.5 px per view, 89 % of the
    # positions the same within 0.5 px)
    reg0 = _first(session, images[0], "register")
    both = reg0.measured & ref[0].measured
    assert both.sum() >= 0.95 * ref[0].measured.sum()
    assert np.mean(np.linalg.norm(reg0.uv[both] - ref[0].uv[both], axis=1) < 0.5) > 0.85
    assert (_shares(reg0, uv[0], visible[0], session)
            >= _shares(ref[0], uv[0], visible[0], session) - 0.12).all()


def test_a_registered_pair_off_its_epipolar_line_starts_lost(sample):
    """Tracker step 8 (the epipolar check) at a registered start: the placements whose front/mirror
    pair is off its epipolar line are guesses; they start LOST, and most of them were wrong."""
    images, uv, visible, session, ref = sample
    placed = {}
    for px in (0.0, 2.0):
        cfg = replace(session.tracker, epipolar_px=px, initialise="register")
        placed[px] = MarkerTracker(session, cfg, at_reference=False).update(images[40], 40)
    withdrawn = placed[0.0].measured & ~placed[2.0].measured
    assert (placed[2.0].measured <= placed[0.0].measured).all()
    assert (placed[2.0].status[withdrawn] == MarkerStatus.LOST).all()
    wrong = np.linalg.norm(placed[0.0].uv - uv[40], axis=-1) > 1.5
    assert withdrawn.sum() >= 2 and (withdrawn & wrong).sum() >= 0.6 * withdrawn.sum(), (
        withdrawn.sum(), (withdrawn & wrong).sum())


def test_initialise_key_is_read_and_checked(tmp_path):
    text = SAMPLE_SESSION.read_text().replace("tracker: {interlace: 1}",
                                              "tracker: {interlace: 1, initialise: register}")
    assert "initialise: register" in text
    p = tmp_path / "s.yaml"
    p.write_text(text.replace("uri: sample.mcap", f"uri: {REPO / 'bags' / 'sample.mcap'}"))
    assert load_session(p).tracker.initialise == "register"
    p.write_text(text.replace("initialise: register", "initialise: guess"))
    with pytest.raises(SessionError, match="tracker.initialise"):
        load_session(p)
    with pytest.raises(TrackerError, match="tracker.initialise"):
        MarkerTracker(load_session(SAMPLE_SESSION),
                      replace(load_session(SAMPLE_SESSION).tracker, initialise="guess"))


def test_node_knows_the_reference_frame_by_the_bags_recorded_stamp(sample, tmp_path):
    from facecap_tracker.tracker_node import reference_stamp_ns

    images, uv, visible, session, ref = sample
    from facecap_common.bag import BagReader
    from facecap_common.topics import GT_MARKERS_2D, NAMESPACE
    from facecap_common.wire.markers import markers_2d_from_msg
    first = next(iter(BagReader(REPO / "bags" / "sample.mcap").messages(
        topics=[f"{NAMESPACE}/{GT_MARKERS_2D}"])))
    stamp0 = markers_2d_from_msg(first[1], len(session.markers)).stamp_ns
    assert reference_stamp_ns(session) == stamp0
    video = replace(session, source=replace(session.source, uri=str(Path(tmp_path) / "a.mkv")))
    assert reference_stamp_ns(video) is None          # no recorded stamps: register


# ------------------------------------------------------------------------------------ the node
#: The node started on the sample from frame NODE_START (a restart mid-stream): its markers over
#: the rest of the bag against the truth of the same stamp; measured 1.4 px RMS (NumPy search)
#: and 2.35 px (compiled search: the same choices in every search, a cost differing by < 1e-4
#: flips one lip marker's threshold decision at frame 49; tracking is chaotic, docs/tracking.md),
#: coverage 0.70 offline (bench/initialise.py); the seeds-only start, the failure this guards
#: against, 6.1 px and 0.29.
NODE_START = 40
NODE_RMS_PX = 3.0
NODE_COVERAGE = 0.6


def test_tracker_node_started_mid_stream_registers(processes, ros_node):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from conftest import console_script
    from facecap_common.bag import BagReader
    from facecap_common.topics import GT_MARKERS_2D, MARKERS_2D, NAMESPACE
    from facecap_common.wire.markers import markers_2d_from_msg

    session = load_session(SAMPLE_SESSION)
    n = len(session.markers)
    truth = {}
    for _, msg, _, _ in BagReader(REPO / "bags" / "sample.mcap").messages(
            topics=[f"{NAMESPACE}/{GT_MARKERS_2D}"]):
        m = markers_2d_from_msg(msg, n)
        truth[m.stamp_ns] = m
    stamps = sorted(truth)[NODE_START:]
    got: list = []
    sub = ros_node.create_subscription(
        PointCloud2, f"{NAMESPACE}/{MARKERS_2D}",
        lambda msg: got.append(markers_2d_from_msg(msg, n)),
        QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
    tracker = processes.start(console_script("tracker"), "--ros-args", "-p",
                              f"session:={SAMPLE_SESSION}", "-p", "queue_depth:=100")
    assert ros_node.spin_until(lambda: sub.get_publisher_count() > 0, timeout=30)
    source = processes.start(console_script("frame_source"), "--ros-args",
                             "-p", f"source:={REPO / 'bags' / 'sample.mcap'}", "-p", "rate:=10.0",
                             "-p", f"start_frame:={NODE_START}", "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: source.poll() is not None, timeout=60), "no end of bag"
    assert source.returncode == 0, processes.stop(source)
    ros_node.spin_until(lambda: len(got) >= len(stamps), timeout=10)
    rc, _, err = processes.stop(tracker)
    assert rc == 0, err
    assert "registering its marker layout" in err
    assert len(got) >= len(stamps) - 1, f"{len(got)} of {len(stamps)} frames tracked"
    errors, visible, measured = [], 0, 0
    for m in got:
        t = truth[m.stamp_ns]
        ok = t.measured & m.measured
        visible += int(t.measured.sum())
        measured += int(ok.sum())
        errors.append(np.linalg.norm(m.uv[ok] - t.uv[ok], axis=1))
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e ** 2)) < NODE_RMS_PX
    assert measured / visible > NODE_COVERAGE
