"""What the rerun viewer's workers spend per message (the graph itself only pays a queue append).

Runs the viewer node's handlers (wire unpacking + :class:`RerunLog` calls, what its worker
threads do) on every message of a take with every stage topic (``facecap process`` of the sample,
or ``--bag``), logging into an .rrd, and prints per topic the mean / p95 milliseconds, and what a
frame costs in all. Raw frames (``image_raw``, encoded to JPEG by the viewer) are made from the
take's JPEGs at the session's resolution.

    .venv/bin/python bench/viewer.py [--bag take.mcap] [--frames N]
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "bags" / "sample.session.yaml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default="", help="a take with every stage topic")
    ap.add_argument("--frames", type=int, default=75, help="frames of the sample to process")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-viewer-"))
    bag = Path(args.bag) if args.bag else tmp / "take" / "capture.mcap"
    if not args.bag:
        subprocess.run([str(Path(sys.executable).parent / "facecap"), "process",
                        str(REPO / "bags" / "sample.mcap"), "--out", str(bag.parent),
                        "--max-frames", str(args.frames), "--quiet"], check=True)

    import rclpy

    from facecap_bringup.viewer_node import ViewerNode
    from facecap_common.bag import BagReader
    from facecap_common.wire.image import compressed_from_msg, image_to_msg

    rclpy.init(args=["bench", "--ros-args", "-p", f"session:={SESSION}", "-p",
                     f"rrd:={tmp / 'bench.rrd'}", "-p", "image:=raw"])
    node = ViewerNode()
    # what the first messages load once (the face model, scipy for the mirror planes) is not
    # per-message cost
    import scipy.spatial.transform  # noqa: F401
    from facecap_animator.face_model import generic_model

    node.triangles, node.n_vertices = generic_model().triangles, generic_model().n_vertices
    handlers = {"/facecap/image_raw/compressed": node._image_compressed,
                "/facecap/markers_2d": node._markers_2d, "/facecap/markers_3d": node._markers_3d,
                "/facecap/head_pose": node._head_pose, "/facecap/mirrors": node._mirrors_msg,
                "/facecap/face_mesh/vertices": node._vertices,
                "/facecap/blendshapes": node._blendshapes}
    times: dict[str, list[float]] = {}
    raws = []
    for topic, msg, *_ in BagReader(bag).messages(topics=list(handlers)):
        t0 = time.perf_counter()
        handlers[topic](msg)
        times.setdefault(topic, []).append(time.perf_counter() - t0)
        if topic.endswith("compressed"):
            raws.append(image_to_msg(compressed_from_msg(msg), msg.header))
    for msg in raws:
        t0 = time.perf_counter()
        node._image_raw(msg)
        times.setdefault("/facecap/image_raw (jpeg q85)", []).append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    node.destroy_node()
    close_s = time.perf_counter() - t0
    rclpy.try_shutdown()

    h, w = raws[0].height, raws[0].width
    print(f"viewer worker cost per message ({len(raws)} frames, {w}x{h}, into an .rrd)")
    print(f"{'topic':36s} {'msgs':>5s} {'mean ms':>8s} {'p95 ms':>8s}")
    per_frame = 0.0
    for topic, t in times.items():
        ms = np.array(t) * 1e3
        print(f"{topic:36s} {len(ms):5d} {ms.mean():8.2f} {np.percentile(ms, 95):8.2f}")
        if topic not in ("/facecap/image_raw (jpeg q85)", "/facecap/mirrors"):
            per_frame += ms.sum() / len(raws)
    print(f"{'a frame: every per-frame topic':36s} {'':5s} {per_frame:8.2f}   (mirrors: once)")
    print(f"close (flush, footer): {close_s * 1e3:.0f} ms; "
          f".rrd {(tmp / 'bench.rrd').stat().st_size / 2**20:.1f} MiB")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
