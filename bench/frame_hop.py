#!/usr/bin/env python3
"""Hop latency and loss of bgr8 frames between two processes on loopback (facecap's image QoS).

For each cell (DDS profile x image size x rate) a publisher process sends synthetic frames on
absolute deadlines with publish-time header stamps (``wire.image.image_to_msg`` +
``wire.header.header``, as ``frame_source`` does for files) and a subscriber process records
``receive time - header stamp`` and which frames arrived. Prints a markdown table.

    .venv/bin/python bench/frame_hop.py [--seconds 4] [--sizes 720x480,1920x1080] [--rates 30,60]

Profiles: ``shipped`` = facecap's Fast DDS profile (FACECAP_DDS_PROFILE unset),
``default`` = Fast DDS built-in transports (FACECAP_DDS_PROFILE=default); any other
``--profiles`` entry is taken as the path of an XML profile. Each run uses its own
ROS_DOMAIN_ID with discovery limited to localhost; child processes are always killed.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from facecap_bringup.launch import signal_group

TOPIC = "/facecap_bench/image_raw"
PROFILES = {"shipped": None, "default": "default"}


# ------------------------------------------------------------------------------ child roles
def _init(name):
    from facecap_common.dds import ensure_dds_profile
    ensure_dds_profile()
    import rclpy
    rclpy.init()
    return rclpy, rclpy.create_node(name)


def run_publisher(width: int, height: int, rate: float, n: int) -> None:
    import numpy as np
    from sensor_msgs.msg import Image

    from facecap_common.qos import IMAGE_QOS
    from facecap_common.wire.header import header
    from facecap_common.wire.image import image_to_msg
    from facecap_tracker.sources import Frame, Pacer

    rclpy, node = _init("bench_pub")
    pub = node.create_publisher(Image, TOPIC, IMAGE_QOS)
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)  # let the subscriber side finish matching too (PLATFORM.md: discovery)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (height, width, 3), np.uint8)
    pacer = Pacer(rate)
    clock = node.get_clock()
    for seq in range(n):
        img = base
        img[0, :8, 0] = np.frombuffer(np.int64(seq).tobytes(), np.uint8)  # sequence number
        msg = image_to_msg(img, header(0, "bench"))
        pacer.wait(Frame(img, seq, None))
        msg.header = header(clock.now().nanoseconds, "bench")
        pub.publish(msg)
    time.sleep(1.0)
    print(json.dumps({"late": pacer.late}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def run_subscriber(n: int, timeout: float) -> None:
    import numpy as np
    from sensor_msgs.msg import Image

    from facecap_common.qos import IMAGE_QOS
    from facecap_common.wire.header import stamp_ns

    rclpy, node = _init("bench_sub")
    lat, seqs = [], []

    def on_image(msg):
        t = time.time_ns()
        lat.append(t - stamp_ns(msg.header))
        seqs.append(int(np.frombuffer(bytes(msg.data[:8 * 3:3]), np.uint8).view(np.int64)[0]))

    node.create_subscription(Image, TOPIC, on_image, IMAGE_QOS)
    end = time.monotonic() + timeout
    while time.monotonic() < end and (not seqs or seqs[-1] < n - 1):
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps({"lat_ns": lat, "seqs": seqs}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


# ---------------------------------------------------------------------------------- driver
class Children:
    def __init__(self):
        self.procs = []

    def start(self, args, env):
        p = subprocess.Popen([sys.executable, __file__, *args], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.procs.append(p)
        return p

    def kill_all(self):
        for p in self.procs:
            if p.poll() is None:
                signal_group(p, signal.SIGKILL)
            try:
                p.communicate(timeout=5)
            except Exception:
                pass
        self.procs.clear()


def run_cell(children, domain, profile, width, height, rate, seconds):
    import numpy as np
    env = dict(os.environ)
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                "FACECAP_DDS_PROFILE"):
        env.pop(var, None)
    choice = PROFILES.get(profile, profile)   # a name above, or the path of an XML profile
    if choice:
        env["FACECAP_DDS_PROFILE"] = choice
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    n = int(round(rate * seconds))
    try:
        sub = children.start(["--role", "sub", "--n", str(n), "--timeout", str(seconds + 25)],
                             env)
        time.sleep(0.3)
        pub = children.start(["--role", "pub", "--n", str(n), "--rate", str(rate),
                              "--size", f"{width}x{height}"], env)
        out, err = sub.communicate(timeout=seconds + 40)
        pub_out, pub_err = pub.communicate(timeout=15)
    finally:
        children.kill_all()
    if sub.returncode != 0 or not out.strip():
        raise RuntimeError(f"subscriber failed: {err.strip()[-500:]}")
    res = json.loads(out.strip().splitlines()[-1])
    lat = np.array(res["lat_ns"], float) / 1e6
    received = len(set(res["seqs"]))
    late = json.loads(pub_out.strip().splitlines()[-1])["late"] if pub_out.strip() else -1
    return {"profile": profile, "size": f"{width}x{height}", "rate": rate, "sent": n,
            "received": received, "loss_pct": 100.0 * (n - received) / n,
            "p50": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "p95": float(np.percentile(lat, 95)) if lat.size else float("nan"),
            "max": float(lat.max()) if lat.size else float("nan"), "pub_late": late}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["driver", "pub", "sub"], default="driver")
    ap.add_argument("--n", type=int, default=0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--size", default="720x480")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=4.0, help="frames per cell, in seconds")
    ap.add_argument("--sizes", default="720x480,1920x1080")
    ap.add_argument("--rates", default="30,60")
    ap.add_argument("--profiles", default="shipped,default")
    ap.add_argument("--json", help="also write the results to this file")
    a = ap.parse_args(argv)
    if a.role == "pub":
        w, h = map(int, a.size.split("x"))
        return run_publisher(w, h, a.rate, a.n)
    if a.role == "sub":
        return run_subscriber(a.n, a.timeout)

    children = Children()
    signal.signal(signal.SIGTERM, lambda *_: (children.kill_all(), sys.exit(1)))
    domain = 150 + os.getpid() % 70
    rows = []
    print("| DDS profile | image | rate Hz | sent | lost % | p50 ms | p95 ms | max ms |")
    print("|---|---|---|---|---|---|---|---|")
    try:
        for profile in a.profiles.split(","):
            for size in a.sizes.split(","):
                w, h = map(int, size.split("x"))
                for rate in map(float, a.rates.split(",")):
                    r = run_cell(children, domain, profile, w, h, rate, a.seconds)
                    rows.append(r)
                    print(f"| {profile} | {r['size']} | {rate:g} | {r['sent']} | "
                          f"{r['loss_pct']:.1f} | {r['p50']:.1f} | {r['p95']:.1f} | "
                          f"{r['max']:.1f} |", flush=True)
    finally:
        children.kill_all()
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
