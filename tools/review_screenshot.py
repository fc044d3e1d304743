"""Make docs/label-review.png: the review page of ``facecap label --review`` on the sample bag.

    .venv/bin/python tools/review_screenshot.py [--take DIR] [--out docs/label-review.png]

Processes bags/sample.mcap (75 frames) into a temporary folder unless ``--take`` names a
processed one, serves the review page in-process, drives Debian's chromium with Playwright to a
problem frame, makes two corrections the way a user does (drag a marker onto its dot, mark one
occluded) and saves the screenshot.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VIEWPORT = {"width": 1400, "height": 860}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--take", type=Path, help="a facecap process output folder")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "label-review.png")
    args = ap.parse_args(argv)
    from facecap_bringup.cli import main as facecap
    from facecap_bringup.label.http import start
    from facecap_bringup.label.review_app import ReviewApp
    from playwright.sync_api import sync_playwright

    tmp = None
    take = args.take
    if take is None:
        tmp = Path(tempfile.mkdtemp(prefix="facecap-review-"))
        take = tmp / "take"
        if facecap(["process", str(REPO / "bags" / "sample.mcap"), "--out", str(take),
                    "--quiet", "--no-rrd"]) != 0:
            return 1
    (take / "corrections.yaml").unlink(missing_ok=True)
    app = ReviewApp(take)
    frame, (v, m), target = _lost_but_visible(app)
    server = start(app)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium"),
                                         args=["--no-sandbox", "--disable-gpu"])
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(server.url)
            page.wait_for_selector("body[data-ready='1']")
            page.evaluate("(f) => fcReview.goto(f)", frame["frame"])
            page.wait_for_selector(f"body[data-shown-frame='{frame['frame']}']")
            # drag the lost marker from its last known place onto its dot (the bag's truth)
            start_xy = page.evaluate("([v, m]) => fcReview.pageXY(v, m)", [v, m])
            drop = page.evaluate("([x, y]) => fcReview.pageOfImage(x, y)",
                                 [float(target[0]) + 1.0, float(target[1]) - 0.5])
            page.mouse.move(*start_xy)
            page.mouse.down()
            page.mouse.move(*drop, steps=6)
            page.mouse.up()
            page.wait_for_selector(".correction")
            page.evaluate("([v, m]) => fcReview.state.selected = {view: v, marker: m}", [v, m])
            page.evaluate("fcReview.goto(fcReview.state.frame)")
            page.wait_for_timeout(300)     # a screenshot tool, not a test: let the frame paint
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {args.out}")
    return 0


def _lost_but_visible(app):
    """The first problem frame (after 20) with a marker lost in a view where the bag's ground
    truth still sees its dot: (problem, (view, marker), true uv)."""
    import numpy as np

    from facecap_bringup.pipeline import _truth_markers_2d

    truth = _truth_markers_2d(app.report.get("input"), len(app.session.markers)) or {}
    for p in app.problems:
        if p["frame"] <= 20:
            continue
        t = truth.get(app.frames_2d[p["frame"]].stamp_ns)
        for v, m in p["lost"]:
            if t is not None and t.measured[v, m]:
                return p, (v, m), np.asarray(t.uv[v, m])
    raise SystemExit("no lost marker with a visible dot in this take (give a rig bag's take)")


if __name__ == "__main__":
    sys.exit(main())
