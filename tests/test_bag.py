"""MCAP bag layer: write and read back field by field, rosbag2 layout, rosbags, bad files."""
from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer

from facecap_common.bag import BagReader, BagWriter, message_definition, qos_from_yaml, qos_to_yaml
from facecap_common.bag.qos import DEFAULT_QOS, playback_qos, request_qos
from facecap_common.errors import BagError
from facecap_common.qos import IMAGE_QOS, LATCHED_QOS
from facecap_common.wire.header import header, stamp_ns
from facecap_common.wire.image import image_from_msg, image_to_msg
from facecap_common.wire.markers import markers_3d_array, markers_3d_from_msg, markers_3d_to_msg
from facecap_common.wire.pose import pose_from_msg, pose_to_msg

T0 = 1_700_000_000_123_456_789
SHARE = Path(sys.prefix) / "share"
QOS_KEYS = ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"]


def _camera_info(stamp):
    from sensor_msgs.msg import CameraInfo
    msg = CameraInfo()
    msg.header = header(stamp, "facecap_camera_optical")
    msg.width, msg.height = 720, 480
    msg.distortion_model = "plumb_bob"
    msg.d = [0.1, -0.2, 0.001, 0.002, 0.0]
    msg.k = np.array([[800.0, 0, 360], [0, 805.0, 240], [0, 0, 1]]).ravel()  # numpy double[9]
    msg.r = np.eye(3).ravel()
    msg.p = np.hstack([msg.k.reshape(3, 3), np.zeros((3, 1))]).ravel()
    msg.roi.width = 17
    return msg


def _sample(n=3):
    """n frames of (topic, msg, log_time, publish_time, qos); images are 720x480 random bytes."""
    rng = np.random.default_rng(1)
    out = [("/facecap/camera_info", _camera_info(T0), T0 + 5, T0, LATCHED_QOS)]
    for i in range(n):
        t = T0 + i * 33_333_333
        bgr = rng.integers(0, 256, (480, 720, 3), dtype=np.uint8)
        out.append(("/facecap/image_raw", image_to_msg(bgr, header(t, "cam")), t + 1000, t,
                    IMAGE_QOS))
        pts = markers_3d_array(4)
        pts["x"], pts["y"], pts["z"] = rng.normal(size=(3, 4)).astype(np.float32)
        pts["marker"] = np.arange(4) + i
        out.append(("/facecap/markers_3d", markers_3d_to_msg(pts, header(t, "cam")), t + 2000, t,
                    None))
        R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
        out.append(("/facecap/head_pose", pose_to_msg(R, [0.1 * i, 0.2, 0.5], header(t, "head")),
                    t + 3000, t, None))
    return out


@pytest.fixture
def sample_bag(tmp_path):
    path = tmp_path / "sample.mcap"
    records = _sample()
    with BagWriter(path) as w:
        for topic, msg, lt, pt, qos in records:
            w.write(topic, msg, lt, pt, qos=qos)
    return path, records


# ------------------------------------------------------------------------------ round trip
def test_round_trip_in_memory_field_by_field():
    records = _sample()
    buf = io.BytesIO()
    with BagWriter(buf) as w:
        for topic, msg, lt, pt, qos in records:
            w.write(topic, msg, lt, pt, qos=qos)
    buf.seek(0)
    reader = BagReader(buf)
    got = list(reader.messages())
    assert len(got) == len(records) == reader.message_count
    by_time = sorted(records, key=lambda r: r[2])
    for (topic, msg, lt, pt, _), (gtopic, gmsg, glt, gpt) in zip(by_time, got):
        assert (gtopic, glt, gpt) == (topic, lt, pt)
        assert type(gmsg) is type(msg)
        assert stamp_ns(gmsg.header) == stamp_ns(msg.header)
        assert gmsg.header.frame_id == msg.header.frame_id
        if topic.endswith("camera_info"):
            np.testing.assert_array_equal(gmsg.k, msg.k)
            np.testing.assert_array_equal(gmsg.p, msg.p)
            np.testing.assert_array_equal(gmsg.d, msg.d)
            assert (gmsg.width, gmsg.height, gmsg.roi.width) == (720, 480, 17)
            assert gmsg.distortion_model == "plumb_bob"
        elif topic.endswith("image_raw"):
            assert (gmsg.width, gmsg.height, gmsg.step, gmsg.encoding) == (720, 480, 2160, "bgr8")
            np.testing.assert_array_equal(image_from_msg(gmsg), image_from_msg(msg))
        elif topic.endswith("markers_3d"):
            np.testing.assert_array_equal(markers_3d_from_msg(gmsg), markers_3d_from_msg(msg))
        else:
            R, t = pose_from_msg(gmsg)
            R0, t0 = pose_from_msg(msg)
            np.testing.assert_allclose(R, R0, atol=1e-12)
            np.testing.assert_allclose(t, t0)


def test_summary_helpers_and_filters(sample_bag):
    path, records = sample_bag
    r = BagReader(path)
    assert r.topics() == {"/facecap/camera_info": "sensor_msgs/msg/CameraInfo",
                          "/facecap/image_raw": "sensor_msgs/msg/Image",
                          "/facecap/markers_3d": "sensor_msgs/msg/PointCloud2",
                          "/facecap/head_pose": "geometry_msgs/msg/PoseStamped"}
    assert r.message_count == 10
    assert r.message_counts() == {"/facecap/camera_info": 1, "/facecap/image_raw": 3,
                                  "/facecap/markers_3d": 3, "/facecap/head_pose": 3}
    last = max(lt for _, _, lt, _, _ in records)
    assert (r.start_time_ns, r.end_time_ns) == (T0 + 5, last)
    assert r.duration_ns == last - T0 - 5
    assert r.duration == pytest.approx((last - T0 - 5) / 1e9)
    images = list(r.messages(topics=["/facecap/image_raw", "/facecap/image_raw/compressed"]))
    assert [m.topic for m in images] == ["/facecap/image_raw"] * 3
    t1 = T0 + 33_333_333
    window = list(r.messages(start_ns=t1 + 1000, end_ns=t1 + 3000))  # inclusive bounds
    assert [(m.topic, m.log_time_ns) for m in window] == [
        ("/facecap/image_raw", t1 + 1000), ("/facecap/markers_3d", t1 + 2000),
        ("/facecap/head_pose", t1 + 3000)]
    assert list(r.messages(topics=["/not/there"])) == []


def test_messages_come_in_log_time_order(tmp_path):
    from std_msgs.msg import String
    path = tmp_path / "order.mcap"
    times = [50, 10, 40, 20, 30]
    with BagWriter(path, chunk_size=64) as w:  # one chunk per message: order across chunks
        for i, t in enumerate(times):
            w.write("/a" if i % 2 else "/b", String(data=str(t)), t)
    got = [(m.log_time_ns, m.msg.data, m.publish_time_ns) for m in BagReader(path).messages()]
    assert got == [(t, str(t), t) for t in sorted(times)]


# ------------------------------------------------------------------------------ rosbag2 layout
def test_rosbag2_layout(sample_bag):
    path, _ = sample_bag
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary.statistics.message_count == 10
    assert summary.statistics.channel_count == 4
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/Image",
                            "sensor_msgs/msg/PointCloud2", "geometry_msgs/msg/PoseStamped"}
    assert {s.encoding for s in schemas.values()} == {"ros2msg"}
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert isinstance(profiles, list) and len(profiles) == 1
        assert list(profiles[0]) == QOS_KEYS
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    cam = next(c for c in summary.channels.values() if c.topic == "/facecap/camera_info")
    p = yaml.safe_load(cam.metadata["offered_qos_profiles"])[0]
    assert (p["history"], p["depth"], p["reliability"], p["durability"]) == \
        ("keep_last", 1, "reliable", "transient_local")
    pose = next(c for c in summary.channels.values() if c.topic == "/facecap/head_pose")
    p = yaml.safe_load(pose.metadata["offered_qos_profiles"])[0]  # the default offer
    assert p == {"history": "keep_last", "depth": 10, "reliability": "reliable",
                 "durability": "volatile", "deadline": {"sec": 0, "nsec": 0},
                 "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "system_default",
                 "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                 "avoid_ros_namespace_conventions": False}


@pytest.mark.parametrize("type_name, deps", [
    ("sensor_msgs/msg/Image", ["std_msgs/Header", "builtin_interfaces/Time"]),
    ("sensor_msgs/msg/CameraInfo", ["sensor_msgs/RegionOfInterest", "std_msgs/Header",
                                    "builtin_interfaces/Time"]),
    ("sensor_msgs/msg/PointCloud2", ["sensor_msgs/PointField", "std_msgs/Header",
                                     "builtin_interfaces/Time"]),
    ("geometry_msgs/msg/PoseStamped", ["geometry_msgs/Pose", "geometry_msgs/Point",
                                       "geometry_msgs/Quaternion", "std_msgs/Header",
                                       "builtin_interfaces/Time"]),
])
def test_schema_text_is_rosbag2s(type_name, deps):
    pkg, _, name = type_name.split("/")
    text = message_definition(type_name)
    root = (SHARE / pkg / "msg" / f"{name}.msg").read_text()
    assert text.startswith(root)  # verbatim: comments and constants kept
    blocks = text.split("\n" + "=" * 80 + "\n")
    assert blocks[0] == root
    assert [b.split("\n", 1)[0] for b in blocks[1:]] == [f"MSG: {d}" for d in deps]
    for dep in deps:
        assert text.count(f"\nMSG: {dep}\n") == 1
        dpkg, dname = dep.split("/")
        body = next(b for b in blocks[1:] if b.startswith(f"MSG: {dep}\n"))
        assert body == f"MSG: {dep}\n" + (SHARE / dpkg / "msg" / f"{dname}.msg").read_text()
    if name == "PointCloud2":  # PointField's constants (INT8 = 1 ...) are kept
        assert "uint8 INT8    = 1" in text


def test_rosbags_reads_the_bag_with_its_embedded_schemas(sample_bag):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosReliability

    path, records = sample_bag
    by_time = sorted(records, key=lambda r: r[2])
    # AnyReader with no typestore builds its types from the bag's own definitions and checks
    # each one against the channel's topic_type_hash (RIHS01).
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/facecap/image_raw"].msgtype == "sensor_msgs/msg/Image"
        assert conns["/facecap/image_raw"].msgdef.data.startswith(
            (SHARE / "sensor_msgs/msg/Image.msg").read_text())
        qos = conns["/facecap/camera_info"].ext.offered_qos_profiles[0]
        assert qos.reliability == QosReliability.RELIABLE
        assert qos.durability == QosDurability.TRANSIENT_LOCAL
        assert qos.depth == 1
        decoded = [(c.topic, t, reader.deserialize(raw, c.msgtype))
                   for c, t, raw in reader.messages()]
    assert [(t, lt) for t, lt, _ in decoded] == [(r[0], r[2]) for r in by_time]
    for (topic, lt, d), (_, msg, _, _, _) in zip(decoded, by_time):
        assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == stamp_ns(msg.header)
        if topic.endswith("camera_info"):
            np.testing.assert_array_equal(d.k, msg.k)
            assert d.roi.width == 17
        elif topic.endswith("image_raw"):
            assert bytes(d.data) == bytes(msg.data) and d.step == 2160
        elif topic.endswith("markers_3d"):
            assert [f.name for f in d.fields] == [f.name for f in msg.fields]
            assert bytes(d.data) == bytes(msg.data)
        else:
            assert d.pose.position.x == msg.pose.position.x
            assert d.pose.orientation.w == msg.pose.orientation.w


# ------------------------------------------------------------------------------ QoS YAML
def test_qos_yaml_round_trip_and_legacy_forms():
    text = qos_to_yaml([LATCHED_QOS, IMAGE_QOS])
    assert text.startswith("- history: keep_last\n  depth: 1\n  reliability: reliable\n")
    back = qos_from_yaml(text)
    for q, b in zip([LATCHED_QOS, IMAGE_QOS], back):
        assert (b.history, b.depth, b.reliability, b.durability) == \
            (q.history, q.depth, q.reliability, q.durability)
    # as recorded by rosbag2 Jazzy from a live publisher (history unknown, infinite durations)
    live = ("- history: unknown\n  depth: 0\n  reliability: best_effort\n  durability: volatile\n"
            "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n"
            "    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n"
            "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
            "  avoid_ros_namespace_conventions: false")
    q = playback_qos(qos_from_yaml(live))
    assert q.depth == 10 and q.reliability.name == "BEST_EFFORT"
    # metadata version <= 8 (integers) and Foxy's "infinity"
    legacy = ("- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n"
              "  deadline: {sec: 2147483647, nsec: 4294967295}\n  lifespan: {sec: 0, nsec: 0}\n"
              "  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
              "  avoid_ros_namespace_conventions: false")
    q = qos_from_yaml(legacy)[0]
    assert (q.depth, q.reliability.name, q.durability.name) == (5, "BEST_EFFORT", "TRANSIENT_LOCAL")
    assert q.deadline.nanoseconds == 2**63 - 1
    with pytest.raises(BagError, match="offered_qos_profiles is malformed"):
        qos_from_yaml("- history: keep_last\n  depth: 1")
    assert playback_qos([]) is DEFAULT_QOS
    mixed = request_qos([LATCHED_QOS, IMAGE_QOS])
    assert (mixed.reliability.name, mixed.durability.name, mixed.depth) == \
        ("RELIABLE", "VOLATILE", 10)


def test_reader_restores_qos(sample_bag):
    path, _ = sample_bag
    r = BagReader(path)
    (cam,) = r.qos_profiles("/facecap/camera_info")
    assert (cam.depth, cam.durability.name) == (1, "TRANSIENT_LOCAL")
    (img,) = r.qos_profiles("/facecap/image_raw")
    assert (img.depth, img.reliability.name) == (5, "RELIABLE")


def test_metadata_passthrough(tmp_path):
    from std_msgs.msg import String
    path = tmp_path / "m.mcap"
    with BagWriter(path, compression="lz4") as w:
        w.add_metadata("facecap", {"session": "demo.yaml", "frames": 3})
        w.write("/s", String(data="x"), 1)
    r = BagReader(path)
    assert r.metadata() == {"facecap": {"session": "demo.yaml", "frames": "3"}}
    assert [m.msg.data for m in r.messages()] == ["x"]


# ------------------------------------------------------------------------------ errors
def _one_line(e: BagError, path) -> str:
    text = str(e)
    assert "\n" not in text and str(path) in text
    return text


def test_not_an_mcap(tmp_path):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(b"this is not a bag\n" * 100)
    with pytest.raises(BagError) as e:
        BagReader(path)
    assert "not an MCAP file" in _one_line(e.value, path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BagError, match="not an MCAP file"):
        BagReader(empty)
    with pytest.raises(BagError, match="No such file"):
        BagReader(tmp_path / "missing.mcap")


def test_truncated(sample_bag, tmp_path):
    path, _ = sample_bag
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 3, 20):
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        with pytest.raises(BagError) as e:
            BagReader(bad)
        assert "truncated" in _one_line(e.value, bad)


def test_corrupt_chunk(sample_bag, tmp_path):
    path, _ = sample_bag
    data = bytearray(path.read_bytes())
    mid = len(data) // 2  # inside the compressed image chunk
    data[mid:mid + 64] = bytes(64)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError) as e:
        list(BagReader(bad).messages())
    assert "damaged" in _one_line(e.value, bad)


def test_corrupt_summary(sample_bag, tmp_path):
    path, _ = sample_bag
    data = bytearray(path.read_bytes())
    data[-60:-30] = b"\xff" * 30  # footer's summary offsets
    bad = tmp_path / "badsummary.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError) as e:
        BagReader(bad)
    _one_line(e.value, bad)


def test_unknown_type(tmp_path):
    path = tmp_path / "unknown.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema("nonexistent_msgs/msg/Thing", "ros2msg", b"int32 x\n")
        cid = w.register_channel("/thing", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00\x05\x00\x00\x00")
        w.finish()
    r = BagReader(path)
    assert r.topics() == {"/thing": "nonexistent_msgs/msg/Thing"}
    assert [m.data for m in r.raw_messages()] == [b"\x00\x01\x00\x00\x05\x00\x00\x00"]
    with pytest.raises(BagError) as e:
        next(r.messages())
    assert "nonexistent_msgs/msg/Thing is not installed" in _one_line(e.value, path)


def test_writer_errors(tmp_path):
    from std_msgs.msg import Int32, String
    with pytest.raises(BagError, match="cannot write bag"):
        BagWriter(tmp_path / "no" / "such" / "dir.mcap")
    with pytest.raises(BagError, match="unknown compression 'gzip'"):
        BagWriter(io.BytesIO(), compression="gzip")
    buf = io.BytesIO()
    with BagWriter(buf) as w:
        w.write("/t", String(data="a"), 1)
        with pytest.raises(BagError, match="recorded as std_msgs/msg/String"):
            w.write("/t", Int32(data=1), 2)
        with pytest.raises(BagError, match="not an rclpy message"):
            w.write("/u", "a string", 3)
    with pytest.raises(BagError, match="closed"):
        w.write("/t", String(data="b"), 4)
    buf.seek(0)
    assert [m.msg.data for m in BagReader(buf).messages()] == ["a"]  # still a valid file


def test_writer_closes_file_when_body_raises(tmp_path):
    from std_msgs.msg import String
    path = tmp_path / "partial.mcap"
    with pytest.raises(RuntimeError):
        with BagWriter(path) as w:
            w.write("/t", String(data="kept"), 1)
            raise RuntimeError("boom")
    assert [m.msg.data for m in BagReader(path).messages()] == ["kept"]


def test_compare_sees_content_not_serialised_bytes(tmp_path):
    from geometry_msgs.msg import PoseStamped

    from facecap_common.bag.compare import first_difference, main

    def bag(path, x):
        with BagWriter(path) as w:
            for i in range(3):
                msg = PoseStamped()
                msg.header.frame_id = "facecap_camera_optical"  # followed by CDR padding
                msg.pose.position.x = float(x + i)
                w.write("/facecap/head_pose", msg, log_time_ns=1000 + i)
        return path

    a, b, c = bag(tmp_path / "a.mcap", 0), bag(tmp_path / "b.mcap", 0), bag(tmp_path / "c.mcap", 1)
    assert first_difference(a, b) is None and main([str(a), str(b)]) == 0
    assert first_difference(a, c) == "message 0 on /facecap/head_pose @ 1000: content differs"
    assert main([str(a), str(c)]) == 1


def test_a_bag_whose_camera_info_is_a_fisheye_lens_is_refused_in_one_line(tmp_path):
    """A recorded camera_info facecap cannot model (equidistant, non-zero) stops the bag source
    with one SourceError naming the bag, the topic and the lens model, not a traceback."""
    from facecap_common.errors import SourceError
    from facecap_tracker.sources import open_source
    path = tmp_path / "fisheye.mcap"
    records = _sample(1)
    records[0][1].distortion_model = "equidistant"
    records[0][1].d = [0.05, -0.01, 0.0, 0.0]
    with BagWriter(path) as w:
        for topic, msg, lt, pt, qos in records:
            w.write(topic, msg, lt, pt, qos=qos)
    with pytest.raises(SourceError) as e:
        open_source(str(path))
    message = str(e.value)
    assert "fisheye.mcap" in message and "/facecap/camera_info" in message
    assert "equidistant" in message and "\n" not in message
