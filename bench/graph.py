#!/usr/bin/env python3
"""End-to-end latency and drops of the node graph across its processes, and offline speed.

For each cell (image size x rate) the graph of ``facecap launch`` (``graph_spec.graph``: the
same nodes, parameters and one ``--params-file``) runs as separate processes in its own
``ROS_DOMAIN_ID`` with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: ``frame_source`` plays a
capture at the cell's rate with ``restamp:=true`` (each frame's header stamp is its publish
time), ``tracker`` -> ``reconstructor`` -> ``animator``. A bench-side subscriber takes every
stage topic raw (only the header stamp is read) and notes its receive time; per topic the latency
is receive time - stamp (from the frame's publication), per hop the difference of the receive
times of the same stamp on a topic and on the one before it. Drops: the stamps a topic lacks of
those its input had (frames in vs messages out). The first ``warm-up`` seconds of frames (the
reconstructor's calibration window, ``plane_frames``: it holds its first ``first_plane_frames``
frames for the mirror-plane estimate and answers them in a burst, then estimates the planes
again at twice as many frames up to the window, each time a pause of up to a few seconds)
count for drops but not for latency.

Captures: 720x480 is ``bags/sample.mcap``'s 75 frames played forward and back (no jump at a
loop) as long as the cell needs; 1920x1080 is the same frames upscaled 2.25x (to 1620x1080,
centred) with the session scaled to it (camera, view polygons, clicks and the tracker's pixel
sizes). Both are written once into ``--cache`` (default ``out/bench_graph``).

Offline: ``facecap process bags/sample.mcap`` (every output) timed as a command, frames/s
against real time (30 fps). ``--profile``: cProfile of that run, the top cumulative entries.

    .venv/bin/python bench/graph.py [--seconds 15] [--rates 30,60] [--sizes 720x480,1920x1080]
                                    [--no-process] [--profile] [--json FILE]

Targets (issue 9): at 60 Hz 720x480 p50 <= 10 ms and p99 <= 25 ms from frame publish to
face_mesh/vertices with nothing dropped; ``process`` >= 10x real time.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from facecap_bringup import graph_spec
from facecap_bringup.launch import (PRIVATE_DOMAIN_BASE, PRIVATE_DOMAIN_SPAN, Graph, NodeSpec,
                                    wait_for_subscriptions, wait_until)
from facecap_common import topics

REPO = Path(__file__).resolve().parents[1]

SAMPLE = REPO / "bags" / "sample.mcap"
NS = topics.NAMESPACE
# The cells of the issue: 720x480 at 30 and 60 Hz, 1080p at 30 Hz (--rates/--sizes filter).
CELLS = (("720x480", 30.0), ("720x480", 60.0), ("1920x1080", 30.0))
# Topics in graph order: (topic, the topic it is computed from, the stage that sends it).
HOPS = ((topics.IMAGE_RAW, None, "frame_source -> DDS -> bench"),
        (topics.MARKERS_2D, topics.IMAGE_RAW, "tracker"),
        (topics.MARKERS_3D, topics.MARKERS_2D, "reconstructor"),
        (topics.FACIAL_MOTION, topics.MARKERS_2D, "reconstructor"),
        (topics.FACE_MESH_VERTICES, topics.FACIAL_MOTION, "animator"))
END_TOPIC = topics.FACE_MESH_VERTICES
# Subscriptions the graph has before the frames start (stages + this bench), as facecap demo.
CONSUMERS = {f"{NS}/{topics.IMAGE_RAW}": 2, f"{NS}/{topics.MARKERS_2D}": 2,
             f"{NS}/{topics.FACIAL_MOTION}": 2, f"{NS}/{topics.MARKERS_3D}": 1,
             f"{NS}/{topics.FACE_MESH_VERTICES}": 1}
# Frames not counted for latency: at least this long, and the calibration window's frames plus
# its last plane estimate (~4 s for 450 frames on this machine).
MIN_WARM_UP_S = 3.0
PLANE_WARM_UP_EXTRA_S = 5.0
# ... and not before this long after the first face_mesh/vertices arrived: the reconstructor
# answers the frames it held for the plane estimate in a burst that the animator works off.
AFTER_FIRST_OUTPUT_S = 1.0
START_TIMEOUT_S = 90.0
# --compose (graph_spec.compose: the chain in one container process): the frames its source
# plays beyond the warm-up and the measured seconds, for the time until the first output
# (the plane estimate)
COMPOSE_START_S = 3.0
# After the source's last frame: wait until every stage's /diagnostics account for all its
# input (at most DRAIN_TIMEOUT_S: the plane estimate takes seconds on a loaded machine), then
# until the last topic has been quiet for QUIET_S (messages in flight).
STAGES = ("tracker", "reconstructor", "animator")
DIAGNOSTICS_PERIOD_S = 1.0   # the stages' default diagnostics_period
QUIET_S = 0.5
DRAIN_TIMEOUT_S = 30.0
# The 1080p capture: the sample upscaled by this factor (480 -> 1080 rows), centred in 1920.
SCALE_1080P = 1080 / 480
JPEG_QUALITY = 90
SAMPLE_FPS = 30.0
SAMPLE_FRAMES = 75     # frames of bags/sample.mcap
# Tracker / reconstruction session fields in pixels, scaled with the image (ints stay ints).
PIXEL_FIELDS = {"tracker": ("search_window_px", "template_px", "sigma_base_px",
                            "velocity_sigma_px", "min_search_px", "reacquire_px",
                            "min_separation_px", "centroid_px", "snap_px", "max_deviation_px"),
                "reconstruction": ("max_residual_px",)}
TARGETS = {"p50_ms": 10.0, "p99_ms": 25.0, "dropped": 0, "process_x_realtime": 10.0}
PROCESS_REALTIME_FPS = 30.0
PROFILE_TOP = 15
CPU_SAMPLE_S = 0.25


# ----------------------------------------------------------------------------- captures
def _sample_frames_and_session():
    from facecap_common.bag import BagReader
    from facecap_common.bag.session import SESSION_ATTACHMENT

    reader = BagReader(SAMPLE)
    frames = [m.msg for m in reader.messages([f"{NS}/{topics.IMAGE_COMPRESSED}"])]
    session = yaml.safe_load(reader.attachments(SESSION_ATTACHMENT)[-1].data.decode())
    return frames, session


def _scale_session(session: dict, s: float, pad_x: float, width: int, height: int) -> dict:
    """The session of frames upscaled by ``s`` (cv2.resize: pixel centres map as
    ``s (u + 0.5) - 0.5``) and shifted right by ``pad_x`` into a ``width`` x ``height`` image."""
    def uv(p):
        return [round(s * (p[0] + 0.5) - 0.5 + pad_x, 2), round(s * (p[1] + 0.5) - 0.5, 2)]
    out = json.loads(json.dumps(session))
    cam = out["camera"]
    cam.update(width=width, height=height, fx=cam["fx"] * s, fy=cam["fy"] * s,
               cx=uv([cam["cx"], cam["cy"]])[0], cy=uv([cam["cx"], cam["cy"]])[1])
    for view in out["views"].values():
        view["polygon"] = [uv(p) for p in view["polygon"]]
    for m in out["markers"]:
        m["initial"] = {v: uv(p) for v, p in m["initial"].items()}
    from facecap_common.session import ReconstructionConfig, TrackerConfig
    for section, cls in (("tracker", TrackerConfig), ("reconstruction", ReconstructionConfig)):
        values = out.setdefault(section, {}) or {}
        defaults = cls()
        for name in PIXEL_FIELDS[section]:
            v = values.get(name, getattr(defaults, name)) * s
            values[name] = int(round(v)) if isinstance(getattr(defaults, name), int) else v
        out[section] = values
    out["name"] = f"{session.get('name', 'sample')}-1080p"
    return out


def make_capture(size: str, n_frames: int, cache: Path) -> tuple[Path, Path]:
    """A bag of ``n_frames`` frames of ``size`` (the sample forward and back) carrying its
    session, and the session file; written once into ``cache``."""
    import cv2

    from facecap_common.bag import BagWriter
    from facecap_common.bag.session import attach_session, session_yaml

    if not n_frames:   # one period forward and back: a looping source plays it seamlessly
        n_frames = 2 * SAMPLE_FRAMES - 2
    st = SAMPLE.stat()   # a regenerated sample makes new captures
    key = f"{size}_{n_frames}_{st.st_size:x}{int(st.st_mtime):x}"
    bag = cache / f"capture_{key}.mcap"
    session_path = cache / f"session_{key}.yaml"
    if bag.exists() and session_path.exists():
        return bag, session_path
    cache.mkdir(parents=True, exist_ok=True)
    frames, session = _sample_frames_and_session()
    width, height = map(int, size.split("x"))
    if (width, height) != (session["camera"]["width"], session["camera"]["height"]):
        s = height / session["camera"]["height"]
        inner = int(round(session["camera"]["width"] * s))
        pad = (width - inner) // 2
        session = _scale_session(session, s, pad, width, height)
        for msg in frames:
            img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
            big = cv2.resize(img, (inner, height), interpolation=cv2.INTER_LINEAR)
            big = cv2.copyMakeBorder(big, 0, 0, pad, width - inner - pad, cv2.BORDER_CONSTANT)
            msg.data = cv2.imencode(".jpg", big, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[1] \
                .tobytes()
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))   # forward, back
    t0 = 1_700_000_000 * 10**9
    tmp = bag.with_suffix(".tmp")
    with BagWriter(tmp, compression="none") as w:
        attach_session(w, session)
        for i in range(n_frames):
            msg = frames[order[i % len(order)]]
            stamp = t0 + int(round(i * 1e9 / SAMPLE_FPS))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            w.write(f"{NS}/{topics.IMAGE_COMPRESSED}", msg, stamp, stamp)
    tmp.replace(bag)
    session_path.write_text(session_yaml(session, f"# bench/graph.py: the sample at {size}\n"))
    return bag, session_path


# ----------------------------------------------------------------------------- collector
class Collector:
    """Raw subscriptions to every hop's topic on ``domain``: (stamp ns, receive ns) per topic."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from facecap_common import qos
        from facecap_common.bag.reader import message_class
        from facecap_common.dds import ensure_dds_profile
        from facecap_common.wire.header import stamp_ns_from_cdr

        ensure_dds_profile()
        self._rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("facecap_bench_graph", context=self.ctx)
        self.got: dict[str, list[tuple[int, int]]] = {t: [] for t, _, _ in HOPS}
        self.lock = threading.Lock()
        types = {topics.IMAGE_RAW: "sensor_msgs/msg/Image"}
        for topic, _, _ in HOPS:
            cls = message_class(types.get(topic, "sensor_msgs/msg/PointCloud2"))
            profile = qos.IMAGE_QOS if topic == topics.IMAGE_RAW else qos.BURST_QOS

            def on_message(data, topic=topic):
                now = time.time_ns()
                stamp = stamp_ns_from_cdr(data)
                with self.lock:
                    self.got[topic].append((stamp, now))
            self.node.create_subscription(cls, f"{NS}/{topic}", on_message, profile, raw=True)
        from diagnostic_msgs.msg import DiagnosticArray

        from facecap_common.wire.diagnostics import status_values
        self.diag: dict[str, dict[str, str]] = {}   # node name -> its last status values
        self.diag_time: dict[str, float] = {}       # ... and when it arrived (monotonic)

        def on_diagnostics(msg):
            for name, values in status_values(msg).items():
                node = name.split(":", 1)[0].rsplit("/", 1)[-1]
                with self.lock:
                    self.diag[node] = values
                    self.diag_time[node] = time.monotonic()
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def settled(self, after: float) -> bool:
        """Whether every stage's diagnostics account for all its input: it published, dropped
        or refused each message it received, and (after the tracker, whose image subscription
        may lose frames by design: keep last 5) it received all that the stage before it
        published. Only statuses that arrived after ``after`` (monotonic) count."""
        upstream = 0
        with self.lock:
            diag, when = dict(self.diag), dict(self.diag_time)
        for stage in STAGES:
            v = diag.get(stage)
            if v is None or when[stage] < after:
                return False
            received, published = int(v["frames_received"]), int(v["frames_published"])
            if received < upstream or received != published + int(v["frames_dropped"]) \
                    + int(v["frames_refused"]):
                return False
            upstream = published
        return True

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.got[topic])

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.ctx)


# ----------------------------------------------------------------------------- CPU per node
def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process so far (``/proc/PID/stat``), None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuSampler:
    """The last CPU time seen of each node process, sampled every ``CPU_SAMPLE_S`` (a node
    that exits by itself, the frame source, keeps its last sample)."""

    def __init__(self, graph: Graph):
        self.graph = graph
        self.last: dict[str, float] = {}
        self.base: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        for name, p in list(self.graph.procs.items()):
            t = cpu_seconds(p.pid)
            if t is not None:
                self.last[name] = t

    def _run(self) -> None:
        while not self._stop.wait(CPU_SAMPLE_S):
            self._sample()

    def mark(self) -> None:
        """The frames start: CPU from here on counts."""
        self._sample()
        self.base = dict(self.last)

    def used(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join(timeout=2)
        self._sample()
        return {n: t - self.base.get(n, 0.0) for n, t in self.last.items()}


# ----------------------------------------------------------------------------- one cell
def run_cell(size: str, rate: float, seconds: float, cache: Path, domain: int,
             run_dir: Path, overrides: dict | None = None, record: bool = False,
             compose: bool = False) -> dict:
    """One cell: the graph runs until ``seconds`` of frames were published after its first
    output (+ ``AFTER_FIRST_OUTPUT_S``), then the source is stopped and the stages drain.
    ``overrides``: {node: {parameter: value}} over the launch graph's (--set); ``record``: with
    the recorder of ``facecap launch --record``, also recording the raw ``image_raw``
    (``RUN_DIR/capture.mcap``, deleted after it was counted). ``compose``: frame_source,
    tracker, reconstructor and animator in one container process (``facecap launch
    --compose``); the source then plays a fixed number of frames (``max_frames``) and the
    container keeps running until the stages have drained."""
    from facecap_common.session import load_session

    bag, session_path = make_capture(size, 0, cache)
    plane_frames = load_session(session_path).reconstruction.plane_frames
    warm_up_s = max(MIN_WARM_UP_S, plane_frames / rate + PLANE_WARM_UP_EXTRA_S)
    run_dir.mkdir(parents=True, exist_ok=True)
    recorded = run_dir / "capture.mcap"
    recorded.unlink(missing_ok=True)
    nodes = graph_spec.graph(graph_spec.LaunchOptions(
        session=str(session_path), source=str(bag), loop=True,
        record=str(recorded) if record else ""))
    consumers = dict(CONSUMERS)
    if record:   # the recorder listens to every stage topic too (it subscribes to image_raw
        # and image_raw/compressed once they appear: the source waits for those)
        consumers = {t: n + 1 for t, n in consumers.items() if t != f"{NS}/{topics.IMAGE_RAW}"}
    for n in nodes:   # what a user would edit in the parameter file for a latency run
        if n.name == "frame_source":
            n.parameters.update(rate=f"{rate:g}", restamp=True,
                                wait_for_subscribers=CONSUMERS[f"{NS}/{topics.IMAGE_RAW}"]
                                + (2 if record else 0))
        if n.name == "recorder":
            n.parameters["topics"] = n.parameters["topics"] + [f"{NS}/{topics.IMAGE_RAW}"]
        n.parameters.update((overrides or {}).get(n.name, {}))
    n_frames = 0
    if compose:   # the source cannot be stopped alone: it plays as many frames as a run needs
        n_frames = int(rate * (warm_up_s + AFTER_FIRST_OUTPUT_S + COMPOSE_START_S + seconds))
        for n in nodes:
            if n.name == "frame_source":
                n.parameters["max_frames"] = n_frames
    graph_spec.give_state_dir(nodes, run_dir / "state")     # as facecap launch does
    params = run_dir / "facecap.params.yaml"
    params.write_text(graph_spec.dump_params(nodes))
    entries = graph_spec.compose(nodes) if compose else nodes
    specs = [NodeSpec(n.name, n.module, n.parameters, composes=n.composes) for n in entries]
    source = next(n.name for n in entries if n.source)      # frame_source, or the container
    if compose:   # before the container starts only the bench subscribes (its tracker is local)
        consumers = {t: c - 1 if t == f"{NS}/{topics.IMAGE_RAW}" else c
                     for t, c in consumers.items() if t == f"{NS}/{topics.IMAGE_RAW}"}
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"   # Graph's nodes inherit it
    collector = Collector(domain)
    t_start = time.monotonic()
    try:
        with Graph(run_dir, domain_id=domain) as graph:
            cpu = CpuSampler(graph)
            for spec in specs:   # start order: consumers first, the frame source last
                if spec.name == source and not wait_for_subscriptions(
                        domain, consumers, START_TIMEOUT_S,
                        alive=lambda: all(graph.alive(s.name) for s in specs
                                          if s.name != source)):
                    raise RuntimeError("the graph did not come up: " + "; ".join(
                        f"{s.name}: {graph.last_line(s.name)}" for s in specs
                        if s.name != source))
                graph.start(spec, params_file=params)
            wait_until(lambda: collector.count(topics.IMAGE_RAW) > 0 or
                       not graph.alive(source), START_TIMEOUT_S)
            t_frames = time.monotonic()
            cpu.mark()   # the first frame is out: CPU from here on is the frames' work
            if not wait_until(lambda: collector.count(END_TOPIC) > 0 or
                              not graph.alive(source), START_TIMEOUT_S):
                raise RuntimeError(f"no {END_TOPIC} within {START_TIMEOUT_S:g} s: " + "; ".join(
                    f"{s.name}: {graph.last_line(s.name)}" for s in specs))
            t_first = time.monotonic()
            if compose:   # until the source's last frame went out
                wait_until(lambda: collector.count(topics.IMAGE_RAW) >= n_frames or
                           not graph.alive(source), n_frames / rate * 3 + START_TIMEOUT_S)
            else:
                stop_at = max(t_frames + warm_up_s, t_first + AFTER_FIRST_OUTPUT_S) + seconds
                wait_until(lambda: time.monotonic() >= stop_at or not graph.alive(source),
                           stop_at - time.monotonic() + 1.0, interval=0.05)
                graph.stop(source)
            t_end = time.monotonic()
            settled = wait_until(lambda: collector.settled(t_end + DIAGNOSTICS_PERIOD_S),
                                 DRAIN_TIMEOUT_S, interval=0.1)
            last = [-1, time.monotonic()]

            def quiet():   # the last messages in flight
                n = collector.count(END_TOPIC)
                if n != last[0]:
                    last[:] = [n, time.monotonic()]
                return time.monotonic() - last[1] > QUIET_S
            wait_until(quiet, DRAIN_TIMEOUT_S, interval=0.1)
            cpu_s = cpu.used()
            if record:
                graph.stop("recorder")   # SIGINT: drains its queue, closes the bag
            logs = {s.name: graph.last_line(s.name) for s in specs}
    finally:
        collector.close()
    res = analyse(collector.got, warm_up_s)
    if record:
        res["recorded"] = count_recorded(recorded, collector.got)
        recorded.unlink(missing_ok=True)
    res.update(size=size, rate=rate, warm_up_s=warm_up_s, composed=compose,
               plane_frames=plane_frames, start_s=round(t_frames - t_start, 1),
               play_s=round(t_end - t_frames, 1), logs=logs, settled=settled,
               cpu_s={n: round(t, 2) for n, t in cpu_s.items()})
    return res


def count_recorded(bag: Path, got: dict[str, list[tuple[int, int]]]) -> dict:
    """Per topic the bench saw: messages in the bag (by header stamp) and those missing."""
    from facecap_common.bag import BagReader

    in_bag: dict[str, set[int]] = {}
    size = bag.stat().st_size if bag.exists() else 0
    for m in BagReader(bag).raw_messages():
        in_bag.setdefault(m.topic, set()).add(m.publish_time_ns)
    out = {}
    for topic, pairs in got.items():
        seen = {stamp for stamp, _ in pairs if stamp is not None}
        have = in_bag.get(f"{NS}/{topic}", set())
        out[topic] = {"seen": len(seen), "recorded": len(have & seen),
                      "missing": len(seen - have)}
    out["bag_mb"] = round(size / 2**20, 1)
    return out


def _percentiles(values_ms: np.ndarray) -> dict:
    if not values_ms.size:
        return {"p50": float("nan"), "p95": float("nan"), "p99": float("nan"),
                "max": float("nan")}
    p50, p95, p99 = np.percentile(values_ms, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99),
            "max": float(values_ms.max())}


def analyse(got: dict[str, list[tuple[int, int]]], warm_up_s: float) -> dict:
    """Per topic: messages, drops against its input (by stamp), latency from the frame's
    publication and of the hop itself (ms), over the frames after the warm-up."""
    recv = {t: {} for t in got}
    for t, pairs in got.items():
        for stamp, now in pairs:
            if stamp is not None:
                recv[t].setdefault(stamp, now)   # the first of a repeated stamp
    # every frame some topic carried (the bench's own image subscription may miss a few)
    frames = sorted(set().union(*(set(r) for r in recv.values())))
    t0 = frames[0] if frames else 0
    # after the warm-up, and a while after the graph's first output (the plane estimate done,
    # the frames held for it answered)
    ready = min(recv[END_TOPIC].values(), default=t0)
    start = max(t0 + warm_up_s * 1e9, ready + AFTER_FIRST_OUTPUT_S * 1e9)
    measured = {s for s in frames if s >= start}
    hops = []
    for topic, source, stage in HOPS:
        have = recv[topic]
        # the tracker's input: every frame (the bench may have missed one the tracker got)
        inputs = set(frames) if source in (None, topics.IMAGE_RAW) else set(recv[source])
        dropped = len(inputs - set(have))
        stamps = sorted(s for s in have if s in measured)
        total = np.array([have[s] - s for s in stamps], float) / 1e6
        hop = np.array([have[s] - recv[source][s] for s in stamps if s in recv[source]],
                       float) / 1e6 if source else total
        hops.append({"topic": topic, "stage": stage, "source": source, "in": len(inputs),
                     "out": len(have), "dropped": dropped,
                     "dropped_vs_frames": len(set(frames) - set(have)),
                     "dropped_measured": len(measured - set(have)),
                     "frames_measured": len(measured),
                     "measured": len(stamps), "total_ms": _percentiles(total),
                     "hop_ms": _percentiles(hop)})
    return {"frames_published": len(frames), "frames_received": len(recv[topics.IMAGE_RAW]),
            "hops": hops,
            "first_output_s": round((ready - t0) / 1e9, 2),
            "measured_from_s": round((start - t0) / 1e9, 2)}


# ----------------------------------------------------------------------------- offline
def run_process(profile: bool, capture: Path = SAMPLE) -> dict:
    """``facecap process`` of ``capture`` (all outputs) as a command: wall time and frames/s."""
    out = Path(tempfile.mkdtemp(prefix="facecap_bench_process_"))
    try:
        cmd = [sys.executable]
        prof = out / "process.prof"
        if profile:
            cmd += ["-m", "cProfile", "-o", str(prof)]
        cmd += ["-m", "facecap_bringup.cli", "process", str(capture), "--out", str(out / "o"),
                "--quiet"]
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        wall = time.monotonic() - t0
        if r.returncode != 0:
            raise RuntimeError(f"facecap process failed: {r.stderr.strip()[-500:]}")
        report = json.loads((out / "o" / "report.json").read_text())
        frames = int(report["frames"])
        stages = {"tracking": report.get("elapsed_s"),
                  "reconstruction": (report.get("reconstruction") or {}).get("elapsed_s"),
                  "animation": (report.get("animation") or {}).get("elapsed_s")}
        res = {"frames": frames, "wall_s": round(wall, 2), "fps": frames / wall,
               "x_realtime": frames / wall / PROCESS_REALTIME_FPS, "stages_s": stages,
               "tracker_core_ms_per_frame": report.get("core_ms_per_frame"),
               "profiled": profile, "input": capture.name}
        if profile:
            import io
            import pstats
            text = io.StringIO()
            stats = pstats.Stats(str(prof), stream=text).sort_stats("cumulative")
            stats.print_stats(PROFILE_TOP)
            text.write("the tracker hop (entries under facecap_tracker):\n")
            stats.print_stats("facecap_tracker", PROFILE_TOP)
            res["profile"] = text.getvalue()
        return res
    finally:
        shutil.rmtree(out, ignore_errors=True)


# ----------------------------------------------------------------------------- report
def _f(x: float) -> str:
    return "–" if x != x else f"{x:.1f}"


def print_cells(cells: list[dict]) -> None:
    print("| cell | topic (stage) | in → out | dropped | from frame publish p50 / p95 / p99 "
          "ms | hop p50 / p95 / p99 ms |")
    print("|---|---|---|---|---|---|")
    for c in cells:
        name = f"{c['size']} @ {c['rate']:g} Hz"
        for h in c["hops"]:
            t, p = h["total_ms"], h["hop_ms"]
            print(f"| {name} | {h['topic']} ({h['stage']}) | {h['in']} → {h['out']} | "
                  f"{h['dropped']} | {_f(t['p50'])} / {_f(t['p95'])} / {_f(t['p99'])} | "
                  f"{_f(p['p50'])} / {_f(p['p95'])} / {_f(p['p99'])} |")
            name = ""
    print()


# The topic whose messages count a node's frames (CPU per frame it answered).
NODE_OUTPUT = {"frame_source": topics.IMAGE_RAW, "tracker": topics.MARKERS_2D,
               "reconstructor": topics.MARKERS_3D, "animator": topics.FACE_MESH_VERTICES,
               graph_spec.CONTAINER: topics.FACE_MESH_VERTICES}


def print_recorded(cells: list[dict]) -> None:
    cells = [c for c in cells if "recorded" in c]
    if not cells:
        return
    print("Recorded (--record): messages the bench received / of those in the bag, by stamp:")
    print("| cell | " + " | ".join(t for t, _, _ in HOPS) + " | missing | bag MB | recorder |")
    print("|---|" + "---|" * len(HOPS) + "---|---|---|")
    for c in cells:
        r = c["recorded"]
        print(f"| {c['size']} @ {c['rate']:g} Hz | "
              + " | ".join(f"{r[t]['seen']} / {r[t]['recorded']}" for t, _, _ in HOPS)
              + f" | {sum(r[t]['missing'] for t, _, _ in HOPS)} | {r['bag_mb']} | "
              f"{c['logs'].get('recorder', '')} |")
    print()


def print_cpu(cells: list[dict]) -> None:
    names = [n for n in NODE_OUTPUT if any(n in c["cpu_s"] for c in cells)]
    print("CPU of each node process while the frames played (user + system): share of one "
          "core over the playback, and ms per frame the node answered:")
    print("| cell | playback s | " + " | ".join(names) + " | sum (cores) |")
    print("|---|---|" + "---|" * len(names) + "---|")
    for c in cells:
        play = max(c["play_s"], 1e-9)
        out = {h["topic"]: h["out"] for h in c["hops"]}
        parts = [f"{c['cpu_s'].get(n, 0) / play:.2f} "
                 f"({1000 * c['cpu_s'].get(n, 0) / max(out[NODE_OUTPUT[n]], 1):.1f} ms)"
                 for n in names]
        total = sum(c["cpu_s"].get(n, 0) for n in names) / play
        extra = f" (recorder {c['cpu_s']['recorder'] / play:.2f} more)" \
            if "recorder" in c["cpu_s"] else ""
        print(f"| {c['size']} @ {c['rate']:g} Hz | {c['play_s']} | " + " | ".join(parts)
              + f" | {total:.2f}{extra} |")
    print()


def target_rows(cells: list[dict], proc: dict | None) -> list[tuple]:
    rows = []
    for c in cells:
        end = next(h for h in c["hops"] if h["topic"] == END_TOPIC)
        dropped = end["dropped_vs_frames"]
        name = f"{c['size']} @ {c['rate']:g} Hz"
        target = c["size"] == "720x480" and c["rate"] == 60.0
        rows.append((f"{name}: frame publish → {END_TOPIC} p50 ms", end["total_ms"]["p50"],
                     TARGETS["p50_ms"] if target else None, "<="))
        rows.append((f"{name}: p99 ms", end["total_ms"]["p99"],
                     TARGETS["p99_ms"] if target else None, "<="))
        rows.append((f"{name}: frames dropped (of {c['frames_published']})", dropped,
                     TARGETS["dropped"] if target else None, "<="))
        rows.append((f"{name}: ... of them after the warm-up (of {end['frames_measured']})",
                     end["dropped_measured"], TARGETS["dropped"] if target else None, "<="))
    if proc:
        rows.append((f"facecap process ({proc['input']}, {proc['frames']} frames): x real time",
                     proc["x_realtime"], TARGETS["process_x_realtime"], ">="))
    return rows


def print_targets(rows: list[tuple]) -> None:
    print("| measure | measured | target | measured / target | met |")
    print("|---|---|---|---|---|")
    for name, value, target, sense in rows:
        if target is None:
            print(f"| {name} | {value:.4g} | – | – | – |")
            continue
        ratio = value / target if target else float("inf") if value else 1.0
        ok = value <= target if sense == "<=" else value >= target
        ratio_text = "–" if target == 0 else f"{ratio:.2f}"
        print(f"| {name} | {value:.4g} | {sense} {target:g} | {ratio_text} | "
              f"{'yes' if ok else 'NO'} |")
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0,
                    help="measured seconds per cell, after the warm-up (default 15)")
    ap.add_argument("--rates", default="30,60", help="rates of the cells to run (Hz)")
    ap.add_argument("--sizes", default="720x480,1920x1080", help="sizes of the cells to run")
    ap.add_argument("--no-process", action="store_true", help="skip facecap process")
    ap.add_argument("--process-frames", type=int, default=0, metavar="N",
                    help="time facecap process on a generated 720x480 capture of N frames "
                         "(the sample forward and back) instead of the 75-frame sample: "
                         "fixed costs amortised")
    ap.add_argument("--profile", action="store_true",
                    help=f"cProfile facecap process: top {PROFILE_TOP} cumulative entries")
    ap.add_argument("--cache", default=str(REPO / "out" / "bench_graph"),
                    help="folder of the generated captures and the runs' logs")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="a parameter over the launch graph's, as in its parameter file "
                         "(YAML value), e.g. animator.publish_marker=false; repeatable")
    ap.add_argument("--record", action="store_true",
                    help="add the recorder of facecap launch --record (plus the raw image_raw) "
                         "and count what reached the bag, by stamp")
    ap.add_argument("--compose", action="store_true",
                    help="frame_source, tracker, reconstructor and animator composed in one "
                         "container process (facecap launch --compose), stage topics "
                         "in-process")
    ap.add_argument("--json", help="also write the results to this file")
    a = ap.parse_args(argv)
    overrides: dict[str, dict] = {}
    for item in a.set:
        key, sep, value = item.partition("=")
        node, dot, name = key.partition(".")
        if not sep or not dot:
            ap.error(f"--set {item!r}: expected NODE.PARAM=VALUE")
        overrides.setdefault(node, {})[name] = yaml.safe_load(value)
    rates = {float(r) for r in a.rates.split(",") if r}
    sizes = {s for s in a.sizes.split(",") if s}
    cache = Path(a.cache)
    print(f"bench/graph.py: {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}"
          + (f", parameters over the launch graph's: {overrides}" if overrides else ""),
          flush=True)
    cells = []
    for i, (size, rate) in enumerate(CELLS):
        if size not in sizes or rate not in rates:
            continue
        domain = PRIVATE_DOMAIN_BASE + (os.getpid() + i) % PRIVATE_DOMAIN_SPAN
        t0 = time.monotonic()
        c = run_cell(size, rate, a.seconds, cache, domain,
                     cache / f"run_{size}_{rate:g}Hz", overrides, a.record, a.compose)
        end = c["hops"][-1]["total_ms"]
        if not c["settled"]:
            print(f"  warning: the stages' diagnostics did not account for every frame within "
                  f"{DRAIN_TIMEOUT_S:g} s after the last one", flush=True)
        print(f"  {size} @ {rate:g} Hz: {c['frames_received']}/{c['frames_published']} frames, "
              f"source {c['frames_published'] / max(c['play_s'], 1e-9):.1f} Hz, "
              f"first output at {c['first_output_s']} s, latency from {c['measured_from_s']} s "
              f"({c['hops'][-1]['measured']} frames): end-to-end p50 {_f(end['p50'])} ms "
              f"({time.monotonic() - t0:.0f} s)", flush=True)
        cells.append(c)
    proc = None
    if not a.no_process:
        capture = make_capture("720x480", a.process_frames, cache)[0] if a.process_frames \
            else SAMPLE
        proc = run_process(a.profile, capture)
    print()
    if cells:
        print_cells(cells)
        print_cpu(cells)
        print_recorded(cells)
    print_targets(target_rows(cells, proc))
    if proc:
        st = proc["stages_s"]
        print(f"facecap process: {proc['frames']} frames in {proc['wall_s']} s wall "
              f"({proc['fps']:.1f} fps{', under cProfile' if proc['profiled'] else ''}); "
              f"stages: tracking {st['tracking']} s (tracker core "
              f"{proc['tracker_core_ms_per_frame']} ms/frame), reconstruction "
              f"{st['reconstruction']} s, animation {st['animation']} s")
        if proc.get("profile"):
            print(proc["profile"])
    print(f"load average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if a.json:
        Path(a.json).write_text(json.dumps({"cells": cells, "process": proc}, indent=1,
                                           default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
