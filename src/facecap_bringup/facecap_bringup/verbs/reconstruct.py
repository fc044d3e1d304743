"""``facecap reconstruct MARKERS_2D_CSV --session SESSION --out DIR``: the geometry stage alone.

Reads the tracker's ``markers_2d.csv`` (measured rows are used, raw pixels), estimates the mirror
planes from the first ``reconstruction.plane_frames`` frames (or takes them from ``--mirrors`` /
the session's ``reconstruction.mirrors_file``), and writes markers_3d.csv, facial_motion.csv,
head_pose.csv, mirrors.yaml, head_frame.yaml and reconstruction.json
(:mod:`facecap_geometry.offline`).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from facecap_common.csvfiles import read_markers_2d
from facecap_common.session import load_session


def add_parser(sub) -> None:
    p = sub.add_parser(
        "reconstruct", help="3D markers, head pose and facial motion from a markers_2d.csv",
        description="Run the reconstruction stage (paper section 4) on a markers_2d.csv: mirror "
                    "planes, 3D markers, head pose and facial motion. Writes markers_3d.csv, "
                    "facial_motion.csv, head_pose.csv, mirrors.yaml, head_frame.yaml and "
                    "reconstruction.json.")
    p.add_argument("markers_2d", metavar="MARKERS_2D_CSV", help="the tracker's markers_2d.csv")
    p.add_argument("--session", required=True, help="session YAML of the capture")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--method", choices=("linear", "refined"),
                   help="linear: the paper's eqs. 4-15; refined: bundle adjustment and "
                        "multi-view triangulation (default: the session's, refined)")
    p.add_argument("--mirrors", metavar="YAML",
                   help="reuse the planes of a previous run's mirrors.yaml (no estimate)")
    p.add_argument("--head-frame", metavar="YAML",
                   help="measure the facial motion against a previous run's head_frame.yaml "
                        "(its neutral face) instead of this take's neutral frame")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run)


def run(args) -> int:
    from facecap_geometry.offline import write_reconstruction

    session = load_session(args.session)
    cfg = session.reconstruction
    if args.method:
        cfg = replace(cfg, method=args.method)
    if args.mirrors:
        cfg = replace(cfg, mirrors_file=str(Path(args.mirrors).expanduser().resolve()))
    if args.head_frame:
        cfg = replace(cfg, head_frame_file=str(Path(args.head_frame).expanduser().resolve()))
    frames = read_markers_2d(args.markers_2d, session.marker_names)
    rep = write_reconstruction(session, frames, args.out, force=args.force, config=cfg)
    planes = ", ".join(f"{v} d={m['d_mm']:.1f} mm ({m['residual_px']} px)"
                       for v, m in rep["mirrors"].items())
    print(f"facecap reconstruct: {rep['frames']} frames, {rep['marker_frames_3d']} 3D marker "
          f"positions (median residual {rep['residual_px_median']} px, "
          f"{rep['rejected_residual']} dropped above max_residual_px, {rep['single_view']} seen "
          f"in one view only); planes {rep['planes']['method']}: {planes}; wrote {args.out}")
    return 0
