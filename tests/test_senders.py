"""The streaming nodes as their own processes, checked by real receivers in the test.

vmc_sender -> a python-osc UDP server; livelink_sender -> a UDP socket and an independent
decoder of the packet's field list; face_joints -> a ROS subscription. The test node publishes
``blendshapes`` and ``head_pose`` (frame by frame, each after the previous one came out, so
nothing here sleeps) and compares what arrives with what it sent. Robustness: no receiver, a
host that does not resolve, a local port that is taken: one line, the node keeps running and
reports the problem on /diagnostics; a receiver that appears later gets the stream.
"""
from __future__ import annotations

import socket
import struct
import threading

import numpy as np
import pytest

from conftest import console_script

N_FRAMES = 8
STAMP0_NS = 1_767_268_800 * 1_000_000_000     # 2026-01-01T12:00:00Z
FRAME_NS = 16_666_667                         # 60 Hz
FLOAT32_TOL = 1e-6
TIMEOUT_S = 20.0


def weights(k: int) -> np.ndarray:
    """Frame k's 52 ARKit weights: distinct per shape and per frame."""
    return (np.arange(52) * 0.013 + k * 0.07) % 1.0


class Publisher:
    """The test's blendshapes and head_pose publishers."""

    def __init__(self, node):
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        from facecap_common import qos, topics
        self.node = node
        self.shapes = node.create_publisher(JointState, f"/facecap/{topics.BLENDSHAPES}",
                                            qos.DATA_QOS)
        self.pose = node.create_publisher(PoseStamped, f"/facecap/{topics.HEAD_POSE}",
                                          qos.DATA_QOS)

    def wait_for(self, timeout=TIMEOUT_S):
        assert self.node.spin_until(lambda: self.shapes.get_subscription_count() > 0
                                    and self.pose.get_subscription_count() > 0, timeout), \
            "the sender did not subscribe"

    def head(self, ypr, t, stamp):
        from facecap_animator.head_angles import head_rotation
        from facecap_common.wire.header import header
        from facecap_common.wire.pose import pose_to_msg
        self.pose.publish(pose_to_msg(head_rotation(ypr), np.asarray(t, float),
                                      header(stamp, "facecap_camera_optical")))

    def frame(self, w, stamp, names=None):
        from facecap_animator.arkit import ARKIT_NAMES
        from facecap_common.stages import Blendshapes
        from facecap_common.wire.blendshapes import blendshapes_to_msg
        self.shapes.publish(blendshapes_to_msg(Blendshapes(0, stamp, names or ARKIT_NAMES, w)))


# ------------------------------------------------------------------------------ receivers
class OscReceiver:
    """A python-osc UDP server on 127.0.0.1 (free port) collecting every VMC message in order."""

    def __init__(self):
        from pythonosc.dispatcher import Dispatcher
        from pythonosc.osc_server import BlockingOSCUDPServer
        self.messages: list[tuple[str, list]] = []
        self.lock = threading.Lock()
        d = Dispatcher()
        d.set_default_handler(self._on)
        # one thread handles the datagrams in arrival order (the threading server would hand
        # the two bundles of a frame to two threads, in either order)
        self.server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def _on(self, address, *args):
        with self.lock:
            self.messages.append((address, list(args)))

    def frames(self) -> list[list[tuple[str, list]]]:
        """The messages grouped into frames, each ending with /VMC/Ext/Blend/Apply."""
        with self.lock:
            msgs = list(self.messages)
        out, cur = [], []
        for m in msgs:
            cur.append(m)
            if m[0] == "/VMC/Ext/Blend/Apply":
                out.append(cur)
                cur = []
        return out

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def osc():
    r = OscReceiver()
    yield r
    r.close()


class UdpReceiver:
    """A UDP socket on a free loopback port; with ``prefix``, datagrams that do not start with
    it (strays from another test's sender that had the port before) are counted, not kept."""

    def __init__(self, port: int = 0, prefix: bytes = b""):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.prefix = prefix
        self.packets: list[bytes] = []
        self.strays = 0

    def poll(self) -> int:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return len(self.packets)
            if data.startswith(self.prefix):
                self.packets.append(data)
            else:
                self.strays += 1

    def close(self):
        self.sock.close()


def decode_livelink(packet: bytes) -> dict:
    """Field list of a Live Link Face packet (version 6): uint8 version, int32-prefixed device
    id and subject, int32 frame, float32 sub-frame, int32 rate numerator and denominator, uint8
    count, count float32 values; big-endian."""
    off = 0

    def take(fmt):
        nonlocal off
        v = struct.unpack_from(">" + fmt, packet, off)
        off += struct.calcsize(">" + fmt)
        return v

    version, = take("B")
    strings = []
    for _ in range(2):
        n, = take("i")
        strings.append(packet[off:off + n].decode())
        off += n
    frame, sub, num, den = take("ifii")
    count, = take("B")
    values = np.array(take(f"{count}f"))
    assert off == len(packet)
    return dict(version=version, device=strings[0], subject=strings[1], frame=frame,
                sub_frame=sub, rate=(num, den), values=values)


def free_port() -> int:
    """A UDP port nobody listens on (bound, then released)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start(processes, script, **params):
    args = [console_script(script), "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return processes.start(*args)


# ------------------------------------------------------------------------------ VMC
@pytest.mark.parametrize("naming", ["perfect_sync", "vrm0"])
def test_vmc_sender(processes, ros_node, osc, naming):
    from facecap_animator.arkit import ARKIT_NAMES
    from facecap_animator.head_angles import head_rotation
    from facecap_animator.vmc import VRM0_PRESETS, head_to_unity, vrm0_weights

    proc = start(processes, "vmc_sender", host="127.0.0.1", port=osc.port, naming=naming)
    pub = Publisher(ros_node)
    pub.wait_for()
    ypr, t_a, t_b = [0.25, -0.1, 0.05], [0.0, -0.01, 0.58], [0.004, -0.013, 0.575]
    pub.head([0.0, 0.0, 0.0], t_a, STAMP0_NS)        # the first pose: the position reference
    pub.head(ypr, t_b, STAMP0_NS)
    # a malformed message is refused and the node goes on
    from sensor_msgs.msg import JointState
    pub.shapes.publish(JointState(name=["jawOpen", "mouthClose"], position=[0.5]))
    # frame 0 until the head pose (another topic) has reached the node: then frames 1..N
    pos, quat = head_to_unity(head_rotation(ypr), np.subtract(t_b, t_a))

    def head_arrived():
        pub.frame(weights(0), STAMP0_NS)
        frames = osc.frames()
        bones = [a for a in (frames[-1] if frames else []) if a[0] == "/VMC/Ext/Bone/Pos"]
        return bool(bones) and np.allclose(bones[0][1][4:8], quat, atol=FLOAT32_TOL)
    assert ros_node.spin_until(head_arrived, TIMEOUT_S), "the head pose did not come through"
    ros_node.spin_until(lambda: False, 0.2)  # let the remaining warm-up frames drain
    warm_up = len(osc.frames())
    for k in range(1, N_FRAMES):
        pub.frame(weights(k), STAMP0_NS + k * FRAME_NS)
        assert ros_node.spin_until(lambda: len(osc.frames()) >= warm_up + k, TIMEOUT_S), \
            f"frame {k} did not arrive"
    frames = osc.frames()[warm_up - 1:]
    assert len(frames) == N_FRAMES
    names = ARKIT_NAMES if naming == "perfect_sync" else VRM0_PRESETS
    for k, msgs in enumerate(frames):
        by = {}
        for address, args in msgs:
            by.setdefault(address, []).append(args)
        assert by["/VMC/Ext/OK"] == [[1, 3, 0, 1]]
        assert by["/VMC/Ext/T"][0][0] == pytest.approx(k * FRAME_NS * 1e-9, abs=1e-6)
        bone = by["/VMC/Ext/Bone/Pos"][0]
        assert bone[0] == "Head"
        assert np.allclose(bone[1:4], pos, atol=FLOAT32_TOL)
        assert np.allclose(bone[4:8], quat, atol=FLOAT32_TOL)
        vals = by["/VMC/Ext/Blend/Val"]
        assert [v[0] for v in vals] == list(names)
        expected = weights(k) if naming == "perfect_sync" else vrm0_weights(weights(k))
        assert np.allclose([v[1] for v in vals], expected, atol=FLOAT32_TOL)
        assert msgs[-1][0] == "/VMC/Ext/Blend/Apply"
    rc, _, err = processes.stop(proc)
    assert rc == 0, err
    assert "refused a malformed message (2 names but 1 positions;" in err


# ------------------------------------------------------------------------------ Live Link
def test_livelink_sender(processes, ros_node):
    from facecap_animator.arkit import UNREAL_INDEX

    # a Live Link v6 packet of this sender: version, then the length-prefixed device id
    rx = UdpReceiver(prefix=b"\x06" + struct.pack(">i", len(b"test-device")) + b"test-device")
    try:
        proc = start(processes, "livelink_sender", host="127.0.0.1", port=rx.port,
                     subject_name="facecap_test", device_id="test-device")
        pub = Publisher(ros_node)
        pub.wait_for()
        # head: yaw 0.3 (to the subject's left), pitch 0.2 (down), roll 0.1
        pub.head([0.3, 0.2, 0.1], [0.0, 0.0, 0.58], STAMP0_NS)
        # frame 0 until the head pose (another topic) has reached the node: then frames 1..N

        def head_arrived():
            pub.frame(weights(0), STAMP0_NS)
            return rx.poll() and decode_livelink(rx.packets[-1])["values"][52] != 0
        assert ros_node.spin_until(head_arrived, TIMEOUT_S), "the head pose did not come through"
        ros_node.spin_until(lambda: False, 0.2)  # let the remaining warm-up frames drain
        warm_up = rx.poll()
        for k in range(1, N_FRAMES):
            pub.frame(weights(k), STAMP0_NS + k * FRAME_NS)
            assert ros_node.spin_until(lambda: rx.poll() >= warm_up + k, TIMEOUT_S), \
                f"frame {k} lost"
        rx.packets = rx.packets[warm_up - 1:]
        assert len(rx.packets) == N_FRAMES
        for k, packet in enumerate(rx.packets):
            got = decode_livelink(packet)
            assert got["version"] == 6 and got["device"] == "test-device"
            assert got["subject"] == "facecap_test" and got["rate"] == (60, 1)
            # 12:00:00 UTC plus k frames of 1/60 s: frames since midnight at 60 fps
            frames = (12 * 3600 + k * FRAME_NS * 1e-9) * 60
            assert got["frame"] == int(frames)
            assert got["sub_frame"] == pytest.approx(frames - int(frames), abs=1e-3)
            assert np.allclose(got["values"][UNREAL_INDEX], weights(k), atol=FLOAT32_TOL)
            # Unreal's signs: yaw > 0 to the right, pitch > 0 up, roll > 0 to the right
            assert np.allclose(got["values"][52:55], [-0.3, -0.2, 0.1], atol=1e-6)
            assert np.all(got["values"][55:] == 0)
        rc, _, err = processes.stop(proc)
        assert rc == 0, err
    finally:
        rx.close()


# ------------------------------------------------------------------------------ robustness
def diagnostics_listener(node, name_part):
    from diagnostic_msgs.msg import DiagnosticArray

    from facecap_common.wire.diagnostics import status_values
    got = []

    def on(msg):
        for s in msg.status:
            if name_part in s.name:
                got.append((s.level, s.message, status_values(msg)[s.name]))
    node.create_subscription(DiagnosticArray, "/diagnostics", on, 10)
    return got


@pytest.mark.parametrize("case", ["no_receiver", "host_unresolved", "local_port_taken"])
def test_sender_problems_are_one_line(processes, ros_node, case):
    from diagnostic_msgs.msg import DiagnosticStatus

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("0.0.0.0", 0))
    port = free_port()
    params = {"host": "127.0.0.1", "port": port}
    expect = f"no receiver listening at 127.0.0.1:{port}"
    if case == "host_unresolved":
        params["host"], expect = "no-such-host.invalid", "does not resolve"
    elif case == "local_port_taken":
        params["local_port"] = taken.getsockname()[1]
        expect = f"local port {params['local_port']} is taken"
    try:
        proc = start(processes, "livelink_sender", **params)
        diag = diagnostics_listener(ros_node, "livelink_sender")
        pub = Publisher(ros_node)
        pub.wait_for()
        k = 0

        def warned():
            nonlocal k
            pub.frame(weights(k), STAMP0_NS + k * FRAME_NS)    # keep frames coming
            k += 1
            return any(level == DiagnosticStatus.WARN and expect in msg
                       for level, msg, _ in diag)
        assert ros_node.spin_until(warned, TIMEOUT_S), f"no WARN diagnostics with {expect!r}"
        assert proc.poll() is None, "the node exited"
        rx = None
        if case == "no_receiver":
            # the receiver appears: the stream reaches it and the problem clears
            rx = UdpReceiver(port)

            def receiving():
                nonlocal k
                pub.frame(weights(k), STAMP0_NS + k * FRAME_NS)
                k += 1
                return rx.poll() > 0 and diag[-1][0] == DiagnosticStatus.OK
            assert ros_node.spin_until(receiving, TIMEOUT_S), "the stream did not recover"
        rc, _, err = processes.stop(proc)
        if rx is not None:
            rx.close()
        assert rc == 0, err
        lines = [ln for ln in err.splitlines() if expect in ln]
        assert len(lines) == 1, err           # one line, however many frames went by
        assert "Traceback" not in err
        if case == "no_receiver":
            assert "127.0.0.1:%d: sending" % port in err
    finally:
        taken.close()


# ------------------------------------------------------------------------------ face joints
def test_face_joints(processes, ros_node):
    from sensor_msgs.msg import JointState

    from facecap_animator.arkit import INDEX
    from facecap_animator.retarget import EXAMPLE_FILE, load_retarget
    from facecap_common import qos, topics
    from facecap_common.wire.blendshapes import joint_commands_from_msg

    m = load_retarget(EXAMPLE_FILE)
    got = []
    ros_node.create_subscription(JointState, f"/facecap/{topics.FACE_JOINT_COMMANDS}",
                                 lambda msg: got.append(joint_commands_from_msg(msg)),
                                 qos.DATA_QOS)
    proc = start(processes, "face_joints")
    pub = Publisher(ros_node)
    pub.wait_for()
    w = np.zeros(52)
    w[INDEX["jawOpen"]] = 1.0
    n = 40
    for k in range(n):
        # a head pose with every frame, as the reconstructor sends them: one sent only before
        # the first frame could reach the node after the last (its head_pose reader matched
        # later than its blendshapes one), and the pan would stay 0
        pub.head([0.2, 0.0, 0.0], [0.0, 0.0, 0.58], STAMP0_NS + k * FRAME_NS)
        pub.frame(w, STAMP0_NS + k * FRAME_NS)
        assert ros_node.spin_until(lambda: len(got) > k, TIMEOUT_S), f"command {k} missing"
    names, _, _, stamp = got[0]
    assert names == m.names and stamp == STAMP0_NS
    jaw, pan = m.names.index("jaw"), m.names.index("neck_pan")
    p = np.array([g[1] for g in got])
    v = np.array([g[2] for g in got])
    assert np.all(p >= m.lower - 1e-12) and np.all(p <= m.upper + 1e-12)
    assert np.all(np.abs(v) <= m.max_velocity + 1e-9)
    assert np.all(np.diff(p[:, jaw]) <= m.max_velocity[jaw] * FRAME_NS * 1e-9 + 1e-9)
    assert p[-1, jaw] == pytest.approx(0.45)        # jawOpen 1 -> the jaw's upper limit
    assert p[-1, pan] == pytest.approx(0.2)         # neck pan follows the head yaw
    assert [g[3] for g in got] == [STAMP0_NS + k * FRAME_NS for k in range(n)]
    rc, _, err = processes.stop(proc)
    assert rc == 0, err


# ------------------------------------------------------------------------------ solver node
def test_animator_publishes_blendshapes(processes, ros_node, tmp_path):
    """Rig facial motion in (head frame, metres, ruler markers NaN), ARKit weights out of the
    animator (the FaceStage: the mesh's blinks are the weights' eyeBlinks)."""
    import yaml
    from sensor_msgs.msg import JointState, PointCloud2

    from facecap_animator.arkit import ARKIT_NAMES, INDEX
    from facecap_common import qos, topics
    from facecap_common.stages import FacialMotion
    from facecap_common.wire.blendshapes import blendshapes_from_msg
    from facecap_common.wire.markers import facial_motion_to_msg
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import PRESETS

    sim = Simulator(PRESETS["default"])
    session = tmp_path / "session.yaml"
    session.write_text(yaml.safe_dump(session_dict(sim, sim.truth(0), None)))
    head, n_session = sim.rig.head, len(sim.rig.marker_names)
    neutral = np.full((n_session, 3), np.nan)
    neutral[:head.n] = head.neutral * 1e-3
    got = []
    ros_node.create_subscription(JointState, f"/facecap/{topics.BLENDSHAPES}",
                                 lambda m: got.append(blendshapes_from_msg(m)), qos.DATA_QOS)
    pub = ros_node.create_publisher(PointCloud2, f"/facecap/{topics.FACIAL_MOTION}",
                                    qos.DATA_QOS)
    proc = start(processes, "animator", session=session, publish_marker="false")
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0, TIMEOUT_S)
    frames = 90     # 3 s: a blink or two (mean interval 2.5 s)
    truth = []
    for i in range(frames):
        xyz = neutral.copy()
        xyz[:head.n] += sim.motion.displacement(i / sim.fps) * 1e-3
        truth.append(sim.motion.weights(i / sim.fps))
        pub.publish(facial_motion_to_msg(FacialMotion(i, sim.stamp_ns(i), xyz, neutral),
                                         topics.HEAD_FRAME))
        assert ros_node.spin_until(lambda: len(got) > i, TIMEOUT_S), f"frame {i} not solved"
    assert [b.stamp_ns for b in got] == [sim.stamp_ns(i) for i in range(frames)]
    assert all(b.names == ARKIT_NAMES for b in got)
    w = np.array([b.weights for b in got])
    assert w.min() >= 0.0 and w.max() <= 1.0
    jaw = np.corrcoef(w[:, INDEX["jawOpen"]], np.array(truth)[:, 0])[0, 1]
    assert jaw > 0.9
    # the eyelids: the animator's blink process on the same stamps (both eyes together)
    from facecap_animator.blink import BlinkProcess
    from facecap_common.session import load_session
    a = load_session(session).animation
    blinks = BlinkProcess(a.blink_period_s, a.blink_duration_s, a.blink_seed)
    expected = [blinks.closure(sim.stamp_ns(i) * 1e-9) for i in range(frames)]
    assert max(expected) > 0.5                  # these 3 s hold a blink
    assert np.allclose(w[:, INDEX["eyeBlinkLeft"]], expected)
    assert np.allclose(w[:, INDEX["eyeBlinkRight"]], expected)
    rc, _, err = processes.stop(proc)
    assert rc == 0, err
