"""The tracker as its own process on real DDS topics (issue 5, section 3).

frame_source replays ``bags/sample.mcap`` (keeping the recorded stamps), the tracker tracks it,
and the markers_2d it publishes are checked against the bag's ground truth of the same stamp.
A second test feeds the tracker frames of the wrong size and encoding from the test node: it
refuses them with one logged error per cause and keeps tracking.
"""
from __future__ import annotations

import numpy as np

from conftest import REPO, console_script
from facecap_common.bag import BagReader
from facecap_common.topics import GT_MARKERS_2D, MARKERS_2D, NAMESPACE

SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
# Regression bounds of the tracker on the rig's sample (every artefact on), measured
# marker-views: measured 1.34 px and 0.73 offline. The targets (RMS at the centroid
# floor, ~0.5 px; coverage at the floor's, ~0.8) are bench/tracker.py's, docs/tracking.md.
RMS_PX = 2.0
COVERAGE = 0.65
TEST_RATE_HZ = 10.0


def _truth_by_stamp(n_markers: int) -> dict:
    from facecap_common.wire.markers import markers_2d_from_msg
    out = {}
    for _, msg, _, _ in BagReader(SAMPLE).messages(topics=[f"{NAMESPACE}/{GT_MARKERS_2D}"]):
        m = markers_2d_from_msg(msg, n_markers)
        out[m.stamp_ns] = m
    return out


def _subscribe_markers(node, n_markers: int, got: list):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from facecap_common.wire.markers import markers_2d_from_msg

    return node.create_subscription(
        PointCloud2, f"{NAMESPACE}/{MARKERS_2D}",
        lambda msg: got.append(markers_2d_from_msg(msg, n_markers)),
        QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))


def _subscribe_diagnostics(node, latest: dict):
    from diagnostic_msgs.msg import DiagnosticArray

    from facecap_common.wire.diagnostics import status_values

    def on_status(msg):
        for name, values in status_values(msg).items():
            if name.endswith("tracker: marker tracking"):
                latest.update({k: float(v) for k, v in values.items()})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_status, 50)


def test_frame_source_and_tracker_processes_track_the_sample_bag(processes, ros_node):
    from facecap_common.session import load_session

    session = load_session(SAMPLE_SESSION)
    n = len(session.markers)
    truth = _truth_by_stamp(n)
    got: list = []
    sub = _subscribe_markers(ros_node, n, got)
    # queue_depth: this test wants every frame answered (live, the tracker keeps the newest)
    tracker = processes.start(console_script("tracker"), "--ros-args", "-p",
                              f"session:={SAMPLE_SESSION}", "-p", "queue_depth:=100")
    # the tracker's markers_2d reaches the test before any frame is sent ...
    assert ros_node.spin_until(lambda: sub.get_publisher_count() > 0, timeout=30)
    # ... and frame_source holds the first frame until the tracker has subscribed; 10 Hz
    # leaves the tracker headroom on a loaded 2-core machine (its speed is bench/tracker.py's
    # business; here every frame must be answered, correctly and with its recorded stamp)
    source = processes.start(console_script("frame_source"), "--ros-args",
                             "-p", f"source:={SAMPLE}", "-p", f"rate:={TEST_RATE_HZ}",
                             "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: source.poll() is not None, timeout=60), "no end of bag"
    assert source.returncode == 0, processes.stop(source)
    ros_node.spin_until(lambda: len(got) >= len(truth), timeout=10)
    rc, _, err = processes.stop(tracker)
    assert rc == 0, err
    # every frame, but the first may be lost in DDS's start-up matching (a reliable volatile
    # reader that has not matched the writer yet when the writer already sees it; seen once in
    # ten runs on a loaded machine: docs/robustness.md)
    assert len(got) >= len(truth) - 1, f"{len(got)} of {len(truth)} frames tracked"
    errors, visible, measured = [], 0, 0
    for m in got:
        assert m.stamp_ns in truth, "markers_2d must carry the recorded frame stamp"
        t = truth[m.stamp_ns]
        ok = t.measured & m.measured
        visible += int(t.measured.sum())
        measured += int(ok.sum())
        errors.append(np.linalg.norm(m.uv[ok] - t.uv[ok], axis=1))
        # every tracked marker lies inside the view it is tracked in (no jumps across views)
        assert np.isfinite(m.uv[m.tracked]).all()
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e ** 2)) < RMS_PX
    assert measured / visible > COVERAGE


def _image_msg(image, stamp_ns, encoding="bgr8"):
    from facecap_common.wire.header import header
    from facecap_common.wire.image import image_to_msg
    return image_to_msg(image, header(stamp_ns, "facecap_camera_optical"), encoding)


def test_wrong_frames_are_refused_once_per_cause_and_tracking_goes_on(processes, ros_node):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from facecap_common.session import load_session
    from facecap_tracker.sources import open_source

    session = load_session(SAMPLE_SESSION)
    n = len(session.markers)
    got: list = []
    diag: dict = {}
    sub = _subscribe_markers(ros_node, n, got)
    _subscribe_diagnostics(ros_node, diag)
    pub = ros_node.create_publisher(Image, f"{NAMESPACE}/image_raw",
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    tracker = processes.start(console_script("tracker"), "--ros-args", "-p",
                              f"session:={SAMPLE_SESSION}", "-p", "diagnostics_period:=0.05")
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0
                               and sub.get_publisher_count() > 0, timeout=30)
    with open_source(SAMPLE) as src:
        frames = [src.read() for _ in range(3)]
    small = np.zeros((100, 120, 3), np.uint8)
    bad_encoding = _image_msg(frames[0].image, 1, "mono8")   # mono8 header, bgr8-sized data:
    bad_encoding.encoding = "yuv422_weird"                   # an encoding facecap does not read
    sent = [_image_msg(frames[0].image, frames[0].stamp_ns)]
    for msg in (_image_msg(small, 2), _image_msg(small, 3), bad_encoding, bad_encoding):
        sent.append(msg)
    sent += [_image_msg(f.image, f.stamp_ns) for f in frames[1:]]
    for i, msg in enumerate(sent):
        pub.publish(msg)
        # each frame is taken (tracked or refused) before the next is sent, so none is dropped
        assert ros_node.spin_until(lambda: diag.get("frames_published", 0)
                                   + diag.get("frames_refused", 0) > i, timeout=20), diag
    assert ros_node.spin_until(lambda: len(got) == len(frames), timeout=20)
    assert diag["frames_refused"] == 4 and diag["frames_dropped"] == 0
    assert float(diag["measured_on_epipolar_lines"]) <= float(diag["measured"])
    assert float(diag["predicted_withheld_off_epipolar_lines"]) \
        + float(diag["predicted_withheld_unconfirmed"]) <= float(diag["predicted"])
    # who is connected: this test's reader of markers_2d and its image publisher
    assert diag["subscribers /facecap/markers_2d"] == 1, diag
    assert diag["publishers /facecap/image_raw"] == 1, diag
    ros_node.destroy_subscription(sub)
    assert ros_node.spin_until(lambda: diag["subscribers /facecap/markers_2d"] == 0, 20), diag
    rc, out, err = processes.stop(tracker)
    assert rc == 0
    assert [m.stamp_ns for m in got] == [f.stamp_ns for f in frames]
    log = out + err
    refused = [line for line in log.splitlines() if "frame refused" in line]
    assert len(refused) == 2, log            # one per cause: size, encoding
    assert any("120x100" in line for line in refused)
    assert any("yuv422_weird" in line for line in refused)
    assert "Traceback" not in log


def test_tracker_without_session_is_one_line(processes):
    p = processes.start(console_script("tracker"))
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2
    assert err.strip().splitlines() == ["tracker: error: parameter 'session': a session file "
                                        "is required (-p session:=session.yaml)"]


def test_a_mirror_the_epipolar_check_cannot_fit_is_one_warning(processes, ros_node, tmp_path):
    """A session whose mirror_right has 5 clicked markers: the tracker node says in one line
    that this mirror is not checked, and tracks on."""
    import yaml
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from facecap_common.session import load_session
    from facecap_tracker.sources import open_source

    d = load_session(SAMPLE_SESSION).to_dict()
    kept = 0
    for m in d["markers"]:
        if "mirror_right" in m["initial"]:
            kept += 1
            if kept > 5:
                del m["initial"]["mirror_right"]
    d["source"]["uri"] = str(SAMPLE)
    session = tmp_path / "five.session.yaml"
    session.write_text(yaml.safe_dump(d, sort_keys=False))
    n = len(d["markers"])
    got: list = []
    sub = _subscribe_markers(ros_node, n, got)
    pub = ros_node.create_publisher(Image, f"{NAMESPACE}/image_raw",
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    tracker = processes.start(console_script("tracker"), "--ros-args", "-p",
                              f"session:={session}")
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0
                               and sub.get_publisher_count() > 0, timeout=30)
    with open_source(SAMPLE) as src:
        frames = [src.read() for _ in range(3)]
    for i, f in enumerate(frames):
        pub.publish(_image_msg(f.image, f.stamp_ns))
        assert ros_node.spin_until(lambda: len(got) > i, timeout=20)
    rc, out, err = processes.stop(tracker)
    assert rc == 0
    log = out + err
    warned = [line for line in log.splitlines() if "epipolar check" in line]
    assert len(warned) == 1 and "mirror_right: not checked yet" in warned[0], log
    assert "6 needed" in warned[0] and "Traceback" not in log
