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
