"""frame_source as its own process: every frame delivered in order, stamps, camera_info, exit codes.

Each frame carries its index as a row of black/white blocks, so the subscriber checks order and
content on the received pixels.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from conftest import console_script

W, H, BITS, BLOCK = 160, 120, 8, 16
N_FRAMES = 45


def pattern(i: int) -> np.ndarray:
    img = np.full((H, W, 3), 60, np.uint8)
    img[BLOCK * 2:, :, 2] = (i * 37) % 256
    row = np.repeat(((i >> np.arange(BITS)) & 1) * 255, BLOCK).astype(np.uint8)
    img[:BLOCK, :BITS * BLOCK] = row[None, :, None]
    return img


def decode_index(img: np.ndarray) -> int:
    blocks = img[:BLOCK, :BITS * BLOCK].reshape(BLOCK, BITS, BLOCK, 3).mean(axis=(0, 2, 3))
    return int(((blocks > 127) << np.arange(BITS)).sum())


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(N_FRAMES):
        cv2.imwrite(str(d / f"f{i:03d}.png"), pattern(i))
    return d


@pytest.fixture
def camera_yaml(tmp_path):
    from facecap_common.camera import CameraIntrinsics
    cam = CameraIntrinsics.from_focal(W, H, 210.0, 211.0, 79.5, 59.5, D=[0.1, -0.05, 0, 0, 0])
    path = tmp_path / "camera_info.yaml"
    cam.save(path)
    return path, cam


def subscribe(node, ns="/facecap", camera_info=True):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image

    from facecap_common import topics
    from facecap_common.wire.header import stamp_ns
    from facecap_common.wire.image import image_from_msg

    got = {"images": [], "infos": []}

    def on_image(msg):
        got["images"].append((time.time_ns(), stamp_ns(msg.header), msg.header.frame_id,
                              decode_index(image_from_msg(msg)), msg.width, msg.height))

    def on_info(msg):
        got["infos"].append((stamp_ns(msg.header), np.asarray(msg.k, float).reshape(3, 3),
                             np.asarray(msg.d, float), msg.width, msg.height))

    if camera_info:
        node.create_subscription(CameraInfo, f"{ns}/camera_info", on_info,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
    node.create_subscription(Image, f"{ns}/{topics.IMAGE_RAW}", on_image,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    return got


def test_every_frame_in_order_with_stamps_and_camera_info(processes, ros_node, folder,
                                                          camera_yaml):
    cam_path, cam = camera_yaml
    got = subscribe(ros_node)
    p = processes.start(console_script("frame_source"), "--ros-args",
                        "-p", f"source:={folder}", "-p", "rate:=30.0",
                        "-p", "wait_for_subscribers:=1", "-p", f"camera_info_url:={cam_path}")
    t0 = time.monotonic()
    # the source exits only once its reliable subscribers acknowledged every frame
    ros_node.spin_until(lambda: p.poll() is not None and len(got["images"]) >= N_FRAMES,
                        timeout=25)
    rc, out, err = processes.stop(p)
    assert rc == 0, err
    images = got["images"]
    assert len(images) == N_FRAMES, f"received {len(images)} of {N_FRAMES} frames\n{err}"
    recv, stamps, frame_ids, idx, widths, heights = map(np.array, zip(*images))
    assert list(idx) == list(range(N_FRAMES))
    assert set(frame_ids) == {"facecap_camera_optical"}
    assert set(widths) == {W} and set(heights) == {H}
    assert np.all(np.diff(stamps) > 0)
    # publish-time stamps: close to the receive time (same host clock)
    latency_ms = (recv - stamps) / 1e6
    assert np.all(latency_ms > -1.0) and np.median(latency_ms) < 50, latency_ms
    # paced at 30 Hz on absolute deadlines: never early, the typical period is 1/30 s
    _assert_paced(stamps, 30.0)
    assert time.monotonic() - t0 < 20
    # camera_info: same stamps as the images, the calibrated K and D
    infos = got["infos"]
    assert len(infos) >= N_FRAMES - 1, f"{len(infos)} camera_info messages"
    info_stamps = [s for s, *_ in infos]
    assert set(info_stamps) <= set(stamps.tolist()) and info_stamps[-1] == stamps[-1]
    for _, K, D, w, h in infos:
        np.testing.assert_allclose(K, cam.K)
        np.testing.assert_allclose(D, cam.D)
        assert (w, h) == (W, H)
    assert "published 45 frames" in err
    assert "Traceback" not in err


def test_namespace_remap_start_frame_and_max_frames(processes, ros_node, folder):
    got = subscribe(ros_node, ns="/rig2", camera_info=False)
    p = processes.start(console_script("frame_source"), "--ros-args", "-r", "__ns:=/rig2",
                        "-p", f"source:={folder}", "-p", "rate:=max", "-p", "start_frame:=40",
                        "-p", "loop:=true", "-p", "max_frames:=8",
                        "-p", "wait_for_subscribers:=1", "-p", "frame_id:=cam_b")
    ros_node.spin_until(lambda: p.poll() is not None and len(got["images"]) >= 8, timeout=20)
    rc, out, err = processes.stop(p)
    assert rc == 0, err
    assert [i[3] for i in got["images"]] == [40, 41, 42, 43, 44, 40, 41, 42]
    assert {i[2] for i in got["images"]} == {"cam_b"}
    assert "no camera_info_url" in err              # warned: nothing to publish on camera_info


def _assert_paced(stamps, hz: float) -> None:
    """Frames released on absolute deadlines at ``hz``: the run is never shorter than the schedule
    (no frame early), its typical period is 1/hz; a loaded machine only makes single frames late
    (each re-anchors the schedule), so the total is bounded loosely from above."""
    stamps = np.asarray(stamps, dtype=np.int64)
    n = len(stamps) - 1
    span = (stamps[-1] - stamps[0]) / 1e9
    assert span >= n / hz - 0.005, span
    assert span < 2.0 * n / hz + 0.5, span
    assert np.median(np.diff(stamps)) / 1e9 == pytest.approx(1 / hz, rel=0.2)


def test_video_file_source(processes, ros_node, tmp_path):
    path = tmp_path / "clip.mkv"
    n = 40
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 50.0, (W, H))
    for i in range(n):
        w.write(pattern(i))
    w.release()
    got = subscribe(ros_node, camera_info=False)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={path}",
                        "-p", "wait_for_subscribers:=1")           # rate realtime: 50 fps file
    ros_node.spin_until(lambda: p.poll() is not None and len(got["images"]) >= n, timeout=20)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    stamps = np.array([i[1] for i in got["images"]])
    assert [i[3] for i in got["images"]] == list(range(n))
    _assert_paced(stamps, 50.0)


def _one_line_error(processes, *params, expect: str):
    p = processes.start(console_script("frame_source"), "--ros-args",
                        *[a for kv in params for a in ("-p", kv)])
    try:
        out, err = p.communicate(timeout=8)
    except subprocess.TimeoutExpired:
        pytest.fail("frame_source did not exit within 8 s on bad input")
    rc = p.returncode
    assert rc != 0
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("frame_source: error: ") and expect in lines[0], lines[0]
    return lines[0]


def test_missing_device_is_one_line(processes):
    line = _one_line_error(processes, "source:=/dev/video99", expect="/dev/video99")
    assert line == "frame_source: error: /dev/video99: no such video device"


def test_corrupt_file_is_one_line(processes, tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(os.urandom(40_000))
    _one_line_error(processes, f"source:={bad}", expect=f"{bad}: not a decodable video")


def test_bad_parameter_is_one_line(processes, folder):
    _one_line_error(processes, f"source:={folder}", "rate:=fast", expect="parameter 'rate'")


def test_session_gives_source_camera_and_defaults(processes, ros_node, folder, tmp_path):
    """source.uri relative to the session file; camera_info and frame_id from `camera`; rate and
    start_frame from `source`; a command-line parameter overrides the session (start_frame)."""
    import yaml
    from conftest import REPO
    session = yaml.safe_load((REPO / "docs" / "session.example.yaml").read_text())
    session["camera"]["frame_id"] = "session_cam"
    session["source"] = {"uri": "frames", "rate": 60, "loop": False, "start_frame": 30}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(session))
    got = subscribe(ros_node)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"session:={path}",
                        "-p", "start_frame:=15", "-p", "wait_for_subscribers:=1",
                        cwd=str(REPO))                  # not the session's folder
    ros_node.spin_until(lambda: p.poll() is not None and len(got["images"]) >= 30, timeout=20)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    assert [i[3] for i in got["images"]] == list(range(15, 45))
    assert {i[2] for i in got["images"]} == {"session_cam"}
    _assert_paced([i[1] for i in got["images"]], 60.0)
    assert got["infos"], "no camera_info from the session camera"
    np.testing.assert_allclose(got["infos"][-1][1], [[800, 0, 359.5], [0, 800, 239.5], [0, 0, 1]])
    assert "frames are 160x120 but camera_info is 720x480" in err


def test_sigint_stops_a_looping_source_cleanly(processes, ros_node, folder):
    got = subscribe(ros_node, camera_info=False)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={folder}",
                        "-p", "loop:=true", "-p", "rate:=100.0", "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: len(got["images"]) >= 60, timeout=20)   # looped once
    assert p.poll() is None
    t0 = time.monotonic()
    rc, _, err = processes.stop(p)
    assert rc == 0 and time.monotonic() - t0 < 8, err  # 1.4 s idle; loaded CI is slower
    assert "Traceback" not in err
    idx = [i[3] for i in got["images"]]
    assert idx[:N_FRAMES + 3] == list(range(N_FRAMES)) + [0, 1, 2]


# A subscriber process that stops itself (SIGSTOP: its DDS threads too, so it acknowledges
# nothing) on the first frame, until the test resumes it; then it takes every frame that comes.
STALLING_SUBSCRIBER = """
import json, os, signal, sys, time
import numpy as np, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from facecap_common.dds import ensure_dds_profile
want, BITS, BLOCK = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
ensure_dds_profile()
rclpy.init()
node = rclpy.create_node("stalling_subscriber")
got = []
def on_image(msg):
    img = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
    blocks = img[:BLOCK, :BITS * BLOCK].reshape(BLOCK, BITS, BLOCK, 3).mean(axis=(0, 2, 3))
    got.append(int(((blocks > 127) << np.arange(BITS)).sum()))
    if len(got) == 1:
        os.kill(os.getpid(), signal.SIGSTOP)
node.create_subscription(Image, "/facecap/image_raw", on_image,
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 20
while len(got) < want and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(got), flush=True)
"""


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "?"


def test_rate_max_waits_for_a_stalled_reliable_subscriber(processes, folder):
    """rate:=max goes as fast as the slowest reliable subscriber: frames published while it is
    stalled are not overwritten in the publisher's short queue (before: most of them were)."""
    n = 90                                                     # the folder twice
    sub = processes.start(sys.executable, "-c", STALLING_SUBSCRIBER, n, BITS, BLOCK)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={folder}",
                        "-p", "rate:=max", "-p", "loop:=true", "-p", f"max_frames:={n}",
                        "-p", "wait_for_subscribers:=1")
    deadline = time.monotonic() + 30
    while _state(sub.pid) != "T" and sub.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _state(sub.pid) == "T", "the subscriber never got a frame"
    time.sleep(1.0)          # stalled for longer than publishing everything takes at rate max
    os.kill(sub.pid, signal.SIGCONT)
    try:
        out, err = sub.communicate(timeout=40)
    except subprocess.TimeoutExpired:
        pytest.fail("the subscriber did not finish")
    got = json.loads(out.strip().splitlines()[-1])
    _wait_exit(p, 20)
    rc, _, perr = processes.stop(p)
    assert rc == 0, perr
    assert got == [i % N_FRAMES for i in range(n)], f"received {len(got)} of {n} frames"
    assert "Traceback" not in perr + err


def _wait_exit(p, timeout):
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{p.args[0]} did not finish within {timeout} s")
