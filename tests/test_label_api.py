"""facecap label's server: the framework (label/http.py) and the set-up page's JSON API
(label/setup_app.py), called directly and over a real socket."""
from __future__ import annotations

import http.client
import json

import pytest

from facecap_bringup.label import http as lh
from facecap_common.errors import FacecapError


# --------------------------------------------------------------------------- the framework
class EchoApp(lh.App):
    index = "common.css"

    def __init__(self, root):
        super().__init__(allowed_root=root)
        self.routes = [
            ("GET", r"/api/item/(?P<n>\d+)", lambda r: {"n": int(r.params["n"]), "q": r.query}),
            ("POST", r"/api/echo", lambda r: r.json_object()),
            ("POST", r"/api/path", lambda r: {"path": str(self.check_path(
                r.json_object().get("path"), "session"))}),
            ("GET", r"/api/user-error", self._user_error),
            ("GET", r"/api/bug", self._bug),
        ]

    def _user_error(self, r):
        raise FacecapError("session.yaml: markers[3].name: duplicate 'lip_l'")

    def _bug(self, r):
        raise KeyError("secret internals")


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("label_root")


@pytest.fixture(scope="module")
def server(root):
    s = lh.start(EchoApp(root))
    yield s
    s.shutdown()
    s.server_close()


def call(server, method, path, body=None, headers=None, raw=None):
    """(status, parsed JSON or bytes, headers) of one request over the socket."""
    conn = http.client.HTTPConnection("127.0.0.1", server.server_address[1], timeout=10)
    h = dict(headers or {})
    data = raw
    if body is not None:
        data = json.dumps(body).encode()
        h.setdefault("Content-Type", "application/json")
    conn.request(method, path, body=data, headers=h)
    resp = conn.getresponse()
    payload = resp.read()
    conn.close()
    if resp.getheader("Content-Type", "").startswith("application/json"):
        payload = json.loads(payload)
    return resp.status, payload, resp


def test_routes_params_and_query(server):
    status, body, _ = call(server, "GET", "/api/item/12?x=1&y=two")
    assert status == 200 and body == {"n": 12, "q": {"x": "1", "y": "two"}}
    status, body, _ = call(server, "POST", "/api/echo", {"a": [1, 2]})
    assert status == 200 and body == {"a": [1, 2]}


@pytest.mark.parametrize("method,path,kw,status,words", [
    ("GET", "/api/nope", {}, 404, "no such route"),
    ("PUT", "/api/echo", {"body": {}}, 405, "use POST"),
    ("POST", "/api/echo", {"raw": b"{not json", "headers": {"Content-Type": "application/json"}},
     400, "not valid JSON"),
    ("POST", "/api/echo", {"raw": b"[1]", "headers": {"Content-Type": "application/json"}},
     400, "JSON object"),
    ("POST", "/api/echo", {"raw": b'{"a": 1}', "headers": {"Content-Type": "text/plain"}},
     415, "application/json"),
    ("GET", "/api/user-error", {}, 400, "duplicate 'lip_l'"),
    ("GET", "/api/bug", {}, 500, "internal error"),
    ("GET", "/static/../http.py", {}, 403, "outside the static folder"),
    ("GET", "/static/%2e%2e/http.py", {}, 403, "outside the static folder"),
    ("GET", "/static/nothing.js", {}, 404, "no static file"),
    ("POST", "/api/path", {"body": {"path": "../elsewhere.yaml"}}, 403, "outside"),
    ("POST", "/api/path", {"body": {"path": "/etc/passwd"}}, 403, "outside"),
    ("GET", "/api/item/1", {"headers": {"Host": "evil.example:80"}}, 403, "not this server"),
])
def test_malformed_requests_get_one_line_4xx(server, method, path, kw, status, words):
    got, body, _ = call(server, method, path, **kw)
    assert got == status, body
    assert isinstance(body, dict) and words in body["error"], body
    assert "\n" not in body["error"] and "Traceback" not in body["error"]


def test_internal_error_is_logged_not_sent(server, caplog):
    with caplog.at_level("ERROR", logger="facecap.label"):
        status, body, _ = call(server, "GET", "/api/bug")
    assert status == 500 and "KeyError" in body["error"]
    assert "Traceback" in caplog.text                      # the details are in the log


def test_oversize_body_refused_unread(server):
    conn = http.client.HTTPConnection("127.0.0.1", server.server_address[1], timeout=10)
    conn.putrequest("POST", "/api/echo")
    conn.putheader("Content-Type", "application/json")
    conn.putheader("Content-Length", str(lh.MAX_BODY_BYTES + 1))
    conn.endheaders()                                       # no body sent: must not be awaited
    resp = conn.getresponse()
    assert resp.status == 413 and "over the limit" in json.loads(resp.read())["error"]
    conn.close()


def test_static_and_index_with_security_headers(server):
    status, body, resp = call(server, "GET", "/")
    assert status == 200 and b"--accent" in body
    assert resp.getheader("Content-Type").startswith("text/css")
    assert "default-src 'self'" in resp.getheader("Content-Security-Policy")
    status, body, resp = call(server, "GET", "/static/common.js")
    assert status == 200 and resp.getheader("Content-Type").startswith("text/javascript")
    assert b"class Viewer" in body


def test_allowed_path_inside_root(server, root):
    status, body, _ = call(server, "POST", "/api/path", {"path": "sub/session.yaml"})
    assert status == 200 and body["path"] == str(root.resolve() / "sub" / "session.yaml")


def test_exposure_warning_only_off_loopback():
    assert lh.exposure_warning("127.0.0.1") is None
    assert "WARNING" in lh.exposure_warning("0.0.0.0")


# ------------------------------------------------------------------- the set-up page's API
import shutil                                                     # noqa: E402
import subprocess                                                 # noqa: E402
import sys                                                        # noqa: E402

import numpy as np                                                # noqa: E402

from facecap_bringup.label.setup_app import SetupApp, error_item  # noqa: E402
from facecap_common.session import VIEWS, load_session            # noqa: E402

#: The tracker's snap of a click 1.6 px off a face-on dot: within SNAP_TOL_PX of the dot's
#: centre, the median within SNAP_MEDIAN_PX (the rig's artefacts; tests/test_tracker.py holds the
#: median at 0.25 px). Measured: max 0.72 px, median 0.12 px.
SNAP_TOL_PX = 1.0
SNAP_MEDIAN_PX = 0.25
#: Detected dot centres on the rig's artefacts (tests/test_detect.py: 90 % within 1.5 px) of the
#: dots seen within FACE_ON_DEG of face-on.
DETECT_TOL_PX = 1.5
FACE_ON_DEG = 60.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A 1-frame rig capture: its folder, truth and the sim's session (the user's clicks)."""
    out = tmp_path_factory.mktemp("label_api_rig")
    subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "sim", "--out", str(out),
                    "--frames", "1"], check=True, capture_output=True, timeout=120)
    return out, np.load(out / "ground_truth.npz")


@pytest.fixture
def app(rig, tmp_path):
    """The set-up app on the capture with the sim's session (a layout with clicked positions),
    saving into a folder of the test's own."""
    folder, _ = rig
    for name in ("capture.mkv", "camera_info.yaml", "session.yaml"):
        shutil.copy(folder / name, tmp_path / name)
    return SetupApp.open(str(tmp_path / "capture.mkv"), session=str(tmp_path / "session.yaml"),
                         out=str(tmp_path / "labelled.yaml"))


def api(app, method, path, body=None, query=None):
    """(status, JSON) of the app called directly (no socket)."""
    data = b"" if body is None else json.dumps(body).encode()
    r = app.handle(lh.Request(method, path, query or {}, {"content-type": "application/json"},
                              data))
    return r.status, (r.json() if r.content_type == "application/json" else r.body)


def test_info_frame_and_draft_from_a_session(app, rig):
    _, truth = rig
    status, info = api(app, "GET", "/api/info")
    assert status == 200 and (info["width"], info["height"]) == (720, 480)
    assert info["frame_count"] == 1 and info["out_name"] == "labelled.yaml"
    status, png = api(app, "GET", "/api/frame/0.png")
    assert status == 200 and png[:4] == b"\x89PNG"
    assert api(app, "GET", "/api/frame/5.png")[0] == 404          # past the end
    status, d = api(app, "GET", "/api/draft")
    names = [m["name"] for m in d["draft"]["markers"]]
    assert names == [str(n) for n in truth["marker_names"]]
    # a session says where each marker is not visible: nothing is missing
    assert d["revision"] == 0 and d["missing"] == 0
    placed = np.array([[v in m["initial"] for m in d["draft"]["markers"]] for v in VIEWS])
    assert np.array_equal(placed, truth["visible"][0])


def test_dots_snap_and_proposals_find_the_rig(app, rig):
    _, truth = rig
    uv, vis = truth["uv"][0], truth["visible"][0]
    angle = truth["view_angle_deg"][0]
    status, dots = api(app, "GET", "/api/dots")
    assert status == 200 and set(dots["views"]) == set(VIEWS)
    front = np.array([d["uv"] for d in dots["views"]["front"]])
    seen = vis[0] & (angle[0] < FACE_ON_DEG)
    near = np.linalg.norm(front[:, None] - uv[0][seen][None], axis=2).min(axis=0)
    assert np.mean(near < DETECT_TOL_PX) >= 0.9                   # the front dots are found
    names = [str(n) for n in truth["marker_names"]]
    face_on = np.flatnonzero(vis[0] & (angle[0] < 45))
    pts = [{"marker": names[i], "uv": (uv[0, i] + [1.3, -1.0]).tolist(), "view": "front"}
           for i in face_on]
    status, snapped = api(app, "POST", "/api/snap", {"points": pts})
    got = np.array([p["uv"] for p in snapped["points"]])
    err = np.linalg.norm(got - uv[0, face_on], axis=1)
    assert all(p["how"] == "snap" for p in snapped["points"])
    assert err.max() < SNAP_TOL_PX and np.median(err) < SNAP_MEDIAN_PX, np.sort(err)
    # mirrors from the front view: the draft without its mirror positions
    status, d = api(app, "GET", "/api/draft")
    draft = d["draft"]
    for m in draft["markers"]:
        m["initial"] = {k: v for k, v in m["initial"].items() if k == "front"}
        m["invisible"] = [v for v in m["invisible"] if v == "front"]
    assert api(app, "PUT", "/api/draft", {"revision": 0, "draft": draft})[0] == 200
    status, prop = api(app, "POST", "/api/propose", {})
    good = [p for p in prop["proposals"] if p["confidence"] >= 0.6]
    err = [np.hypot(*(np.array(p["uv"]) - uv[VIEWS.index(p["view"]), names.index(p["marker"])]))
           for p in good]
    assert len(good) >= 30 and np.median(err) < SNAP_MEDIAN_PX


def test_save_validates_and_never_overwrites(app, tmp_path):
    status, d = api(app, "GET", "/api/draft")
    draft = d["draft"]
    target = tmp_path / "labelled.yaml"
    # a point outside its view polygon: the loader's line, naming the marker and view
    bad = json.loads(json.dumps(draft))
    bad["markers"][3]["initial"]["front"] = [5.0, 5.0]
    status, body = api(app, "POST", "/api/save", {"revision": 0, "draft": bad})
    assert status == 400 and "lies outside the front view polygon" in body["error"]
    assert body["item"] == {"kind": "marker", "index": 3, "name": draft["markers"][3]["name"],
                            "view": "front"}
    assert not target.exists()
    rev = body["revision"]
    status, body = api(app, "POST", "/api/save", {"revision": rev, "draft": draft})
    assert status == 200 and body["path"] == str(target) and body["missing"] == 0
    first = target.read_text()
    assert load_session(target).marker_names == tuple(m["name"] for m in draft["markers"])
    # the file exists now: 409 until the page says overwrite
    draft["name"] = "renamed"
    status, body = api(app, "POST", "/api/save", {"revision": body["revision"], "draft": draft})
    assert status == 409 and body["exists"] and target.read_text() == first
    status, body = api(app, "POST", "/api/save", {"revision": body["revision"], "draft": draft,
                                                  "overwrite": True})
    assert status == 200 and load_session(target).name == "renamed"
    # another file in the folder is fine; outside it is not
    status, body = api(app, "POST", "/api/save", {"revision": body["revision"], "draft": draft,
                                                  "path": "other.yaml"})
    assert status == 200 and (tmp_path / "other.yaml").exists()
    rev = body["revision"]
    for outside in ("../escape.yaml", "/tmp/escape.yaml", "sub/../../escape.yaml"):
        status, got = api(app, "POST", "/api/save", {"revision": rev, "draft": draft,
                                                     "path": outside})
        assert status == 403 and "outside" in got["error"], outside
    assert not (tmp_path.parent / "escape.yaml").exists()


def test_stale_revision_refused(app):
    status, d = api(app, "GET", "/api/draft")
    assert api(app, "PUT", "/api/draft", {"revision": 0, "draft": d["draft"]})[0] == 200
    status, body = api(app, "PUT", "/api/draft", {"revision": 0, "draft": d["draft"]})
    assert status == 409 and body["stale"] and "another tab" in body["error"]
    status, body = api(app, "POST", "/api/save", {"revision": 0, "draft": d["draft"]})
    assert status == 409 and body["stale"]


@pytest.mark.parametrize("body,words", [
    ({"revision": 0, "draft": {"views": [], "markers": [], "rigid_markers": [], "rulers": []}},
     "draft.views must be a mapping"),
    ({"revision": 0, "draft": {"views": {"side": [[0, 0]]}, "markers": [], "rigid_markers": [],
                               "rulers": []}}, "unknown view 'side'"),
    ({"revision": 0, "draft": {"views": {"front": [[0, "x"]]}, "markers": [],
                               "rigid_markers": [], "rulers": []}}, "list of [x, y] points"),
    ({"revision": 0, "draft": {"views": {}, "markers": [{"name": "a", "colour": "blue"}],
                               "rigid_markers": [], "rulers": []}}, "colour must be '#rrggbb'"),
    ({"revision": "0", "draft": {}}, "revision must be the integer"),
])
def test_malformed_drafts_refused(app, body, words):
    status, got = api(app, "PUT", "/api/draft", body)
    assert status == 400 and words in got["error"], got


@pytest.mark.parametrize("points,words", [
    (None, "non-empty list"),
    ([{"marker": "nobody", "uv": [1, 2]}], "must name a marker"),
    ([{"marker": "lip_contour_00", "uv": [1]}], "[x, y] pixels"),
    ([{"marker": "lip_contour_00", "uv": [1, 2], "view": "side"}], "must be one of"),
])
def test_malformed_snaps_refused(app, points, words):
    status, got = api(app, "POST", "/api/snap", {"points": points})
    assert status == 400 and words in got["error"], got


@pytest.mark.parametrize("message,item", [
    ("s.yaml: markers[2] (nose_tip).initial.mirror_left: (1.0, 2.0) lies outside the "
     "mirror_left view polygon", {"kind": "marker", "index": 2, "view": "mirror_left"}),
    ("s.yaml: rulers[1].length_mm: must be > 0, got 0", {"kind": "ruler", "index": 1}),
    ("s.yaml: views.front.polygon: polygon has no area", {"kind": "view", "name": "front"}),
    ("s.yaml: head.rigid_markers: need at least 3 marker names", {"kind": "rigid"}),
    ("s.yaml: camera.camera_info: file not found: x", {"kind": "session"}),
])
def test_error_item_names_the_offending_item(message, item):
    assert error_item(message, {"markers": []}) == item


def test_api_over_a_socket_and_a_new_rig(rig, tmp_path):
    """No session: the standard layout; served on a real socket; the page's files load."""
    folder, truth = rig
    shutil.copy(folder / "capture.mkv", tmp_path / "capture.mkv")
    app = SetupApp.open(str(tmp_path / "capture.mkv"))
    assert app.out == (tmp_path / "session.yaml").resolve()
    assert any("GUESSED" in w for w in app.warnings)
    s = lh.start(app)
    try:
        status, d, _ = call(s, "GET", "/api/draft")
        assert status == 200 and d["missing"] == len(truth["marker_names"]) * len(VIEWS)
        status, page, _ = call(s, "GET", "/")
        assert status == 200 and b"setup.js" in page
        for name in ("setup.js", "setup.css", "common.js"):
            assert call(s, "GET", f"/static/{name}")[0] == 200
        status, body, _ = call(s, "POST", "/api/save", {"revision": 0, "draft": d["draft"]})
        assert status == 400 and "must be placed in at least one view" in body["error"]
        assert body["item"]["kind"] == "marker" and not (tmp_path / "session.yaml").exists()
    finally:
        s.shutdown()
        s.server_close()


def test_verb_refuses_bad_arguments(tmp_path, capsys):
    from facecap_bringup.cli import main
    assert main(["label"]) == 2
    assert "give a SOURCE" in capsys.readouterr().err
    assert main(["label", str(tmp_path / "none.mkv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_host_other_than_loopback_warns_loudly(rig, tmp_path):
    """`--host 0.0.0.0` serves, after a banner saying the page is open to the network."""
    from label_browser import LabelServer
    folder, _ = rig
    with LabelServer([folder / "capture.mkv", "--out", tmp_path / "s.yaml",
                      "--host", "0.0.0.0"]) as s:
        banner = "\n".join(s.lines)
        assert "WARNING: facecap label is listening on 0.0.0.0" in banner
        assert "ANYONE" in banner and s.url.startswith("http://0.0.0.0:")
    with LabelServer([folder / "capture.mkv", "--out", tmp_path / "s.yaml"]) as s:
        assert "WARNING" not in "\n".join(s.lines) and s.url.startswith("http://127.0.0.1:")


def test_camera_of_another_size_refused(rig, tmp_path):
    folder, _ = rig
    text = (folder / "camera_info.yaml").read_text()
    (tmp_path / "small.yaml").write_text(text.replace("image_width: 720", "image_width: 640"))
    with pytest.raises(FacecapError, match="frames are 720x480 but the session's camera is "
                                            "640x480"):
        SetupApp.open(str(folder / "capture.mkv"), camera=str(tmp_path / "small.yaml"),
                      out=str(tmp_path / "s.yaml"))
