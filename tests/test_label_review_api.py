"""The review page's JSON API (``facecap label --review DIR``, issue 11 part 2) over a processed
rig take: tracks as in markers_2d.csv, residuals and problem frames, snapping against the rig's
truth, and saving corrections without ever replacing a file unasked or writing outside DIR."""
from __future__ import annotations

import json
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from facecap_bringup.cli import main as facecap
from facecap_bringup.label.http import Request, start
from facecap_bringup.label.review_app import (JUMP_THRESHOLD_PX, OFF_THRESHOLD_PX, ReviewApp,
                                              ReviewError, problem_frames,
                                              reprojection_residuals)
from facecap_common.csvfiles import read_markers_2d
from facecap_common.session import VIEWS, load_session
from facecap_common.stages import MarkerStatus, Mirror
from facecap_tracker.corrections import load_corrections

FRAMES = 6
#: The tracker's snap lands this close to the rig's true dot centre (JPEG frames: ~0.2 px).
SNAP_TOLERANCE_PX = 0.6


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("review")
    sim = root / "sim"
    assert facecap(["sim", "--out", str(sim), "--frames", str(FRAMES), "--seed", "5"]) == 0
    out = root / "out"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(sim / "session.yaml"),
                    "--out", str(out), "--quiet", "--no-rrd"]) == 0
    return sim, out, load_session(sim / "session.yaml"), np.load(sim / "ground_truth.npz")


@pytest.fixture(scope="module")
def app(take):
    return ReviewApp(take[1])


def call(app, method, path, body=None, query=None, raw=None, ctype="application/json"):
    data = raw if raw is not None else (b"" if body is None else json.dumps(body).encode())
    headers = {"content-type": ctype} if data else {}
    return app.handle(Request(method, path, query or {}, headers, data))


@pytest.fixture
def clean(take):
    """No corrections file before and after the test."""
    path = take[1] / "corrections.yaml"
    path.unlink(missing_ok=True)
    yield path
    path.unlink(missing_ok=True)


def test_info_names_the_take_and_its_markers(app, take):
    _, out, session, _ = take
    info = call(app, "GET", "/api/info").json()
    assert info["frames"] == FRAMES and info["views"] == list(VIEWS)
    assert [m["name"] for m in info["markers"]] == list(session.marker_names)
    assert (info["width"], info["height"]) == (session.camera.width, session.camera.height)
    assert info["frame_source"] == str(out / "capture.mcap")
    assert info["jump_threshold_px"] == JUMP_THRESHOLD_PX


def test_frames_are_the_recorded_jpegs(app, take):
    _, _, session, _ = take
    r = call(app, "GET", "/api/frame/2")
    assert r.status == 200 and r.content_type == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(r.body, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (session.camera.height, session.camera.width, 3)
    assert r.body != call(app, "GET", "/api/frame/3").body
    bad = call(app, "GET", f"/api/frame/{FRAMES}")
    assert bad.status == 404 and f"frames 0..{FRAMES - 1}" in bad.json()["error"]
    assert call(app, "GET", "/api/frame/x").status == 404


def test_tracks_match_markers_2d_csv(app, take):
    _, out, session, _ = take
    csv = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    tracks = call(app, "GET", "/api/tracks").json()
    assert tracks["frames"] == FRAMES
    letter = {MarkerStatus.MEASURED: "m", MarkerStatus.PREDICTED: "p", MarkerStatus.LOST: "l"}
    for v, view in enumerate(tracks["views"]):
        assert view["view"] == VIEWS[v]
        for i, t in enumerate(view["markers"]):
            assert t["status"] == "".join(letter[MarkerStatus(m.status[v, i])] for m in csv)
            for f, m in enumerate(csv):
                if m.status[v, i] == MarkerStatus.LOST:
                    assert t["x"][f] is None and t["y"][f] is None
                else:
                    assert abs(t["x"][f] - m.uv[v, i, 0]) < 0.01
                    assert abs(t["y"][f] - m.uv[v, i, 1]) < 0.01


def test_residuals_per_frame_are_small_on_the_rig(app):
    res = call(app, "GET", "/api/residuals").json()
    assert res["available"] and len(res["rms_px"]) == FRAMES
    rms = np.array(res["rms_px"], float)
    assert np.all(np.isfinite(rms)) and np.all(rms < 2.0)       # report: median ~0.2 px
    assert all(np.array(res["max_px"]) >= rms)
    assert all(w[0] in VIEWS for w in res["worst"])


def test_reprojection_residuals_vanish_at_the_truth(take):
    _, _, session, truth = take
    planes = truth["mirror_planes"]
    mirrors = [Mirror(v, planes[k, :3], planes[k, 3]) for k, v in enumerate(VIEWS[1:])]
    status = np.where(truth["visible"], MarkerStatus.MEASURED, MarkerStatus.LOST)
    res = reprojection_residuals(truth["markers_3d_m"], truth["uv"], status, mirrors,
                                 session.camera)
    assert res.shape == truth["visible"].shape
    assert np.nanmax(res) < 0.01
    assert np.isnan(res[~truth["visible"]]).all()


def test_problem_frames_are_losses_and_jumps_beyond_the_views_motion():
    F, V, N = 5, 3, 6
    rng = np.random.default_rng(1)
    uv = 100 + 50 * rng.random((1, V, N, 2)) + np.zeros((F, 1, 1, 1))
    uv += 10.0 * np.arange(F)[:, None, None, None]       # the whole head moves 10 px/frame
    status = np.full((F, V, N), MarkerStatus.MEASURED, np.uint8)
    uv[3, 0, 2] += JUMP_THRESHOLD_PX + 2.0                   # a slip at frame 3 (and back at 4)
    status[2:, 1, 4] = MarkerStatus.LOST                     # lost from frame 2
    uv[2:, 1, 4] = np.nan
    status[1, 2, 5] = MarkerStatus.PREDICTED                 # predicted is not a problem
    residual = np.full((F, V, N), 0.3)
    residual[1, 0, 0] = OFF_THRESHOLD_PX + 0.5              # off its 3D point at frame 1
    residual[2, 0, 1] = np.nan                               # no 3D point: not a problem
    got = problem_frames(uv, status, residual)
    assert [p["frame"] for p in got] == [1, 2, 3, 4]
    assert got[0] == {"frame": 1, "lost": [], "jumped": [],
                      "off": [[0, 0, OFF_THRESHOLD_PX + 0.5]]}
    assert got[1]["lost"] == [[1, 4]] and got[1]["jumped"] == [] == got[1]["off"]
    assert [j[:2] for j in got[2]["jumped"]] == [[0, 2]] and got[2]["lost"] == []
    assert got[2]["jumped"][0][2] > JUMP_THRESHOLD_PX
    assert [j[:2] for j in got[3]["jumped"]] == [[0, 2]]
    assert [p["frame"] for p in problem_frames(uv, status)] == [2, 3, 4]
    assert problem_frames(uv[:1], status[:1]) == []


def test_snap_lands_on_the_true_dot(app, take):
    _, _, session, truth = take
    f, v = 3, 0
    i = int(np.flatnonzero(truth["visible"][f, v])[0])
    click = truth["uv"][f, v, i] + [1.5, -1.0]
    r = call(app, "POST", "/api/snap", {"frame": f, "marker": session.marker_names[i],
                                        "view": VIEWS[v], "uv": click.tolist()})
    assert r.status == 200, r.body
    body = r.json()
    assert body["found"]
    assert np.linalg.norm(np.array(body["uv"]) - truth["uv"][f, v, i]) < SNAP_TOLERANCE_PX
    bad = call(app, "POST", "/api/snap", {"frame": f, "marker": "nobody", "view": "front",
                                          "uv": [1, 2]})
    assert bad.status == 400 and "is not a marker" in bad.json()["error"]


def _entry(session, frame=2, i=0, view="front", uv=(300.0, 200.0)):
    return {"frame": frame, "marker": session.marker_names[i], "view": view, "uv": list(uv)}


def test_save_writes_a_file_process_reads_and_never_overwrites_unasked(app, take, clean):
    _, out, session, _ = take
    got = call(app, "GET", "/api/corrections").json()
    assert got == {"path": "corrections.yaml", "exists": False, "version": None,
                   "corrections": []}
    entries = [_entry(session), {"frame": 4, "marker": session.marker_names[1],
                                 "view": "mirror_left", "occluded": True}]
    r = call(app, "PUT", "/api/corrections", {"corrections": entries, "version": None})
    assert r.status == 200, r.body
    v1 = r.json()["version"]
    assert r.json()["saved"] == 2 and "--corrections" in r.json()["command"]
    c = load_corrections(clean, session, FRAMES)
    assert c.frame.tolist() == [2, 4] and c.occluded.tolist() == [False, True]
    assert call(app, "GET", "/api/corrections").json()["corrections"] == entries
    before = clean.read_bytes()
    # a second save without the user's OK: 409, file untouched
    r = call(app, "PUT", "/api/corrections", {"corrections": entries[:1], "version": v1})
    assert r.status == 409 and r.json()["exists"] and not r.json()["changed"]
    assert "replace it" in r.json()["error"] and clean.read_bytes() == before
    # with it: replaced
    r = call(app, "PUT", "/api/corrections", {"corrections": entries[:1], "version": v1,
                                              "overwrite": True})
    assert r.status == 200 and r.json()["warning"] is None
    assert len(load_corrections(clean, session)) == 1


def test_two_tabs_the_later_save_is_told_the_file_changed(app, take, clean):
    _, _, session, _ = take
    tab_a = call(app, "GET", "/api/corrections").json()["version"]            # no file yet
    assert call(app, "PUT", "/api/corrections", {"corrections": [_entry(session)],
                                                 "version": None}).status == 200   # tab B
    before = clean.read_bytes()
    r = call(app, "PUT", "/api/corrections", {"corrections": [_entry(session, i=3)],
                                              "version": tab_a})
    assert r.status == 409 and r.json()["changed"] and "changed since" in r.json()["error"]
    assert clean.read_bytes() == before
    r = call(app, "PUT", "/api/corrections", {"corrections": [_entry(session, i=3)],
                                              "version": tab_a, "overwrite": True})
    assert r.status == 200 and "another tab" in r.json()["warning"]   # last save wins, warned
    assert load_corrections(clean, session).marker.tolist() == [3]


@pytest.mark.parametrize("body,status,match", [
    ({"corrections": [{"frame": 2, "marker": "nobody", "view": "front", "uv": [1, 1]}]}, 400,
     "corrections[0].marker: 'nobody' is not a marker"),
    ({"corrections": [{"frame": FRAMES, "marker": None, "view": "front", "uv": [1, 1]}]}, 400,
     "is beyond the take"),
    ({"corrections": "all"}, 400, "corrections: expected a list"),
    ({"corrections": [], "colour": 1}, 400, "unknown field 'colour'"),
    ({"corrections": [], "path": "../elsewhere.yaml"}, 403, "is outside"),
    ({"corrections": [], "path": "/tmp/elsewhere.yaml"}, 403, "is outside"),
    ({"corrections": [], "path": "markers_2d.csv"}, 400, "expected a .yaml file"),
])
def test_bad_saves_are_refused_with_one_line_and_write_nothing(app, take, clean, body, status,
                                                               match):
    _, out, session, _ = take
    for e in body["corrections"] if isinstance(body["corrections"], list) else []:
        e["marker"] = e["marker"] or session.marker_names[0]
    before = (out / "markers_2d.csv").read_bytes()
    r = call(app, "PUT", "/api/corrections", body)
    assert r.status == status, r.body
    err = r.json()["error"]
    assert "\n" not in err and match in err, err
    assert not clean.exists() and (out / "markers_2d.csv").read_bytes() == before
    if "corrections[0]" in match:
        assert r.json()["item"] == 0                       # the page marks that entry


def test_malformed_requests_get_a_4xx(app):
    assert call(app, "PUT", "/api/corrections", raw=b"{nope").status == 400
    assert call(app, "PUT", "/api/corrections", raw=b"[]").status == 400
    assert call(app, "PUT", "/api/corrections", raw=b"{}", ctype="text/plain").status == 415
    assert call(app, "DELETE", "/api/corrections").status == 405
    assert call(app, "GET", "/api/corrections", query={"path": "../../etc/passwd.yaml"}
                ).status == 403


def test_over_http_a_frame_and_a_refusal(app):
    server = start(app)
    try:
        with urllib.request.urlopen(server.url + "api/frame/0", timeout=10) as r:
            assert r.headers["Content-Type"] == "image/jpeg" and len(r.read()) > 1000
        with urllib.request.urlopen(server.url, timeout=10) as r:
            assert b"review.js" in r.read()
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(server.url + "api/frame/999", timeout=10)
        assert e.value.code == 404 and "frame 999" in json.loads(e.value.read())["error"]
    finally:
        server.shutdown()
        server.server_close()


def test_a_folder_that_is_not_a_processed_take_is_refused(tmp_path, capsys):
    with pytest.raises(ReviewError, match="no markers_2d.csv"):
        ReviewApp(tmp_path)
    assert facecap(["label", "--review", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no such folder" in err


def test_without_a_bag_the_frames_come_from_the_runs_input(take, tmp_path):
    sim, out, session, _ = take
    nobag = tmp_path / "nobag"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(sim / "session.yaml"),
                    "--out", str(nobag), "--quiet", "--no-rrd", "--no-bag",
                    "--start-frame", "1"]) == 0
    app = ReviewApp(nobag)
    assert call(app, "GET", "/api/info").json()["frame_source"] == str(sim / "capture.mkv")
    assert app.n_frames == FRAMES - 1
    # frame 0 of this run is frame 1 of the video, and of the first run's bag
    mine = cv2.imdecode(np.frombuffer(call(app, "GET", "/api/frame/0").body, np.uint8), 1)
    bag = ReviewApp(out)
    theirs = cv2.imdecode(np.frombuffer(call(bag, "GET", "/api/frame/1").body, np.uint8), 1)
    other = cv2.imdecode(np.frombuffer(call(bag, "GET", "/api/frame/0").body, np.uint8), 1)
    d_same = np.abs(mine.astype(int) - theirs).mean()
    assert d_same < 2.0 and d_same < np.abs(mine.astype(int) - other).mean()
