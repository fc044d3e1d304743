"""The fault-injection suite, node part: garbage on every stage node's input topics (issue 10,
item 7: malformed messages, wrong encodings, NaN points, empty clouds).

Each node runs as its own process on the sample session. The test publishes each malformed
message, waits until the node's /diagnostics counts it as refused, then sends one good message
and waits for the node's output: the node refused everything bad, kept running and still
works. It ends with SIGINT: exit 0 and no traceback. Messages are built field by field, so they
are exactly as malformed as a foreign publisher's would be.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from conftest import REPO, console_script

SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
SAMPLE = REPO / "bags" / "sample.mcap"
TIMEOUT_S = 30.0


def _session():
    from facecap_common.session import load_session
    return load_session(SAMPLE_SESSION)


def _cloud(fields: list[tuple[str, str]], points: np.ndarray | None = None, n: int = 0,
           stamp: int = 1):
    """A PointCloud2 with exactly ``fields`` (name, numpy format) and ``n`` points of zeros
    (or the structured ``points``)."""
    from facecap_common.wire.header import header
    from facecap_common.wire.pointcloud import points_to_cloud
    if points is None:
        points = np.zeros(n, np.dtype([(name, fmt) for name, fmt in fields]))
    return points_to_cloud(points, header(stamp, "facecap_camera_optical"))


# ---------------------------------------------------------------------------- the inputs
def tracker_inputs():
    from sensor_msgs.msg import Image

    from facecap_common.wire.header import header
    from facecap_common.wire.image import image_to_msg
    from facecap_tracker.sources import open_source

    with open_source(SAMPLE) as src:
        frame = src.read()
    good = image_to_msg(frame.image, header(frame.stamp_ns, "facecap_camera_optical"))
    wrong_encoding = image_to_msg(frame.image, header(2, "facecap_camera_optical"))
    wrong_encoding.encoding = "32FC1"
    short = Image(header=header(3, "c"), height=480, width=720, encoding="bgr8", step=2160,
                  data=b"\x00" * 100)                              # data shorter than h * step
    empty = Image(header=header(4, "c"), height=0, width=0, encoding="bgr8", step=0)
    small = image_to_msg(np.zeros((10, 12, 3), np.uint8), header(5, "c"))
    return Image, "image_raw", [wrong_encoding, short, empty, small], good


def reconstructor_inputs():
    from sensor_msgs.msg import PointCloud2

    from facecap_common.stages import Markers2D
    from facecap_common.wire.markers import markers_2d_points_from_msg, markers_2d_to_msg

    n = len(_session().markers)
    rng = np.random.default_rng(0)
    m = Markers2D.from_truth(rng.uniform(100, 600, (3, n, 2)), np.ones((3, n), bool), 0, 10)
    points = markers_2d_points_from_msg(markers_2d_to_msg(m, "facecap_camera_optical"))
    nan = points.copy()
    nan["x"][0] = np.nan                                   # a measured point at NaN
    far = points.copy()
    far["marker"][0] = n + 5                               # a marker the session lacks
    odd = points.copy()
    odd["status"][0] = 9                                   # not a MarkerStatus
    missing = _cloud([("x", "<f4"), ("y", "<f4"), ("marker", "<u2")], n=4)   # no view field
    bad = [_cloud(None, nan), _cloud(None, far), _cloud(None, odd), missing]
    return PointCloud2, "markers_2d", bad, None


def animator_inputs():
    from sensor_msgs.msg import PointCloud2

    from facecap_common.stages import FacialMotion
    from facecap_common.wire.markers import facial_motion_to_msg

    from facecap_sim.capture import Simulator
    from facecap_sim.config import PRESETS

    n = len(_session().markers)
    head = Simulator(PRESETS["sample"]).rig.head      # the sample session's markers, in order
    neutral = np.full((n, 3), np.nan)
    neutral[:head.n] = head.neutral * 1e-3
    good = facial_motion_to_msg(FacialMotion(0, 10, neutral.copy(), neutral), "facecap_head")
    too_few = facial_motion_to_msg(FacialMotion(0, 11, neutral[:5], neutral[:5]), "facecap_head")
    empty = _cloud([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("marker", "<u2")], n=0)
    no_neutral = _cloud([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("marker", "<u2")], n=n)
    return PointCloud2, "facial_motion", [too_few, empty, no_neutral], good


def sender_inputs():
    from sensor_msgs.msg import JointState

    from facecap_common.wire.header import header
    names = ["jawOpen", "browInnerUp"]
    mismatch = JointState(header=header(1, ""), name=names, position=[0.5])
    nan = JointState(header=header(2, ""), name=names, position=[float("nan"), 0.1])
    inf = JointState(header=header(3, ""), name=names, position=[0.2, float("inf")])
    # (names that are not ARKit shapes are ignored with a warning, not refused: another
    # producer may publish more shapes than a receiver knows)
    return JointState, "blendshapes", [mismatch, nan, inf], None


@dataclass(frozen=True)
class NodeCase:
    script: str
    inputs: Callable
    output: str | None          # topic whose message proves the node still works
    refused_key: str
    params: tuple = ()


NODES = [
    NodeCase("tracker", tracker_inputs, "markers_2d", "frames_refused",
             (f"session:={SAMPLE_SESSION}",)),
    NodeCase("reconstructor", reconstructor_inputs, None, "frames_refused",
             (f"session:={SAMPLE_SESSION}",)),
    NodeCase("animator", animator_inputs, "face_mesh/vertices", "frames_refused",
             (f"session:={SAMPLE_SESSION}", "publish_marker:=false")),
    NodeCase("face_joints", sender_inputs, None, "messages_refused"),
    NodeCase("vmc_sender", sender_inputs, None, "messages_refused"),
]


@pytest.mark.parametrize("case", NODES, ids=[c.script for c in NODES])
def test_malformed_inputs_are_refused_and_the_node_goes_on(case, processes, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from facecap_common.wire.diagnostics import status_values

    kind, topic, bad, good = case.inputs()
    refused = {"n": 0}

    def on_diag(msg):
        for name, values in status_values(msg).items():
            if name.startswith(f"/facecap/{case.script}") and case.refused_key in values:
                refused["n"] = int(values[case.refused_key])

    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    out = []
    if case.output:
        ros_node.create_subscription(PointCloud2, f"/facecap/{case.output}", out.append,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    pub = ros_node.create_publisher(kind, f"/facecap/{topic}",
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    args = ["-p", "diagnostics_period:=0.05"]
    for p in case.params:
        args += ["-p", p]
    node = processes.start(console_script(case.script), "--ros-args", *args)
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0, TIMEOUT_S), \
        f"{case.script} did not subscribe {topic}"
    for i, msg in enumerate(bad):
        pub.publish(msg)      # one at a time: a worker that takes the newest drops none
        assert ros_node.spin_until(lambda: refused["n"] > i, TIMEOUT_S), \
            f"{case.script}: malformed message {i} not counted as refused"
    assert node.poll() is None, f"{case.script} died on malformed input"
    if good is not None:
        pub.publish(good)
        assert ros_node.spin_until(lambda: len(out) > 0, TIMEOUT_S), \
            f"{case.script} stopped working after malformed input"
    rc, stdout, stderr = processes.stop(node)
    log = stdout + stderr
    assert rc == 0 and "Traceback" not in log, log
    assert refused["n"] == len(bad)
