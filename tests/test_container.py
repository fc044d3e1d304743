"""Nodes composed in one process: the in-process stage topics (facecap_common.intra) and the
``container`` executable running the processing chain on bags/sample.mcap over real DDS."""
from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
import yaml

from conftest import REPO, console_script
from output_lines import OutputLines

SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_FRAMES = 75


def test_a_local_subscription_gets_the_publishers_bytes_and_dds_still_gets_them(ros_node):
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2

    from facecap_common import intra

    table = intra.LocalTopics()                 # this test's own, not the process's
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    producer = rclpy.create_node("producer", namespace="/facecap", context=ros_node.context)
    consumer = rclpy.create_node("consumer", namespace="/facecap", context=ros_node.context)
    try:
        local: list = []
        remote: list = []
        pub = intra.create_publisher(producer, PointCloud2, "stage_topic", qos, table=table)
        sub = intra.create_subscription(consumer, PointCloud2, "stage_topic", local.append, qos,
                                        table=table)
        assert isinstance(sub, intra.LocalSubscription)
        assert sub.topic_name == pub.topic_name == "/facecap/stage_topic"
        # a topic nobody in the process publishes is a DDS subscription
        other = intra.create_subscription(consumer, PointCloud2, "not_local", local.append, qos,
                                          table=table)
        assert not isinstance(other, intra.LocalSubscription)
        ros_node.create_subscription(PointCloud2, "/facecap/stage_topic", remote.append, qos,
                                     raw=True)
        assert ros_node.spin_until(lambda: pub.get_subscription_count() == 2, 10)  # 1 + 1 DDS
        msg = PointCloud2()
        msg.header.frame_id = "facecap_camera_optical"
        data = serialize_message(msg)
        pub.publish(data)
        assert len(local) == 1 and local[0] is data      # at once, the same object: no copy
        assert ros_node.spin_until(lambda: remote, 10) and remote[0] == data
        intra.destroy_local(sub)
        pub.publish(data)
        assert len(local) == 1 and table.count(pub.topic_name) == 0
    finally:
        producer.destroy_node()
        consumer.destroy_node()


def _session(tmp_path):
    """The sample's session as the node e2e test takes it: planes from 15 frames, the ruler's
    outer pair as a third ruler, the source naming the bag (the tracker starts at the clicks)."""
    data = yaml.safe_load((REPO / "bags" / "sample.session.yaml").read_text())
    data["rulers"].append({"markers": ["ruler_left", "ruler_right"], "length_mm": 80.0})
    data["reconstruction"] = {"plane_frames": 15}
    data["source"]["uri"] = str(SAMPLE)
    path = tmp_path / "session.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_the_composed_chain_runs_the_sample_in_one_process(tmp_path, processes, ros_node):
    """frame_source, tracker, reconstructor and animator in one ``container`` process: every
    stage topic still reaches a DDS subscriber (the test), every frame is tracked and animated,
    markers_3d lie on the bag's ground truth by stamp, and SIGINT stops it with exit 0."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2

    from facecap_common.qos import IMAGE_QOS
    from facecap_common.session import load_session
    from facecap_common.wire.markers import markers_3d_stage_from_msg
    from geometry_support import bag_truth_3d

    session = _session(tmp_path)
    n = len(load_session(session).markers)
    ns = "/facecap"
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({
        f"{ns}/frame_source": {"ros__parameters": {
            "session": str(session), "rate": "realtime",
            "wait_for_subscribers": 2}},        # the composed tracker and this test
        f"{ns}/tracker": {"ros__parameters": {"session": str(session), "queue_depth": 100}},
        f"{ns}/reconstructor": {"ros__parameters": {"session": str(session)}},
        f"{ns}/animator": {"ros__parameters": {"session": str(session)}}}))
    reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    got: dict[str, dict] = {"markers_2d": {}, "markers_3d": {}, "face_mesh/vertices": {}}
    for topic, stamps in got.items():
        ros_node.create_subscription(
            PointCloud2, f"{ns}/{topic}",
            lambda m, s=stamps: s.__setitem__(m.header.stamp.sec * 10**9
                                              + m.header.stamp.nanosec, m), reliable)
    frames: list[bytes] = []                     # the frames stay on DDS too (raw: cheap)
    ros_node.create_subscription(Image, f"{ns}/image_raw", frames.append, IMAGE_QOS, raw=True)
    p = processes.start(console_script("container"), "animator", "reconstructor", "tracker",
                        "frame_source", "--ros-args", "--params-file", params,
                        stderr=subprocess.STDOUT)
    out = OutputLines(p.stdout)
    done = lambda: len(got["face_mesh/vertices"]) >= SAMPLE_FRAMES   # noqa: E731
    assert ros_node.spin_until(done, 120), out.text()
    # the three stage inputs came in-process (built producers first, whatever the order named)
    local = [line for line in out.lines
             if "in-process from this process's publisher" in (line or "")]
    assert {re.search(r"(/facecap/\S+): in-process", line).group(1) for line in local} == {
        "/facecap/image_raw", "/facecap/markers_2d", "/facecap/facial_motion"}, out.text()
    out.wait_for(r"frame_source has finished; the other nodes of this process keep running", 10)
    assert p.poll() is None                      # the stages go on after the file's end
    truth = bag_truth_3d(SAMPLE, n)
    assert set(got["markers_2d"]) == set(truth)              # every frame, recorded stamps
    assert len(frames) == SAMPLE_FRAMES
    assert set(got["face_mesh/vertices"]) == set(got["markers_3d"]) == set(truth)
    errs = np.concatenate([np.linalg.norm(markers_3d_stage_from_msg(m, n).xyz_m - truth[s],
                                          axis=1) for s, m in got["markers_3d"].items()])
    rms_mm = 1000.0 * np.sqrt(np.nanmean(errs ** 2))
    print(f"composed: {np.isfinite(errs).sum()} points, RMS {rms_mm:.2f} mm")
    assert rms_mm < 3.0
    p.send_signal(2)                             # SIGINT, as a user or the launcher stops it
    assert p.wait(timeout=30) == 0, out.text()
    out.join(5)
    summaries = [line for line in out.lines
                 if re.search(r"\d+ inputs, \d+ published", line or "")]
    assert len(summaries) == 3, out.text()      # each stage node said what it did
    assert "Traceback" not in out.text()


@pytest.mark.parametrize("args, message", [
    ((), "usage: container NODE"),
    (("tracker", "trakcer"), "unknown node 'trakcer'"),
    (("tracker", "tracker"), "a node is named twice"),
])
def test_bad_container_arguments_are_one_line(args, message):
    r = subprocess.run([str(console_script("container")), *args], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    text = (r.stdout + r.stderr).strip()
    assert message in text and "Traceback" not in text, text
    if args:
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("container: "
                                                                                "error: ")


def test_a_composed_node_refusing_its_parameters_is_one_line_and_exit_2(tmp_path, ros_env):
    """The second node named cannot be built (no session): one line naming the parameter, and
    the node built before it is destroyed cleanly (no traceback, no abort)."""
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"/facecap/frame_source": {"ros__parameters": {
        "source": str(SAMPLE)}}}))
    r = subprocess.run([str(console_script("container")), "frame_source", "tracker",
                        "--ros-args", "--params-file", str(params)], env=ros_env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("container: error:")]
    assert errors == ["container: error: parameter 'session': a session file is required "
                      "(-p session:=session.yaml)"], r.stderr
    assert "Traceback" not in r.stdout + r.stderr and "terminate called" not in r.stderr
