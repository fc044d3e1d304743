"""``facecap detect VIDEO --session S``: find the marker dots in one frame and write a session.

    facecap detect VIDEO --session S [--out NEW.yaml] [--frame N] [--force]
                   [--propose missing|all|off] [--min-confidence C]

VIDEO is a video file, an image folder or an .mcap bag. In the chosen frame (default 0) the
coloured dots of every view are found (:mod:`facecap_tracker.dots`), the session's clicked
positions are snapped to them, and the mirror positions of markers placed only in the front view
are proposed (:mod:`facecap_tracker.detect`). The result is a new session file for the user to
review (default ``S.detected.yaml`` beside S); an existing file is not overwritten without
``--force``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from facecap_common.errors import FacecapError
from facecap_common.outputs import check_output
from facecap_common.session import VIEWS, Session, load_session, parse_session
from facecap_tracker.detect import (LINE_ONLY_CONFIDENCE, label_dots, labelled_initial,
                                    propose_mirrors)
from facecap_tracker.dots import detect_dots
from facecap_tracker import sources

PROPOSE_MODES = ("missing", "all", "off")
#: Proposals below this confidence are reported but not written: the line-only proposals
#: (capped at LINE_ONLY_CONFIDENCE) need the user's eye.
DEFAULT_MIN_CONFIDENCE = 0.6
OUT_SUFFIX = ".detected.yaml"


class DetectError(FacecapError):
    """The frame cannot be read or does not fit the session."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "detect", help="find the marker dots in a frame and write a reviewed session",
        description="Find the coloured marker dots in one frame of VIDEO (video file, image "
                    "folder or .mcap bag) inside each view polygon of the session, snap the "
                    "session's clicked positions to them, propose the mirror positions of "
                    "markers placed only in the front view, and write a new session file to "
                    "review. Prints per view: dots found, markers labelled, unmatched markers "
                    "and dots, the largest correction.")
    p.add_argument("video", metavar="VIDEO", help="video file, image folder or .mcap bag")
    p.add_argument("--session", required=True, metavar="S", help="session YAML (the layout)")
    p.add_argument("--out", metavar="NEW_SESSION.yaml",
                   help=f"session file to write (default: S with suffix {OUT_SUFFIX})")
    p.add_argument("--frame", type=int, default=0, metavar="N",
                   help="frame index to detect in (default 0)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--propose", choices=PROPOSE_MODES, default="missing",
                   help="mirror positions to propose from the front view: 'missing' (markers "
                        "with no position in a mirror view; default), 'all' (ignore the given "
                        "mirror positions: a new rig), 'off' (only snap given positions)")
    p.add_argument("--min-confidence", type=float, default=DEFAULT_MIN_CONFIDENCE, metavar="C",
                   help="write a proposed position only at this confidence or above (0..1, "
                        f"default {DEFAULT_MIN_CONFIDENCE}; line-only proposals have at most "
                        f"{LINE_ONLY_CONFIDENCE})")
    p.set_defaults(func=run)


def read_frame(uri: str, frame: int) -> np.ndarray:
    """The BGR image (H, W, 3) of frame ``frame`` of a source; one-line errors."""
    if frame < 0:
        raise DetectError(f"--frame must be >= 0, got {frame}")
    return sources.read_frame(uri, frame)[0]


def _relative(path, folder: Path) -> str:
    """``path`` relative to ``folder`` when that is shorter to read, else absolute."""
    p = Path(path).resolve()
    try:
        return os.path.relpath(p, folder.resolve())
    except ValueError:                      # another drive
        return str(p)


def session_mapping(session: Session, initial: list[dict], out: Path) -> dict:
    """The session's YAML mapping with the new ``initial`` positions, its camera_info and source
    paths made relative to the output's folder."""
    d = session.to_dict()
    if session.camera_info_path is not None:
        d["camera"] = {"camera_info": _relative(session.camera_info_path, out.parent),
                       "frame_id": session.camera_frame_id}
    uri = d["source"].get("uri")
    if isinstance(uri, str) and Path(uri).exists():
        d["source"]["uri"] = _relative(uri, out.parent)
    for m, init in zip(d["markers"], initial):
        m["initial"] = init
    return d


def run(args) -> int:
    if not 0.0 <= args.min_confidence <= 1.0:
        raise DetectError(f"--min-confidence must be within 0..1, got {args.min_confidence}")
    session = load_session(args.session)
    out = Path(args.out) if args.out else Path(args.session).with_suffix(OUT_SUFFIX)
    out = check_output(out, force=args.force, what="session file")
    image = read_frame(args.video, args.frame)
    cam = session.camera
    if image.shape[:2] != (cam.height, cam.width):
        raise DetectError(f"{args.video}: frames are {image.shape[1]}x{image.shape[0]} but "
                          f"{args.session} describes a {cam.width}x{cam.height} camera")
    dots = detect_dots(image, session)
    lab = label_dots(dots, session)
    if args.propose != "off":
        lab, _ = propose_mirrors(dots, session, lab, replace_given=args.propose == "all")
    initial = labelled_initial(session, lab, args.min_confidence)
    mapping = session_mapping(session, initial, out)
    parse_session(mapping, path=out)           # never write a file the loader refuses
    names = session.marker_names
    held = [(VIEWS[v], names[i], lab.confidence[v, i])
            for v, i in zip(*np.nonzero(lab.proposed & (lab.dot >= 0)))
            if lab.confidence[v, i] < args.min_confidence]
    header = [f"# facecap session written by `facecap detect` from {args.video} frame "
              f"{args.frame} and {args.session}",
              "# initial positions: detected dot centres; review them (facecap check-session)"]
    proposed = [(VIEWS[v], names[i], lab.confidence[v, i])
                for v, i in zip(*np.nonzero(lab.proposed & (lab.dot >= 0)))
                if lab.confidence[v, i] >= args.min_confidence]
    if proposed:
        header.append("# proposed (view marker confidence): " + ", ".join(
            f"{v} {n} {c:.2f}" for v, n, c in proposed))
    if held:
        header.append(f"# proposed below {args.min_confidence:g}, not written: " + ", ".join(
            f"{v} {n} {c:.2f}" for v, n, c in held))
    unmatched = [(view, names[i]) for view in dots.views for i in lab.unmatched_markers(view)]
    if unmatched:
        header.append("# no dot found (position kept as given): " + ", ".join(
            f"{v} {n}" for v, n in unmatched))
    text = "\n".join(header) + "\n" + yaml.safe_dump(mapping, sort_keys=False,
                                                      default_flow_style=None, width=100)
    try:
        out.write_text(text)
    except OSError as e:
        raise DetectError(f"cannot write session file '{out}': {e.strerror}") from None
    summary = lab.summary(dots)
    for view, s in summary.items():
        v = VIEWS.index(view)
        placed = int(np.isfinite(lab.given[v, :, 0]).sum())
        low = sum(1 for hv, _, _ in held if hv == view)
        print(f"{view}: {s['dots']} dots, {s['labelled'] - s['proposed']}/{placed} given "
              f"positions snapped, {s['proposed']} proposed ({low} below --min-confidence), "
              f"{s['unmatched_markers']} unmatched markers, {s['unmatched_dots']} unmatched "
              f"dots, largest correction {s['max_moved_px']:.2f} px")
    print(f"wrote {out} (diameter of the dots {dots.diameter_px:.1f} px); review it, then "
          f"facecap check-session {out}")
    return 0
