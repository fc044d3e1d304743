"""The review page in a real browser (issue 11 part 2): Debian's chromium driven by Playwright
over ``facecap label --review DIR`` run as its own process, on a processed rig take whose first
click of one marker was deliberately wrong. The test scrubs frames, drags that marker onto its
dot at a frame, saves, runs ``facecap process --corrections`` and checks that the marker's track
at that frame moved to the dot (the rig's truth, within the snap tolerance). Synchronised on the
page's state (data attributes, elements), never on sleeps.

``FACECAP_SCREENSHOTS=DIR`` also writes ``DIR/label-review-test.png`` (docs/label-review.png is
made by tools/review_screenshot.py on the sample bag).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from facecap_bringup.cli import main as facecap
from facecap_common.csvfiles import read_markers_2d
from facecap_common.session import VIEWS, load_session
from facecap_common.stages import MarkerStatus
from facecap_tracker.corrections import load_corrections
from label_browser import LabelServer, browser, canvas_point, new_page  # noqa: F401

FRAMES = 8
#: The frame the test corrects.
FIXED_AT = 3
#: The bad first click lies this far (px) from its dot: beyond tracker.snap_px, no dot found.
SEED_ERROR_PX = 9.0
#: Where the user drops the marker, relative to its dot (px): within snap_px.
DROP_ERROR_PX = (1.5, -1.0)
#: A snapped, measured track lies this close to the rig's true dot centre.
SNAP_TOLERANCE_PX = 0.8
#: Zoom (screen px per image px) the test works at, as a user placing a marker would.
WORK_ZOOM = 4.0


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A processed rig take (capture.mcap for the frames) over a session whose front click of
    one isolated marker is SEED_ERROR_PX off its dot."""
    root = tmp_path_factory.mktemp("review_browser")
    sim = root / "sim"
    assert facecap(["sim", "--out", str(sim), "--frames", str(FRAMES), "--seed", "3"]) == 0
    session = load_session(sim / "session.yaml")
    truth = np.load(sim / "ground_truth.npz")
    uv0, vis = truth["uv"][0, 0], truth["visible"][:, 0].all(axis=0)
    placed = np.isfinite(session.initial_positions()[0, :, 0])
    gaps = np.linalg.norm(uv0[:, None] - uv0[None], axis=2) + np.diag(np.full(len(uv0), np.inf))
    marker = int(np.argmax(np.where(vis & placed, gaps.min(axis=1), -1.0)))
    away = uv0[marker] - uv0[int(np.argmin(gaps[marker]))]
    data = yaml.safe_load((sim / "session.yaml").read_text())
    data["camera"]["camera_info"] = str(sim / "camera_info.yaml")
    seed = uv0[marker] + SEED_ERROR_PX * away / np.linalg.norm(away)
    data["markers"][marker]["initial"]["front"] = [round(float(c), 2) for c in seed]
    # without the line search (tracker step 9), which finds this dot on its mirror image's
    # epipolar line: the track must stay wrong for a correction to have something to fix
    data["tracker"] = {**(data.get("tracker") or {}), "line_search_px": 0.0}
    # and another marker left out of the left mirror (as if hidden there at the first frame)
    left = truth["visible"][:, 1].all(axis=0) & np.isfinite(session.initial_positions()[1, :, 0])
    left[marker] = False
    unplaced = int(np.flatnonzero(left)[len(np.flatnonzero(left)) // 2])
    del data["markers"][unplaced]["initial"]["mirror_left"]
    bad = root / "session.yaml"
    bad.write_text(yaml.safe_dump(data, sort_keys=False))
    out = root / "out"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(bad), "--out",
                    str(out), "--quiet", "--no-rrd"]) == 0
    return {"sim": sim, "session_path": bad, "out": out, "session": session, "truth": truth,
            "marker": marker, "unplaced": (1, unplaced)}


@pytest.fixture
def server(take):
    (take["out"] / "corrections.yaml").unlink(missing_ok=True)
    with LabelServer(["--review", str(take["out"])]) as s:
        yield s


def shown(page, frame: int) -> None:
    """Wait until the page shows frame ``frame`` (its image loaded and drawn)."""
    page.wait_for_selector(f"body[data-shown-frame='{frame}']")
    assert page.inner_text("#frame-index") == str(frame)


def canvas_png(page) -> bytes:
    return page.locator("#view").screenshot()


def test_the_page_scrubs_frames(browser, server, take):
    page = new_page(browser, server.url)
    shown(page, 0)
    assert page.inner_text("#frame-count") == str(FRAMES - 1)
    first = canvas_png(page)
    page.keyboard.press("ArrowRight")
    shown(page, 1)
    page.keyboard.press("End")
    shown(page, FRAMES - 1)
    assert canvas_png(page) != first                     # another image (and other tracks)
    page.locator("#scrub").fill("2")                      # the slider
    shown(page, 2)
    page.keyboard.press("ArrowLeft")
    shown(page, 1)
    # Shift+arrow: the next problem frame the server found, or a message that there is none
    problems = page.evaluate("fcReview.state.problems.map((p) => p.frame)")
    page.keyboard.press("Shift+ArrowRight")
    after = [f for f in problems if f > 1]
    if after:
        shown(page, after[0])
    else:
        page.wait_for_selector("#status:has-text('no problem frame after 1')")
    assert page.errors == []


def test_dragging_a_marker_to_its_dot_corrects_the_next_run(browser, server, take, tmp_path):
    session, truth, m = take["session"], take["truth"], take["marker"]
    name = session.marker_names[m]
    page = new_page(browser, server.url)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    shown(page, FIXED_AT)
    dot = truth["uv"][FIXED_AT, 0, m]
    page.evaluate("([x, y, z]) => fcReview.viewer.centreOn(x, y, z)",
                  [float(dot[0]), float(dot[1]), WORK_ZOOM])
    start = page.evaluate("([v, m]) => fcReview.pageXY(v, m)", [0, m])
    drop = canvas_point(page, *(dot + np.array(DROP_ERROR_PX)))
    # the marker is drawn off its dot (the bad first click): it is where the run left it
    tracked = take_track(take["out"], session, m, FIXED_AT)
    assert np.linalg.norm(tracked - dot) > 3.0
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*drop, steps=8)
    page.mouse.up()
    row = page.wait_for_selector(f".correction[data-frame='{FIXED_AT}'][data-marker='{name}']"
                                 f"[data-view='front']")
    assert "→" in row.inner_text()
    page.wait_for_selector("#status.ok:has-text('snapped to its dot')")
    page.click("#save")
    page.wait_for_selector("body[data-saved='1']")
    assert page.errors == []

    fixes = take["out"] / "corrections.yaml"
    corr = load_corrections(fixes, session, FRAMES)
    assert corr.frame.tolist() == [FIXED_AT] and corr.marker.tolist() == [m]
    assert np.linalg.norm(corr.uv[0] - dot) < SNAP_TOLERANCE_PX     # the page saved the snap
    out = tmp_path / "corrected"
    assert facecap(["process", str(take["sim"] / "capture.mkv"), "--session",
                    str(take["session_path"]), "--out", str(out), "--quiet", "--no-rrd",
                    "--no-bag", "--corrections", str(fixes)]) == 0
    frames = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    assert frames[FIXED_AT].status[0, m] == MarkerStatus.MEASURED
    for f in range(FIXED_AT, FRAMES):
        assert np.linalg.norm(frames[f].uv[0, m] - truth["uv"][f, 0, m]) < SNAP_TOLERANCE_PX
    shots = os.environ.get("FACECAP_SCREENSHOTS")
    if shots:
        page.evaluate("fcReview.viewer.fit()")
        page.screenshot(path=str(Path(shots) / "label-review-test.png"))


def take_track(out: Path, session, marker: int, frame: int) -> np.ndarray:
    """The front-view track of ``marker`` at ``frame`` in a run's markers_2d.csv."""
    return read_markers_2d(out / "markers_2d.csv", session.marker_names)[frame].uv[0, marker]


def test_saving_over_an_existing_file_asks_first_and_tabs_are_warned(browser, take):
    session, out = take["session"], take["out"]
    fixes = out / "corrections.yaml"
    fixes.write_text(yaml.safe_dump({"facecap_corrections": 1, "corrections": [
        {"frame": 1, "marker": session.marker_names[0], "view": "front", "occluded": True}]}))
    before = fixes.read_bytes()
    dialogs = []
    with LabelServer(["--review", str(out)]) as server:
        page = new_page(browser, server.url)
        page.wait_for_selector(".correction[data-frame='1']")       # the file was loaded
        shown(page, 0)
        page.keyboard.press("ArrowRight")
        page.keyboard.press("ArrowRight")
        shown(page, 2)
        xy = page.evaluate("fcReview.pageXY(0, 1)")
        page.mouse.click(*xy)                                         # select, no drag
        page.wait_for_selector(f"#selected:has-text('{session.marker_names[1]}')")
        page.keyboard.press("o")
        page.wait_for_selector(".correction[data-frame='2']")
        page.once("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.click("#save")
        page.wait_for_selector("#status.warn:has-text('not saved')")
        assert fixes.read_bytes() == before and "exists: replace it" in dialogs[-1]
        page.once("dialog", lambda d: (dialogs.append(d.message), d.accept()))
        page.click("#save")
        page.wait_for_selector("body[data-saved='1']")
        assert len(dialogs) == 2
        corr = load_corrections(fixes, session, FRAMES)
        assert corr.frame.tolist() == [1, 2] and corr.occluded.all()
        # a second tab saves; the first tab's next save is told and asked again
        tab = new_page(browser, server.url)
        tab.wait_for_selector(".correction[data-frame='2']")
        tab.once("dialog", lambda d: d.accept())
        tab.keyboard.press("End")
        shown(tab, FRAMES - 1)
        tab.click(".correction[data-frame='2'] button.x")           # remove one, save
        tab.click("#save")
        tab.wait_for_selector("body[data-saved='1']")
        assert load_corrections(fixes, session).frame.tolist() == [1]
        page.once("dialog", lambda d: (dialogs.append(d.message), d.accept()))
        page.click("#save")
        page.wait_for_selector("body[data-saved='2']")
        assert "written since this page read it" in dialogs[-1]
        assert load_corrections(fixes, session).frame.tolist() == [1, 2]   # last save wins
        assert page.errors == [] and tab.errors == []
    fixes.unlink()


def test_placing_a_marker_the_session_never_placed_in_a_view(browser, server, take, tmp_path):
    """A marker the first frame did not place in a view (hidden there then) is placed by
    choosing it and clicking its dot; the next run tracks it from that frame."""
    session, truth = take["session"], take["truth"]
    f = FIXED_AT
    v, m = take["unplaced"]
    dot = truth["uv"][f, v, m]
    page = new_page(browser, server.url)
    page.locator("#scrub").fill(str(f))
    shown(page, f)
    assert page.evaluate("([v, m]) => fcReview.pageXY(v, m)", [v, m]) is None   # not drawn
    page.select_option("#place-marker", str(m))
    page.select_option("#place-view", str(v))
    page.click("#place")
    page.evaluate("([x, y, z]) => fcReview.viewer.centreOn(x, y, z)",
                  [float(dot[0]), float(dot[1]), WORK_ZOOM])
    page.mouse.click(*canvas_point(page, *(dot + np.array(DROP_ERROR_PX))))
    page.wait_for_selector(f".correction[data-frame='{f}'][data-view='{VIEWS[v]}']")
    page.click("#save")
    page.wait_for_selector("body[data-saved='1']")
    assert page.errors == []
    out = tmp_path / "placed"
    assert facecap(["process", str(take["sim"] / "capture.mkv"), "--session",
                    str(take["session_path"]), "--out", str(out), "--quiet", "--no-rrd",
                    "--no-bag", "--corrections", str(take["out"] / "corrections.yaml")]) == 0
    frames = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    assert all(fr.status[v, m] == MarkerStatus.LOST for fr in frames[:f])
    assert frames[f].status[v, m] == MarkerStatus.MEASURED
    assert np.linalg.norm(frames[f].uv[v, m] - dot) < SNAP_TOLERANCE_PX
