"""The recorder writes from a bounded queue on its own thread (issue 9, part 2).

A burst faster than real time (a second of 1080p frames, plus per-frame stage messages on four
topics, published back to back) lands in the bag whole at the default queue bound: every message
by topic and stamp. With the smallest bound (1 MiB, less than one 1080p frame) every frame is
dropped and counted, in /diagnostics and in the summary line, while the small stage messages are
still recorded. The recorder is a real process; the burst comes from the test's node.
"""
from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from conftest import REPO, console_script

SAMPLE = REPO / "bags" / "sample.mcap"
FRAMES = 30                      # one second of 1080p30
WIDTH, HEIGHT = 1920, 1080
NS = "/facecap"
STAGE_TOPICS = {                 # topic -> ground-truth topic of the sample whose message it carries
    f"{NS}/markers_2d": f"{NS}/ground_truth/markers_2d",
    f"{NS}/markers_3d": f"{NS}/ground_truth/markers_3d",
    f"{NS}/facial_motion": f"{NS}/ground_truth/markers_3d",
    f"{NS}/head_pose": f"{NS}/ground_truth/head_pose",
}
IMAGE_TOPIC = f"{NS}/image_raw"
T0_NS = 1_700_000_000 * 10**9
PERIOD_NS = 33_333_333


@pytest.fixture(scope="module")
def burst():
    """(frame bytes of a 1080p bgr8 image upscaled from the sample, {topic: stage message})."""
    from facecap_common.bag import BagReader

    reader = BagReader(SAMPLE)
    stage = {}
    for m in reader.messages([f"{NS}/image_raw/compressed", *STAGE_TOPICS.values()]):
        stage.setdefault(m.topic, m.msg)
    jpeg = stage.pop(f"{NS}/image_raw/compressed")
    image = cv2.imdecode(np.frombuffer(bytes(jpeg.data), np.uint8), cv2.IMREAD_COLOR)
    frame = cv2.resize(image, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
    return frame.tobytes(), {t: stage[gt] for t, gt in STAGE_TOPICS.items()}


def _record_burst(processes, ros_node, tmp_path, burst, *params):
    """Start a recorder of every /facecap topic, publish the burst once it subscribed, wait until
    its diagnostics say it received every message, stop it (SIGINT); returns (bag path, the last
    status values before SIGINT, the recorder's stderr)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from facecap_common.node import wait_for_acks
    from facecap_common.wire.diagnostics import status_values

    out = tmp_path / "burst.mcap"
    log = tmp_path / "recorder.log"
    with open(log, "w") as f:
        rec = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}",
                              "-p", "diagnostics_period:=0.2", *params, stderr=f)
    # every message of the burst stays in the writers' history until acknowledged
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=FRAMES,
                          reliability=ReliabilityPolicy.RELIABLE)
    data, stage = burst
    pubs = {IMAGE_TOPIC: ros_node.create_publisher(Image, IMAGE_TOPIC, keep_all)}
    for topic, msg in stage.items():
        pubs[topic] = ros_node.create_publisher(type(msg), topic, keep_all)
    statuses = []
    ros_node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
        v for k, v in status_values(m).items() if k.startswith("/recorder")), 50)
    assert ros_node.spin_until(lambda: all(p.get_subscription_count() > 0
                                           for p in pubs.values()), 30), \
        f"the recorder did not subscribe to every topic:\n{log.read_text()}"

    image = Image(height=HEIGHT, width=WIDTH, encoding="bgr8", step=WIDTH * 3)
    image.data = data          # bytes: assigning them is cheap, a numpy array is not
    image.header.frame_id = "facecap_camera_optical"
    for i in range(FRAMES):    # back to back: far faster than 30 Hz
        stamp = T0_NS + i * PERIOD_NS
        t = Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
        image.header.stamp = t
        pubs[IMAGE_TOPIC].publish(image)
        for topic, msg in stage.items():
            msg.header.stamp = t
            pubs[topic].publish(msg)
    assert wait_for_acks(list(pubs.values()), 60), "the recorder did not acknowledge the burst"
    total = FRAMES * len(pubs)

    def taken():   # every message taken from DDS into the queue (written or dropped there)
        return statuses and int(statuses[-1]["messages_received"]) >= total
    assert ros_node.spin_until(taken, 60), f"{statuses[-1:]}\n{log.read_text()}"
    # SIGINT now: what is still queued must be written before the bag is closed
    print(f"queue at SIGINT: {statuses[-1]['queue_mb']} MB, "
          f"{total - int(statuses[-1]['messages_written']) - int(statuses[-1]['messages_dropped'])}"
          f" messages to write; peak "
          f"{statuses[-1]['queue_peak_mb']} MB")
    rc, _, _ = processes.stop(rec)
    err = log.read_text()
    assert rc == 0, err
    return out, statuses[-1], err


def _summary(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("recorder: ")]
    assert len(lines) == 1, err
    return lines[0]


def _stamps(out) -> dict[str, list[int]]:
    from facecap_common.bag import BagReader

    stamps: dict[str, list[int]] = {}
    for m in BagReader(out).raw_messages():
        stamps.setdefault(m.topic, []).append(m.publish_time_ns)
    return stamps


def test_burst_of_1080p_and_stage_topics_is_recorded_whole(processes, ros_node, tmp_path, burst):
    """SIGINT as soon as everything was received: the queue is usually not empty yet (the
    writer compresses ~40-120 ms per 1080p frame on a busy 2-core machine), and is drained
    into the bag before it closes. drain_timeout is raised from its 3 s default so that a loaded
    machine cannot turn this into a test of the timeout (processes.stop waits 10 s)."""
    out, status, err = _record_burst(processes, ros_node, tmp_path, burst,
                                     "-p", "drain_timeout:=8.0")
    want = [T0_NS + i * PERIOD_NS for i in range(FRAMES)]
    stamps = _stamps(out)
    assert set(stamps) == {IMAGE_TOPIC, *STAGE_TOPICS}
    for topic, got in stamps.items():
        assert sorted(got) == want, topic            # every message, by topic and stamp
    assert status["messages_dropped"] == "0", status
    total = FRAMES * (1 + len(STAGE_TOPICS))
    assert _summary(err) == f"recorder: wrote {total} messages to {out}"


def test_tiny_queue_drops_and_counts(processes, ros_node, tmp_path, burst):
    out, status, err = _record_burst(processes, ros_node, tmp_path, burst, "-p",
                                     "queue_size_mb:=1.0")
    # a 6 MB frame never fits in a 1 MiB queue: each one is dropped; stage messages still fit
    assert status["messages_dropped"] == str(FRAMES), status
    assert status[f"dropped {IMAGE_TOPIC}"] == str(FRAMES), status
    stamps = _stamps(out)
    assert IMAGE_TOPIC not in stamps
    for topic in STAGE_TOPICS:
        assert len(stamps[topic]) == FRAMES, topic
    summary = _summary(err)
    assert re.fullmatch(rf"recorder: wrote {FRAMES * len(STAGE_TOPICS)} messages to \S+, "
                        rf"{FRAMES} dropped \(write queue of 1 MiB full\)", summary), summary
    assert err.count("write queue full") == 1, err   # logged once, then counted


def test_drain_timeout_bounds_the_close_and_counts_what_was_left(processes, ros_node, tmp_path,
                                                                  burst):
    """drain_timeout 0: SIGINT closes the bag at once; what was still queued is counted in the
    summary, and the bag holds exactly the rest (a valid, closed file)."""
    from facecap_common.bag import BagReader

    out, status, err = _record_burst(processes, ros_node, tmp_path, burst,
                                     "-p", "drain_timeout:=0.0")
    summary = _summary(err)
    m = re.fullmatch(r"recorder: wrote (\d+) messages to \S+?(?:, (\d+) received but not "
                     r"written \(the writing stopped, or drain_timeout 0 s ran out\))?", summary)
    assert m, summary
    written, left = int(m[1]), int(m[2] or 0)
    total = FRAMES * (1 + len(STAGE_TOPICS))
    assert written + left == total, summary
    assert BagReader(out).message_count == written
    print(f"left in the queue at SIGINT: {left} of {total}")
