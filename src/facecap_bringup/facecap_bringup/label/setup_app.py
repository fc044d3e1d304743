"""The set-up page's JSON API (issue 11, part 1): one frame of a capture, its detected dots, and a
session *draft* the page edits and saves through the project's own session loader.

The paper's semi-automatic initialisation (section 3.2, step 1) is the user designating each
marker h_i(0) in every view where it is visible in the first frame; this is the page that lets
them click it instead of typing ~55 markers x 3 views of pixels into YAML.

The draft (JSON, what the page edits; ``GET/PUT /api/draft``)::

    {"name": str,
     "views": {view: [[x, y], ...] polygon (K >= 3 points), ...},          # VIEWS only
     "markers": [{"name", "region", "colour": "#rrggbb",
                  "initial": {view: [x, y]},                               # placed positions
                  "invisible": [view, ...]}, ...],                          # seen missing
     "rigid_markers": [name, ...],
     "rulers": [{"markers": [a, b], "length_mm": float}, ...]}

Everything else of the session (camera, source, tracker/reconstruction/animation parameters) is
kept from the session the page started from. ``invisible`` is the page's own bookkeeping (a
marker absent from ``initial`` in a view is not visible there, as in the session file); it makes
the *missing* count: markers x views neither placed nor marked invisible.

Two tabs: every draft carries the ``revision`` it was based on; a PUT or save based on an older
revision than the server's is refused with 409 (the page says: reload), so one tab never
silently overwrites the other's work.
"""
from __future__ import annotations

import copy
import os
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import yaml

from facecap_common.errors import FacecapError, SessionError, SourceError
from facecap_common.outputs import write_atomic
from facecap_common.session import (MARKER_REGIONS, VIEWS, MarkerSpec, Session, load_session,
                                    parse_session)
from facecap_tracker.detect import LABEL_GATE_PX, label_dots, propose_mirrors
from facecap_tracker.dots import detect_dots
from facecap_tracker.sources import FramePastEndError, read_frame
from facecap_tracker.tracker import snap

from .http import App, HttpError, Response

#: Frames kept decoded (the page shows one frame; a few more when the user steps).
FRAME_CACHE = 4
#: JPEG quality of ``/api/frame/N.jpg`` (PNG is lossless and the default for placement).
JPEG_QUALITY = 92
#: Proposals at or above this confidence are pre-selected by "accept proposed labelling" (the
#: line-only ones, capped at LINE_ONLY_CONFIDENCE = 0.5, need the user's eye): as facecap detect.
ACCEPT_CONFIDENCE = 0.6
#: A new rig without a session: the focal length guessed as this many image widths (a ~53 deg
#: horizontal field of view) until `facecap calibrate` measures it; the page says so.
GUESSED_FOCAL_WIDTHS = 1.0
#: Default polygons of a new rig: the mirrors at the image's sides, the face in the middle
#: (fractions of the width); the user drags them onto the real views.
DEFAULT_VIEW_SPLIT = (0.3, 0.7)
#: The session loader's error: "FILE: key.path: problem"; the key path names the item.
_KEY = re.compile(r"^(?P<key>(markers|rulers|views|head|camera|name|source|tracker|"
                  r"reconstruction|animation|facecap_session)[^:]*): ")


class SetupError(FacecapError):
    """The source, session or output the set-up page was started on is unusable."""


def _hex(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


def _rgb(value, where: str) -> tuple[int, int, int]:
    if not isinstance(value, str) or not re.fullmatch(r"#?[0-9a-fA-F]{6}", value):
        raise HttpError(400, f"{where}: colour must be '#rrggbb', got {value!r}")
    h = value.lstrip("#")
    return (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))


def template_session(width: int, height: int) -> tuple[dict, list[str]]:
    """A session mapping for a new rig with no session yet: the standard marker layout (the
    synthetic rig's 54 face and ear markers and the 3-dot ruler, names, regions and colours; no
    positions), guessed intrinsics and default view polygons; and the warnings to show."""
    from facecap_sim.rig import RULER_NAMES, build_rig

    rig = build_rig()
    a, b = (int(round(f * width)) for f in DEFAULT_VIEW_SPLIT)
    box = lambda x0, x1: [[x0, 0], [x1, 0], [x1, height - 1], [x0, height - 1]]  # noqa: E731
    f = GUESSED_FOCAL_WIDTHS * width
    markers = [{"name": n, "region": r, "colour": _hex(bgr[::-1]), "initial": {}}
               for n, r, bgr in zip(rig.marker_names, rig.marker_regions, rig.marker_colours)]
    return {
        "facecap_session": 1, "name": "new-rig",
        "camera": {"width": width, "height": height, "fx": f, "fy": f, "cx": (width - 1) / 2,
                   "cy": (height - 1) / 2, "distortion": [0.0] * 5},
        "views": {"mirror_left": {"polygon": box(0, a)}, "front": {"polygon": box(a, b)},
                  "mirror_right": {"polygon": box(b, width - 1)}},
        "markers": markers,
        "head": {"rigid_markers": [n for n, r in zip(rig.marker_names, rig.marker_regions)
                                   if r == "ear"]},
        "rulers": [{"markers": [RULER_NAMES[0], RULER_NAMES[-1]],
                    "length_mm": 2.0 * float(rig.cfg.ruler_spacing_mm)}],
    }, ["no session given: the standard marker layout, default view polygons and GUESSED "
        "camera intrinsics (run facecap calibrate and edit camera: in the saved file)"]


def draft_from_mapping(d: dict) -> dict:
    """The page's draft of a session mapping (see the module docstring)."""
    views = {v: [list(map(float, p)) for p in d["views"][v]["polygon"]]
             for v in VIEWS if v in d.get("views", {})}
    markers = []
    for m in d["markers"]:
        init = {v: [float(x) for x in uv] for v, uv in (m.get("initial") or {}).items()}
        # a session that places a marker somewhere says where it is not visible; a layout
        # without any positions says nothing yet
        invisible = [v for v in views if v not in init] if init else []
        colour = m["colour"] if isinstance(m["colour"], str) else _hex(m["colour"])
        markers.append({"name": m["name"], "region": m["region"],
                        "colour": colour if colour.startswith("#") else "#" + colour,
                        "initial": init, "invisible": invisible})
    return {"name": d.get("name", "session"), "views": views, "markers": markers,
            "rigid_markers": list(d.get("head", {}).get("rigid_markers", [])),
            "rulers": [{"markers": list(r["markers"]), "length_mm": float(r["length_mm"])}
                       for r in d.get("rulers", [])]}


def error_item(message: str, draft: dict) -> dict:
    """Which draft item a session loader error names, for the page to show the message beside:
    {"kind": "marker"|"ruler"|"view"|"rigid"|"name"|"session", "index"?, "name"?, "view"?}."""
    text = message.split(": ", 1)[1] if ": " in message else message
    m = _KEY.match(text)
    key = m.group("key") if m else ""
    if (g := re.match(r"markers\[(\d+)\]", key)):
        i = int(g.group(1))
        item = {"kind": "marker", "index": i}
        if i < len(draft.get("markers", [])):
            item["name"] = draft["markers"][i].get("name")
        if (v := re.search(r"\.initial\.(\w+)", key)):
            item["view"] = v.group(1)
        return item
    if (g := re.match(r"rulers\[(\d+)\]", key)):
        return {"kind": "ruler", "index": int(g.group(1))}
    if (g := re.match(r"views\.(\w+)", key)):
        return {"kind": "view", "name": g.group(1)}
    if key.startswith("head"):
        g = re.search(r"\[(\d+)\]", key)
        return {"kind": "rigid", **({"index": int(g.group(1))} if g else {})}
    if key == "name":
        return {"kind": "name"}
    return {"kind": "session"}


class SetupApp(App):
    """The set-up page over one frame source and a session draft."""

    index = "setup.html"

    def __init__(self, source: str, base: dict, out: Path, *, frame: int = 0,
                 warnings: list[str] | None = None, base_path: Path | None = None):
        out = Path(out).expanduser().resolve()
        super().__init__(allowed_root=out.parent)
        self.source = str(source)
        self.base = base                       # the session mapping the page started from
        self.base_path = base_path
        self.out = out
        self.frame = int(frame)
        self.warnings = list(warnings or [])
        self._frames: dict[int, np.ndarray] = {}
        self.frame_count = None
        img = self.image(self.frame)           # fail now, not in the browser
        self._base_session = self._parse_base(base, out)
        cam = self._base_session.camera
        if img.shape[:2] != (cam.height, cam.width):
            raise SetupError(f"{source}: frames are {img.shape[1]}x{img.shape[0]} but the "
                             f"session's camera is {cam.width}x{cam.height} (give the right "
                             f"--session or --camera)")
        self.draft = draft_from_mapping(base)
        self.revision = 0
        self._dots_key = None
        self._dots = None
        self.routes = [
            ("GET", r"/api/info", self.get_info),
            ("GET", r"/api/frame/(?P<n>\d+)\.(?P<fmt>png|jpg)", self.get_frame),
            ("GET", r"/api/draft", self.get_draft),
            ("PUT", r"/api/draft", self.put_draft),
            ("GET", r"/api/dots", self.get_dots),
            ("POST", r"/api/propose", self.post_propose),
            ("POST", r"/api/snap", self.post_snap),
            ("POST", r"/api/validate", self.post_validate),
            ("POST", r"/api/save", self.post_save),
        ]

    # ------------------------------------------------------------------------ construction
    @classmethod
    def open(cls, source: str, *, session: str | None = None, frame: int = 0,
             out: str | None = None, camera: str | None = None) -> "SetupApp":
        """The app for ``facecap label SOURCE [--session S] [--frame N] [--out FILE] [--camera
        camera_info.yaml]``: the session given, else a bag's own session, else the standard
        layout (new rig); ``camera`` replaces the session's intrinsics (or the guess)."""
        if frame < 0:
            raise SetupError(f"--frame must be >= 0, got {frame}")
        warnings: list[str] = []
        base_path = None
        if session:
            base_path = Path(session).expanduser().resolve()
            s = load_session(base_path)
            base = cls._mapping(s, Path(out) if out else base_path)
        elif Path(source).suffix.lower() == ".mcap" and Path(source).is_file():
            from facecap_common.bag.session import session_from_bag
            s = session_from_bag(source)
            base = None if s is None else s.to_dict()
        else:
            base = None
        if out:
            out_path = Path(out)
        elif base_path is not None:
            out_path = base_path
        elif Path(source).exists() and not str(source).startswith("/dev/"):
            p = Path(source).resolve()
            out_path = (p if p.is_dir() else p.parent) / "session.yaml"
        else:
            out_path = Path.cwd() / "session.yaml"
        if not out_path.parent.is_dir():
            raise SetupError(f"--out {out_path}: folder {out_path.parent} does not exist")
        if base is None:
            img = read_frame(source, frame)[0]
            base, warnings = template_session(img.shape[1], img.shape[0])
            if camera:
                warnings = [w.split(" and GUESSED")[0] for w in warnings]
        if camera:
            cam = Path(camera).expanduser().resolve()
            if not cam.is_file():
                raise SetupError(f"--camera {camera}: no such file")
            base["camera"] = {"camera_info": os.path.relpath(cam, out_path.parent.resolve()),
                              "frame_id": base.get("camera", {}).get(
                                  "frame_id", "facecap_camera_optical")}
        src = source
        if Path(source).exists():
            src = os.path.relpath(Path(source).resolve(), out_path.parent.resolve())
        base.setdefault("source", {})["uri"] = src
        base["source"].setdefault("start_frame", 0)
        return cls(source, base, out_path, frame=frame, warnings=warnings, base_path=base_path)

    @staticmethod
    def _mapping(session: Session, out: Path) -> dict:
        """A loaded session's mapping with its paths relative to ``out``'s folder."""
        from ..verbs.detect import session_mapping
        return session_mapping(session, [dict(m.initial) for m in session.markers], out)

    def image(self, n: int) -> np.ndarray:
        """Frame ``n`` (H, W, 3) uint8 BGR, decoded once."""
        if n not in self._frames:
            if len(self._frames) >= FRAME_CACHE:
                self._frames.pop(next(iter(self._frames)))
            try:
                self._frames[n], self.frame_count = read_frame(self.source, n)
            except SourceError as e:
                if n == self.frame and not isinstance(e, FramePastEndError):
                    raise
                raise HttpError(404, str(e)) from None
        return self._frames[n]

    # ---------------------------------------------------------------------- draft handling
    def layout(self, draft: dict | None = None) -> Session:
        """A :class:`Session` of the draft's polygons and marker colours for detection and
        snapping (not validated: a draft being edited is incomplete)."""
        d = self.draft if draft is None else draft
        base = self._base_session
        views = {}
        for v, poly in d["views"].items():
            pts = np.asarray(poly, float).reshape(-1, 2)
            if len(pts) >= 3:
                views[v] = pts
        markers = tuple(MarkerSpec(m["name"], m["region"],
                                   _rgb(m["colour"], f"markers[{i}]"), {})
                        for i, m in enumerate(d["markers"]))
        return replace(base, views=views, markers=markers, rigid_markers=(), rulers=())

    @staticmethod
    def _parse_base(mapping: dict, path: Path) -> Session:
        """The base session's camera, source and parameters (its layout may be incomplete: a
        new rig's has no positions): parsed with one placeholder marker at the first vertex of
        the front polygon and no head set or rulers."""
        d = copy.deepcopy(mapping)
        front = d["views"]["front"]["polygon"][0]
        d["markers"] = [{"name": "placeholder", "region": "nose", "colour": "#ffffff",
                         "initial": {"front": front}}]
        d["head"] = {"rigid_markers": ["a", "b", "c"]}
        d["markers"] += [{"name": n, "region": "ear", "colour": "#ffffff",
                          "initial": {"front": front}} for n in "abc"]
        d["rulers"] = []
        try:
            return parse_session(d, path=path)
        except SessionError as e:
            raise SetupError(str(e)) from None

    def check_draft(self, draft) -> dict:
        """The shape of a draft the page sent (the values are the loader's to judge)."""
        if not isinstance(draft, dict):
            raise HttpError(400, "draft must be a JSON object")
        for key, kind in (("views", dict), ("markers", list), ("rigid_markers", list),
                          ("rulers", list)):
            if not isinstance(draft.get(key), kind):
                what = "mapping" if kind is dict else "list"
                raise HttpError(400, f"draft.{key} must be a {what}")
        for v, poly in draft["views"].items():
            if v not in VIEWS:
                raise HttpError(400, f"draft.views: unknown view '{v}' (one of "
                                     f"{', '.join(VIEWS)})")
            if not isinstance(poly, list) or not all(
                    isinstance(p, list) and len(p) == 2 and all(
                        isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
                    for p in poly):
                raise HttpError(400, f"draft.views.{v} must be a list of [x, y] points")
        for i, m in enumerate(draft["markers"]):
            if not isinstance(m, dict) or not isinstance(m.get("name"), str) \
                    or not isinstance(m.get("initial", {}), dict) \
                    or not isinstance(m.get("invisible", []), list):
                raise HttpError(400, f"draft.markers[{i}] must be an object with name, region, "
                                     f"colour, initial {{view: [x, y]}} and invisible [views]")
            _rgb(m.get("colour"), f"draft.markers[{i}]")
        return draft

    def mapping(self, draft: dict) -> dict:
        """The session mapping to write: the base session with the draft's layout."""
        d = copy.deepcopy(self.base)
        d["name"] = draft.get("name") or d.get("name", "session")
        d["views"] = {v: {"polygon": [[round(float(x), 2), round(float(y), 2)]
                                      for x, y in draft["views"][v]]}
                      for v in VIEWS if v in draft["views"]}
        d["markers"] = [{"name": m["name"], "region": m.get("region"), "colour": m["colour"],
                         "initial": {v: [round(float(uv[0]), 2), round(float(uv[1]), 2)]
                                     for v, uv in m.get("initial", {}).items()
                                     if v not in m.get("invisible", [])}}
                        for m in draft["markers"]]
        d["head"] = {"rigid_markers": list(draft["rigid_markers"])}
        d["rulers"] = [copy.deepcopy(r) for r in draft["rulers"]]
        return d

    def validate(self, draft: dict, path: Path) -> tuple[Session | None, dict | None]:
        """(the loaded session, None) or (None, {"error": one line, "item": ...})."""
        try:
            return parse_session(self.mapping(draft), path=path), None
        except SessionError as e:
            return None, {"error": str(e), "item": error_item(str(e), draft)}

    def missing(self, draft: dict) -> list[dict]:
        """Markers x views neither placed nor marked invisible."""
        out = []
        for m in draft["markers"]:
            for v in draft["views"]:
                if v not in m.get("initial", {}) and v not in m.get("invisible", []):
                    out.append({"marker": m["name"], "view": v})
        return out

    def _revision(self, body: dict) -> None:
        rev = body.get("revision")
        if not isinstance(rev, int) or isinstance(rev, bool):
            raise HttpError(400, "revision must be the integer the draft was loaded with")
        if rev != self.revision:
            raise HttpError(409, f"the session was changed in another tab (revision "
                                 f"{self.revision}, this page has {rev}): reload the page to "
                                 f"get the newer draft", stale=True, revision=self.revision)

    # ------------------------------------------------------------------------------ routes
    def get_info(self, request):
        img = self.image(self.frame)
        return {"source": self.source, "frame": self.frame, "frame_count": self.frame_count,
                "width": int(img.shape[1]), "height": int(img.shape[0]),
                "out": str(self.out), "out_name": self.out.name, "folder": str(self.out.parent),
                "out_exists": self.out.exists(), "views": list(VIEWS),
                "regions": list(MARKER_REGIONS), "warnings": self.warnings,
                "snap_px": self.layout().tracker.snap_px, "label_gate_px": LABEL_GATE_PX,
                "accept_confidence": ACCEPT_CONFIDENCE}

    def get_frame(self, request):
        img = self.image(int(request.params["n"]))
        if request.params["fmt"] == "png":
            ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            return Response(200, "image/png", buf.tobytes())
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        return Response(200, "image/jpeg", buf.tobytes())

    def get_draft(self, request):
        return {"revision": self.revision, "draft": self.draft,
                "missing": len(self.missing(self.draft))}

    def put_draft(self, request):
        body = request.json_object()
        self._revision(body)
        self.draft = self.check_draft(body.get("draft"))
        self.revision += 1
        return {"revision": self.revision, "missing": len(self.missing(self.draft))}

    def dots(self):
        """The dots of the current frame inside the draft's polygons (cached per layout)."""
        key = (self.frame, repr(self.draft["views"]),
               tuple(m["colour"] for m in self.draft["markers"]))
        if key != self._dots_key:
            self._dots = detect_dots(self.image(self.frame), self.layout())
            self._dots_key = key
        return self._dots

    def get_dots(self, request):
        return self.dots().to_json()

    def _positions(self, draft: dict) -> np.ndarray:
        """(V, N, 2) placed positions of the draft, NaN where none."""
        out = np.full((len(VIEWS), len(draft["markers"]), 2), np.nan)
        for i, m in enumerate(draft["markers"]):
            for v, uv in m.get("initial", {}).items():
                if v in VIEWS and v not in m.get("invisible", []):
                    out[VIEWS.index(v), i] = uv
        return out

    def post_propose(self, request):
        """Mirror positions proposed from the front view (:func:`propose_mirrors`) for markers
        not placed (nor marked invisible) in a mirror: per view, {marker, uv, confidence}."""
        dots = self.dots()
        layout = self.layout()
        lab = label_dots(dots, layout, self._positions(self.draft))
        lab, fits = propose_mirrors(dots, layout, lab)
        proposals = []
        for v, i in zip(*np.nonzero(lab.proposed & (lab.dot >= 0))):
            m = self.draft["markers"][i]
            if VIEWS[v] in m.get("invisible", []):
                continue
            proposals.append({"marker": m["name"], "view": VIEWS[v],
                              "uv": [round(float(c), 3) for c in lab.uv[v, i]],
                              "confidence": round(float(lab.confidence[v, i]), 3)})
        return {"proposals": proposals,
                "fits": {v: None if f is None else {"pairs": f.pairs,
                                                    "support": round(f.support, 3)}
                         for v, f in fits.items()}}

    def post_snap(self, request):
        """Clicks to dot centres: the tracker's snap (what it does to the initial positions at
        frame 0); where it finds no dot (a faint, edge-on or JPEG-smeared one), the nearest dot
        of the marker's colour that detection found in that view within LABEL_GATE_PX; else the
        click. Body {"points": [{"marker": name, "uv": [x, y], "view"?: name}, ...]} ->
        {"points": [{"uv": [x, y], "found": bool, "how": "snap"|"dot"|"click",
        "moved_px": float}, ...]}."""
        body = request.json_object()
        pts = body.get("points")
        if not isinstance(pts, list) or not pts:
            raise HttpError(400, "points must be a non-empty list of {marker, uv}")
        names = [m["name"] for m in self.draft["markers"]]
        idx, uv, views = [], [], []
        for j, p in enumerate(pts):
            if not isinstance(p, dict) or p.get("marker") not in names:
                raise HttpError(400, f"points[{j}].marker must name a marker of the draft")
            xy = p.get("uv")
            if not (isinstance(xy, list) and len(xy) == 2 and all(
                    isinstance(c, (int, float)) and not isinstance(c, bool)
                    and np.isfinite(c) for c in xy)):
                raise HttpError(400, f"points[{j}].uv must be [x, y] pixels")
            if p.get("view") is not None and p["view"] not in VIEWS:
                raise HttpError(400, f"points[{j}].view must be one of {', '.join(VIEWS)}")
            idx.append(names.index(p["marker"]))
            uv.append(xy)
            views.append(p.get("view"))
        img = self.image(self.frame)
        clicks = np.clip(np.asarray(uv, float), 0, [img.shape[1] - 1, img.shape[0] - 1])
        layout = self.layout()
        colours = layout.marker_colours()[idx][:, ::-1].astype(np.float32)       # BGR
        cfg = layout.tracker
        field = 0 if int(cfg.interlace) == 2 else None
        pos, found = snap(img, clicks, colours, int(cfg.snap_px), int(cfg.centroid_px), field)
        how = np.where(found, "snap", "click").astype(object)
        if not found.all():
            dots = self.dots()
            for k in np.flatnonzero(~found):
                vd = dots.views.get(views[k]) if views[k] else None
                if vd is None or not len(vd):
                    continue
                same = vd.colour == dots.marker_colour[idx[k]]
                d = np.where(same, np.linalg.norm(vd.uv - clicks[k], axis=1), np.inf)
                if d.min() <= LABEL_GATE_PX:
                    pos[k], how[k] = vd.uv[int(np.argmin(d))], "dot"
        return {"points": [{"uv": [round(float(a), 3), round(float(b), 3)],
                            "found": h != "click", "how": h,
                            "moved_px": round(float(np.hypot(*(q - c))), 3)}
                           for (a, b), h, q, c in zip(pos, how, pos, clicks)]}

    def _target(self, body: dict) -> Path:
        name = body.get("path")
        return self.out if name in (None, "") else self.check_path(name, "session file")

    def post_validate(self, request):
        body = request.json_object()
        draft = self.check_draft(body.get("draft", self.draft))
        session, problem = self.validate(draft, self._target(body))
        missing = self.missing(draft)
        if problem:
            return {"ok": False, **problem, "missing": len(missing)}
        return {"ok": True, "missing": len(missing), "markers": len(session.markers)}

    def post_save(self, request):
        """Validate the draft with the session loader and write it; never overwrites an
        existing file unless ``overwrite`` is true (409 ``exists`` otherwise)."""
        body = request.json_object()
        self._revision(body)
        draft = self.check_draft(body.get("draft", self.draft))
        target = self._target(body)
        session, problem = self.validate(draft, target)
        self.draft = draft
        self.revision += 1
        if problem:
            raise HttpError(400, problem["error"], item=problem["item"], revision=self.revision)
        if target.is_dir():
            raise HttpError(400, f"{target} is a folder: give a file name")
        if target.exists() and body.get("overwrite") is not True:
            raise HttpError(409, f"{target.name} exists in {target.parent}: overwrite it?",
                            exists=True, path=str(target), revision=self.revision)
        mapping = self.mapping(draft)
        header = (f"# facecap session written by `facecap label` from {self.source} frame "
                  f"{self.frame}\n")
        text = header + yaml.safe_dump(mapping, sort_keys=False, default_flow_style=None,
                                       width=100)
        self._write(target, text)
        load_session(target)                       # what was written loads
        self.out = target
        missing = self.missing(draft)
        return {"path": str(target), "revision": self.revision, "missing": len(missing),
                "markers": len(session.markers)}

    @staticmethod
    def _write(target: Path, text: str) -> None:
        """Write atomically (a crash leaves the old file, never half a session)."""
        try:
            write_atomic(target, text)
        except OSError as e:
            raise HttpError(500, f"cannot write {target}: {e.strerror}") from None

