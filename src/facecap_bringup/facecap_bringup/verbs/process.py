"""``facecap process INPUT --session SESSION --out DIR``: the whole pipeline offline.

INPUT is a video, an image folder or an ``.mcap`` bag; the session may be left out for a bag
that carries one (``facecap sim --bag`` and ``bags/sample.mcap`` do). Deterministic: the same
input and session give the same files. Writes, per stage that exists, the files of DESIGN.md's
"Offline files" table into DIR (``markers_2d.csv``, ``capture.mcap``, ``facecap.rrd``,
``report.json``) and prints a summary.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from facecap_common.errors import FacecapError
from facecap_common.outputs import prepare_output_dir
from facecap_common.session import load_session

# sys.argv[0] of the facecap command: the console script, or python -m facecap_bringup.cli
FACECAP_PROGRAMS = ("facecap", "cli.py")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("process", help="run the whole pipeline offline over a capture",
                       description=__doc__.split("\n\n")[0].split(": ", 1)[1])
    p.add_argument("input", metavar="INPUT", help="video file, image folder or .mcap bag")
    p.add_argument("--session", metavar="SESSION",
                   help="session YAML (default: the session stored in a bag)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace the files of an earlier run in DIR")
    p.add_argument("--start-frame", type=int, default=0, metavar="N",
                   help="first frame to process (default 0)")
    p.add_argument("--max-frames", type=int, default=0, metavar="N",
                   help="process at most N frames (default: all)")
    p.add_argument("--corrections", metavar="FILE",
                   help="apply a corrections file (facecap label --review): each corrected "
                        "marker is re-placed at its frame and tracked on from there")
    p.add_argument("--no-bag", action="store_true", help="do not write DIR/capture.mcap")
    p.add_argument("--no-rrd", action="store_true", help="do not write DIR/facecap.rrd")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)
    return p


def session_for(input_uri: str, session_path: str | None):
    """The session to use: the file given, else the one stored in a bag input (``process``,
    ``export``)."""
    if session_path:
        return load_session(session_path)
    if Path(input_uri).suffix.lower() == ".mcap" and Path(input_uri).is_file():
        from facecap_common.bag.session import session_from_bag
        session = session_from_bag(input_uri)
        if session is not None:
            return session
        raise FacecapError(f"{input_uri}: the bag carries no session: give --session")
    raise FacecapError("--session is required for a video or an image folder")


def process_age_s() -> float | None:
    """Seconds since this process started (Linux ``/proc/self/stat``: the interpreter and the
    imports before the pipeline are part of what ``facecap process`` costs) when the process is
    the ``facecap`` command; None elsewhere (another OS, or ``cli.main`` called from a test,
    whose own start-up is not facecap's)."""
    if Path(sys.argv[0]).name not in FACECAP_PROGRAMS:
        return None
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")    # field 22: starttime, ticks
        return max(time.clock_gettime(time.CLOCK_BOOTTIME) - started, 0.0)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def run(args) -> int:
    from ..pipeline import StageError, output_names, process_capture

    if args.start_frame < 0 or args.max_frames < 0:
        raise FacecapError("--start-frame and --max-frames must be >= 0")
    session = session_for(args.input, args.session)
    out = prepare_output_dir(args.out, output_names(bag=not args.no_bag, rrd=not args.no_rrd),
                             force=args.force)
    startup_s = process_age_s()
    try:
        report = process_capture(args.input, session, out, start_frame=args.start_frame,
                                 max_frames=args.max_frames, bag=not args.no_bag,
                                 rrd=not args.no_rrd, progress=not args.quiet,
                                 corrections=args.corrections, startup_s=startup_s)
    except StageError as e:
        print(f"facecap process: error: {e} (the files of the earlier stages are in {out})",
              file=sys.stderr)
        return 1
    _print_summary(report, out)
    return 0


def _print_summary(report: dict, out: Path) -> None:
    rows = [("frames", f"{report['frames']} in {report['elapsed_s']} s "
                       f"(tracker core {report['core_ms_per_frame']} ms/frame)")]
    for view, v in report["views"].items():
        rows.append((f"  {view}", f"{v['tracks']} tracks, {100 * v['measured_share']:.1f} % "
                                  f"measured, {100 * v['predicted_share']:.1f} % predicted, "
                                  f"{v['lost_at_end']} lost at the end"))
    for line in report.get("epipolar_not_checked", []):
        rows.append(("epipolar check", line))
    fixes = report.get("corrections")
    if fixes:
        rows.append(("corrections", f"{fixes['applied']} of {fixes['entries']} applied from "
                                    f"{fixes['file']}"))
    acc = report.get("tracking_accuracy")
    if acc and acc.get("frames_matched"):
        rows.append(("2D vs ground truth", f"RMS {acc['rms_px']} px, p99 {acc['p99_px']} px, "
                                           f"max {acc['max_px']} px, coverage "
                                           f"{100 * acc['coverage']:.1f} %"))
    rec = report.get("reconstruction")
    if rec:
        rows.append(("3D points", f"{rec['marker_frames_3d']} marker-frames, residual median "
                                  f"{rec['residual_px_median']} px, p95 {rec['residual_px_p95']} "
                                  f"px; planes by {rec['planes']['method']}"))
    anim = report.get("animation") or {}
    if anim.get("frames"):
        peaks = ", ".join(f"{k} {v}" for k, v in sorted(anim["blendshapes_peak"].items(),
                                                         key=lambda kv: -kv[1])[:4])
        rows.append(("animation", f"{anim['frames']} frames, {anim['markers_attached']} markers "
                                  f"on the face model; peak weights {peaks}"))
    timing = report.get("timing")
    if timing:
        stages = ", ".join(f"{k} {v:.1f}" for k, v in _stage_ms(timing).items())
        rows.append(("speed", f"{timing['per_frame_ms']['total']:.1f} ms/frame ({stages}) + "
                              f"{timing['fixed_total_s']:.2f} s fixed: "
                              f"{timing['x_real_time']}x real time here, "
                              f"{timing['steady_x_real_time']}x on a long take "
                              f"at {timing['rate_hz']:g} fps"))
    rows.append(("outputs", f"{out}/ " + ", ".join(report["outputs"])))
    width = max(len(k) for k, _ in rows)
    print("facecap process")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def _stage_ms(timing: dict) -> dict:
    """{stage: ms/frame over its parts} of report.json ``timing``."""
    return {stage: sum(parts.values()) for stage, parts in timing["per_frame_ms"].items()
            if isinstance(parts, dict)}
