"""``facecap export BAG --to c3d|trc|csv|glb --out PATH``: mocap files from a recorded bag.

Reads ``/facecap/markers_3d`` (c3d, trc, csv: millimetres, camera optical frame, the session's
marker names) or ``/facecap/face_mesh/vertices`` (glb: the animated face model) from any bag the
recorder or ``facecap process`` wrote; the session comes from ``--session`` or the bag itself.
The frame rate is the median interval of the message stamps.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.outputs import check_output

from .process import session_for

FORMATS = ("c3d", "trc", "csv", "glb")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="C3D / TRC / CSV / glTF from a recorded bag",
                       description=__doc__.split("\n\n")[0].split(": ", 1)[1])
    p.add_argument("bag", metavar="BAG", help="an .mcap recorded by facecap")
    p.add_argument("--to", required=True, choices=FORMATS, help="output format")
    p.add_argument("--out", required=True, metavar="PATH", help="the file to write")
    p.add_argument("--session", metavar="SESSION",
                   help="session YAML (default: the session stored in the bag)")
    p.add_argument("--model", metavar="MESH", help="glb: the face model the mesh was animated "
                                                   "on (default: the generic model)")
    p.add_argument("--force", action="store_true", help="replace PATH if it exists")
    p.set_defaults(func=run)
    return p


def _messages(bag: str, topic: str):
    from facecap_common.bag import BagReader
    reader = BagReader(bag)
    if topic not in reader.topics():
        raise FacecapError(f"{bag}: no {topic} messages (record it, or run facecap process)")
    return [msg for _, msg, _, _ in reader.messages(topics=[topic])]


def rate_of(stamps_ns: np.ndarray) -> float:
    """Frames per second from the median stamp interval (30 for a single frame)."""
    d = np.diff(np.asarray(stamps_ns, np.int64))
    d = d[d > 0]
    return 1e9 / float(np.median(d)) if len(d) else 30.0


def markers_3d_of_bag(bag: str, n_markers: int) -> tuple[np.ndarray, np.ndarray]:
    """(F,) stamps and (F, N, 3) metres of the bag's markers_3d, in stamp order."""
    from facecap_common.wire.markers import markers_3d_stage_from_msg
    frames = [markers_3d_stage_from_msg(m, n_markers)
              for m in _messages(bag, "/facecap/markers_3d")]
    frames.sort(key=lambda m: m.stamp_ns)
    return (np.array([m.stamp_ns for m in frames], np.int64),
            np.array([m.xyz_m for m in frames]).reshape(len(frames), n_markers, 3))


def run(args) -> int:
    from ..exports import write_c3d, write_trc

    out = check_output(args.out, args.force, f"{args.to} export")
    session = session_for(args.bag, args.session)
    names = session.marker_names
    if args.to == "glb":
        from facecap_animator.export_gltf import export_glb
        from facecap_animator.face_model import generic_model, load_model
        from facecap_common.wire.mesh import vertices_from_cloud
        model = load_model(args.model) if args.model else generic_model()
        frames = sorted((vertices_from_cloud(m, model.n_vertices) for m in
                         _messages(args.bag, "/facecap/face_mesh/vertices")),
                        key=lambda vs: vs[1])
        summary = export_glb(out, model, np.array([v for v, _ in frames]),
                             [s for _, s in frames])
    else:
        stamps, xyz = markers_3d_of_bag(args.bag, len(names))
        if args.to == "c3d":
            summary = write_c3d(out, xyz, names, rate_of(stamps))
        elif args.to == "trc":
            summary = write_trc(out, xyz, names, rate_of(stamps), stamps)
        else:
            from facecap_common.csvfiles import Points3DWriter
            with Points3DWriter(out, names) as w:
                for f, (t, x) in enumerate(zip(stamps, xyz)):
                    w.write(f, int(t), x)
            summary = {"frames": len(stamps), "rows": w.rows}
    print(f"facecap export: {Path(out)}: " + ", ".join(f"{k} {v}" for k, v in summary.items()
                                                       if not isinstance(v, (dict, list))))
    return 0
