#!/usr/bin/env python3
"""CPU per message of each stage node, as its own process, fed real messages at a fixed rate.

Each node (``python -m <module>``, the session of ``bench/graph.py``'s 720x480 capture) runs
alone in a private ``ROS_DOMAIN_ID``; this bench publishes its input topic at ``--rate`` from
real messages and subscribes raw to its output:

- ``frame_source``: plays ``bench/graph.py``'s 720x480 capture (jpeg) at ``--rate``,
  ``restamp:=true``, looping; the bench subscribes ``image_raw`` (so the frames are sent);
- ``tracker``: ``image_raw`` (bgr8, the capture's frames forward and back, packed by
  ``wire.image``), ``queue_depth`` 1 as live: it drops what arrives while it works;
- ``reconstructor``: ``markers_2d`` and ``animator``: ``facial_motion``, both as
  ``facecap process`` published them on the sample (its ``capture.mcap``), forward and back.

Every input is published as serialised CDR with its header stamp set to the publish time.
CPU is user + system time of the node process (``/proc/PID/stat``): idle (the node up, no
input, ``--idle`` s) and while the inputs play (from the first to ``--seconds`` later, plus the
drain), as ms per input message and per output message, minus the idle rate.

``--profile DIR``: the node runs under cProfile, every thread (the executor's and the worker's)
with its own profile, merged; the top ``--top`` entries by own time are printed per node and
the stats written to ``DIR/<node>.prof``.

    .venv/bin/python bench/node_overhead.py [--nodes reconstructor,animator,tracker,frame_source]
                                            [--seconds 5] [--rate 60] [--profile DIR]
    .venv/bin/python bench/node_overhead.py --paths     # the conversion paths, in one process
"""
from __future__ import annotations

import argparse
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

NODES = ("reconstructor", "animator", "tracker", "frame_source")
MODULES = {"frame_source": "facecap_tracker.frame_source_node",
           "tracker": "facecap_tracker.tracker_node",
           "reconstructor": "facecap_geometry.reconstructor_node",
           "animator": "facecap_animator.animator_node"}
# (input topic, input type, output topic) per node; frame_source has no input.
TOPICS = {"frame_source": (None, None, "image_raw"),
          "tracker": ("image_raw", "sensor_msgs/msg/Image", "markers_2d"),
          "reconstructor": ("markers_2d", "sensor_msgs/msg/PointCloud2", "facial_motion"),
          "animator": ("facial_motion", "sensor_msgs/msg/PointCloud2", "face_mesh/vertices")}
START_TIMEOUT_S = 60.0
DRAIN_S = 1.0            # after the last input: the node works off its queue
STOP_TIMEOUT_S = 10.0
CDR_STAMP_OFFSET = 4     # header.stamp right after the 4-byte encapsulation header


# ------------------------------------------------------------------------------ inputs
def inputs(cache: Path) -> tuple[Path, Path, dict[str, list[bytes]]]:
    """The 720x480 capture bag and session of bench/graph.py, and the serialised input
    messages of each node (real messages: the capture's frames, facecap process's topics)."""
    import cv2
    import numpy as np
    from rclpy.serialization import serialize_message

    from facecap_common.bag import BagReader
    from facecap_common.wire.header import header
    from facecap_common.wire.image import image_to_msg
    from graph import make_capture

    bag, session = make_capture("720x480", 0, cache)
    processed = cache / "node_overhead_process"
    if not (processed / "capture.mcap").exists():
        subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "process",
                        str(REPO / "bags" / "sample.mcap"), "--out", str(processed), "--quiet"],
                       check=True, stdout=subprocess.DEVNULL)
    frames = []
    for m in BagReader(bag).messages():
        img = cv2.imdecode(np.frombuffer(bytes(m.msg.data), np.uint8), cv2.IMREAD_COLOR)
        frames.append(serialize_message(image_to_msg(img, header(0, m.msg.header.frame_id))))
    out = {"tracker": frames}
    reader = BagReader(processed / "capture.mcap")
    for node, topic in (("reconstructor", "markers_2d"), ("animator", "facial_motion")):
        msgs = [r.data for r in reader.raw_messages([f"/facecap/{topic}"])]
        out[node] = msgs + msgs[-2:0:-1]       # forward and back: no jump at the loop
    return bag, session, out


def with_stamp(data: bytes, stamp_ns: int) -> bytes:
    """``data`` (little-endian CDR whose first field is a Header) with a new header stamp."""
    return b"".join((data[:CDR_STAMP_OFFSET], struct.pack("<iI", *divmod(stamp_ns, 10**9)),
                     data[CDR_STAMP_OFFSET + 8:]))


# ------------------------------------------------------------------------------ CPU
def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds so far of the threads of a process by role: ``main`` (the executor's
    thread), ``python`` (the other Python threads: the stage's worker), and Fast DDS's threads
    by their name (``dds.shm.*``: shared-memory receive, ``dds.ev.*``: events, ...)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            head, tail = (task / "stat").read_text().rsplit(")", 1)
        except OSError:
            continue
        name = "main" if task.name == str(pid) else head.split("(", 1)[1].split(".")[0]
        name = {"python": "worker"}.get(name, name)
        fields = tail.split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


# ------------------------------------------------------------------------------ one node
def run_node(name: str, session: Path, bag: Path, msgs: list[bytes] | None, rate: float,
             seconds: float, idle_s: float, warm_up_s: float, domain: int,
             profile: Path | None, mirrors: Path) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from facecap_common import qos
    from facecap_common.bag.reader import message_class
    from facecap_common.dds import ensure_dds_profile

    in_topic, in_type, out_topic = TOPICS[name]
    params = ["-p", f"session:={session}"]
    if name == "reconstructor":    # no plane estimate: the per-frame path only
        params += ["-p", f"mirrors_file:={mirrors}"]
    if name == "frame_source":
        params += ["-p", f"source:={bag}", "-p", f"rate:={rate:g}", "-p", "restamp:=true",
                   "-p", "loop:=true", "-p", "wait_for_subscribers:=1"]
    cmd = [sys.executable, "-m", MODULES[name], "--ros-args", *params]
    if profile is not None:
        cmd = [sys.executable, __file__, "--child-profile", str(profile / f"{name}.prof"),
               MODULES[name], "--ros-args", *params]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ensure_dds_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("facecap_bench_node_overhead", context=ctx)
    got = []
    lock = threading.Lock()

    def on_output(data):
        with lock:
            got.append(time.monotonic())
    out_qos = qos.IMAGE_QOS if out_topic == "image_raw" else qos.BURST_QOS
    out_type = "sensor_msgs/msg/Image" if out_topic == "image_raw" else \
        "sensor_msgs/msg/PointCloud2"
    sub = node.create_subscription(message_class(out_type), f"/facecap/{out_topic}", on_output,
                                   out_qos, raw=True)
    pub = None
    if in_topic is not None:
        pub = node.create_publisher(message_class(in_type), f"/facecap/{in_topic}",
                                    qos.IMAGE_QOS if in_topic == "image_raw" else qos.BURST_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    stop = threading.Event()
    spin = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05)
                                            for _ in iter(stop.is_set, True)], daemon=True)
    spin.start()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, text=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while (pub is not None and pub.get_subscription_count() < 1) or \
                sub.get_publisher_count() < 1:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"{name} did not come up: {proc.stderr.read()[-500:]}")
            time.sleep(0.05)
        time.sleep(idle_s if pub is not None else 0.0)   # frame_source starts at once
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        time.sleep(idle_s if pub is not None else 0.0)
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
        idle_rate = (c1 - c0) / (t1 - t0) if t1 > t0 else 0.0
        sent = 0
        start = time.monotonic()
        marks = {}      # the CPU time and the counts once the warm-up is over
        period = 1.0 / rate
        warm_end = start + warm_up_s     # moved on until warm_up_s after the first output
        while not marks or time.monotonic() < marks["t"] + seconds:
            with lock:
                first = got[0] if got else None
            if first is None and time.monotonic() - start > START_TIMEOUT_S:
                raise RuntimeError(f"{name}: no {out_topic} within {START_TIMEOUT_S:g} s")
            warm_end = max(warm_end, (first or time.monotonic()) + warm_up_s)
            if not marks and time.monotonic() >= warm_end:
                with lock:
                    marks = {"cpu": cpu_seconds(proc.pid), "t": time.monotonic(), "sent": sent,
                             "got": len(got), "threads": thread_cpu(proc.pid)}
            if pub is None:
                time.sleep(period)
                continue
            delay = start + sent * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.publish(with_stamp(msgs[sent % len(msgs)], time.time_ns()))
            sent += 1
        time.sleep(DRAIN_S)
        c2, t2 = cpu_seconds(proc.pid), time.monotonic()
        threads = {k: v - marks["threads"].get(k, 0.0) for k, v in thread_cpu(proc.pid).items()}
        with lock:
            outputs = len(got) - marks["got"]
        busy = c2 - marks["cpu"] - idle_rate * (t2 - marks["t"])
        inputs_n = sent - marks["sent"] if pub is not None else outputs
        return {"node": name, "inputs": inputs_n, "outputs": outputs, "idle_pct": 100 * idle_rate,
                "cpu_s": c2 - marks["cpu"], "ms_per_input": 1e3 * busy / max(inputs_n, 1),
                "ms_per_output": 1e3 * busy / max(outputs, 1),
                "cores": (c2 - marks["cpu"]) / (t2 - marks["t"]),
                "threads_ms": {k: 1e3 * v / max(sent - marks["sent"] if pub is not None
                                                 else outputs, 1)
                               for k, v in sorted(threads.items(), key=lambda kv: -kv[1])
                               if v > 0}}
    finally:
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        stop.set()
        spin.join(timeout=2)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


# ------------------------------------------------------------------------------ profiling
def child_profile(out: str, module: str, argv: list[str]) -> int:
    """Run ``module``'s ``main`` with every thread under its own cProfile; on exit the merged
    stats go to ``out``."""
    import cProfile
    import importlib
    import pstats

    profiles = []
    original = threading.Thread.run

    def run(self):
        prof = cProfile.Profile(time.thread_time)
        profiles.append(prof)
        prof.enable()
        try:
            original(self)
        finally:
            prof.disable()
    threading.Thread.run = run
    main_prof = cProfile.Profile(time.thread_time)
    profiles.append(main_prof)
    mod = importlib.import_module(module)
    code = 0
    main_prof.enable()
    try:
        mod.main([module, *argv])
    except SystemExit as e:
        code = int(e.code or 0)
    finally:
        main_prof.disable()
        stats = pstats.Stats(profiles[0])
        for p in profiles[1:]:
            try:
                stats.add(p)
            except TypeError:   # a thread whose profile has no data
                pass
        stats.dump_stats(out)
    return code


def print_profile(path: Path, top: int) -> None:
    import io
    import pstats

    buf = io.StringIO()
    pstats.Stats(str(path), stream=buf).sort_stats("tottime").print_stats(top)
    text = buf.getvalue()
    print("```\n" + text[text.find("   ncalls"):].rstrip().replace(str(REPO) + "/", "")
          + "\n```")


# ------------------------------------------------------------------------------ wire paths
def wire_paths(cache: Path, repeats: int = 3) -> list[tuple[str, str, float, float]]:
    """Per node and step, ms per message of the message-object path (``*_to_msg`` +
    ``serialize_message``, which is what ``publish`` of a message does: convert to C and
    serialise; ``deserialize_message`` + ``*_from_msg``, what a subscription's take and the
    worker do) and of the serialised path the nodes use, in one process on the real messages of
    :func:`inputs` (a warm loop: a node doing it once per frame pays more)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image, PointCloud2

    from facecap_common.bag import BagReader
    from facecap_common.session import load_session
    from facecap_common.wire.camera_info import camera_info_to_msg
    from facecap_common.wire.header import cdr_with_stamp, header
    from facecap_common.wire.image import image_from_cdr, image_from_msg, image_to_cdr, \
        image_to_msg
    from facecap_common.wire.markers import (facial_motion_from_msg, facial_motion_to_cdr,
                                             facial_motion_to_msg, markers_2d_from_msg,
                                             markers_2d_to_cdr, markers_2d_to_msg,
                                             markers_3d_stage_from_msg, markers_3d_stage_to_cdr,
                                             markers_3d_stage_to_msg)
    from facecap_common.wire.mesh import vertices_from_cloud, vertices_to_cloud, \
        vertices_to_cloud_cdr
    from facecap_common.wire.pointcloud import cloud_from_cdr

    _, session_path, msgs = inputs(cache)
    session = load_session(session_path)
    n = len(session.markers)
    reader = BagReader(cache / "node_overhead_process" / "capture.mcap")
    raw = {t: [r.data for r in reader.raw_messages([f"/facecap/{t}"])]
           for t in ("markers_3d", "face_mesh/vertices")}
    m2d = [markers_2d_from_msg(deserialize_message(d, PointCloud2), n)
           for d in msgs["reconstructor"]]
    m3d = [markers_3d_stage_from_msg(deserialize_message(d, PointCloud2), n)
           for d in raw["markers_3d"]]
    motion = [facial_motion_from_msg(deserialize_message(d, PointCloud2), n)
              for d in msgs["animator"]]
    verts = [vertices_from_cloud(deserialize_message(d, PointCloud2))[0]
             for d in raw["face_mesh/vertices"]]
    frames = [image_from_msg(deserialize_message(d, Image)) for d in msgs["tracker"][:30]]
    cam, fid, stamp = session.camera, "facecap_camera_optical", 1_700_000_000_000_000_000
    info = serialize_message(camera_info_to_msg(cam, header(0, fid)))
    steps = [
        ("frame_source", "image_raw + camera_info out",
         lambda i: (serialize_message(image_to_msg(frames[i % 30], header(stamp, fid))),
                    serialize_message(camera_info_to_msg(cam, header(stamp, fid)))),
         lambda i: (image_to_cdr(frames[i % 30], stamp, fid), cdr_with_stamp(info, stamp))),
        ("tracker", "image_raw in (take + unpack)",
         lambda i: image_from_msg(deserialize_message(msgs["tracker"][i % 30], Image)),
         lambda i: image_from_msg(image_from_cdr(msgs["tracker"][i % 30]))),
        ("tracker", "markers_2d out",
         lambda i: serialize_message(markers_2d_to_msg(m2d[i % len(m2d)], fid)),
         lambda i: markers_2d_to_cdr(m2d[i % len(m2d)], fid)),
        ("reconstructor", "markers_2d in",
         lambda i: markers_2d_from_msg(deserialize_message(msgs["reconstructor"][
             i % len(m2d)], PointCloud2), n),
         lambda i: markers_2d_from_msg(cloud_from_cdr(msgs["reconstructor"][i % len(m2d)]), n)),
        ("reconstructor", "markers_3d + facial_motion out",
         lambda i: (serialize_message(markers_3d_stage_to_msg(m3d[i % len(m3d)], fid)),
                    serialize_message(facial_motion_to_msg(motion[i % len(motion)], "h"))),
         lambda i: (markers_3d_stage_to_cdr(m3d[i % len(m3d)], fid),
                    facial_motion_to_cdr(motion[i % len(motion)], "h"))),
        ("animator", "facial_motion in",
         lambda i: facial_motion_from_msg(deserialize_message(msgs["animator"][
             i % len(motion)], PointCloud2), n),
         lambda i: facial_motion_from_msg(cloud_from_cdr(msgs["animator"][i % len(motion)]), n)),
        ("animator", "face_mesh/vertices out",
         lambda i: serialize_message(vertices_to_cloud(verts[i % len(verts)], stamp, "h")),
         lambda i: vertices_to_cloud_cdr(verts[i % len(verts)], stamp, "h")),
    ]
    rows = []
    for node, what, old, new in steps:
        best = []
        for fn in (old, new):
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                for i in range(60):
                    fn(i)
                times.append((time.perf_counter() - t0) / 60)
            best.append(1e3 * min(times))
        rows.append((node, what, *best))
    return rows


# ------------------------------------------------------------------------------ main
def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child-profile":
        return child_profile(argv[1], argv[2], argv[3:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", default=",".join(NODES))
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=60.0)
    ap.add_argument("--idle", type=float, default=1.0)
    ap.add_argument("--warm-up", type=float, default=2.0)
    ap.add_argument("--cache", type=Path, default=REPO / "out" / "bench_graph")
    ap.add_argument("--profile", type=Path, default=None)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--paths", action="store_true",
                    help="only the in-process table of the message-object vs serialised paths")
    a = ap.parse_args(argv)
    if a.paths:
        load = os.getloadavg()
        rows = wire_paths(a.cache)
        print(f"wire paths, ms per message (best of 3 x 60, one process; load average "
              f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}):\n")
        print("| node | step | message objects | serialised (now) |")
        print("|---|---|---|---|")
        for node, what, old, new in rows:
            print(f"| {node} | {what} | {old:.3f} | {new:.3f} |")
        return 0
    names = [n for n in a.nodes.split(",") if n]
    bag, session, msgs = inputs(a.cache)
    if a.profile is not None:
        a.profile.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    rows = []
    for i, name in enumerate(names):
        domain = 101 + (os.getpid() + i) % 100
        rows.append(run_node(name, session, bag, msgs.get(name), a.rate, a.seconds, a.idle,
                             a.warm_up, domain, a.profile,
                             a.cache / "node_overhead_process" / "mirrors.yaml"))
    print(f"node overhead: {a.rate:g} Hz for {a.seconds:g} s per node, 720x480; load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the start, "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end\n")
    print("| node | inputs | outputs | idle CPU % | cores while fed | CPU ms per input | "
          "CPU ms per output |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['node']} | {r['inputs']} | {r['outputs']} | {r['idle_pct']:.1f} | "
              f"{r['cores']:.2f} | {r['ms_per_input']:.2f} | {r['ms_per_output']:.2f} |")
    print("\nCPU ms per input by thread (name: ms):")
    for r in rows:
        print(f"- {r['node']}: " + ", ".join(f"{k} {v:.2f}" for k, v in r["threads_ms"].items()))
    if a.profile is not None:
        for name in names:
            print(f"\n{name} (cProfile, every thread, by own time):")
            print_profile(a.profile / f"{name}.prof", a.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
