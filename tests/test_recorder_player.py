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


def _start_recorder(processes, log, *cmd):
    """A recorder whose stderr goes to the file ``log`` (read while it runs)."""
    with open(log, "w") as f:
        return processes.start(*cmd, stderr=f)


def _stop_recorder_when_done(processes, recorder, log, topics, timeout=20.0) -> str:
    """Once the recorder saw the last publisher of every topic leave (the player exits only after
    its reliable subscribers acknowledged everything), stop it; returns its stderr."""
    want = [f"{t}: no publisher left" for t in topics]
    deadline = time.monotonic() + timeout
    while not all(w in log.read_text() for w in want) and time.monotonic() < deadline:
        if recorder.poll() is not None:
            break
        time.sleep(0.05)
    rc, _, _ = processes.stop(recorder)
    err = log.read_text()
    assert rc == 0, err
    missing = [w for w in want if w not in err]
    assert not missing, f"recorder never logged {missing}\n{err}"
    return err


def test_play_then_record_reproduces_the_bag(bag, tmp_path, processes):
    out, log = tmp_path / "out.mcap", tmp_path / "recorder.log"
    recorder = _start_recorder(processes, log, console_script("recorder"), "--ros-args",
                               "-p", f"output:={out}")
    player = processes.start(console_script("player"), "--ros-args", "-p", f"bag:={bag}",
                             "-p", "rate:=1.0")
    _wait(player, 30)
    rc, _, perr = processes.stop(player)
    assert rc == 0, perr
    rerr = _stop_recorder_when_done(processes, recorder, log, BagReader(bag).topics())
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
    # not bunched up: the typical spacing is the recorded one (single gaps vary under load)
    assert np.median(np.diff(stamps)) == pytest.approx(PERIOD_NS, rel=0.3)
    # the recorder stored the QoS the player offered (restored from the original bag)
    (cam,) = recorded.qos_profiles("/facecap/camera_info")
    assert (cam.reliability.name, cam.durability.name) == ("RELIABLE", "TRANSIENT_LOCAL")
    (img,) = recorded.qos_profiles("/facecap/image_raw")
    assert (img.reliability.name, img.durability.name) == ("RELIABLE", "VOLATILE")


def test_cli_filtered_fast_play_from_an_offset(bag, tmp_path, processes):
    out, log = tmp_path / "part.mcap", tmp_path / "recorder.log"
    facecap = console_script("facecap")
    topics = ["/facecap/head_pose", "/facecap/camera_info"]
    recorder = _start_recorder(processes, log, facecap, "record", "-o", out, *topics)
    t = time.monotonic()
    player = processes.start(facecap, "play", bag, "--rate", "2", "--start-offset", "0.5",
                             "--topics", *topics)
    _wait(player, 30)
    elapsed = time.monotonic() - t
    rc, _, perr = processes.stop(player)
    assert rc == 0, perr
    _stop_recorder_when_done(processes, recorder, log, topics)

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
        f"not closed cleanly); recover its complete chunks with: facecap bag recover {cut} "
        f"-o FIXED.mcap"]


def test_recorder_refuses_unwritable_output(tmp_path, processes):
    out = tmp_path / "missing_dir" / "out.mcap"
    recorder = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}")
    _wait(recorder, 20)
    rc, _, err = processes.stop(recorder)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("recorder: error: cannot write bag"), err


# -------------------------------------------------------------------------- bad parameters
def _usage_error(processes, name, *params) -> str:
    p = processes.start(console_script(name), "--ros-args",
                        *[a for kv in params for a in ("-p", kv)])
    _wait(p, 20)
    rc, out, err = processes.stop(p)
    assert rc == 2, err
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("value, got", [("5", "5"), ("[1,2]", "[1, 2]"), ("true", "True")])
def test_recorder_topics_of_the_wrong_type(tmp_path, processes, value, got):
    line = _usage_error(processes, "recorder", f"output:={tmp_path / 'o.mcap'}",
                        f"topics:={value}")
    assert line == (f"recorder: error: parameter 'topics': expected a list of strings, "
                    f"got {got}")


def test_recorder_invalid_topic_name(tmp_path, processes):
    line = _usage_error(processes, "recorder", f"output:={tmp_path / 'o.mcap'}",
                        "topics:=['/facecap/ok', 'bad topic!']")
    assert line.startswith("recorder: error: parameter 'topics': invalid topic name "
                           "'bad topic!'"), line


def test_player_topics_of_the_wrong_type_and_invalid_names(bag, processes):
    line = _usage_error(processes, "player", "bag:=x.mcap", "topics:=5")
    assert line == "player: error: parameter 'topics': expected a list of strings, got 5"
    line = _usage_error(processes, "player", f"bag:={bag}", "topics:=['bad topic!']")
    assert line.startswith("player: error: parameter 'topics': invalid topic name "
                           "'bad topic!'"), line


def test_coerce_list_parameter():
    from facecap_common.errors import FacecapError
    from facecap_common.node import coerce_parameter
    assert coerce_parameter("topics", ["/a", "b"], []) == ["/a", "b"]
    assert coerce_parameter("topics", "/a, /b c", []) == ["/a", "/b", "c"]
    assert coerce_parameter("topics", "", []) == []
    for bad in (5, 2.5, True, [1, 2], ["/a", 3]):
        with pytest.raises(FacecapError, match=r"^parameter 'topics': expected a list of "
                                               r"strings, got "):
            coerce_parameter("topics", bad, [])


# -------------------------------------------------------------------------- header stamps
@pytest.mark.parametrize("stamp", [0, 1, 999_999_999, 1_000_000_000, T0 + 123_456_789,
                                   (2**31 - 1) * 1_000_000_000 + 999_999_999])
def test_stamp_from_cdr_matches_rclpy_serialisation(stamp):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from facecap_common.wire.header import stamp_ns_from_cdr

    image = image_to_msg(np.zeros((2, 3, 3), np.uint8), header(stamp, "some_frame"))
    pose = PoseStamped(header=header(stamp, ""))
    for msg in (image, pose, Image(header=header(stamp, "x" * 50))):
        data = serialize_message(msg)
        assert stamp_ns_from_cdr(data) == stamp
        # the same message in big-endian CDR (identifier 0x0000): the stamp fields byte-swapped
        be = bytes([0, 0]) + data[2:4] + data[4:8][::-1] + data[8:12][::-1] + data[12:]
        assert stamp_ns_from_cdr(be) == stamp


def test_stamp_from_cdr_refuses_what_it_cannot_read():
    from facecap_common.wire.header import stamp_ns_from_cdr
    assert stamp_ns_from_cdr(b"") is None
    assert stamp_ns_from_cdr(b"\x00\x01\x00\x00\x01\x00") is None          # too short
    assert stamp_ns_from_cdr(b"\x00\x03\x00\x00" + bytes(8)) is None         # PL_CDR
    negative = b"\x00\x01\x00\x00" + (-5).to_bytes(4, "little", signed=True) + bytes(4)
    assert stamp_ns_from_cdr(negative) is None
