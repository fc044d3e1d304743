"""bags/sample.mcap: small, self-consistent, and replayable through the graph (issue 2 item 6)."""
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
