"""``facecap demo``: the synthetic capture played through the graph that exists so far.

1. ``facecap sim`` renders the default mirror-rig capture (video, session, ground truth).
2. ``frame_source`` (its own process) plays the video over DDS; ``recorder`` (another process)
   records ``image_raw/compressed`` and ``camera_info`` into ``OUT/capture.mcap``.
3. The recording is checked against the video (every frame arrived, in order) and the hop
   latency (recorder receive time − image stamp) is reported.
4. ``OUT/facecap.rrd`` holds the recorded frames with the rig's ground truth (2D per view, 3D,
   head pose) for the rerun viewer: ``rerun OUT/facecap.rrd``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from facecap_common.bag import BagReader
from facecap_common.errors import FacecapError
from facecap_common.outputs import prepare_output_dir
from facecap_common.session import load_session
from facecap_common.topics import CAMERA_INFO, IMAGE_COMPRESSED, NAMESPACE
from facecap_common.wire.header import stamp_ns

from ..launch import Graph, NodeSpec, private_domain_id, wait_until

# After frame_source has ended (its frames acknowledged), the recorder still writes the last ones
# from its reader queue: the demo waits until every frame is in the bag on disk (the recorder
# flushes every flush_period, 0.5 s), at most this long, before SIGINT closes the bag.
RECORDER_DRAIN_TIMEOUT_S = 5.0
IMAGE_TOPIC = f"{NAMESPACE}/{IMAGE_COMPRESSED}"
# What a demo writes in --out (refused when present, unless --force).
DEMO_OUTPUTS = ("capture.mcap", "facecap.rrd", "summary.json", "sim")
INFO_TOPIC = f"{NAMESPACE}/{CAMERA_INFO}"


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="render the synthetic rig and play it through the graph",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--preset", default="default", help="facecap sim preset (default: default)")
    p.add_argument("--frames", type=int, default=None, help="override the preset's frame count")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="seconds the playback may take before the demo gives up")
    p.add_argument("--force", action="store_true",
                   help="replace the outputs of an earlier demo in --out")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..cli import main as facecap

    domain_id = private_domain_id()  # a bad ROS_DOMAIN_ID fails before anything is rendered
    out = prepare_output_dir(args.out, DEMO_OUTPUTS, args.force)
    sim_dir = out / "sim"
    t0 = time.monotonic()
    # the demo's own folder, checked above
    sim_args = ["sim", "--preset", args.preset, "--out", str(sim_dir), "--force"]
    if args.frames is not None:
        sim_args += ["--frames", str(args.frames)]
    if facecap(sim_args) != 0:
        raise FacecapError("the synthetic rig failed (see above)")
    t_sim = time.monotonic() - t0
    session_path = sim_dir / "session.yaml"
    session = load_session(session_path)
    truth = np.load(sim_dir / "ground_truth.npz")
    n_frames = int(truth["stamps_ns"].shape[0])

    bag_path = out / "capture.mcap"
    t1 = time.monotonic()
    with Graph(out / "run", domain_id=domain_id) as graph:
        graph.start(NodeSpec("recorder", "facecap_bringup.recorder_node",
                             {"output": str(bag_path), "overwrite": bool(args.force),
                              "topics": [IMAGE_TOPIC, INFO_TOPIC]}))
        graph.start(NodeSpec("frame_source", "facecap_tracker.frame_source_node",
                             {"session": str(session_path), "rate": "realtime",
                              "publish_compressed": True, "wait_for_subscribers": 1}))
        graph.wait("frame_source", timeout=args.timeout)
        wait_until(lambda: _frames_on_disk(bag_path) >= n_frames, RECORDER_DRAIN_TIMEOUT_S,
                   interval=0.1)
        if graph.stop("recorder") != 0:
            raise FacecapError(f"recorder failed: {graph.last_line('recorder')}")
    t_play = time.monotonic() - t1

    summary = _check_recording(bag_path, n_frames)
    t2 = time.monotonic()
    _write_rrd(out / "facecap.rrd", session, bag_path, truth)
    summary.update({"sim_s": round(t_sim, 2), "playback_s": round(t_play, 2),
                    "rrd_s": round(time.monotonic() - t2, 2),
                    "outputs": {"capture": str(sim_dir / "capture.mkv"),
                                "session": str(session_path), "bag": str(bag_path),
                                "rrd": str(out / "facecap.rrd")}})
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _print_summary(summary)
    return 0 if summary["frames_recorded"] == n_frames else 1


def _frames_on_disk(bag_path: Path) -> int:
    """Image messages in the complete chunks of the bag being recorded."""
    from facecap_common.bag.recover import scan

    if not bag_path.exists():
        return 0
    return scan(bag_path).per_topic.get(IMAGE_TOPIC, 0)


def _check_recording(bag_path: Path, n_frames: int) -> dict:
    latencies, stamps, infos = [], [], 0
    for topic, msg, log_ns, _ in BagReader(bag_path).messages(topics=[IMAGE_TOPIC, INFO_TOPIC]):
        if topic == IMAGE_TOPIC:
            stamps.append(stamp_ns(msg.header))
            latencies.append((log_ns - stamps[-1]) / 1e6)
        else:
            infos += 1
    lat = np.array(latencies) if latencies else np.array([np.nan])
    stamps = np.array(stamps)
    return {
        "frames_video": n_frames,
        "frames_recorded": len(stamps),
        "camera_info_recorded": infos,
        "stamps_increasing": bool(np.all(np.diff(stamps) > 0)) if len(stamps) > 1 else True,
        "rate_hz": round(float((len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)), 2)
        if len(stamps) > 1 else None,
        "hop_latency_ms": {"p50": round(float(np.percentile(lat, 50)), 2),
                           "p95": round(float(np.percentile(lat, 95)), 2),
                           "max": round(float(np.max(lat)), 2)},
    }


def _write_rrd(path: Path, session, bag_path: Path, truth) -> None:
    """The recorded frames with the rig's ground truth, frame by frame."""
    from facecap_common.stages import Markers2D

    from ..rerun_log import RerunLog

    uv, visible = truth["uv"], truth["visible"]            # (F, V, N, 2), (F, V, N)
    X, R, t = truth["markers_3d_m"], truth["head_R"], truth["head_t_m"]
    with RerunLog(session, save=path) as log:
        reader = BagReader(bag_path)
        for frame, (_, msg, _, _) in enumerate(reader.messages(topics=[IMAGE_TOPIC])):
            if frame >= len(visible):
                break
            log.set_frame(frame, stamp_ns(msg.header))
            log.log_image(jpeg=bytes(msg.data))
            log.log_markers_2d(Markers2D.from_truth(uv[frame], visible[frame], frame),
                               source="truth")
            log.log_markers_3d(X[frame], source="truth")
            log.log_head_pose(R[frame], t[frame], source="truth")


def _print_summary(s: dict) -> None:
    lat = s["hop_latency_ms"]
    rows = [
        ("frames rendered / recorded", f"{s['frames_video']} / {s['frames_recorded']}"),
        ("camera_info recorded", str(s["camera_info_recorded"])),
        ("stamps strictly increasing", "yes" if s["stamps_increasing"] else "NO"),
        ("playback rate", f"{s['rate_hz']} Hz"),
        ("hop latency p50 / p95 / max", f"{lat['p50']} / {lat['p95']} / {lat['max']} ms"),
        ("render / playback / rrd", f"{s['sim_s']} / {s['playback_s']} / {s['rrd_s']} s"),
    ]
    width = max(len(k) for k, _ in rows)
    print("facecap demo")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    for k, v in s["outputs"].items():
        print(f"  {k:<{width}}  {v}")
