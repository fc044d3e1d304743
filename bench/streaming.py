#!/usr/bin/env python3
"""Latency of the streaming nodes, message in to packet out, at 60 Hz on loopback (issue 8).

The bench process publishes, on absolute 60 Hz deadlines, each message stamped with its publish
time (``time.time_ns``), and receives what the nodes (each its own process, console scripts of
``make venv``) send: UDP datagrams on sockets bound to free ports on 127.0.0.1, and
``face_joint_commands`` over ROS. Latency = receive time - the input's stamp (both the wall
clock of this machine). Two set-ups:

- ``hop``: ``blendshapes`` (JointState) in -> ``vmc_sender`` (OSC bundles; the frame's last
  bundle counts), ``livelink_sender`` (one packet), ``face_joints`` (JointState out);
- ``chain``: ``facial_motion`` (the rig's motion, PointCloud2) in -> ``animator`` ->
  ``blendshapes`` -> ``vmc_sender`` / ``livelink_sender`` / ``face_joints``.

The first ``WARM_UP_S`` seconds of frames are not counted (the solver attaches the markers to
the model on its first message). A frame is identified by its stamp: VMC's ``/VMC/Ext/T``
(seconds since the first frame), Live Link's frame time (frames since UTC midnight), the
JointState's header. Prints a markdown table (p50, p95, max in ms, frames received / sent).

    .venv/bin/python bench/streaming.py [--seconds 10] [--rate 60]
"""
from __future__ import annotations

import argparse
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from facecap_bringup.launch import signal_group

BIN = Path(sys.executable).parent
DOMAIN_ID = 100 + os.getpid() % 100
SUBSCRIBE_TIMEOUT_S = 30.0
DRAIN_S = 1.0               # after the last frame, wait this long for stragglers
MATCH_TOL_NS = 2_000_000    # a decoded stamp matches a sent one within 2 ms (float32 times)
# Frames sent before the measured ones: the solver attaches the markers on its first message
# (~0.5 s) and every process warms up its caches; those frames are not counted.
WARM_UP_S = 2.0


class UdpCollector:
    """Receives datagrams on a free 127.0.0.1 port in a thread: (receive time ns, bytes)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.got: list[tuple[int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            self.got.append((time.time_ns(), data))

    def close(self):
        self._stop.set()
        self._thread.join()
        self.sock.close()


def vmc_stamps(got, stamp0: int) -> list[tuple[int, int]]:
    """(receive ns, frame stamp ns) of each frame's bundle that carries /VMC/Ext/Blend/Apply."""
    from pythonosc.osc_bundle import OscBundle
    out, t_frame = [], None
    for recv, data in got:
        for m in OscBundle(data):
            if m.address == "/VMC/Ext/T":
                t_frame = m.params[0]
            elif m.address == "/VMC/Ext/Blend/Apply" and t_frame is not None:
                out.append((recv, stamp0 + int(round(t_frame * 1e9))))
    return out


def livelink_stamps(got, midnight_ns: int, rate: int) -> list[tuple[int, int]]:
    out = []
    for recv, data in got:
        off = 1
        for _ in range(2):
            n, = struct.unpack_from(">i", data, off)
            off += 4 + n
        frame, sub, num, den = struct.unpack_from(">ifii", data, off)
        out.append((recv, midnight_ns + int(round((frame + sub) * den / num * 1e9))))
    return out


def latencies(pairs, sent: np.ndarray) -> np.ndarray:
    """ms from each sent stamp to its first arrival (frames that never arrived are left out)."""
    first = {}
    for recv, stamp in pairs:
        k = int(np.searchsorted(sent, stamp))
        for j in (k - 1, k):
            if 0 <= j < len(sent) and abs(int(sent[j]) - stamp) <= MATCH_TOL_NS:
                first.setdefault(j, recv - int(sent[j]))
    return np.array(sorted(first.values())) / 1e6 if first else np.zeros(0)


def start(name, env, **params):
    cmd = [str(BIN / name), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def run(setup: str, seconds: float, rate: int, workdir: Path) -> list[tuple[str, np.ndarray, int]]:
    import rclpy
    from sensor_msgs.msg import JointState, PointCloud2

    from facecap_animator.arkit import ARKIT_NAMES
    from facecap_common import qos, topics
    from facecap_common.dds import ensure_dds_profile
    from facecap_common.stages import Blendshapes, FacialMotion
    from facecap_common.wire.blendshapes import blendshapes_to_msg
    from facecap_common.wire.header import stamp_ns
    from facecap_common.wire.markers import facial_motion_to_msg
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import PRESETS

    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    vmc, ll = UdpCollector(), UdpCollector()
    procs = [start("vmc_sender", env, port=vmc.port, naming="perfect_sync"),
             start("livelink_sender", env, port=ll.port, frame_rate=rate),
             start("face_joints", env)]
    sim = Simulator(PRESETS["default"])
    head, n_session = sim.rig.head, len(sim.rig.marker_names)
    if setup == "chain":
        import yaml
        session = workdir / "session.yaml"
        session.write_text(yaml.safe_dump(session_dict(sim, sim.truth(0), None)))
        procs.append(start("animator", env, session=session, publish_marker="false"))
    ensure_dds_profile()
    rclpy.init()
    node = rclpy.create_node("bench_streaming", namespace=topics.NAMESPACE)
    joints = []
    node.create_subscription(JointState, topics.FACE_JOINT_COMMANDS,
                             lambda m: joints.append((time.time_ns(), stamp_ns(m.header))),
                             qos.DATA_QOS)
    if setup == "chain":
        pub = node.create_publisher(PointCloud2, topics.FACIAL_MOTION, qos.DATA_QOS)
    else:
        pub = node.create_publisher(JointState, topics.BLENDSHAPES, qos.DATA_QOS)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Event()

    def spinner():
        while not spin.is_set():
            executor.spin_once(timeout_sec=0.05)
    t_spin = threading.Thread(target=spinner, daemon=True)
    t_spin.start()
    try:
        deadline = time.monotonic() + SUBSCRIBE_TIMEOUT_S
        want = 1 if setup == "chain" else 3
        while pub.get_subscription_count() < want:
            if time.monotonic() > deadline:
                raise SystemExit(f"{setup}: the nodes did not subscribe: "
                                 + " | ".join((p.stderr.read() if p.poll() is not None else "")
                                              for p in procs))
            time.sleep(0.05)
        time.sleep(1.0)      # the chain's downstream subscriptions discover each other too
        neutral = np.full((n_session, 3), np.nan)
        neutral[:head.n] = head.neutral * 1e-3
        n = int(seconds * rate)
        warm = int(WARM_UP_S * rate)
        first_stamp = 0
        sent = np.zeros(n, np.int64)
        t0 = time.monotonic()
        for i in range(-warm, n):
            delay = t0 + (i + warm) / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stamp = time.time_ns()
            if setup == "chain":
                xyz = neutral.copy()
                xyz[:head.n] += sim.motion.displacement(abs(i) / rate) * 1e-3
                msg = facial_motion_to_msg(FacialMotion(i, stamp, xyz, neutral),
                                           topics.HEAD_FRAME)
            else:
                msg = blendshapes_to_msg(Blendshapes(i, stamp, ARKIT_NAMES,
                                                     np.full(52, (abs(i) % 100) / 100)))
            if i == -warm:
                first_stamp = stamp      # the vmc_sender's /VMC/Ext/T counts from here
            if i >= 0:
                sent[i] = stamp
            pub.publish(msg)
        time.sleep(DRAIN_S)
    finally:
        spin.set()
        t_spin.join()
        for p in procs:
            signal_group(p, 2)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                signal_group(p, 9)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        vmc.close()
        ll.close()
    midnight = int(sent[0]) - int(sent[0]) % (86_400 * 10**9)
    return [("vmc_sender (last bundle)", latencies(vmc_stamps(vmc.got, first_stamp), sent), n),
            ("livelink_sender", latencies(livelink_stamps(ll.got, midnight, rate), sent), n),
            ("face_joints", latencies(joints, sent), n)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=int, default=60)
    ap.add_argument("--setups", default="hop,chain")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for setup in args.setups.split(","):
            for name, lat, n in run(setup, args.seconds, args.rate, Path(tmp)):
                rows.append((setup, name, lat, n))
    print(f"| set-up | output | p50 ms | p95 ms | max ms | frames out / in ({args.rate} Hz) |")
    print("|---|---|---|---|---|---|")
    for setup, name, lat, n in rows:
        if len(lat):
            print(f"| {setup} | {name} | {np.median(lat):.2f} | {np.percentile(lat, 95):.2f} | "
                  f"{lat.max():.2f} | {len(lat)} / {n} |")
        else:
            print(f"| {setup} | {name} | - | - | - | 0 / {n} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
