"""A small JSON-over-HTTP server for the ``facecap label`` pages (issue 11, parts 3 and 5).

Standard library only (:class:`http.server.ThreadingHTTPServer`): the pages need a dozen JSON
routes, a few images and some static files for one user on localhost, which does not justify a
new dependency (an ASGI stack or aiohttp) in a product that otherwise runs from a pinned venv.
Everything the browser loads ships in ``label/static/`` (no CDN, no build step).

The protocol an app implements
------------------------------
An app is an :class:`App` subclass with

* ``routes``: a list of ``(method, pattern, handler)``; ``pattern`` is a regular expression
  matched in full against the URL path (named groups land in ``request.params``), ``handler``
  takes a :class:`Request` and returns a :class:`Response` (or a dict/list, sent as JSON);
* ``index``: the static file served at ``/`` (e.g. ``"setup.html"``); every file of
  :data:`STATIC_DIR` is served at ``/static/<name>`` (``common.js``/``common.css`` are shared);
* ``allowed_root``: the folder the API may read or write paths in (:meth:`App.check_path`
  refuses others with 403).

Handlers run one at a time (``App.lock`` is held around each), so an app's state needs no
locking of its own. A handler reports a problem by raising:

* :class:`HttpError` (status, message, and optional extra JSON fields, e.g. ``item=...``);
* :class:`~facecap_common.errors.FacecapError`: 400 with its one line;
* anything else: 500 with a one-line message (the traceback goes to the log, never the client).

Every error body is JSON ``{"error": "one line", ...}``. The framework itself answers 404
(unknown route), 405 (known route, wrong method), 400 (body not JSON), 413 (body over
:data:`MAX_BODY_BYTES`), 415 (body not ``application/json``), 403 (static path outside the
static folder, or a ``Host`` header naming another server: DNS rebinding).

A review app, for instance::

    class ReviewApp(App):
        index = "review.html"
        def __init__(self, folder):
            super().__init__(allowed_root=folder)
            self.routes = [("GET", r"/api/frame/(?P<n>\\d+)", self.frame), ...]
        def frame(self, request):
            return Response(200, "image/jpeg", jpeg_bytes)

    serve(ReviewApp(folder), port=0, on_ready=print)

Cross-site requests: a JSON body must be sent as ``application/json``, which a foreign page can
only do after a CORS preflight this server never grants, so another site open in the same browser
cannot save a session behind the user's back.
"""
from __future__ import annotations

import json
import logging
import mimetypes
import re
import sys
import threading
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Callable
from urllib.parse import parse_qsl, unquote, urlsplit

from facecap_common.errors import FacecapError

log = logging.getLogger("facecap.label")

#: The package's static folder: every page, script and style sheet the browser loads.
STATIC_DIR = Path(__file__).resolve().parent / "static"
#: Largest request body accepted: a session draft of ~60 markers x 3 views with polygons is
#: ~30 kB and a corrections file smaller still; 2 MiB leaves room and stops a runaway client.
MAX_BODY_BYTES = 2 * 1024 * 1024
#: Hosts that mean "this machine only".
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
DEFAULT_HOST = "127.0.0.1"
#: Types of the static files (mimetypes' table depends on the machine's /etc/mime.types).
STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
                ".json": "application/json"}
#: Sent with every answer: nothing is cached (the session changes under the page), nothing is
#: loaded from elsewhere (everything ships with the package), types are not sniffed.
SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; "
                               "style-src 'self'; script-src 'self'; frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
}


class HttpError(Exception):
    """Raised by a handler (or the framework): answered with ``status`` and JSON
    ``{"error": message, **extra}``."""

    def __init__(self, status: int, message: str, **extra):
        super().__init__(message)
        self.status = int(status)
        self.message = message
        self.extra = extra


@dataclass
class Request:
    """One HTTP request: ``method`` ("GET"...), ``path`` (decoded, no query), ``query`` (last
    value of each key), ``headers`` (lower-case names), ``body`` (raw bytes, at most
    :data:`MAX_BODY_BYTES`), ``params`` (the route pattern's named groups)."""

    method: str
    path: str
    query: dict[str, str] = field(default_factory=dict)
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes = b""
    params: dict[str, str] = field(default_factory=dict)

    def json(self) -> Any:
        """The body parsed as JSON (None when empty); 415 unless sent as application/json,
        400 when it does not parse."""
        if not self.body:
            return None
        ctype = self.headers.get("content-type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise HttpError(415, f"request body must be sent as application/json, got "
                                 f"'{ctype or 'no content type'}'")
        try:
            return json.loads(self.body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise HttpError(400, f"request body is not valid JSON: {e}") from None

    def json_object(self) -> dict:
        """The body as a JSON object; 400 when it is anything else."""
        obj = self.json()
        if not isinstance(obj, dict):
            raise HttpError(400, "request body must be a JSON object")
        return obj

    def query_int(self, key: str, default: int | None = None) -> int:
        """Query parameter ``key`` as an int; 400 naming it when missing or not an integer."""
        raw = self.query.get(key)
        if raw is None:
            if default is None:
                raise HttpError(400, f"query parameter '{key}' is required")
            return default
        try:
            return int(raw)
        except ValueError:
            raise HttpError(400, f"query parameter '{key}' must be an integer, got "
                                 f"'{raw}'") from None


@dataclass
class Response:
    """An answer: status, content type, body bytes, extra headers."""

    status: int = 200
    content_type: str = "application/json"
    body: bytes = b""
    headers: dict[str, str] = field(default_factory=dict)

    def json(self) -> Any:
        """The body parsed as JSON (for tests and callers of :meth:`App.handle`)."""
        return json.loads(self.body.decode("utf-8"))


def json_response(obj: Any, status: int = 200) -> Response:
    """``obj`` as a JSON answer (NaN is refused: send None for a missing value)."""
    return Response(status, "application/json",
                    json.dumps(obj, allow_nan=False, separators=(",", ":")).encode("utf-8"))


def error(status: int, message: str, **extra) -> Response:
    """JSON ``{"error": message, **extra}`` with ``status``; the message is kept to one line."""
    line = " ".join(str(message).split())
    return json_response({"error": line, **extra}, status)


Handler = Callable[[Request], Any]


class App:
    """Base of the label pages' apps (see the module docstring for the protocol)."""

    #: Static file served at ``/``.
    index: str = "setup.html"

    def __init__(self, allowed_root=None):
        self.routes: list[tuple[str, str, Handler]] = []
        self.allowed_root = None if allowed_root is None else Path(allowed_root).resolve()
        self.lock = threading.Lock()
        self._compiled: list[tuple[str, re.Pattern, Handler]] | None = None

    # ---------------------------------------------------------------- paths the API is given
    def check_path(self, path, what: str = "path") -> Path:
        """``path`` resolved (relative to ``allowed_root``); 403 when it lies outside that
        folder (``..``, an absolute path elsewhere, a symlink out of it)."""
        if not isinstance(path, str) or not path.strip():
            raise HttpError(400, f"{what} must be a non-empty string")
        root = self.allowed_root
        if root is None:
            raise HttpError(403, f"{what} '{path}': this server writes no files")
        p = Path(path).expanduser()
        p = (p if p.is_absolute() else root / p).resolve()
        if p != root and root not in p.parents:
            raise HttpError(403, f"{what} '{path}' is outside {root}; only files in that "
                                 f"folder can be read or written")
        return p

    # -------------------------------------------------------------------------- dispatching
    def _routes(self):
        if self._compiled is None or len(self._compiled) != len(self.routes):
            self._compiled = [(m.upper(), re.compile(p), h) for m, p, h in self.routes]
        return self._compiled

    def handle(self, request: Request) -> Response:
        """The answer to ``request``: a route, a static file, or a JSON error. Never raises."""
        try:
            return self._dispatch(request)
        except HttpError as e:
            return error(e.status, e.message, **e.extra)
        except FacecapError as e:
            return error(400, str(e))
        except Exception as e:                                   # noqa: BLE001 - never leak
            log.exception("label: %s %s failed", request.method, request.path)
            name = type(e).__name__
            return error(500, f"internal error in {request.method} {request.path}: {name}: "
                              f"{e} (details in the server's log)")

    def _dispatch(self, request: Request) -> Response:
        allowed = []
        for method, pattern, handler in self._routes():
            m = pattern.fullmatch(request.path)
            if not m:
                continue
            if method != request.method and not (method == "GET" and request.method == "HEAD"):
                allowed.append(method)
                continue
            request.params = {k: v for k, v in m.groupdict().items() if v is not None}
            with self.lock:
                out = handler(request)
            return out if isinstance(out, Response) else json_response(out)
        if allowed:
            r = error(405, f"{request.method} is not allowed on {request.path} (use "
                           f"{' or '.join(sorted(set(allowed)))})")
            r.headers["Allow"] = ", ".join(sorted(set(allowed)))
            return r
        if request.path == "/favicon.ico":
            return Response(204, "image/x-icon", b"")
        if request.path == "/" or request.path.startswith("/static/"):
            if request.method not in ("GET", "HEAD"):
                raise HttpError(405, f"{request.method} is not allowed on {request.path} "
                                     f"(use GET)")
            name = self.index if request.path == "/" else request.path[len("/static/"):]
            return static_file(name)
        raise HttpError(404, f"no such route: {request.method} {request.path}")


def static_file(name: str) -> Response:
    """The file ``name`` of :data:`STATIC_DIR`; 403 for a path leaving it (or a hidden file),
    404 when missing."""
    root = STATIC_DIR
    p = (root / name).resolve()
    if root not in p.parents or any(part.startswith(".") for part in Path(name).parts):
        raise HttpError(403, f"static file '{name}' is outside the static folder")
    if not p.is_file():
        raise HttpError(404, f"no static file '{name}'")
    ctype = STATIC_TYPES.get(p.suffix.lower()) or mimetypes.guess_type(p.name)[0] \
        or "application/octet-stream"
    return Response(200, ctype, p.read_bytes())


# ------------------------------------------------------------------------------- the server
class _Handler(BaseHTTPRequestHandler):
    """Converts between the socket and :class:`Request`/:class:`Response`."""

    server_version = "facecap-label"
    protocol_version = "HTTP/1.1"

    def _request(self) -> Request | Response:
        url = urlsplit(self.path)
        headers = {k.lower(): v for k, v in self.headers.items()}
        host_ok = self.server.host_ok(headers.get("host", ""))
        if not host_ok:
            return error(403, f"Host '{headers.get('host', '')}' is not this server (open "
                              f"{self.server.url})")
        raw_len = headers.get("content-length", "0") or "0"
        try:
            length = int(raw_len)
        except ValueError:
            return error(400, f"Content-Length '{raw_len}' is not a number")
        if length < 0:
            return error(400, f"Content-Length '{raw_len}' is negative")
        if length > MAX_BODY_BYTES:
            self.close_connection = True                     # the body is not read
            return error(413, f"request body of {length} bytes is over the limit of "
                              f"{MAX_BODY_BYTES} bytes")
        if "chunked" in headers.get("transfer-encoding", "").lower():
            self.close_connection = True
            return error(411, "chunked request bodies are not accepted: send Content-Length")
        body = self.rfile.read(length) if length else b""
        return Request(self.command, unquote(url.path),
                       dict(parse_qsl(url.query, keep_blank_values=True)), headers, body)

    def _answer(self):
        req = self._request()
        resp = req if isinstance(req, Response) else self.server.app.handle(req)
        self.send_response(resp.status)
        self.send_header("Content-Type", resp.content_type)
        self.send_header("Content-Length", str(len(resp.body)))
        for k, v in {**SECURITY_HEADERS, **resp.headers}.items():
            self.send_header(k, v)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(resp.body)

    do_GET = do_POST = do_PUT = do_DELETE = do_PATCH = do_HEAD = _answer

    def send_error(self, code, message=None, explain=None):
        """Malformed request lines and headers (parsed before any handler): JSON, one line."""
        try:
            body = json.dumps({"error": f"{code} {message or HTTPStatus(code).phrase}"}).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Connection", "close")
            self.end_headers()
            if self.command != "HEAD" and code >= 200:
                self.wfile.write(body)
        except OSError:
            pass
        self.close_connection = True

    def log_message(self, fmt, *args):
        log.debug("%s %s", self.address_string(), fmt % args)


class LabelServer(ThreadingHTTPServer):
    """The HTTP server of one app; ``url`` is the page's address."""

    daemon_threads = True

    def __init__(self, app: App, host: str = DEFAULT_HOST, port: int = 0):
        try:
            super().__init__((host, port), _Handler)
        except OSError as e:
            raise FacecapError(f"cannot listen on {host}:{port}: {e.strerror}") from None
        self.app = app
        self.host = host
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.server_address[1]}/"

    def host_ok(self, host_header: str) -> bool:
        """A request bound to a loopback server must name a loopback host (a foreign site that
        re-points its DNS name at 127.0.0.1 sends its own name)."""
        if self.host not in LOOPBACK_HOSTS:
            return True
        name = host_header.rsplit(":", 1)[0] if not host_header.startswith("[") \
            else host_header[1:].split("]")[0]
        return name in LOOPBACK_HOSTS


def is_loopback(host: str) -> bool:
    return host in LOOPBACK_HOSTS


def exposure_warning(host: str) -> str | None:
    """The loud warning printed when the page is reachable from other machines."""
    if is_loopback(host):
        return None
    bar = "!" * 78
    return (f"{bar}\nWARNING: facecap label is listening on {host}: ANYONE who can reach this "
            f"machine\ncan read the frames and write session files in its folder. There is no "
            f"login.\nUse the default (127.0.0.1) unless this network is yours alone.\n{bar}")


def start(app: App, host: str = DEFAULT_HOST, port: int = 0) -> LabelServer:
    """Serve ``app`` on a background thread (tests, embedding); ``server.shutdown()`` and
    ``server.server_close()`` stop it."""
    server = LabelServer(app, host, port)
    threading.Thread(target=server.serve_forever, name="label-http", daemon=True).start()
    return server


def serve(app: App, host: str = DEFAULT_HOST, port: int = 0, *,
          on_ready: Callable[[str], None] | None = None) -> int:
    """Serve ``app`` until Ctrl-C. Prints the URL (the line ``facecap label: open URL``; a
    launcher waits for it) or calls ``on_ready(url)``; warns loudly off loopback. Returns 0."""
    server = LabelServer(app, host, port)
    warning = exposure_warning(host)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    if on_ready is None:
        print(f"facecap label: open {server.url}  (Ctrl-C to stop)", flush=True)
    else:
        on_ready(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
