"""The reconstructor node as its own process: ground-truth markers_2d of a rig capture in,
markers_3d / head_pose / facial_motion / mirrors out, checked against the truth by stamp;
malformed messages refused while the node keeps running."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from conftest import console_script
from facecap_common.stages import Mirror
from facecap_common.wire.header import header
from facecap_sim.capture import session_dict

from geometry_support import bag_truth_3d, markers_2d, observations, simulator

N_FRAMES = 16
PLANE_FRAMES = 12          # the calibration window: live, first planes after 6 frames, again at 12
FIRST_PLANE_FRAMES = 6


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    sim = simulator()
    d = tmp_path_factory.mktemp("rig")
    sim.rig.camera.save(d / "camera_info.yaml")
    s = session_dict(sim, sim.truth(0), "camera_info.yaml")
    s["reconstruction"] = {"plane_frames": PLANE_FRAMES, "first_plane_frames": FIRST_PLANE_FRAMES}
    (d / "session.yaml").write_text(yaml.safe_dump(s, sort_keys=False))
    return sim, d / "session.yaml"


def _reconstruction_status(ros_node, stage: str = "reconstructor: reconstruction") -> dict:
    """The values of the reconstructor's (or another ``stage``'s) latest /diagnostics status,
    kept up to date."""
    from diagnostic_msgs.msg import DiagnosticArray

    from facecap_common.wire.diagnostics import status_values

    diag: dict = {}

    def on_diag(msg):
        for name, values in status_values(msg).items():
            if name.endswith(stage):
                diag.update(values)

    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    return diag


def test_wire_layouts_round_trip():
    from facecap_common.stages import Markers3D
    from facecap_common.wire.markers import markers_3d_stage_from_msg, markers_3d_stage_to_msg
    from facecap_common.wire.mirrors import mirrors_from_msg, mirrors_to_msg

    X = np.array([[0.1, 0.2, 0.5], [np.nan] * 3, [0.0, -0.1, 0.6]])
    m = Markers3D(0, 123, X, np.array([0.3, np.nan, 0.1]), np.zeros(3, np.uint8))
    back = markers_3d_stage_from_msg(markers_3d_stage_to_msg(m, "cam"), 3)
    assert back.stamp_ns == 123 and np.allclose(back.xyz_m, X, equal_nan=True, atol=1e-7)
    u = np.array([0.9135, 0.0, -0.4067])
    mirrors = (Mirror("mirror_left", u / np.linalg.norm(u), -0.3228),
               Mirror("mirror_right", [-u[0], 0.0, u[2]] / np.linalg.norm(u), -0.3228))
    got = mirrors_from_msg(mirrors_to_msg(mirrors, header(1, "cam"), centre_hint=[0, 0, 0.58]))
    for a, b in zip(got, mirrors):
        assert a.view == b.view and np.allclose(a.u, b.u) and np.isclose(a.d_m, b.d_m)

    from scipy.spatial.transform import Rotation

    from facecap_common.wire.tf import transform_stamped
    R = Rotation.from_euler("xyz", [5, -10, 3], degrees=True).as_matrix()
    tf = transform_stamped(R, [0.0, -0.01, 0.58], header(7, "facecap_camera_optical"),
                           "facecap_head")
    q = tf.transform.rotation
    assert tf.child_frame_id == "facecap_head" and tf.header.frame_id == "facecap_camera_optical"
    assert np.allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), R)
    assert np.isclose(tf.transform.translation.z, 0.58)


def test_markers_3d_follow_the_truth_and_bad_messages_are_refused(capture, processes,
                                                                   ros_node):
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    from facecap_common.wire.markers import markers_2d_to_msg, markers_3d_stage_from_msg
    from facecap_common.wire.mirrors import mirrors_from_msg
    from facecap_common.wire.pointcloud import points_to_cloud
    from facecap_common.wire.pose import pose_from_msg

    sim, session = capture
    proc = processes.start(console_script("reconstructor"), "--ros-args", "-p",
                           f"session:={session}", "-p", "diagnostics_period:=0.2")
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    got = {"3d": {}, "pose": {}, "motion": 0, "mirrors": None}
    n = sim.rig.n_markers
    subs = [ros_node.create_subscription(
        PointCloud2, "/facecap/markers_3d",
        lambda m: got["3d"].__setitem__(markers_3d_stage_from_msg(m, n).stamp_ns,
                                        markers_3d_stage_from_msg(m, n)), reliable)]
    subs.append(ros_node.create_subscription(
        PoseStamped, "/facecap/head_pose",
        lambda m: got["pose"].__setitem__(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                          pose_from_msg(m)), reliable))
    subs.append(ros_node.create_subscription(
        PointCloud2, "/facecap/facial_motion",
        lambda m: got.__setitem__("motion", got["motion"] + 1), reliable))
    diag = _reconstruction_status(ros_node)
    ros_node.create_subscription(
        MarkerArray, "/facecap/mirrors", lambda m: got.__setitem__("mirrors", m),
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    pub = ros_node.create_publisher(PointCloud2, "/facecap/markers_2d", reliable)
    # every output matched before the first input: nothing published is lost to discovery
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0 and all(
        s.get_publisher_count() > 0 for s in subs), 30), processes.stop(proc)
    # malformed: a cloud without the markers_2d fields, and one from another camera frame
    bad = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4")])
    pub.publish(points_to_cloud(bad, header(5, "facecap_camera_optical")))
    frames = markers_2d(sim, range(N_FRAMES), sigma_px=0.3, seed=5)
    pub.publish(markers_2d_to_msg(frames[0], "some_other_camera"))
    # and a camera_info of a fisheye lens (a model facecap does not undistort): refused, the
    # session's camera kept
    from sensor_msgs.msg import CameraInfo

    from facecap_common.qos import LATCHED_QOS
    fisheye = CameraInfo(width=720, height=480, distortion_model="equidistant",
                         d=[0.05, -0.01, 0.0, 0.0], k=[800.0, 0, 360, 0, 800, 240, 0, 0, 1])
    info_pub = ros_node.create_publisher(CameraInfo, "/facecap/camera_info", LATCHED_QOS)
    assert ros_node.spin_until(lambda: info_pub.get_subscription_count() > 0, 30)
    info_pub.publish(fisheye)
    for m in frames:
        pub.publish(markers_2d_to_msg(m, "facecap_camera_optical"))
    ok = ros_node.spin_until(lambda: len(got["3d"]) >= N_FRAMES and got["mirrors"] is not None
                             and len(got["pose"]) >= N_FRAMES and got["motion"] >= N_FRAMES
                             and diag.get("frames_published") == str(N_FRAMES)
                             and diag.get("frames_refused") == "3", 60)
    assert proc.poll() is None, "the node must keep running after refusing messages"
    rc, out, err = processes.stop(proc)
    assert ok, err[-2000:]
    assert "field 'marker' is missing" in err and "some_other_camera" in err
    assert "equidistant (fisheye) distortion model is not supported" in err
    assert diag["frames_refused"] == "3" and diag["planes"] == "refined"
    # progressive: planes after 6 frames (published at once), again on all 12 of the window
    assert "mirror planes (refined, 6 of 12 frames)" in err, err[-2000:]
    assert "mirror planes (refined, 12 frames)" in err
    assert diag["frames_received"] == str(N_FRAMES)
    _, truth = observations(sim, range(N_FRAMES))
    errs = []
    for f, m in enumerate(frames):
        X = got["3d"][m.stamp_ns].xyz_m
        errs.append(np.linalg.norm(X - truth[f], axis=1))
    errs = np.concatenate(errs)
    assert np.isfinite(errs).mean() > 0.95
    assert 1000 * np.sqrt(np.nanmean(errs ** 2)) < 1.5
    missing = [f for f, m in enumerate(frames) if m.stamp_ns not in got["pose"]]
    assert not missing and got["motion"] == N_FRAMES, (missing, got["motion"])
    R0, t0 = got["pose"][frames[0].stamp_ns]
    assert np.allclose(R0, np.eye(3), atol=1e-6)
    mirrors = mirrors_from_msg(got["mirrors"])
    assert [m.view for m in mirrors] == ["mirror_left", "mirror_right"]
    assert abs(1000 * mirrors[0].d_m - sim.rig.mirrors[0].d) < 3.0


def test_without_a_neutral_frame_the_node_says_so(capture, processes, ros_node):
    """Rigid markers never reconstructed: nothing can be published (section 4.2 needs them);
    the node says why, once in its log and in every /diagnostics status."""
    from dataclasses import replace

    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from facecap_common.session import load_session
    from facecap_common.stages import MarkerStatus
    from facecap_common.wire.markers import markers_2d_to_msg

    sim, session = capture
    rigid = load_session(session).rigid_indices()
    proc = processes.start(console_script("reconstructor"), "--ros-args", "-p",
                           f"session:={session}", "-p", "diagnostics_period:=0.2")
    diag = _reconstruction_status(ros_node)
    pub = ros_node.create_publisher(PointCloud2, "/facecap/markers_2d",
                                    QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0, 30)
    frames = 40
    for m in markers_2d(sim, range(frames)):
        m = replace(m, uv=m.uv.copy(), status=m.status.copy())
        m.uv[:, rigid] = np.nan
        m.status[:, rigid] = MarkerStatus.LOST
        pub.publish(markers_2d_to_msg(m, "facecap_camera_optical"))
    assert ros_node.spin_until(
        lambda: diag.get("frames_waiting_for_neutral") == str(frames), 60), diag
    rc, out, err = processes.stop(proc)
    assert diag["frames_published"] == "0" and diag["planes"] == "refined"
    assert "no neutral frame after 30 frames" in err and "ear_l_upper" in err, err[-2000:]


def test_a_restarted_reconstructor_takes_over_the_planes_and_the_head_frame(capture, processes,
                                                                          ros_node, tmp_path):
    """A reconstructor killed mid-take, and one started in its place with the same state_dir
    (as facecap launch restarts it): the second frames have each rigid marker in one view only
    (the sample's ears), so a reconstructor starting afresh would find no neutral frame and
    publish nothing (test above). This one takes over the planes (no estimate) and the head
    frame: it publishes every frame, with the first one's neutral face, and poses them from the
    rigid markers' images, from the last pose the first one wrote."""
    import signal
    from dataclasses import replace

    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from facecap_bringup.launch import signal_group
    from facecap_common.session import load_session
    from facecap_common.stages import MarkerStatus
    from facecap_common.wire.markers import facial_motion_from_msg, markers_2d_to_msg
    from facecap_common.wire.pose import pose_from_msg

    sim, session = capture
    n, rigid = sim.rig.n_markers, load_session(session).rigid_indices()
    frames = markers_2d(sim, range(2 * N_FRAMES), sigma_px=0.3, seed=6)
    for k, m in enumerate(frames[N_FRAMES:], N_FRAMES):     # each rigid marker in one view
        m = replace(m, uv=m.uv.copy(), status=m.status.copy())
        seen = m.status[:, rigid] == MarkerStatus.MEASURED
        first = seen & (np.cumsum(seen, axis=0) == 1)
        m.status[:, rigid] = np.where(first, MarkerStatus.MEASURED, MarkerStatus.LOST)
        m.uv[:, rigid] = np.where(first[..., None], m.uv[:, rigid], np.nan)
        frames[k] = m
    assert (frames[-1].status[:, rigid] == MarkerStatus.MEASURED).sum() >= 3
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    motion: dict = {}
    sub = ros_node.create_subscription(
        PointCloud2, "/facecap/facial_motion",
        lambda msg: motion.__setitem__(facial_motion_from_msg(msg, n).stamp_ns,
                                       facial_motion_from_msg(msg, n)), reliable)
    poses: dict = {}
    ros_node.create_subscription(
        PoseStamped, "/facecap/head_pose",
        lambda msg: poses.__setitem__(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                      pose_from_msg(msg)[0]), reliable)
    pub = ros_node.create_publisher(PointCloud2, "/facecap/markers_2d", reliable)
    state = tmp_path / "state"
    args = ("--ros-args", "-p", f"session:={session}", "-p", f"state_dir:={state}", "-p",
            "state_period:=0.0", "-p", "diagnostics_period:=0.2")
    logs = []
    for part in (frames[:N_FRAMES], frames[N_FRAMES:]):
        proc = processes.start(console_script("reconstructor"), *args)
        diag = _reconstruction_status(ros_node)
        assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0
                                   and sub.get_publisher_count() > 0
                                   and "frames_received" in diag, 30), processes.stop(proc)
        for m in part:
            pub.publish(markers_2d_to_msg(m, "facecap_camera_optical"))
        ok = ros_node.spin_until(lambda: all(m.stamp_ns in motion and m.stamp_ns in poses
                                             for m in part), 60)
        if part is frames[:N_FRAMES]:
            signal_group(proc, signal.SIGKILL)           # dies: no clean shutdown
        logs.append(processes.stop(proc)[2])
        assert ok, (sorted(set(m.stamp_ns for m in part) - set(motion)), logs[-1][-3000:])
    assert (state / "mirrors.yaml").exists() and (state / "head_frame.yaml").exists()
    assert "taken over from the previous reconstructor: the mirror planes; the head frame" \
        in logs[1], logs[1][-3000:]
    assert "estimating the mirror planes" not in logs[1]
    assert f"planes from {state / 'mirrors.yaml'}; head frame from {state / 'head_frame.yaml'})" \
        in logs[1], logs[1][-3000:]
    before = motion[frames[N_FRAMES - 1].stamp_ns].neutral_m
    errs = []
    for m in frames[N_FRAMES:]:
        assert np.allclose(motion[m.stamp_ns].neutral_m, before, equal_nan=True, atol=1e-7)
        # the head's rotation since the neutral frame, estimated against true
        true = sim.truth(m.frame).R @ sim.truth(0).R.T
        errs.append(np.degrees(np.arccos(np.clip((np.trace(poses[m.stamp_ns].T @ true) - 1) / 2,
                                                 -1.0, 1.0))))
    turn = [np.degrees(np.arccos(np.clip((np.trace(sim.truth(m.frame).R @ sim.truth(0).R.T)
                                          - 1) / 2, -1.0, 1.0))) for m in frames[N_FRAMES:]]
    # the head turned 4-6 deg since the neutral frame; posed from four noisy images (one per
    # rigid marker) the rotation is 0.7-2.5 deg off (1.6 RMS): what remains of the head
    # motion in the facial motion is under half of what holding any one pose would leave
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(errs) < 0.5 * rms(turn), (np.round(errs, 2), np.round(turn, 2))


def test_frame_source_tracker_and_reconstructor_processes_on_the_sample_bag(processes,
                                                                           ros_node, tmp_path):
    """The graph's first three nodes as separate processes on bags/sample.mcap (every artefact
    on): markers_3d against the bag's ground truth of the same stamp.

    The tracker loses ruler_centre in both mirrors of the sample (an oblique dot), so neither
    40 mm ruler is seen whole in a mirror; the session gets the outer pair as a third ruler
    (80 mm, the same bar), which both mirrors measure."""
    pytest.importorskip("facecap_tracker.tracker", reason="the tracker core is not installed")
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from conftest import REPO
    from facecap_common.session import load_session
    from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_stage_from_msg

    sample = REPO / "bags" / "sample.mcap"
    session_path = tmp_path / "session.yaml"
    data = yaml.safe_load((REPO / "bags" / "sample.session.yaml").read_text())
    data["rulers"].append({"markers": ["ruler_left", "ruler_right"], "length_mm": 80.0})
    # planes from 15 frames: a busy machine's tracker drops frames (it keeps the newest)
    data["reconstruction"] = {"plane_frames": 15}
    # the copy lives elsewhere: its source names the bag, so the tracker knows the bag's frame 0
    # is the session's reference frame and starts at the clicked positions (tracker.initialise)
    data["source"]["uri"] = str(sample)
    session_path.write_text(yaml.safe_dump(data, sort_keys=False))
    n = len(load_session(session_path).markers)
    truth = bag_truth_3d(sample, n)
    got, measured = {}, {}
    reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)

    def on_2d(msg):
        m = markers_2d_from_msg(msg, n)
        measured[m.stamp_ns] = m.measured.sum(0) >= 2      # what a 3D point can be made of

    sub_2d = ros_node.create_subscription(PointCloud2, "/facecap/markers_2d", on_2d, reliable)
    sub = ros_node.create_subscription(
        PointCloud2, "/facecap/markers_3d",
        lambda m: got.__setitem__(markers_3d_stage_from_msg(m, n).stamp_ns,
                                  markers_3d_stage_from_msg(m, n).xyz_m), reliable)
    rec = processes.start(console_script("reconstructor"), "--ros-args", "-p",
                          f"session:={session_path}")
    # the tracker takes every frame (as the demo's does): a live one (queue_depth 1) on a busy
    # machine skips frames, and a run that tracked fewer of them ended 6.7 mm RMS off (once in
    # a full-suite run; quiet runs: 0.99 mm); here the reconstruction is under test
    tracker = processes.start(console_script("tracker"), "--ros-args", "-p",
                              f"session:={session_path}", "-p", "compressed:=true",
                              "-p", "queue_depth:=100")
    # the tracker's markers_2d reaches both the test and the reconstructor before any frame:
    # the tracker's writer itself has matched both readers (the test seeing the reconstructor's
    # subscription is not enough: once, its first 9 frames went to the test only)
    tracker_diag = _reconstruction_status(ros_node, "tracker: marker tracking")
    assert ros_node.spin_until(lambda: sub.get_publisher_count() > 0
                               and sub_2d.get_publisher_count() > 0
                               and int(tracker_diag.get("subscribers /facecap/markers_2d", 0))
                               >= 2, 30), tracker_diag
    source = processes.start(console_script("frame_source"), "--ros-args", "-p",
                             f"source:={sample}", "-p", "rate:=realtime", "-p",
                             "publish_compressed:=true", "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: source.poll() is not None, 90), "no end of bag"
    # the tracker may drop frames on a busy machine; the reconstructor drops none it gets
    # (the guard is generous: the first plane estimate is a bundle adjustment, seconds on a
    # loaded machine, and the frames it waited for come out at once after it)
    ros_node.spin_until(lambda: measured and set(measured) <= set(got), 120)
    _, _, err_rec = processes.stop(rec)
    _, _, err_tracker = processes.stop(tracker)
    assert len(measured) >= 20, f"the tracker tracked only {len(measured)} frames"
    # the node says when it starts the plane estimate (seconds in which nothing comes out)
    assert "estimating the mirror planes on 15 frames (refined)" in err_rec, err_rec[-3000:]
    assert set(measured) <= set(got), (
        f"{len(set(measured) - set(got))} of {len(measured)} tracked frames have no markers_3d "
        f"({len(got)} published)\nreconstructor:\n{err_rec[-4000:]}\ntracker:\n"
        f"{err_tracker[-2000:]}")
    errs = np.concatenate([np.linalg.norm(got[s] - truth[s], axis=1) for s in measured])
    two_views = np.concatenate([measured[s] for s in measured])
    reconstructed = np.isfinite(errs[two_views]).mean()
    rms = 1000.0 * np.sqrt(np.nanmean(errs ** 2))
    # every marker measured in two views gets a point (a few dropped for their residual) and
    # the points lie within a few millimetres end to end (tracker errors of ~0.5 px included;
    # the end-to-end target of 1.0 mm / 95 % is the tracker's and the lead's next step)
    print(f"end to end: {reconstructed:.1%} of two-view marker-frames, RMS {rms:.2f} mm, "
          f"{len(measured)} of {len(truth)} frames tracked")
    assert reconstructed > 0.95 and rms < 3.0, (reconstructed, rms)


def test_the_start_up_line_names_the_planes_and_the_head_frame_given():
    """The planes from a file get no "again" estimate; a head frame from a file is named with
    estimated planes as with given ones."""
    from dataclasses import replace

    from facecap_common.session import ReconstructionConfig
    from facecap_geometry.reconstructor_node import inputs_line

    c = replace(ReconstructionConfig(), plane_frames=450)
    assert inputs_line(c, 30) == ("planes estimated from the first 30 frames, again at twice "
                                  "as many up to 450")
    assert inputs_line(replace(c, mirrors_file="m.yaml"), 30) == "planes from m.yaml"
    assert inputs_line(replace(c, head_frame_file="h.yaml"), 30) == (
        "planes estimated from the first 30 frames, again at twice as many up to 450; head "
        "frame from h.yaml")
    assert inputs_line(replace(c, mirrors_file="m.yaml", head_frame_file="h.yaml"), 450) == \
        "planes from m.yaml; head frame from h.yaml"
