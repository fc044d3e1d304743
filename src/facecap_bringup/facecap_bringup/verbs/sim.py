"""``facecap sim``: render a synthetic mirror capture (video, session file, ground truth, bag).

    facecap sim --out DIR [--preset default|sample] [--rig triple24|profile90] [--frames N]
                [--fps F] [--seed S] [--distortion] [--no-noise] [--no-interlace] [--no-jpeg]
                [--no-glare] [--no-occlusion] [--clean] [--bag PATH] [--frames-dir DIR]
                [--self-test] [--force]

``--preset`` chooses the capture (length, artefacts), ``--rig`` the geometry
(:data:`facecap_sim.config.RIG_PRESETS`). Existing output files are not overwritten without
``--force``. See :mod:`facecap_sim` for the rig and :mod:`facecap_sim.capture` for the files.
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from facecap_sim.capture import OUTPUT_NAMES, SimError, frame_png_name, simulate
from facecap_sim.config import DEFAULT_RIG, PRESETS, RIG_PRESETS, SimConfig

_ARTEFACTS = ("noise", "interlace", "jpeg", "glare", "occlusion")
SELF_TEST_MOVING_FRAME = 40   # well into the facial and head motion (1.3 s at 30 fps)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sim", help="render a synthetic mirror capture with ground truth",
        description="Render the synthetic mirror rig: one camera, two mirrors beside the cheeks, "
                    "a generic head with the paper's 54 markers and a ruler. Writes capture.mkv, "
                    "session.yaml, camera_info.yaml, ground_truth.npz and markers_3d.csv to "
                    "--out; optionally a bag and PNG frames. Deterministic for a seed.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="default: 150-frame demo with all artefacts; sample: a short capture "
                        "for bags/sample.mcap")
    p.add_argument("--rig", choices=sorted(RIG_PRESETS), default=DEFAULT_RIG,
                   help="rig geometry: triple24 (mirrors at 24 deg, views ~62 deg off frontal) "
                        "or profile90 (near-profile mirrors, views ~90 deg off frontal); "
                        f"default {DEFAULT_RIG}")
    p.add_argument("--frames", type=int, help="number of frames (preset: 150 / 75)")
    p.add_argument("--fps", type=float, help="frame rate (default 30)")
    p.add_argument("--seed", type=int, help="random seed of motion and artefacts (default 0)")
    p.add_argument("--distortion", action="store_true",
                   help="lens distortion (plumb_bob) on the camera")
    for name in _ARTEFACTS:
        p.add_argument(f"--no-{name}", action="store_true", help=f"switch {name} off")
    p.add_argument("--clean", action="store_true", help="switch every artefact off")
    p.add_argument("--bag", metavar="PATH", help="also write an MCAP bag of images + truth")
    p.add_argument("--frames-dir", metavar="DIR", help="also write every frame as a PNG")
    p.add_argument("--self-test", action="store_true",
                   help="after rendering, check that the dots of the first frame and of a frame "
                        "in motion lie within 0.5 px of the ground truth (exit 1 if not)")
    p.add_argument("--force", action="store_true",
                   help="overwrite output files that already exist (default: refuse)")
    p.set_defaults(func=run)
    return p


def config_from_args(args) -> SimConfig:
    """The :class:`SimConfig` of the preset with the command-line overrides applied."""
    cfg = replace(PRESETS[args.preset], rig=RIG_PRESETS[args.rig])
    if args.frames is not None:
        if args.frames < 1:
            raise SimError(f"--frames must be at least 1, got {args.frames}")
        cfg = replace(cfg, frames=args.frames)
    if args.fps is not None:
        if not args.fps > 0:
            raise SimError(f"--fps must be positive, got {args.fps}")
        cfg = replace(cfg, motion=replace(cfg.motion, fps=args.fps))
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    if args.distortion:
        cfg = replace(cfg, distortion=True)
    art = cfg.artefacts.clean() if args.clean else cfg.artefacts
    off = {name: False for name in _ARTEFACTS if getattr(args, f"no_{name}")}
    return replace(cfg, artefacts=replace(art, **off))


def run(args) -> int:
    cfg = config_from_args(args)
    sinks = []
    if args.bag:
        from ..sim_bag import TruthBagWriter   # rclpy messages only when a bag is asked for
        sinks.append(TruthBagWriter(args.bag, cfg))
    _check_outputs(args, cfg, sinks)
    summary = simulate(cfg, args.out, frames_dir=args.frames_dir, sinks=sinks)
    extra = f", bag {args.bag}" if args.bag else ""
    print(f"facecap sim: {summary['frames']} frames of rig {cfg.rig.name} to "
          f"{summary['out']}{extra} "
          f"({summary['ms_per_frame']:.0f} ms/frame render)")
    return _self_test(cfg) if args.self_test else 0


def _check_outputs(args, cfg: SimConfig, sinks) -> None:
    """Refuse (one line, exit 2) before rendering when a file the run would write exists,
    unless ``--force`` (:mod:`facecap_common.outputs`)."""
    from pathlib import Path

    from facecap_common.outputs import check_output, prepare_output_dir

    prepare_output_dir(args.out, OUTPUT_NAMES, args.force)
    if args.frames_dir is not None and Path(args.frames_dir).is_dir():
        prepare_output_dir(args.frames_dir, [frame_png_name(i) for i in range(cfg.frames)],
                           args.force)
    for sink in sinks:
        for path in sink.outputs:
            check_output(path, args.force, what="bag" if path.suffix == ".mcap" else "session")


def _self_test(cfg: SimConfig) -> int:
    from facecap_sim.selftest import CENTROID_TOLERANCE_PX, check_centroids

    ok = True
    for frame in sorted({0, min(SELF_TEST_MOVING_FRAME, cfg.frames - 1)}):
        r = check_centroids(cfg, frame)
        ok &= r.ok
        print(f"facecap sim: self-test frame {frame}: {r.error_px.size} dots of {r.visible} "
              f"visible, median {np.nanmedian(r.error_px):.3f} px, worst {r.worst_px:.3f} px "
              f"(tolerance {CENTROID_TOLERANCE_PX} px): {'ok' if r.ok else 'FAILED'}")
    return 0 if ok else 1
