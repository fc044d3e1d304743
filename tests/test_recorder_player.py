"""recorder / player as real processes: play a bag, record it again, compare; bad bags."""
from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import console_script
from facecap_common.bag import BagReader, BagWriter
from facecap_common.qos import IMAGE_QOS, LATCHED_QOS
from facecap_common.wire.header import header
from facecap_common.wire.image import image_to_msg
from facecap_common.wire.pose import pose_to_msg

T0 = 1_700_000_000_000_000_000
FRAMES = 20
PERIOD_NS = 50_000_000  # 20 Hz: the bag lasts 0.95 s


@pytest.fixture
def bag(tmp_path):
    from sensor_msgs.msg import CameraInfo
    path = tmp_path / "in.mcap"
    rng = np.random.default_rng(7)
    with BagWriter(path) as w:
        info = CameraInfo()
        info.header = header(T0, "cam")
        info.width, info.height = 160, 120
        info.k = np.array([100.0, 0, 80, 0, 100.0, 60, 0, 0, 1])
        w.write("/facecap/camera_info", info, T0, T0, qos=LATCHED_QOS)
        for i in range(FRAMES):
            t = T0 + i * PERIOD_NS
            img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
            w.write("/facecap/image_raw", image_to_msg(img, header(t, "cam")), t + 1, t,
                    qos=IMAGE_QOS)
            w.write("/facecap/head_pose", pose_to_msg(np.eye(3), [i, 0, 0], header(t, "head")),
                    t + 2, t)
    return path


def _by_topic(reader: BagReader, topics=None):
    out = {}
    for m in reader.raw_messages(topics):
        out.setdefault(m.topic, []).append(m)
    return out


def _wait(proc, timeout):
    try:
        proc.wait(timeout=timeout)
    except Exception:
        pytest.fail(f"{proc.args[0]} did not finish within {timeout} s")


def test_play_then_record_reproduces_the_bag(bag, tmp_path, processes):
    out = tmp_path / "out.mcap"
    recorder = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}")
    player = processes.start(console_script("player"), "--ros-args", "-p", f"bag:={bag}",
                             "-p", "rate:=1.0")
    _wait(player, 30)
    rc, _, perr = processes.stop(player)
    assert rc == 0, perr
    time.sleep(0.3)
    rc, _, rerr = processes.stop(recorder)
    assert rc == 0, rerr
    assert "Traceback" not in rerr + perr

    original, recorded = BagReader(bag), BagReader(out)
    assert recorded.topics() == original.topics()
    assert recorded.message_counts() == original.message_counts()
    want, got = _by_topic(original), _by_topic(recorded)
    for topic in want:
        # same CDR in the same order (DDS may append up to 3 alignment bytes, flagged in the
        # encapsulation options); publish_time = header stamp; log_time = receive time
        assert [m.data[:len(w.data)] for m, w in zip(got[topic], want[topic])] == \
            [w.data for w in want[topic]], topic
        assert [m.publish_time_ns for m in got[topic]] == [m.publish_time_ns for m in want[topic]]
    for topic in want:
        assert [m.msg for m in recorded.messages([topic])] == \
            [m.msg for m in original.messages([topic])]
    # across topics, frames arrive in order (messages of one frame 1 ns apart may swap)
    stamps = [m.publish_time_ns for m in recorded.raw_messages()]
    assert stamps == sorted(stamps)
    # real-time replay: the received frames span the bag's duration
    stamps = [m.log_time_ns for m in got["/facecap/image_raw"]]
    span = (stamps[-1] - stamps[0]) / 1e9
    assert 0.8 < span < 1.5, span
    assert np.all(np.diff(stamps) > 20_000_000)  # not bunched up
    # the recorder stored the QoS the player offered (restored from the original bag)
    (cam,) = recorded.qos_profiles("/facecap/camera_info")
    assert (cam.reliability.name, cam.durability.name) == ("RELIABLE", "TRANSIENT_LOCAL")
    (img,) = recorded.qos_profiles("/facecap/image_raw")
    assert (img.reliability.name, img.durability.name) == ("RELIABLE", "VOLATILE")


def test_cli_filtered_fast_play_from_an_offset(bag, tmp_path, processes):
    out = tmp_path / "part.mcap"
    facecap = console_script("facecap")
    topics = ["/facecap/head_pose", "/facecap/camera_info"]
    recorder = processes.start(facecap, "record", "-o", out, *topics)
    t = time.monotonic()
    player = processes.start(facecap, "play", bag, "--rate", "2", "--start-offset", "0.5",
                             "--topics", *topics)
    _wait(player, 30)
    elapsed = time.monotonic() - t
    rc, _, perr = processes.stop(player)
    assert rc == 0, perr
    time.sleep(0.3)
    rc, _, rerr = processes.stop(recorder)
    assert rc == 0, rerr

    recorded = BagReader(out)
    assert recorded.topics() == {"/facecap/camera_info": "sensor_msgs/msg/CameraInfo",
                                 "/facecap/head_pose": "geometry_msgs/msg/PoseStamped"}
    # the latched camera_info from before the offset comes first, then frames 10..19
    msgs = list(recorded.messages())
    assert msgs[0].topic == "/facecap/camera_info" and msgs[0].msg.width == 160
    poses = [m for m in msgs if m.topic == "/facecap/head_pose"]
    assert [m.msg.pose.position.x for m in poses] == [float(i) for i in range(10, FRAMES)]
    span = (poses[-1].log_time_ns - poses[0].log_time_ns) / 1e9
    assert 0.15 < span < 0.4, span  # 0.45 s of bag at rate 2
    assert elapsed < 15


@pytest.mark.parametrize("content, problem", [
    (b"definitely not an mcap file\n" * 50, "not an MCAP file"),
    (b"\x89MCAP0\r\n" + bytes(200), "truncated"),
    (None, "No such file"),
])
def test_player_refuses_bad_bags(tmp_path, processes, content, problem):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    player = processes.start(console_script("player"), "--ros-args", "-p", f"bag:={path}")
    _wait(player, 20)
    rc, out, err = processes.stop(player)
    assert rc != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("player: error:") and str(path) in lines[0] and problem in lines[0]
    assert "Traceback" not in err + out


def test_cli_play_truncated_recording(bag, tmp_path, processes):
    cut = tmp_path / "cut.mcap"
    data = bag.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # a recorder that was killed
    player = processes.start(console_script("facecap"), "play", cut)
    _wait(player, 20)
    rc, _, err = processes.stop(player)
    assert rc == 2
    assert err.strip().splitlines() == [
        f"player: error: bag '{cut}': truncated: no MCAP footer at the end (the recording was "
        f"not closed cleanly)"]


def test_recorder_refuses_unwritable_output(tmp_path, processes):
    out = tmp_path / "missing_dir" / "out.mcap"
    recorder = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}")
    _wait(recorder, 20)
    rc, _, err = processes.stop(recorder)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("recorder: error: cannot write bag"), err
