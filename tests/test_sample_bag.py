"""bags/sample.mcap: small, self-consistent, carrying its session, and replayable through the graph
with its recorded stamps (issue 2 item 6, issue 5 section 1)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import REPO, console_script
from facecap_common.bag import BagReader
from facecap_common.qos import IMAGE_QOS, LATCHED_QOS
from facecap_common.topics import (CAMERA_INFO, GT_HEAD_POSE, GT_MARKERS_2D, GT_MARKERS_3D,
                                   IMAGE_COMPRESSED, IMAGE_RAW, NAMESPACE)

SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
CLICK_PX = 4.0     # the session's initial positions vs the truth (simulated click error)
T = {name: f"{NAMESPACE}/{name}" for name in (IMAGE_COMPRESSED, CAMERA_INFO, GT_MARKERS_2D,
                                              GT_MARKERS_3D, GT_HEAD_POSE)}


@pytest.fixture(scope="module")
def sample():
    """Per topic: list of (msg, log_time_ns)."""
    out = {}
    for topic, msg, log_ns, _ in BagReader(SAMPLE).messages():
        out.setdefault(topic, []).append((msg, log_ns))
    return out


def test_sample_is_small_and_holds_images_camera_info_and_ground_truth(sample):
    assert SAMPLE.stat().st_size <= 8 * 1024 * 1024
    assert set(sample) == set(T.values())
    counts = {t: len(v) for t, v in sample.items()}
    assert len(set(counts.values())) == 1 and counts[T[IMAGE_COMPRESSED]] >= 30, counts


def test_sample_ground_truth_projects_onto_its_own_images(sample):
    """Front-view truth = projection of the 3D truth with the bag's camera_info; the image has the
    marker's colour there (the bag is consistent, not just well-formed)."""
    from facecap_common.wire.camera_info import camera_info_from_msg
    from facecap_common.wire.image import compressed_from_msg
    from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_from_msg

    cam = camera_info_from_msg(sample[T[CAMERA_INFO]][0][0])
    for frame in (0, len(sample[T[IMAGE_COMPRESSED]]) // 2):
        p3 = markers_3d_from_msg(sample[T[GT_MARKERS_3D]][frame][0])
        m2 = markers_2d_from_msg(sample[T[GT_MARKERS_2D]][frame][0], len(p3))
        (marker,) = np.nonzero(m2.measured[0])
        front = m2.uv[0, marker]
        X = np.stack([p3["x"], p3["y"], p3["z"]], 1).astype(float)[marker]
        uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.D)
        assert np.abs(uv[:, 0] - front).max() < 0.01
        img = compressed_from_msg(sample[T[IMAGE_COMPRESSED]][frame][0]).astype(float)
        u, v = np.round(front[:, 0]).astype(int), np.round(front[:, 1]).astype(int)
        # a 3 mm dot is ~5 px wide: 4 px and 7 px below its centre is skin
        at_dot, skin, skin2 = img[v, u], img[v + 4, u], img[v + 7, u]
        dot_contrast = np.linalg.norm(at_dot - skin, axis=1)
        skin_contrast = np.linalg.norm(skin2 - skin, axis=1)
        assert np.median(dot_contrast) > np.median(skin_contrast) + 40


def test_sample_carries_its_session_and_has_it_beside(sample):
    """The bag's session.yaml attachment and bags/sample.session.yaml are the same
    self-contained session (camera inline, the bag as source), consistent with the bag."""
    from facecap_common.bag.session import session_from_bag
    from facecap_common.session import load_session
    from facecap_common.wire.camera_info import camera_info_from_msg
    from facecap_common.wire.markers import markers_2d_from_msg

    carried, beside = session_from_bag(SAMPLE), load_session(SAMPLE_SESSION)
    assert carried is not None
    assert carried.source.uri == str(SAMPLE) and beside.source.uri == str(SAMPLE)
    assert carried.camera_info_path is None and beside.camera_info_path is None
    a, b = carried.to_dict(), beside.to_dict()
    assert {k: v for k, v in a.items() if k != "name"} == {k: v for k, v in b.items()
                                                             if k != "name"}
    cam = camera_info_from_msg(sample[T[CAMERA_INFO]][0][0])
    assert np.allclose(carried.camera.K, cam.K) and np.allclose(carried.camera.D, cam.D)
    m2 = markers_2d_from_msg(sample[T[GT_MARKERS_2D]][0][0], len(carried.markers))
    init = carried.initial_positions()
    assert np.array_equal(~np.isnan(init[..., 0]), m2.measured)
    assert np.linalg.norm(init[m2.measured] - m2.uv[m2.measured], axis=1).max() < CLICK_PX


def _replay(processes, ros_node, *params, frames=None, timeout=40):
    """Run frame_source on the sample with ``params``; (images, camera_infos, stderr)."""
    from sensor_msgs.msg import CameraInfo, Image

    images, infos = [], []
    ros_node.create_subscription(Image, f"{NAMESPACE}/{IMAGE_RAW}", images.append, IMAGE_QOS)
    ros_node.create_subscription(CameraInfo, f"{NAMESPACE}/{CAMERA_INFO}", infos.append,
                                 LATCHED_QOS)
    args = [console_script("frame_source"), "--ros-args", "-p", f"source:={SAMPLE}",
            "-p", "wait_for_subscribers:=1"]
    for p_ in params:
        args += ["-p", p_]
    p = processes.start(*args)
    assert ros_node.spin_until(lambda: len(images) >= frames and p.poll() is not None,
                               timeout=timeout)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    return images, infos, err


def test_replay_keeps_the_recorded_stamps(processes, ros_node, sample):
    """By default a replayed frame carries its recorded header stamp: equal to the stamp of the
    bag's ground truth of that frame, so outputs line up with the truth by stamp."""
    from facecap_common.wire.header import stamp_ns

    n = 10
    images, infos, _ = _replay(processes, ros_node, "rate:=max", f"max_frames:={n}", frames=n)
    assert len(images) == n
    truth = [stamp_ns(m.header) for m, _ in sample[T[GT_MARKERS_3D]][:n]]
    assert [stamp_ns(m.header) for m in images] == truth
    assert stamp_ns(infos[-1].header) == truth[-1]


def test_restamp_gives_publish_time_stamps(processes, ros_node, sample):
    import time

    from facecap_common.wire.header import stamp_ns

    n = 5
    t0 = time.time_ns()
    images, _, _ = _replay(processes, ros_node, "rate:=max", f"max_frames:={n}",
                           "restamp:=true", frames=n)
    t1 = time.time_ns()
    stamps = [stamp_ns(m.header) for m in images]
    assert len(stamps) == n and all(t0 < s < t1 for s in stamps), (t0, stamps, t1)
    assert stamps == sorted(stamps)
    recorded = {stamp_ns(m.header) for m, _ in sample[T[IMAGE_COMPRESSED]]}
    assert not recorded & set(stamps)


def test_frame_source_replays_the_sample_bag(processes, ros_node, sample):
    """frame_source as its own process on the bag: every frame, in order, with camera_info."""
    from sensor_msgs.msg import CameraInfo, Image

    from facecap_common.wire.image import compressed_from_msg, image_from_msg

    frames, infos = [], []
    ros_node.create_subscription(Image, f"{NAMESPACE}/{IMAGE_RAW}",
                                 lambda m: frames.append(image_from_msg(m).copy()), IMAGE_QOS)
    ros_node.create_subscription(CameraInfo, f"{NAMESPACE}/{CAMERA_INFO}", infos.append,
                                 LATCHED_QOS)
    n = len(sample[T[IMAGE_COMPRESSED]])
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={SAMPLE}",
                        "-p", "rate:=60.0", "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: len(frames) >= n and p.poll() is not None, timeout=40)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    assert len(frames) == n
    for i in (0, n // 2, n - 1):
        expected = compressed_from_msg(sample[T[IMAGE_COMPRESSED]][i][0])
        assert np.array_equal(frames[i], expected), f"frame {i} differs"
    assert infos and np.allclose(infos[-1].k, sample[T[CAMERA_INFO]][0][0].k)


def test_player_replays_the_ground_truth(processes, ros_node, sample):
    from sensor_msgs.msg import PointCloud2

    from facecap_common.qos import DATA_QOS
    from facecap_common.wire.markers import markers_3d_from_msg

    got = []
    ros_node.create_subscription(PointCloud2, T[GT_MARKERS_3D], got.append, DATA_QOS)
    p = processes.start(console_script("player"), "--ros-args", "-p", f"bag:={SAMPLE}",
                        "-p", "rate:=4.0", "-p", f"topics:=['{T[GT_MARKERS_3D]}']")
    n = len(sample[T[GT_MARKERS_3D]])
    assert ros_node.spin_until(lambda: len(got) >= n and p.poll() is not None, timeout=40)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    assert len(got) == n
    a, b = markers_3d_from_msg(got[-1]), markers_3d_from_msg(sample[T[GT_MARKERS_3D]][-1][0])
    assert np.array_equal(a, b)
