"""The set-up page in a real browser (Debian's chromium, headless, driven by Playwright): from a
rig capture's video to a valid session file without editing YAML (issue 11, parts 1 and 4).

The user's path: drag the default view polygons onto the views, click each marker's dot in the
front view (a click 1-2 px off, as a user's; marking the hidden ones invisible), let the page
propose the mirror positions, accept them, click what is left, add a ruler, save. The saved
first-frame positions must be the rig's truth within the snap tolerance, and the file must load.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from facecap_common.session import VIEWS, load_session
from label_browser import (LabelServer, browser, canvas_point,  # noqa: F401
                           canvas_transform, new_page)

REPO = Path(__file__).resolve().parents[1]
#: A user's click is this far off the dot (px, image): the snap must correct it.
CLICK_OFFSET_PX = (1.3, -1.0)
#: The snapped (or detected) positions against the rig's projected dot centres, on a capture
#: with the rig's artefacts (interlace, JPEG, noise, glare) as in tests/test_tracker.py and
#: tests/test_detect.py: the median within MEDIAN_TOL_PX and under half the click error; of the
#: dots seen within FACE_ON_DEG of face-on, a share ARTEFACT_SHARE within ARTEFACT_TOL_PX (a
#: JPEG-smeared dot's centroid); every one within the snap radius (4 px) of the truth (an
#: oblique dot the snap does not find keeps the click, 1.6 px off). Measured: median 0.20 px,
#: p90 1.64 px, max 2.5 px over all; face-on 99 % within 1.5 px.
MEDIAN_TOL_PX = 0.3
ARTEFACT_TOL_PX = 1.5
ARTEFACT_SHARE = 0.9
FACE_ON_DEG = 60.0
LOOSE_TOL_PX = 4.0
RULER_LENGTH_MM = 40.0       # facecap_sim RigConfig.ruler_spacing_mm


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A 1-frame rig capture (capture.mkv, camera_info.yaml, ground_truth.npz, session.yaml)."""
    out = tmp_path_factory.mktemp("label_rig")
    subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "sim", "--out", str(out),
                    "--frames", "1"], check=True, capture_output=True, timeout=120)
    truth = np.load(out / "ground_truth.npz")
    rig_session = yaml.safe_load((out / "session.yaml").read_text())
    return out, truth, rig_session


@pytest.fixture
def server(capture, tmp_path):
    """facecap label on the capture's video with the rig's camera_info and no session (a new
    rig: the standard layout), saving into a folder of this test's own."""
    folder, _, _ = capture
    work = tmp_path / "work"
    work.mkdir()
    for name in ("capture.mkv", "camera_info.yaml"):
        shutil.copy(folder / name, work / name)
    with LabelServer([work / "capture.mkv", "--camera", work / "camera_info.yaml",
                      "--out", work / "labelled.yaml"]) as s:
        s.work = work
        yield s


def state(page, expr: str):
    return page.evaluate(f"() => {{ const S = window.fcSetup.state; return {expr}; }}")


def drag_image(page, a, b):
    ax, ay = canvas_point(page, *a)
    bx, by = canvas_point(page, *b)
    page.mouse.move(ax, ay)
    page.mouse.down()
    page.mouse.move((ax + bx) / 2, (ay + by) / 2)
    page.mouse.move(bx, by)
    page.mouse.up()


def wait_snapped(page):
    page.wait_for_selector("#pending[data-count='0']", state="attached")


def drag_polygons_onto_views(page, rig_session):
    """In polygon mode, drag the corners of the default boxes that lie inside another view onto
    the rig's polygons (the front box's sides, the mirrors' inner sides)."""
    page.keyboard.press("e")
    page.wait_for_selector("#mode button.active[data-mode='polygons']")
    boxes = state(page, "S.draft.views")
    rig = {v: np.array(rig_session["views"][v]["polygon"]) for v in VIEWS}
    front = rig["front"]
    left_x = rig["mirror_left"][:, 0].max()
    right_x = rig["mirror_right"][:, 0].min()
    targets = {"front": lambda x, y: (front[:, 0].min() if x < 360 else front[:, 0].max(), y),
               "mirror_left": lambda x, y: (left_x if x > 100 else x, y),
               "mirror_right": lambda x, y: (right_x if x < 600 else x, y)}
    moved = {}
    for v in VIEWS:
        for k, (x, y) in enumerate(boxes[v]):
            tx, ty = targets[v](x, y)
            if abs(tx - x) < 0.5:
                continue
            drag_image(page, (x, y), (tx, ty))
            moved[(v, k)] = (tx, ty)
    page.keyboard.press("e")
    page.wait_for_selector("#mode button.active[data-mode='markers']")
    return moved


def place_missing(page, truth_uv, visible, names):
    """Click every missing (marker, view) in the page's cursor order (or press I where the rig
    hides it): the cursor advances to the next missing one after each."""
    todo = page.evaluate("""() => {
        const S = window.fcSetup.state, out = [];
        const views = S.info.views.filter((v) => S.draft.views[v]);
        const order = [];
        for (const v of views) S.draft.markers.forEach((m, i) => order.push([i, v]));
        const k = order.findIndex(([i, v]) => i === S.cursor.marker && v === S.cursor.view);
        for (let s = 0; s < order.length; s++) {
            const [i, v] = order[(k + s) % order.length], m = S.draft.markers[i];
            if (!m.initial[v] && !m.invisible.includes(v)) out.push([m.name, v]);
        }
        return out;
    }""")
    to_page = canvas_transform(page)
    for name, view in todo:
        i, v = names.index(name), VIEWS.index(view)
        if visible[v, i]:
            page.mouse.click(*to_page(*(truth_uv[v, i] + CLICK_OFFSET_PX)))
        else:
            page.keyboard.press("i")
    return len(todo)


def test_new_rig_to_valid_session(browser, capture, server):
    folder, truth, rig_session = capture
    uv, visible = truth["uv"][0], truth["visible"][0]               # (3, N, 2), (3, N)
    names = [str(n) for n in truth["marker_names"]]
    page = new_page(browser, server.url)
    assert state(page, "S.draft.markers.map(m => m.name)") == names
    assert int(page.get_attribute("#missing", "data-count")) == len(names) * len(VIEWS)

    moved = drag_polygons_onto_views(page, rig_session)
    assert len(moved) == 8                                          # 4 front, 2 per mirror
    page.wait_for_function("() => window.fcSetup.state.revision > 0")

    # front view: every marker in order, the cursor advancing by itself; hidden ones invisible
    front = VIEWS.index("front")
    to_page = canvas_transform(page)
    for i in range(len(names)):
        if visible[front, i]:
            page.mouse.click(*to_page(*(uv[front, i] + CLICK_OFFSET_PX)))
        else:
            page.keyboard.press("i")
    wait_snapped(page)
    assert page.get_attribute("#current", "data-view") == "mirror_left"

    # undo / redo of one placement
    page.keyboard.press("Control+z")
    page.wait_for_selector(f"#m-{len(names) - 1} td.cell[data-view='front']"
                           f"[data-state='missing'], #m-{len(names) - 1} "
                           f"td.cell[data-view='front'][data-state='invisible']")
    page.keyboard.press("Control+y")
    page.wait_for_selector(f"#m-{len(names) - 1} td.cell[data-view='front']"
                           f"[data-state='placed']")

    # the mirrors: proposals from the front view, accepted; then the rest by hand
    page.click("#propose")
    page.wait_for_selector("#accept:not([disabled])")
    if os.environ.get("FACECAP_SCREENSHOTS"):                      # docs/label-setup.png
        page.wait_for_function("() => document.querySelector('#view').dataset.drawn > 0")
        page.screenshot(path=str(Path(os.environ["FACECAP_SCREENSHOTS"]) / "label-setup.png"))
    accepted = int(page.inner_text("#accept").split()[1])
    page.click("#accept")
    page.wait_for_selector("#accept[disabled]")
    missing = place_missing(page, uv, visible, names)
    wait_snapped(page)
    page.wait_for_selector("#missing[data-count='0']")

    # a ruler with length 0: the validator's message beside it, and nothing written
    page.click("#add-ruler")
    ruler = page.locator("#ruler-1")
    ruler.locator("select.ruler-a").select_option("ruler_left")
    ruler.locator("select.ruler-b").select_option("ruler_centre")
    ruler.locator("input.ruler-length").fill("0")
    ruler.locator("input.ruler-length").press("Enter")
    page.click("#save")
    page.wait_for_selector("#ruler-1.bad")
    message = page.inner_text("#ruler-1 .err")
    assert "rulers[1].length_mm: must be > 0" in message
    assert page.inner_text("#save-error") == message
    assert not (server.work / "labelled.yaml").exists()

    page.locator("#ruler-1 input.ruler-length").fill(str(RULER_LENGTH_MM / 2))
    page.locator("#ruler-1 input.ruler-length").press("Enter")
    page.click("#save")
    page.wait_for_selector("body[data-saved]")
    assert page.is_hidden("#save-error")
    out = Path(page.get_attribute("body", "data-saved"))
    assert out == (server.work / "labelled.yaml").resolve()

    # the file loads and its first-frame positions are the rig's truth
    session = load_session(out)
    assert session.marker_names == tuple(names)
    got = session.initial_positions()                               # (3, N, 2)
    placed = np.isfinite(got[..., 0])
    assert not (visible & ~placed).any(), np.argwhere(visible & ~placed).tolist()
    # nothing the rig hides is placed (an accepted proposal onto another marker's dot: the
    # edge-on forehead_04 of mirror_right, issue 5/11, see tests/test_detect.py)
    assert not (placed & ~visible).any(), np.argwhere(placed & ~visible).tolist()
    ok = placed & visible
    err = np.linalg.norm(got - uv, axis=2)[ok]
    click_err = float(np.hypot(*CLICK_OFFSET_PX))
    face_on = (truth["view_angle_deg"][0] < FACE_ON_DEG)[ok]
    print(f"\nset-up page: {placed.sum()} positions ({(placed & ~visible).sum()} of markers "
          f"the rig hides edge-on), {accepted} accepted proposals, {missing} left after them; "
          f"error to truth median {np.median(err):.2f} px, p90 {np.percentile(err, 90):.2f} px, "
          f"max {err.max():.2f} px (clicks {click_err:.2f} px off); face-on "
          f"{np.mean(err[face_on] <= ARTEFACT_TOL_PX):.0%} within {ARTEFACT_TOL_PX} px")
    assert np.median(err) <= MEDIAN_TOL_PX and np.median(err) < 0.5 * click_err
    assert np.mean(err[face_on] <= ARTEFACT_TOL_PX) >= ARTEFACT_SHARE, np.sort(err[face_on])
    where = np.argwhere(ok)
    assert err.max() <= LOOSE_TOL_PX, [(VIEWS[v], names[i], round(float(e), 2))
                                       for (v, i), e in zip(where, err) if e > LOOSE_TOL_PX]
    # the dragged polygons, the rigid set (the ears) and the rulers as set on the page
    for (v, k), target in moved.items():
        assert np.allclose(session.views[v][k], target, atol=1.0), (v, k)
    assert set(session.rigid_markers) == {n for n, r in zip(names, truth["marker_regions"])
                                          if r == "ear"}
    assert [(r.markers, r.length_mm) for r in session.rulers][-1] == \
        (("ruler_left", "ruler_centre"), RULER_LENGTH_MM / 2)
    assert page.errors == []
    assert len(page.http_errors) == 1                          # the refused save


def test_save_never_overwrites_without_asking(browser, capture, server):
    """An existing file is replaced only after the page's confirm; dismissing it keeps it."""
    folder, truth, _ = capture
    target = server.work / "labelled.yaml"
    target.write_text("# the user's own file\n")
    page = new_page(browser, server.url)
    # a valid draft without clicking it all again: each marker at its truth in one view
    uv, visible = truth["uv"][0], truth["visible"][0]
    names = [str(n) for n in truth["marker_names"]]
    for i in range(len(names)):
        v = VIEWS.index("front") if visible[0, i] else int(np.argmax(visible[:, i]))
        page.evaluate("""([i, view, x, y]) => {
            const S = window.fcSetup.state; S.draft.markers[i].initial[view] = [x, y]; }""",
                      [i, VIEWS[v], float(uv[v, i, 0]), float(uv[v, i, 1])])
    dialogs = []

    def dismiss(d):
        dialogs.append(d.message)
        d.dismiss()
    page.once("dialog", dismiss)
    page.click("#save")
    page.wait_for_selector("#status.warn:has-text('not saved (the file exists)')")
    assert "labelled.yaml exists" in dialogs[0]
    assert target.read_text() == "# the user's own file\n"

    page.once("dialog", lambda d: (dialogs.append(d.message), d.accept()))
    page.click("#save")
    page.wait_for_selector("body[data-saved]")
    assert len(dialogs) == 2
    assert load_session(target).marker_names == tuple(names)


def test_second_tab_cannot_overwrite_the_first(browser, server):
    """Two tabs on one session: the one whose draft is older is refused (409) and says reload."""
    a = new_page(browser, server.url)
    b = new_page(browser, server.url)
    a.keyboard.press("i")                                      # tab A edits first
    a.wait_for_function("() => window.fcSetup.state.revision > 0")
    b.keyboard.press("i")                                      # tab B's draft is now stale
    b.wait_for_selector("#status.error:has-text('another tab')")
    assert "reload" in b.inner_text("#save-error")
    b.click("#save")
    b.wait_for_selector("#status.error:has-text('reload the page')")
    assert not (server.work / "labelled.yaml").exists()


def test_a_session_snapped_and_saved_under_another_name(browser, capture, tmp_path):
    """Start from a session (the sim's: clicks 0.7 px off the dots), Snap all, save to a new
    name typed in the page: the positions move onto the dots, the original is untouched."""
    folder, truth, _ = capture
    for name in ("capture.mkv", "camera_info.yaml", "session.yaml"):
        shutil.copy(folder / name, tmp_path / name)
    original = (tmp_path / "session.yaml").read_text()
    with LabelServer([tmp_path / "capture.mkv", "--session", tmp_path / "session.yaml"]) as s:
        page = new_page(browser, s.url)
        assert page.get_attribute("#missing", "data-count") == "0"
        page.click("#snap-all")
        page.wait_for_selector("#status:has-text('snapped')")
        page.fill("#out-name", "snapped.yaml")
        page.click("#save")
        page.wait_for_selector("body[data-saved]")
        assert page.errors == []
    assert (tmp_path / "session.yaml").read_text() == original
    clicked = load_session(tmp_path / "session.yaml").initial_positions()
    snapped = load_session(tmp_path / "snapped.yaml").initial_positions()
    uv, face_on = truth["uv"][0], truth["view_angle_deg"][0] < FACE_ON_DEG
    ok = np.isfinite(clicked[..., 0]) & face_on
    before = np.linalg.norm(clicked - uv, axis=2)[ok]
    after = np.linalg.norm(snapped - uv, axis=2)[ok]
    print(f"\nsnap all: median {np.median(before):.2f} -> {np.median(after):.2f} px")
    assert np.median(after) < 0.5 * np.median(before) and np.median(after) <= MEDIAN_TOL_PX
