"""``facecap label``: set up a capture, or review a processed take, in the browser (issue 11).

    facecap label SOURCE [--session S] [--camera C] [--frame N] [--out session.yaml]
                  [--port P] [--host H]
    facecap label --review DIR [--port P] [--host H]

The page is served on 127.0.0.1 (the URL is printed) until Ctrl-C; see docs/label.md.
"""
from __future__ import annotations

import importlib

from facecap_common.errors import FacecapError

from ..label.http import DEFAULT_HOST, serve


class LabelError(FacecapError):
    """Bad arguments to ``facecap label``."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "label", help="set up a capture (or review a processed take) in the browser",
        description="Serve a local page to set up a capture: the view polygons, the detected "
                    "marker dots and the marker list; click a dot to assign a marker in a "
                    "view, pick the rigid head set and the rulers, and save a session file "
                    "checked by the session loader. With --review DIR, review the tracks of a "
                    "`facecap process` run and write corrections. The URL is printed; the "
                    "page is served until Ctrl-C.")
    p.add_argument("source", nargs="?", metavar="SOURCE",
                   help="video file, image folder, .mcap bag or device (e.g. /dev/video0)")
    p.add_argument("--session", metavar="S",
                   help="session YAML to start from (its markers, polygons, positions); "
                        "default: a bag's own session, else the standard marker layout")
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml",
                   help="camera intrinsics (a camera_info file, e.g. from facecap calibrate) "
                        "for the session; default: the session's, else guessed")
    p.add_argument("--frame", type=int, default=0, metavar="N",
                   help="frame to set up on (default 0: the tracker starts there)")
    p.add_argument("--out", metavar="SESSION.yaml",
                   help="session file Save writes (default: S, or session.yaml beside SOURCE)")
    p.add_argument("--review", metavar="DIR",
                   help="review the output folder of `facecap process` instead")
    p.add_argument("--port", type=int, default=0, metavar="P",
                   help="TCP port (default: a free one)")
    p.add_argument("--host", default=DEFAULT_HOST, metavar="H",
                   help=f"address to listen on (default {DEFAULT_HOST}: this machine only; "
                        "anything else exposes the page to the network, without a login)")
    p.set_defaults(func=run)


def _review_app(folder):
    try:
        module = importlib.import_module("facecap_bringup.label.review_app")
    except ModuleNotFoundError as e:
        if e.name != "facecap_bringup.label.review_app":
            raise
        raise LabelError("--review: the review page is not built yet "
                         "(facecap_bringup.label.review_app is missing)") from None
    return module.ReviewApp(folder)


def run(args) -> int:
    if not 0 <= args.port <= 65535:
        raise LabelError(f"--port must be within 0..65535, got {args.port}")
    if args.review:
        if args.source or args.session or args.out or args.camera:
            raise LabelError("--review DIR takes no SOURCE, --session, --camera or --out")
        app = _review_app(args.review)
    else:
        if not args.source:
            raise LabelError("give a SOURCE (video, image folder, .mcap bag or device), or "
                             "--review DIR")
        from ..label.setup_app import SetupApp
        app = SetupApp.open(args.source, session=args.session, frame=args.frame, out=args.out,
                            camera=args.camera)
    return serve(app, host=args.host, port=args.port)
