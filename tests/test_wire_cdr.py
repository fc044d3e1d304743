"""The serialised paths of the wire modules give the messages of the message-object paths.

``*_to_cdr`` must be what ``serialize_message`` gives of ``*_to_msg``'s message: the same
length and the same bytes except the alignment padding (rmw_fastrtps leaves padding bytes
uninitialised, the CDR writers write zeros), and it must deserialise to an equal message.
``cloud_from_cdr`` / ``image_from_cdr`` must read serialised messages to the same stage data as
the deserialised messages. Checked on real messages: the sample bag's frames and the stage
results of the sample's first frames (the tracker, reconstructor and animator cores).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from facecap_common.bag import BagReader
from facecap_common.bag.session import session_from_bag
from facecap_common.wire.camera_info import camera_info_to_msg
from facecap_common.wire.header import cdr_with_stamp, header, stamp_ns_from_cdr
from facecap_common.wire.image import (ImageEncodingError, image_from_cdr, image_from_msg,
                                       image_to_cdr, image_to_msg)
from facecap_common.wire.markers import (facial_motion_from_msg, facial_motion_to_cdr,
                                         facial_motion_to_msg, markers_2d_from_msg,
                                         markers_2d_to_cdr, markers_2d_to_msg,
                                         markers_3d_stage_from_msg, markers_3d_stage_to_cdr,
                                         markers_3d_stage_to_msg)
from facecap_common.wire.mesh import vertices_from_cloud, vertices_to_cloud, vertices_to_cloud_cdr
from facecap_common.wire.pointcloud import (PointCloudLayoutError, cloud_from_cdr,
                                            cloud_to_points)

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample.mcap"
FRAMES = 4          # sample frames run through the cores
CAMERA_FRAME, HEAD_FRAME = "facecap_camera_optical", "facecap_head"


def assert_same_cdr(written: bytes, msg) -> None:
    """``written`` is ``serialize_message(msg)`` up to the padding, and deserialises to it."""
    reference = serialize_message(msg)
    assert len(written) == len(reference)
    differ = np.flatnonzero(np.frombuffer(written, np.uint8) != np.frombuffer(reference, np.uint8))
    assert all(written[i] == 0 for i in differ), f"non-padding bytes differ at {differ[:8]}"
    assert deserialize_message(written, type(msg)) == msg


@pytest.fixture(scope="module")
def sample():
    """(session, frames (BGR), Markers2D, reconstruction results, meshes) of the first frames."""
    from facecap_geometry.reconstructor import Reconstructor
    from facecap_tracker.tracker import MarkerTracker

    session = session_from_bag(SAMPLE)
    msgs = [m.msg for _, m in zip(range(FRAMES), BagReader(SAMPLE).messages(
        ["/facecap/image_raw/compressed"]))]
    frames = [cv2.imdecode(np.frombuffer(bytes(m.data), np.uint8), cv2.IMREAD_COLOR)
              for m in msgs]
    stamps = [int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec) for m in msgs]
    tracker = MarkerTracker(session)
    tracker.at_reference = True
    m2d = [tracker.update(f, s) for f, s in zip(frames, stamps)]
    rec = Reconstructor(session)
    for m in m2d:
        rec.update(m)
    results = rec.drain() + rec.finish()   # finish: the planes from the frames so far
    return session, frames, stamps, m2d, results


def test_markers_2d_cdr_is_the_message(sample):
    session, _, _, m2d, _ = sample
    for m in m2d:
        data = markers_2d_to_cdr(m, CAMERA_FRAME)
        msg = markers_2d_to_msg(m, CAMERA_FRAME)
        assert_same_cdr(data, msg)
        a = markers_2d_from_msg(cloud_from_cdr(data), len(session.markers), frame=3)
        b = markers_2d_from_msg(msg, len(session.markers), frame=3)
        assert a.stamp_ns == b.stamp_ns == m.stamp_ns
        for field in ("uv", "status", "cost", "sigma_px"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_markers_3d_and_facial_motion_cdr_are_the_messages(sample):
    session, _, _, _, results = sample
    assert results, "the sample's first frames gave no reconstruction"
    n = len(session.markers)
    assert any(r.facial_motion is not None for r in results)
    for r in results:
        data = markers_3d_stage_to_cdr(r.markers_3d, CAMERA_FRAME)
        assert_same_cdr(data, markers_3d_stage_to_msg(r.markers_3d, CAMERA_FRAME))
        a = markers_3d_stage_from_msg(cloud_from_cdr(data), n)
        np.testing.assert_array_equal(a.xyz_m, np.asarray(r.markers_3d.xyz_m, np.float32))
        if r.facial_motion is None:
            continue
        data = facial_motion_to_cdr(r.facial_motion, HEAD_FRAME)
        msg = facial_motion_to_msg(r.facial_motion, HEAD_FRAME)
        assert_same_cdr(data, msg)
        a, b = facial_motion_from_msg(cloud_from_cdr(data), n), facial_motion_from_msg(msg, n)
        assert a.stamp_ns == b.stamp_ns == r.stamp_ns
        np.testing.assert_array_equal(a.xyz_m, b.xyz_m)
        np.testing.assert_array_equal(a.neutral_m, b.neutral_m)


def test_vertices_cdr_is_the_message():
    from facecap_animator.face_model import generic_model

    v = generic_model().vertices
    data = vertices_to_cloud_cdr(v, 1_700_000_000_123_456_789, HEAD_FRAME)
    msg = vertices_to_cloud(v, 1_700_000_000_123_456_789, HEAD_FRAME)
    assert_same_cdr(data, msg)
    a, stamp = vertices_from_cloud(cloud_from_cdr(data), len(v))
    assert stamp == 1_700_000_000_123_456_789
    np.testing.assert_array_equal(a, vertices_from_cloud(msg)[0])


@pytest.mark.parametrize("frame_id", ["", "a", "ab", "abc", CAMERA_FRAME])
def test_cloud_padding_for_every_frame_id_length(sample, frame_id):
    m = sample[3][0]
    assert_same_cdr(markers_2d_to_cdr(m, frame_id), markers_2d_to_msg(m, frame_id))
    assert cloud_from_cdr(markers_2d_to_cdr(m, frame_id)).header.frame_id == frame_id


def test_image_cdr_is_the_message_and_reads_in_place(sample):
    _, frames, stamps, _, _ = sample
    for img, stamp in zip(frames[:2], stamps):
        data = image_to_cdr(img, stamp, CAMERA_FRAME)
        msg = image_to_msg(img, header(stamp, CAMERA_FRAME))
        assert_same_cdr(data, msg)
        view = image_from_cdr(data)
        assert view.header == msg.header and stamp_ns_from_cdr(data) == stamp
        out = image_from_msg(view)
        np.testing.assert_array_equal(out, img)
        assert not out.flags.writeable
        np.testing.assert_array_equal(image_from_msg(deserialize_message(data, Image)), img)
    mono = cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)
    assert_same_cdr(image_to_cdr(mono, 5, "cam", "mono8"),
                    image_to_msg(mono, header(5, "cam"), "mono8"))


def test_stamp_written_last_and_camera_info(sample):
    session, frames, _, _, _ = sample
    data = cdr_with_stamp(image_to_cdr(frames[0], 0, CAMERA_FRAME), 1_700_000_001_000_000_007)
    assert_same_cdr(data, image_to_msg(frames[0], header(1_700_000_001_000_000_007,
                                                          CAMERA_FRAME)))
    info = cdr_with_stamp(serialize_message(camera_info_to_msg(session.camera, header(
        0, CAMERA_FRAME))), 42)
    assert deserialize_message(info, CameraInfo) == camera_info_to_msg(session.camera,
                                                                       header(42, CAMERA_FRAME))


def test_malformed_serialised_messages_are_refused(sample):
    data = markers_2d_to_cdr(sample[3][0], CAMERA_FRAME)
    for bad in (b"", b"\x01\x02\x03\x04", data[:20], data[:-10]):
        with pytest.raises(PointCloudLayoutError):
            cloud_to_points(cloud_from_cdr(bad))
    img = image_to_cdr(sample[1][0], 1, CAMERA_FRAME)
    for bad in (b"", img[:30], img[:-1]):
        with pytest.raises(ImageEncodingError):
            image_from_msg(image_from_cdr(bad))
    with pytest.raises(PointCloudLayoutError):    # an Image is not a PointCloud2
        cloud_to_points(cloud_from_cdr(img))
    assert isinstance(deserialize_message(data, PointCloud2), PointCloud2)
