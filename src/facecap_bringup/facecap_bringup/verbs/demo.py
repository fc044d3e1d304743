"""``facecap demo``: the sample capture through the whole graph of separate processes.

1. ``frame_source`` plays ``bags/sample.mcap`` (its session travels in the bag) into the graph:
   ``tracker``, ``reconstructor`` and ``animator``, each its own process over DDS, and a
   ``recorder`` that records every stage topic into ``OUT/capture.mcap``.
2. Once every frame's face mesh is on disk, the recorder is stopped (the bag closed with its
   summary) and the graph shut down.
3. The recorded topics become the offline files (``markers_2d.csv``, ``markers_3d.csv``,
   ``head_pose.csv``, ``blendshapes.csv``, ``markers.c3d``, ``face.glb``, ``facecap.rrd``), and
   ``OUT/summary.json`` + a one-screen summary say how many frames each stage answered, the 3D
   accuracy against the bag's ground truth and the latency of every hop.

Frames are restamped with their publish time (``restamp:=true``), so a recorded message's
receive time minus its stamp is the latency from the frame's publication to that stage's output
across the processes; the ground truth is matched by frame order.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from facecap_common import topics
from facecap_common.bag import BagReader
from facecap_common.errors import FacecapError
from facecap_common.outputs import prepare_output_dir

from .. import graph_spec
from ..launch import Graph, NodeSpec, private_domain_id, wait_for_subscriptions, wait_until

NS = topics.NAMESPACE
DEFAULT_BAG = Path("bags") / "sample.mcap"
# The demo answers every frame: the stage queues are as deep as the capture (on a loaded machine
# latency grows instead; the summary says by how much), where a live graph keeps only the newest.
QUEUE_DEPTH = 10_000
# Before the frames start, every stage listens (and the recorder to each stage topic): a stage
# that starts late would miss the first frames (the plane estimate needs them).
CONSUMERS = {f"{NS}/{topics.IMAGE_RAW}": 1, f"{NS}/{topics.MARKERS_2D}": 2,
             f"{NS}/{topics.FACIAL_MOTION}": 2, f"{NS}/{topics.MARKERS_3D}": 1,
             f"{NS}/{topics.FACE_MESH_VERTICES}": 1}
# The hops whose latency the summary reports, in graph order (topic: the stage that sends it).
HOPS = ((topics.MARKERS_2D, "tracker"), (topics.MARKERS_3D, "reconstructor"),
        (topics.FACE_MESH_VERTICES, "animator"))
# After the source ended: longest wait for the last stage outputs to reach the bag on disk (the
# reconstructor answers the frames it kept for the plane estimate late; the recorder flushes
# every 0.5 s). A frame lost on the way (a reliable writer overwriting what a CPU-starved reader
# had not acknowledged) is never answered: then the wait ends here and the summary says how
# many frames each stage answered.
DRAIN_TIMEOUT_S = 20.0
DEMO_OUTPUTS = ("capture.mcap", "summary.json", "session.yaml", "markers_2d.csv",
                "markers_3d.csv", "head_pose.csv", "blendshapes.csv", "markers.c3d", "face.glb",
                "facecap.rrd")


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="play the sample capture through the whole graph",
                       description=__doc__.split("\n\n")[0].split(": ", 1)[1])
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--bag", default=str(DEFAULT_BAG),
                   help="a capture that carries its session (default: bags/sample.mcap)")
    p.add_argument("--frames", type=int, default=0, help="play only the first N frames")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="seconds the playback may take before the demo gives up")
    p.add_argument("--force", action="store_true",
                   help="replace the outputs of an earlier demo in --out")
    p.set_defaults(func=run)


def run(args) -> int:
    from facecap_common.bag.session import session_from_bag, session_yaml

    domain_id = private_domain_id()  # a bad ROS_DOMAIN_ID fails before anything starts
    if args.frames < 0:
        raise FacecapError(f"--frames must be >= 0, got {args.frames}")
    out = prepare_output_dir(args.out, DEMO_OUTPUTS, args.force)    # before any work
    session = session_from_bag(args.bag)
    if session is None:
        raise FacecapError(f"{args.bag}: the bag carries no session (facecap sim --bag makes "
                           f"one that does)")
    session_path = out / "session.yaml"
    session_path.write_text(session_yaml(session.to_dict(), "# the session carried by "
                                                            f"{args.bag}\n"))
    truth = _truth(args.bag, len(session.markers))
    n_frames = min(len(truth), args.frames) if args.frames else len(truth)
    bag_path = out / "capture.mcap"
    t0 = time.monotonic()
    # the graph of facecap launch (graph_spec), with the demo's own settings on top
    demo_params = {"tracker": {"queue_depth": QUEUE_DEPTH},
                   "animator": {"queue_depth": QUEUE_DEPTH, "publish_marker": False},
                   "frame_source": {"rate": "realtime", "restamp": True,
                                    "max_frames": n_frames}}
    nodes = graph_spec.graph(graph_spec.LaunchOptions(
        session=str(session_path), source=str(args.bag), record=str(bag_path),
        overwrite=bool(args.force)))
    with Graph(out / "run", domain_id=domain_id) as graph:
        for node in nodes:   # start order: recorder, consumers, the frame source last
            if node.source and not wait_for_subscriptions(
                    domain_id, CONSUMERS, args.timeout,
                    alive=lambda: all(graph.alive(n.name) for n in nodes if not n.source)):
                raise FacecapError(f"the graph did not come up: "
                                   f"{'; '.join(graph.last_line(n.name) for n in nodes if not n.source)}")
            graph.start(NodeSpec(node.name, node.module,
                                 {**node.parameters, **demo_params.get(node.name, {})}))
        graph.wait("frame_source", timeout=args.timeout)
        done = wait_until(lambda: _drained(bag_path, n_frames), DRAIN_TIMEOUT_S, interval=0.2)
        for node in nodes:
            if node.name != "recorder":
                graph.stop(node.name)
        if graph.stop("recorder") != 0:
            raise FacecapError(f"recorder failed: {graph.last_line('recorder')}")
    t_play = time.monotonic() - t0

    from ..bag_outputs import write_bag_outputs
    t1 = time.monotonic()
    files = write_bag_outputs(bag_path, session, out)
    summary = _summary(bag_path, session, truth[:n_frames])
    summary.update({"frames_played": n_frames, "all_frames_answered": bool(done),
                    "playback_s": round(t_play, 2),
                    "outputs_s": round(time.monotonic() - t1, 2), "outputs": files})
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _print_summary(summary, out)
    answered = all(h["frames"] > 0 for h in summary["hops"].values())
    return 0 if answered else 1


def _drained(bag_path: Path, n_frames: int) -> bool:
    """Every stage answered what reached it: in the complete chunks of the bag being recorded,
    every frame has markers_2d, every markers_2d a markers_3d and every facial motion a mesh."""
    from facecap_common.bag.recover import scan

    if not bag_path.exists():
        return False
    count = scan(bag_path).per_topic
    n = {t: count.get(f"{NS}/{t}", 0) for t in (topics.MARKERS_2D, topics.MARKERS_3D,
                                                   topics.FACIAL_MOTION,
                                                   topics.FACE_MESH_VERTICES)}
    return n[topics.MARKERS_2D] >= n_frames and n[topics.MARKERS_3D] >= n[topics.MARKERS_2D] \
        and n[topics.FACE_MESH_VERTICES] >= n[topics.FACIAL_MOTION] > 0


def _truth(bag, n_markers: int) -> list[np.ndarray]:
    """The ground truth 3D markers (N, 3) m of every frame of a rig bag, in frame order."""
    from facecap_common.wire.markers import markers_3d_stage_from_msg

    reader = BagReader(bag)
    topic = f"{NS}/{topics.GT_MARKERS_3D}"
    if topic not in reader.topics():
        raise FacecapError(f"{bag}: no {topic} (the demo needs a rig bag with ground truth)")
    frames = [markers_3d_stage_from_msg(msg, n_markers)
              for _, msg, _, _ in reader.messages(topics=[topic])]
    return [m.xyz_m for m in sorted(frames, key=lambda m: m.stamp_ns)]


def _summary(bag_path: Path, session, truth: list[np.ndarray]) -> dict:
    """Per hop: frames answered and latency (receive time in the recorder minus the frame's
    publish stamp); the 3D markers against the truth of the same frame."""
    from facecap_common.wire.header import stamp_ns
    from facecap_common.wire.markers import markers_3d_stage_from_msg

    reader = BagReader(bag_path)
    frames = {stamp_ns(msg.header): i for i, (_, msg, _, _) in
              enumerate(reader.messages(topics=[f"{NS}/{topics.IMAGE_COMPRESSED}"]))}
    hops = {}
    for topic, stage in HOPS:
        lat = [(log - stamp_ns(msg.header)) / 1e6 for _, msg, log, _ in
               reader.messages(topics=[f"{NS}/{topic}"])]
        lat = np.array(lat) if lat else np.array([np.nan])
        hops[stage] = {"topic": topic, "frames": int(np.isfinite(lat).sum()),
                       "latency_ms_p50": round(float(np.nanpercentile(lat, 50)), 2),
                       "latency_ms_p95": round(float(np.nanpercentile(lat, 95)), 2)}
    errors, answered = [], 0
    for _, msg, _, _ in reader.messages(topics=[f"{NS}/{topics.MARKERS_3D}"]):
        m = markers_3d_stage_from_msg(msg, len(session.markers))
        i = frames.get(m.stamp_ns)
        if i is None or i >= len(truth):
            continue
        answered += 1
        ok = m.valid & np.isfinite(truth[i]).all(axis=1)
        errors.append(np.linalg.norm(m.xyz_m[ok] - truth[i][ok], axis=1))
    e = np.concatenate(errors) * 1000.0 if errors else np.array([np.nan])
    visible = sum(int(np.isfinite(t).all(axis=1).sum()) for t in truth)
    return {"frames_recorded": len(frames), "hops": hops,
            "accuracy_3d_mm": {"rms": round(float(np.sqrt(np.nanmean(e ** 2))), 3),
                               "p95": round(float(np.nanpercentile(e, 95)), 3),
                               "max": round(float(np.nanmax(e)), 3),
                               "marker_frames": int(np.isfinite(e).sum()),
                               "of_truth": visible, "frames": answered}}


def _print_summary(s: dict, out: Path) -> None:
    a = s["accuracy_3d_mm"]
    rows = [("frames played / recorded", f"{s['frames_played']} / {s['frames_recorded']}"
                                          + ("" if s["all_frames_answered"] else
                                             " (not every frame reached every stage)"))]
    for stage, h in s["hops"].items():
        rows.append((f"{stage} ({h['topic']})", f"{h['frames']} frames, latency from the frame "
                                                f"p50 {h['latency_ms_p50']} / p95 "
                                                f"{h['latency_ms_p95']} ms"))
    rows += [("3D vs ground truth", f"RMS {a['rms']} mm, p95 {a['p95']} mm, max {a['max']} mm "
                                    f"({a['marker_frames']} of {a['of_truth']} marker-frames)"),
             ("playback / outputs", f"{s['playback_s']} / {s['outputs_s']} s"),
             ("outputs", f"{out}/ capture.mcap, " + ", ".join(
                 k for k in s["outputs"] if k != "skipped"))]
    if s["outputs"].get("skipped"):
        rows.append(("not written", ", ".join(s["outputs"]["skipped"])))
    width = max(len(k) for k, _ in rows)
    print("facecap demo")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    print(f"  view it: rerun {out}/facecap.rrd")
