"""The review page's JSON API: scrub a processed take, see its tracks, residuals and problem
frames, and write the corrections ``facecap process --corrections`` applies (issue 11, part 2).

``facecap label --review DIR`` serves :class:`ReviewApp` over DIR, the output folder of
``facecap process``. It reads that run's files: ``markers_2d.csv`` (the tracks, through
:mod:`facecap_common.csvfiles`), ``markers_3d.csv`` and ``mirrors.yaml`` (the reprojection
residuals), ``report.json`` (input, start frame, session) and the frames: the JPEG images the run
recorded in ``capture.mcap`` (exactly the frames it tracked), else the run's input read again.
The session is the one stored in ``capture.mcap``, else the file the report names.

Routes (JSON unless said otherwise; errors are ``{"error": "one line"}`` with a 4xx):

==========================  ====================================================================
``GET /api/info``           take name, frame count, image size, views, markers (name, region,
                            colour), the corrections file, thresholds
``GET /api/frame/N``        frame N as JPEG
``GET /api/tracks``         per view per marker: ``x``, ``y`` (F,) pixels (null where LOST) and
                            ``status`` a string of F letters ``m`` measured, ``p`` predicted,
                            ``l`` lost
``GET /api/residuals``      per frame the RMS and max reprojection residual (px) of the 3D points
                            over the measured marker-views, and the worst marker
``GET /api/problems``       frames where a marker was lost, jumped or is off its 3D point
                            (:func:`problem_frames`)
``POST /api/snap``          ``{frame, marker, view, uv}`` -> the dot centre near uv in that
                            frame (the tracker's :func:`~facecap_tracker.tracker.snap`)
``GET /api/corrections``    the corrections file's entries and version
``PUT /api/corrections``    ``{corrections: [...], path?, overwrite?, version?}``: validate
                            (:func:`~facecap_tracker.corrections.parse_corrections`) and write
==========================  ====================================================================

Saving never replaces a file the page has not been told about: an existing file needs
``overwrite: true`` (409 otherwise, the page asks the user), and a file that changed since the
page read it (another tab saved: ``version`` differs) is only replaced with ``overwrite: true``
after a second 409 that says so. Paths outside DIR are refused (403).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from facecap_common.csvfiles import read_markers_2d, read_points_3d
from facecap_common.errors import FacecapError
from facecap_common.outputs import write_atomic
from facecap_common.session import VIEWS, Session, load_session
from facecap_common.stages import MarkerStatus
from facecap_tracker.corrections import (FORMAT_VERSION, Corrections, CorrectionsError,
                                         corrections_dict, corrections_text, load_corrections,
                                         parse_corrections)
from facecap_tracker.tracker import snap

from .http import App, HttpError, Response

#: The corrections file the page writes by default, in DIR.
CORRECTIONS_NAME = "corrections.yaml"
#: A marker "jumps" at a frame when its displacement from the previous frame differs from the
#: median displacement of its view's markers (the head's motion) by more than this (px). The rig
#: moves a dot by at most ~2 px/frame relative to its neighbours at 30 fps (jaw opening); a swap
#: to a neighbouring dot (>= 8 px apart) or a slip onto the skin shows as 4+ px.
JUMP_THRESHOLD_PX = 4.0
#: A measured track "is off" its 3D point when its reprojection residual exceeds this (px): the
#: rig's residuals are ~0.2 px median, 0.8 px p95. On the sample bag, 71 of 7,023 measured
#: marker-frames are above 2 px and 48 of those are gross 2D errors (> 3 px from the truth);
#: above 1 px: 265 flagged, 62 gross (docs/label.md).
OFF_THRESHOLD_PX = 2.0
#: JPEG quality of frames re-encoded from a video/folder input (the bag's are passed through).
FRAME_JPEG_QUALITY = 90
#: Frames kept decoded for snapping (a drag snaps several times on the same frame).
DECODED_CACHE_FRAMES = 4
#: Encoded frames kept (scrubbing back and forth over a few frames reads none twice).
ENCODED_CACHE_FRAMES = 32
STATUS_LETTERS = {int(MarkerStatus.MEASURED): "m", int(MarkerStatus.PREDICTED): "p",
                  int(MarkerStatus.LOST): "l"}


class ReviewError(FacecapError):
    """DIR is not the output of ``facecap process`` (or its files cannot be read)."""


# ------------------------------------------------------------------------ pure computations
def status_array(frames) -> np.ndarray:
    """(F, V, N) uint8 status of a list of :class:`~facecap_common.stages.Markers2D`."""
    return np.stack([m.status for m in frames]).astype(np.uint8)


def uv_array(frames) -> np.ndarray:
    """(F, V, N, 2) pixels, NaN where LOST."""
    return np.stack([np.where((m.status != MarkerStatus.LOST)[..., None], m.uv, np.nan)
                     for m in frames])


def problem_frames(uv: np.ndarray, status: np.ndarray, residual: np.ndarray | None = None, *,
                   jump_px: float = JUMP_THRESHOLD_PX,
                   off_px: float = OFF_THRESHOLD_PX) -> list[dict]:
    """Frames where a marker was lost (tracked in a view at frame f-1, LOST at f), jumped
    (tracked at f-1 and f, moved by more than ``jump_px`` beyond the median motion of its view's
    tracked markers) or is off its 3D point (``residual`` (F, V, N) px, the reprojection
    residual of a measured track, above ``off_px``), from ``uv`` (F, V, N, 2) and ``status``
    (F, V, N). Returns, per problem frame in order, ``{"frame", "lost": [[view, marker], ...],
    "jumped": [[view, marker, px], ...], "off": [[view, marker, px], ...]}``."""
    tracked = status != MarkerStatus.LOST                                   # (F, V, N)
    lost = np.zeros_like(tracked)
    lost[1:] = tracked[:-1] & ~tracked[1:]
    both = np.zeros_like(tracked)
    both[1:] = tracked[:-1] & tracked[1:]
    d = np.full(uv.shape, np.nan)
    d[1:] = np.where(both[1:, ..., None], uv[1:] - uv[:-1], np.nan)        # (F, V, N, 2)
    with np.errstate(invalid="ignore"), _quiet_nan():
        med = np.nanmedian(d, axis=2, keepdims=True)                        # (F, V, 1, 2)
    dev = np.linalg.norm(d - med, axis=-1)
    jumped = both & (np.nan_to_num(dev, nan=0.0) > jump_px)
    res = np.zeros(tracked.shape) if residual is None else np.nan_to_num(residual, nan=0.0)
    off = res > off_px
    out = []
    for f in np.flatnonzero((lost | jumped | off).any(axis=(1, 2))):
        lv, lm = np.nonzero(lost[f])
        jv, jm = np.nonzero(jumped[f])
        ov, om = np.nonzero(off[f])
        out.append({"frame": int(f),
                    "lost": [[int(v), int(m)] for v, m in zip(lv, lm)],
                    "jumped": [[int(v), int(m), round(float(dev[f, v, m]), 2)]
                               for v, m in zip(jv, jm)],
                    "off": [[int(v), int(m), round(float(res[f, v, m]), 2)]
                            for v, m in zip(ov, om)]})
    return out


class _quiet_nan:
    """Silence numpy's "All-NaN slice" warning (a view without tracked markers)."""

    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


def reprojection_residuals(xyz_m: np.ndarray, uv: np.ndarray, status: np.ndarray, mirrors,
                           camera) -> np.ndarray:
    """(F, V, N) distance (px) between each measured 2D track and its 3D point projected into
    that view (front, and each mirror's virtual camera, paper section 4); NaN where there is no
    3D point, no measurement or no plane for the view. ``xyz_m`` (F, N, 3) camera frame."""
    from facecap_geometry.mirror import MirrorPlane
    from facecap_geometry.projection import project_pixels

    by_view = {m.view: MirrorPlane(m.u, m.d_m) for m in mirrors}
    planes = [by_view.get(v) for v in VIEWS[1:]]
    F, N = xyz_m.shape[:2]
    with np.errstate(invalid="ignore", divide="ignore"):
        proj = project_pixels(xyz_m.reshape(-1, 3), planes, camera)          # (V, F*N, 2)
    proj = proj.reshape(len(VIEWS), F, N, 2).transpose(1, 0, 2, 3)         # (F, V, N, 2)
    res = np.linalg.norm(proj - uv, axis=-1)
    return np.where(status == MarkerStatus.MEASURED, res, np.nan)


# ------------------------------------------------------------------------------ the frames
class _BagFrames:
    """The JPEG frames ``facecap process`` recorded in DIR/capture.mcap, in order: indexed by
    log time once (the bytes are not kept: a long take is GBs), read one at a time through the
    MCAP chunk index, the last :data:`ENCODED_CACHE_FRAMES` kept."""

    def __init__(self, path: Path):
        from facecap_common import topics
        from facecap_common.bag import BagReader

        self.topic = f"{topics.NAMESPACE}/{topics.IMAGE_COMPRESSED}"
        self.reader = BagReader(path)
        times = [raw.log_time_ns for raw in self.reader.raw_messages(topics=[self.topic])]
        #: per frame: its log time and which of the images logged at that time it is
        self.index = [(t, times[:i].count(t) if i and times[i - 1] == t else 0)
                      for i, t in enumerate(times)]
        self._cache: dict[int, tuple[bytes, str]] = {}
        self.source = str(path)

    def __len__(self) -> int:
        return len(self.index)

    def encoded(self, n: int) -> tuple[bytes, str]:
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import CompressedImage

        from facecap_common.wire.image import compressed_payload

        hit = self._cache.get(n)
        if hit is not None:
            return hit
        t, k = self.index[n]
        raws = list(self.reader.raw_messages(topics=[self.topic], start_ns=t, end_ns=t))
        out = compressed_payload(deserialize_message(raws[k].data, CompressedImage))
        if len(self._cache) >= ENCODED_CACHE_FRAMES:
            self._cache.pop(next(iter(self._cache)))
        self._cache[n] = out
        return out


class _SourceFrames:
    """Frames read again from the run's input (a video, image folder or bag)."""

    def __init__(self, uri: str, start_frame: int):
        self.uri, self.start = uri, int(start_frame)
        self.source = uri

    def __len__(self) -> int:
        return 0           # unknown: the tracks say how many

    def encoded(self, n: int) -> tuple[bytes, str]:
        from facecap_tracker.sources import open_source

        with open_source(self.uri, start_frame=self.start + n) as src:
            frame = src.read()
        if frame is None:
            raise HttpError(404, f"frame {n}: {self.uri} has no such frame")
        ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY,
                                                     FRAME_JPEG_QUALITY])
        return buf.tobytes(), "image/jpeg"


# ---------------------------------------------------------------------------------- the app
class ReviewApp(App):
    """The review page over ``folder`` (the output of ``facecap process``)."""

    index = "review.html"

    def __init__(self, folder):
        folder = Path(folder).expanduser()
        if not folder.is_dir():
            raise ReviewError(f"{folder}: no such folder (give the --out folder of facecap "
                              f"process)")
        super().__init__(allowed_root=folder)
        self.folder = self.allowed_root
        tracks = self.folder / "markers_2d.csv"
        if not tracks.is_file():
            raise ReviewError(f"{folder}: no markers_2d.csv: not the output of facecap process "
                              f"(run facecap process INPUT --out {folder} first)")
        self.report = self._report()
        self.session = self._session()
        self.frames_2d = read_markers_2d(tracks, self.session.marker_names)
        self.images = self._frames()
        n = max(len(self.frames_2d), len(self.images), int(self.report.get("frames") or 0))
        self.n_frames = n
        self.status = np.full((n, len(VIEWS), len(self.session.markers)),
                              MarkerStatus.LOST, np.uint8)
        self.uv = np.full(self.status.shape + (2,), np.nan)
        if self.frames_2d:
            self.status[:len(self.frames_2d)] = status_array(self.frames_2d)
            self.uv[:len(self.frames_2d)] = uv_array(self.frames_2d)
        self.residual_px = None                 # (F, V, N) once computed
        self.residuals = self._residuals()
        self.problems = problem_frames(self.uv, self.status, self.residual_px)
        self._decoded: dict[int, np.ndarray] = {}
        self.routes = [
            ("GET", r"/api/info", self.info),
            ("GET", r"/api/frame/(?P<n>\d{1,9})", self.frame),
            ("GET", r"/api/tracks", self.tracks),
            ("GET", r"/api/residuals", self.residuals_route),
            ("GET", r"/api/problems", self.problems_route),
            ("POST", r"/api/snap", self.snap_route),
            ("GET", r"/api/corrections", self.get_corrections),
            ("PUT", r"/api/corrections", self.put_corrections),
        ]

    # ----------------------------------------------------------------------- loading DIR
    def _report(self) -> dict:
        path = self.folder / "report.json"
        if not path.is_file():
            return {}
        try:
            report = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ReviewError(f"{path}: cannot read the run's report ({e})") from None
        return report if isinstance(report, dict) else {}

    def _session(self) -> Session:
        bag = self.folder / "capture.mcap"
        if bag.is_file():
            from facecap_common.bag.session import session_from_bag
            session = session_from_bag(bag)
            if session is not None:
                return session
        named = self.report.get("session")
        if named and Path(named).is_file():
            return load_session(named)
        raise ReviewError(f"{self.folder}: cannot find the run's session (no capture.mcap with "
                          f"one, and report.json names no session file that exists)")

    def _frames(self):
        bag = self.folder / "capture.mcap"
        if bag.is_file():
            frames = _BagFrames(bag)
            if len(frames):
                return frames
        uri = self.report.get("input")
        if uri and Path(uri).exists():
            return _SourceFrames(uri, int(self.report.get("start_frame") or 0))
        raise ReviewError(f"{self.folder}: no frames to show (no images in capture.mcap, and "
                          f"report.json's input {uri!r} does not exist)")

    def _residuals(self) -> dict:
        """Per-frame reprojection residuals from markers_3d.csv and mirrors.yaml (if both)."""
        n = self.n_frames
        empty = {"available": False, "rms_px": [None] * n, "max_px": [None] * n,
                 "worst": [None] * n}
        pts, mir = self.folder / "markers_3d.csv", self.folder / "mirrors.yaml"
        if not (pts.is_file() and mir.is_file()):
            return empty
        from facecap_geometry.mirrors_file import load_mirrors

        _, xyz = read_points_3d(pts, self.session.marker_names)
        full = np.full((n, len(self.session.markers), 3), np.nan)
        full[:min(n, len(xyz))] = xyz[:n]
        res = reprojection_residuals(full, self.uv, self.status, load_mirrors(mir),
                                     self.session.camera)                     # (F, V, N)
        self.residual_px = res
        flat = res.reshape(n, -1)
        has = np.isfinite(flat).any(axis=1)
        with np.errstate(invalid="ignore"), _quiet_nan():
            rms = np.sqrt(np.nanmean(flat ** 2, axis=1))
            mx = np.nanmax(flat, axis=1)
        worst = np.argmax(np.nan_to_num(flat, nan=-1.0), axis=1)
        names = self.session.marker_names
        return {"available": True,
                "rms_px": [round(float(v), 3) if h else None for v, h in zip(rms, has)],
                "max_px": [round(float(v), 3) if h else None for v, h in zip(mx, has)],
                "worst": [[VIEWS[w // len(names)], names[w % len(names)]] if h else None
                          for w, h in zip(worst.tolist(), has)]}

    # ----------------------------------------------------------------------------- routes
    def info(self, request) -> dict:
        s = self.session
        return {"name": s.name, "folder": str(self.folder), "frames": self.n_frames,
                "frame_source": self.images.source, "input": self.report.get("input"),
                "width": s.camera.width, "height": s.camera.height, "views": list(VIEWS),
                "markers": [{"name": m.name, "region": m.region,
                             "colour": "#%02x%02x%02x" % tuple(m.colour_rgb)}
                            for m in s.markers],
                "jump_threshold_px": JUMP_THRESHOLD_PX, "off_threshold_px": OFF_THRESHOLD_PX,
                "snap_px": int(s.tracker.snap_px),
                "corrections_path": CORRECTIONS_NAME,
                "corrections_applied": self.report.get("corrections")}

    def _frame_index(self, raw) -> int:
        n = int(raw)
        if not 0 <= n < self.n_frames:
            raise HttpError(404, f"frame {n}: the take has frames 0..{self.n_frames - 1}")
        return n

    def frame(self, request) -> Response:
        n = self._frame_index(request.params["n"])
        data, media = self.images.encoded(n)
        return Response(200, media, data, {"X-Frame-Index": str(n)})

    def tracks(self, request) -> dict:
        letters = np.array([STATUS_LETTERS[k] for k in sorted(STATUS_LETTERS)])
        xy = np.round(self.uv, 2)
        views = []
        for v in range(len(VIEWS)):
            codes = letters[self.status[:, v, :].T]                         # (N, F)
            views.append({"view": VIEWS[v], "markers": [
                {"x": _nullable(xy[:, v, i, 0]), "y": _nullable(xy[:, v, i, 1]),
                 "status": "".join(codes[i])} for i in range(len(self.session.markers))]})
        return {"frames": self.n_frames, "views": views}

    def residuals_route(self, request) -> dict:
        return self.residuals

    def problems_route(self, request) -> dict:
        return {"jump_threshold_px": JUMP_THRESHOLD_PX, "off_threshold_px": OFF_THRESHOLD_PX,
                "frames": self.problems}

    def _decoded_frame(self, n: int) -> np.ndarray:
        img = self._decoded.get(n)
        if img is None:
            data, _ = self.images.encoded(n)
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise HttpError(500, f"frame {n}: cannot decode the recorded image")
            if len(self._decoded) >= DECODED_CACHE_FRAMES:
                self._decoded.pop(next(iter(self._decoded)))
            self._decoded[n] = img
        return img

    def snap_route(self, request) -> dict:
        """``{frame, marker, view, uv}`` -> ``{uv, found, moved_px}``: the dot centre the tracker
        will restart the marker at (found false: no dot within snap_px, uv unchanged)."""
        body = request.json_object()
        entry = {k: body.get(k) for k in ("frame", "marker", "view", "uv")}
        c = self._parse([entry], "snap")
        n = int(c.frame[0])
        image = self._decoded_frame(n)
        cfg = self.session.tracker
        nominal = self.session.marker_colours()[c.marker, ::-1].astype(np.float32)
        pos, found = snap(image, c.uv, nominal, int(cfg.snap_px), int(cfg.centroid_px))
        p = pos[0]
        return {"uv": [round(float(p[0]), 3), round(float(p[1]), 3)], "found": bool(found[0]),
                "moved_px": round(float(np.linalg.norm(p - c.uv[0])), 3)}

    def _parse(self, entries, where) -> Corrections:
        try:
            return parse_corrections({"facecap_corrections": FORMAT_VERSION,
                                      "corrections": entries}, self.session, where,
                                     self.n_frames)
        except CorrectionsError as e:
            raise HttpError(400, str(e), item=_item_of(str(e))) from None

    def _corrections_path(self, raw) -> Path:
        if raw is None:
            raw = CORRECTIONS_NAME
        p = self.check_path(raw, "corrections path")
        if p.suffix.lower() not in (".yaml", ".yml"):
            raise HttpError(400, f"corrections path '{raw}': expected a .yaml file")
        if p.exists() and not p.is_file():
            raise HttpError(400, f"corrections path '{raw}' is not a file")
        return p

    @staticmethod
    def _version(path: Path) -> str | None:
        """A file's version as the page sees it (mtime and size): None when missing."""
        try:
            st = path.stat()
        except FileNotFoundError:
            return None
        return f"{st.st_mtime_ns}-{st.st_size}"

    def get_corrections(self, request) -> dict:
        """The file's entries and version; a malformed file gives no entries and its one-line
        ``error`` (the page can still replace it)."""
        path = self._corrections_path(request.query.get("path"))
        entries, problem = [], None
        if path.is_file():
            try:
                entries = corrections_dict(load_corrections(path, self.session, self.n_frames),
                                           self.session)["corrections"]
            except CorrectionsError as e:
                problem = str(e)
        out = {"path": self._relative(path), "exists": path.is_file(),
               "version": self._version(path), "corrections": entries}
        if problem:
            out["error"] = problem
        return out

    def put_corrections(self, request) -> dict:
        body = request.json_object()
        unknown = sorted(set(body) - {"corrections", "path", "overwrite", "version"})
        if unknown:
            raise HttpError(400, f"unknown field '{unknown[0]}' (expected corrections, path, "
                                 f"overwrite, version)")
        path = self._corrections_path(body.get("path"))
        entries = body.get("corrections")
        if not isinstance(entries, list):
            raise HttpError(400, "corrections: expected a list of {frame, marker, view, uv | "
                                 "occluded}")
        corr = self._parse(entries, "corrections")
        overwrite = body.get("overwrite") is True
        current = self._version(path)
        rel = self._relative(path)
        # "version": what the page read (null: there was no file); left out: unknown
        changed = "version" in body and body["version"] != current
        if current is not None and not overwrite:
            if changed:
                raise HttpError(409, f"{rel} was changed since this page read it (another tab "
                                     f"or program saved it): replace it with these "
                                     f"{len(corr)} corrections?", exists=True, changed=True,
                                path=rel)
            raise HttpError(409, f"{rel} exists: replace it with these {len(corr)} "
                                 f"corrections?", exists=True, changed=False, path=rel)
        warning = None
        if current is not None and changed:
            warning = f"{rel} had been changed by another tab; this save replaced it"
        try:
            write_atomic(path, corrections_text(corr, self.session))
        except OSError as e:
            raise HttpError(500, f"{rel}: cannot write ({e.strerror})") from None
        return {"path": rel, "saved": len(corr), "version": self._version(path),
                "warning": warning,
                "command": f"facecap process {self.report.get('input') or 'INPUT'} --corrections "
                           f"{path} --out NEW_DIR"}

    def _relative(self, path: Path) -> str:
        return str(path.relative_to(self.folder))


def _nullable(values: np.ndarray) -> list:
    """A float array as a JSON list, None where NaN."""
    return [None if v != v else v for v in values.tolist()]


def _item_of(message: str) -> int | None:
    """The entry index a corrections error names (``corrections[i]``), for the page."""
    import re

    m = re.search(r"\[(\d+)\]", message)
    return int(m.group(1)) if m else None
