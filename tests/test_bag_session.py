"""A bag carries its session (the ``session.yaml`` attachment): round trip, refusals, and
frame_source using it when no session parameter is given."""
from __future__ import annotations

import io
import numpy as np
import pytest
import yaml

from conftest import REPO, console_script
from facecap_common.bag import BagReader, BagWriter
from facecap_common.bag.session import (SESSION_ATTACHMENT, SESSION_MEDIA_TYPE, attach_session,
                                        session_from_bag)
from facecap_common.errors import SessionError
from facecap_common.qos import IMAGE_QOS, LATCHED_QOS
from facecap_common.topics import CAMERA_INFO, IMAGE_COMPRESSED, IMAGE_RAW, NAMESPACE

SAMPLE = REPO / "bags" / "sample.mcap"
FRAMES = 4                         # images copied into the test bag


@pytest.fixture(scope="module")
def session():
    """The sample's own session (camera inline, tracker settings and all)."""
    s = session_from_bag(SAMPLE)
    assert s is not None, "bags/sample.mcap carries no session: run `make sample`"
    return s


def _bag_with(path, session_dict, frames: int = FRAMES):
    """A small bag: the sample's first ``frames`` images and camera_info messages as recorded,
    plus ``session_dict`` as its session."""
    wanted = {f"{NAMESPACE}/{IMAGE_COMPRESSED}", f"{NAMESPACE}/{CAMERA_INFO}"}
    src = BagReader(SAMPLE)
    with BagWriter(path) as bag:
        n = {t: 0 for t in wanted}
        for m in src.raw_messages(topics=sorted(wanted)):
            if n[m.topic] < frames:
                n[m.topic] += 1
                bag.write_serialized(m.topic, m.type_name, m.data, m.log_time_ns,
                                     m.publish_time_ns, src.qos_profiles(m.topic))
        if session_dict is not None:
            attach_session(bag, session_dict)
    return path


def test_round_trip_keeps_every_section(tmp_path, session):
    d = session.to_dict()
    d["tracker"] = dict(d["tracker"], search_window_px=d["tracker"]["search_window_px"] + 3)
    bag = _bag_with(tmp_path / "take.mcap", d, frames=1)
    back = session_from_bag(bag)
    assert back.source.uri == str(bag), "the bag is the session's source"
    assert back.to_dict()["source"] == dict(d["source"], uri=str(bag))
    assert {k: v for k, v in back.to_dict().items() if k != "source"} == \
        {k: v for k, v in d.items() if k != "source"}
    assert back.tracker.search_window_px == session.tracker.search_window_px + 3
    assert np.array_equal(back.initial_positions(), session.initial_positions(), equal_nan=True)
    assert back.camera_info_path is None
    # an independent reader (the mcap package itself) sees a named YAML attachment
    from mcap.reader import make_reader
    with open(bag, "rb") as f:
        (att,) = list(make_reader(f).iter_attachments())
    assert (att.name, att.media_type) == (SESSION_ATTACHMENT, SESSION_MEDIA_TYPE)
    carried = yaml.safe_load(att.data)
    assert "uri" not in carried["source"] and "camera_info" not in carried["camera"]


def test_a_bag_without_a_session_gives_none(tmp_path):
    assert session_from_bag(_bag_with(tmp_path / "bare.mcap", None, frames=1)) is None


def test_a_session_naming_a_camera_file_is_refused(session):
    d = session.to_dict()
    d["camera"] = {"camera_info": "camera_info.yaml"}
    with BagWriter(io.BytesIO()) as bag, pytest.raises(SessionError) as e:
        attach_session(bag, d)
    assert "camera.camera_info" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("data, problem", [
    (b"facecap_session: [1\n", "not valid YAML"),
    (b"facecap_session: 1\nname: x\n", "missing"),
    (b"\xff\xfe", "not UTF-8"),
], ids=["yaml", "invalid", "binary"])
def test_a_damaged_carried_session_is_one_line(tmp_path, data, problem):
    path = tmp_path / "bad.mcap"
    with BagWriter(path) as bag:
        bag.add_attachment(SESSION_ATTACHMENT, data, SESSION_MEDIA_TYPE)
    with pytest.raises(SessionError) as e:
        session_from_bag(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: attachment {SESSION_ATTACHMENT}: ") and problem in msg, msg
    assert "\n" not in msg


def test_frame_source_uses_the_bags_session(tmp_path, processes, ros_node, session):
    """No session parameter: camera_info and frame_id come from the carried session, which here
    differs on purpose from the camera_info the bag recorded."""
    from sensor_msgs.msg import CameraInfo, Image

    d = session.to_dict()
    d["camera"] = dict(d["camera"], fx=d["camera"]["fx"] + 12.5, frame_id="session_optical")
    bag = _bag_with(tmp_path / "take.mcap", d)
    frames, infos = [], []
    ros_node.create_subscription(Image, f"{NAMESPACE}/{IMAGE_RAW}", frames.append, IMAGE_QOS)
    ros_node.create_subscription(CameraInfo, f"{NAMESPACE}/{CAMERA_INFO}", infos.append,
                                 LATCHED_QOS)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={bag}",
                        "-p", "rate:=max", "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: len(frames) >= FRAMES and p.poll() is not None,
                               timeout=30)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    assert "using the session the bag carries" in err
    assert infos, "no camera_info published"
    k_recorded = session.camera.K[0, 0]
    assert infos[-1].k[0] == pytest.approx(k_recorded + 12.5) and infos[-1].k[0] != k_recorded
    assert {m.header.frame_id for m in frames} == {"session_optical"}
    assert infos[-1].header.frame_id == "session_optical"


def test_a_session_parameter_wins_over_the_bags(tmp_path, processes, ros_node, session):
    from sensor_msgs.msg import CameraInfo, Image

    carried = session.to_dict()
    carried["camera"] = dict(carried["camera"], fx=carried["camera"]["fx"] + 12.5)
    bag = _bag_with(tmp_path / "take.mcap", carried, frames=1)
    mine = session.to_dict()
    mine["source"] = dict(mine["source"], uri=str(bag))
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(mine))
    frames, infos = [], []
    ros_node.create_subscription(Image, f"{NAMESPACE}/{IMAGE_RAW}", frames.append, IMAGE_QOS)
    ros_node.create_subscription(CameraInfo, f"{NAMESPACE}/{CAMERA_INFO}", infos.append,
                                 LATCHED_QOS)
    p = processes.start(console_script("frame_source"), "--ros-args",
                        "-p", f"session:={tmp_path / 'mine.yaml'}", "-p", "rate:=max",
                        "-p", "wait_for_subscribers:=1")
    assert ros_node.spin_until(lambda: bool(frames) and bool(infos) and p.poll() is not None,
                               timeout=30)
    rc, _, err = processes.stop(p)
    assert rc == 0, err
    assert infos[-1].k[0] == pytest.approx(session.camera.K[0, 0])
