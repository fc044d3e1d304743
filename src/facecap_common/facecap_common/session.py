"""The session file: one YAML describing a capture set-up (camera, views, markers, rulers, params).

A complete, commented example is ``docs/session.example.yaml`` (also in the README). Loading
validates everything and refuses a malformed file with one line naming the file, the key path and
the problem, e.g. ``session.yaml: markers[3].colour: expected '#rrggbb' or [r, g, b], got 'blu'``.

The marker list carries the paper's semi-automatic initialisation (section 3.2, step 1): the user
designates each marker's position h_i(0) in every view where it is visible in the first frame.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .camera import CameraIntrinsics, unsupported_distortion
from .errors import SessionError
from .yamlfile import MAX_QUOTE_CHARS, read_yaml, shorten
from .yamlfile import short_repr as _r

FORMAT_VERSION = 1
#: Views in the order used on the wire (``markers_2d.view``): the front view and the two mirrors,
#: named by the side of the image they appear on.
VIEWS = ("front", "mirror_left", "mirror_right")
#: The 11 regions of the generic face model (paper section 5.2, fig. 8).
FACE_REGIONS = ("jaw", "lower_mouth", "lower_lip", "upper_lip", "upper_mouth", "left_cheek",
                "right_cheek", "nose", "left_eye", "right_eye", "forehead")
#: Markers that are not feature points: the rigid head set (section 4.2) and reference rulers.
OTHER_REGIONS = ("ear", "ruler")
MARKER_REGIONS = FACE_REGIONS + OTHER_REGIONS
RATE_WORDS = ("realtime", "max")


# ----------------------------------------------------------------------------- parameter sections
@dataclass(frozen=True)
class TrackerConfig:
    """Adaptive Kalman marker tracking (paper section 3.2; docs/tracking.md); pixels and frames."""

    search_window_px: int = 15      #: largest half-size of the search window (cap of the gate)
    template_px: int = 3            #: half-size of a marker's RGB template (7x7: dot + skin ring)
    sigma_base_px: float = 0.5      #: sigma_base, base measurement standard deviation
    alpha: float = 4.0              #: weight of the correlation cost in the measurement variance
    velocity_sigma_px: float = 2.0  #: sigma_v, change of the velocity over one frame (1 sigma)
    lost_cost: float = 0.6          #: cost (eq. 3, 0 = perfect, 1 = unrelated) above which a
    #:                                 measurement counts as an occlusion
    gate_sigmas: float = 3.0        #: search window half-size in predicted position sigmas
    min_search_px: int = 2          #: smallest half-size of the search window
    predicted_frames: int = 10      #: frames a rejected marker is predicted before it is lost
    confirm_frames: int = 3         #: a re-acquired marker is reported measured only once it
    #:                                 was measured this many frames in a row (before: predicted;
    #:                                 0 or 1: every measurement is reported)
    confirm_layout_px: float = 4.0  #: ... and only if its offsets to its layout neighbours moved
    #:                                 by at most this (median) since last confirmed (0: no check)
    epipolar_px: float = 2.0        #: a marker measured in the front view and a mirror further
    #:                                 than this from its epipolar line is reported predicted
    #:                                 in the view of the shorter run (0: no check)
    neighbours: int = 6             #: nearest markers of the view whose motion a predicted
    #:                                 marker follows
    reacquire_px: float = 4.0       #: search window cap of a predicted or lost marker
    reacquire_cost: float = 0.4     #: cost below which a predicted or lost marker is re-acquired
    paired_lost_cost: float = 0.8   #: lost_cost of a marker measured in the other view of an
    #:                                 epipolar pair (front and a mirror), whose wrong matches
    #:                                 the epipolar check catches
    paired_reacquire_cost: float = 0.5  #: reacquire_cost of such a marker
    line_search_px: float = 4.0     #: a marker not measured in a view but measured in the
    #:                                 other view of an epipolar pair is sought this far from the
    #:                                 foot of its prediction on that pair's epipolar line (0: no
    #:                                 line search)
    line_min_coverage: float = 0.5  #: ... and reported measured where the dot found there
    #:                                 covers at least this many pixels
    min_separation_px: float = 1.5  #: two markers of a view never measure the same dot
    centroid_px: int = 2            #: half-size of the sub-pixel centroid window
    snap_px: int = 4                #: initial clicks are snapped to a dot within this radius
    adapt_cost: float = 0.3         #: templates adapt only after matches better than this
    template_rate: float = 0.05     #: fraction of the current patch blended into the template
    template_anchor: float = 0.01   #: fraction of the initial template blended back each time
    colour_weight: float = 0.5      #: weight of the colour prior added to the cost: a candidate
    #:                                 whose centre lacks the dot's colour costs up to this more
    distance_weight: float = 0.5    #: motion prior: a candidate on the gate's rim scores this
    #:                                 much worse than one at the prediction
    ambiguity_margin: float = 0.1   #: a match whose runner-up (another dot in the window)
    #:                                 scores within this of it is ambiguous: not measured
    max_deviation_px: float = 4.0   #: a measured step may differ from the mean step of the
    #:                                 marker's measured neighbours by at most this
    twin_px: float = 16.0           #: same-coloured markers of a view closer than this in the
    #:                                 session's layout keep their order: a match past the
    #:                                 midpoint toward the twin's place is refused, and a
    #:                                 track re-acquired while its twin is not measured waits
    #:                                 for a checked epipolar pair (0: off)
    search_candidates: int = 32     #: 0: eq. 3 at every candidate of the window; N: only at
    #:                                 the N best by the colour and motion priors (faster)
    interlace: int = 0              #: 0 progressive; 1 interlaced, tracked per frame; 2
    #:                                 interlaced, the two fields tracked separately
    initialise: str = "auto"        #: seeds: start at the session's initial positions; register:
    #:                                 find that layout in the first frame seen (a start mid-take,
    #:                                 docs/tracking.md); auto: seeds at the session's reference
    #:                                 frame, register otherwise
    kernel: str = "auto"            #: the search of each frame: compiled (numba), numpy (the
    #:                                 reference implementation), auto: compiled when numba is
    #:                                 installed

    #: allowed values of the string fields
    CHOICES: ClassVar[dict] = {"initialise": ("seeds", "register", "auto"),
                               "kernel": ("auto", "compiled", "numpy")}


@dataclass(frozen=True)
class ReconstructionConfig:
    """Mirror reconstruction and head-motion removal (paper sections 4.1, 4.2)."""

    plane_frames: int = 450         #: the calibration window: frames at the start the mirror
    #:                                 planes are estimated from (15 s at 30 fps; the ruler's
    #:                                 scale needs them, docs/geometry.md). Offline every frame of
    #:                                 a take gets the planes of the whole window (or take)
    first_plane_frames: int = 30    #: live (the reconstructor node): first planes from this many
    #:                                 frames, estimated again on every frame kept at twice as
    #:                                 many, and so on, until plane_frames (0: wait for all)
    max_residual_px: float = 3.0    #: reprojection residual above which a 3D point is dropped
    method: str = "refined"         #: linear (the paper's eqs. 4-15) | refined (bundle adjustment)
    mirrors_file: str = ""          #: a previous run's mirrors.yaml: its planes, not re-estimated
    refine_intrinsics: bool = False  #: the bundle adjustment also refines fx, fy, cx, cy
    neutral_frame: int = 0          #: frame whose face is the neutral one (head frame, section 4.2)
    head_frame_file: str = ""       #: a previous run's head_frame.yaml: its head frame and
    #:                                 neutral face instead of this take's neutral_frame
    rigid_weights: bool = False     #: weight each rigid marker by 1 / residual^2 in the head pose
    refine_reference: bool = True   #: the rigid set's shape averaged over the take, anchored on
    #:                                 the neutral frame (head_pose.HeadMotion refine)
    rigid_outlier_mm: float = 2.0   #: a rigid marker this far from the fitted shape is left out
    #:                                 of the pose (0: never)
    rigid_reprojection: bool = True  #: the pose refined on the rigid markers' images in every
    #:                                 view, those seen in one view too (head_pose.refine_pose)
    images_pose: bool = True        #: with fewer than three rigid markers reconstructed, the
    #:                                 pose from their images alone, from the last pose
    #:                                 (head_pose.pose_from_images); False: the last pose held

    #: allowed values of the string fields
    CHOICES: ClassVar[dict] = {"method": ("linear", "refined")}


@dataclass(frozen=True)
class AnimationConfig:
    """RBF face-mesh animation (paper section 5)."""

    rbf_scale_mm: float = 64.0      #: r0 of phi(r) = exp(-r / r0), r in millimetres (eq. 17)
    blink_period_s: float = 2.5     #: mean interval of the random eyelid blinks (0: never)
    blink_duration_s: float = 0.25  #: one blink, closing and opening the lids
    blink_seed: int = 0             #: seed of the random blink process
    blend_band_mm: float = 20.0     #: width of the blend at region boundaries (along the mesh)
    missing_decay_s: float = 0.3    #: a marker missing this frame eases from its last displacement
    #:                                 to the one its region's other markers imply (time constant)


@dataclass(frozen=True)
class SourceConfig:
    """Default frame source; the frame_source node's parameters override it."""

    uri: str | None = None          #: device path or index, video file, image folder or .mcap
    rate: str | float = "realtime"  #: realtime | max | frames per second
    loop: bool = False
    start_frame: int = 0


# --------------------------------------------------------------------------------- the session
@dataclass(frozen=True)
class MarkerSpec:
    """One dot marker: name, region, colour and first-frame positions (pixels) per view."""

    name: str
    region: str
    colour_rgb: tuple[int, int, int]
    initial: dict[str, tuple[float, float]]


@dataclass(frozen=True)
class Ruler:
    """A reference ruler: two markers a known distance apart (paper section 4.1, scale of d)."""

    markers: tuple[str, str]
    length_mm: float


@dataclass(frozen=True)
class Session:
    path: Path | None
    name: str
    camera: CameraIntrinsics
    camera_frame_id: str
    camera_info_path: Path | None
    views: dict[str, np.ndarray]           #: view name -> (K, 2) polygon, pixels
    markers: tuple[MarkerSpec, ...]
    rigid_markers: tuple[str, ...]
    rulers: tuple[Ruler, ...]
    source: SourceConfig = SourceConfig()
    tracker: TrackerConfig = TrackerConfig()
    reconstruction: ReconstructionConfig = ReconstructionConfig()
    animation: AnimationConfig = AnimationConfig()

    @property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    def marker_index(self, name: str) -> int:
        try:
            return self.marker_names.index(name)
        except ValueError:
            raise KeyError(f"no marker named '{name}' in the session") from None

    def initial_positions(self) -> np.ndarray:
        """(len(VIEWS), N, 2) first-frame pixel positions; NaN where a marker is not visible."""
        out = np.full((len(VIEWS), len(self.markers), 2), np.nan)
        for i, m in enumerate(self.markers):
            for view, uv in m.initial.items():
                out[VIEWS.index(view), i] = uv
        return out

    def marker_colours(self) -> np.ndarray:
        """(N, 3) uint8 RGB colour of each marker."""
        return np.array([m.colour_rgb for m in self.markers], dtype=np.uint8)

    def rigid_indices(self) -> np.ndarray:
        return np.array([self.marker_index(n) for n in self.rigid_markers], dtype=int)

    def resolve(self, relative: str | Path) -> Path:
        """A path from the session file, relative to the file's folder."""
        p = Path(relative).expanduser()
        return p if p.is_absolute() or self.path is None else self.path.parent / p

    def to_dict(self) -> dict:
        """The YAML mapping of this session (camera inline), loadable by :func:`parse_session`."""
        cam = self.camera
        camera = {"width": cam.width, "height": cam.height, "fx": float(cam.K[0, 0]),
                  "fy": float(cam.K[1, 1]), "cx": float(cam.K[0, 2]), "cy": float(cam.K[1, 2]),
                  "distortion": [float(v) for v in cam.D], "frame_id": self.camera_frame_id}
        return {
            "facecap_session": FORMAT_VERSION,
            "name": self.name,
            "camera": camera,
            "views": {k: {"polygon": v.tolist()} for k, v in self.views.items()},
            "markers": [{"name": m.name, "region": m.region,
                         "colour": "#%02x%02x%02x" % m.colour_rgb,
                         "initial": {k: [float(a) for a in v] for k, v in m.initial.items()}}
                        for m in self.markers],
            "head": {"rigid_markers": list(self.rigid_markers)},
            "rulers": [{"markers": list(r.markers), "length_mm": r.length_mm}
                       for r in self.rulers],
            "source": asdict(self.source),
            "tracker": asdict(self.tracker),
            "reconstruction": asdict(self.reconstruction),
            "animation": asdict(self.animation),
        }


# ------------------------------------------------------------------------------------ loading
def load_session(path) -> Session:
    """Read and validate a session file; raises :class:`SessionError` with one line."""
    path = Path(path)
    data = read_yaml(path, "session file")
    return parse_session(data, path=path)


def parse_session(data: Any, path: Path | None = None) -> Session:
    """Validate a session mapping (as loaded from YAML)."""
    return _Parser(path).session(data)


_TOP_KEYS = ("facecap_session", "name", "camera", "views", "markers", "head", "rulers",
             "source", "tracker", "reconstruction", "animation")
_HEX = re.compile(r"^#?([0-9a-fA-F]{6})$")


class _Parser:
    def __init__(self, path: Path | None):
        self.path = path
        self.where = str(path) if path is not None else "session"

    # -- helpers -------------------------------------------------------------------------------
    def fail(self, key: str, problem: str):
        """Raise the one-line error; quoted values are cut to about
        :data:`~facecap_common.yamlfile.MAX_QUOTE_CHARS` characters (``_r``), and so is the key
        path and, as a last guard, the problem."""
        problem = shorten(problem, 4 * MAX_QUOTE_CHARS)
        key = shorten(key, 2 * MAX_QUOTE_CHARS)
        raise SessionError(f"{self.where}: {key}: {problem}" if key else f"{self.where}: {problem}")

    def mapping(self, value, key: str, allowed=None, required=()) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"expected a mapping, got {_kind(value)}")
        for k in required:
            if k not in value:
                self.fail(_join(key, k), "missing (required)")
        if allowed is not None:
            for k in value:
                if k not in allowed:
                    name = shorten(str(k))
                    hint = difflib.get_close_matches(name, allowed, n=1)
                    self.fail(_join(key, name), "unknown key"
                              + (f" (did you mean '{hint[0]}'?)" if hint else
                                 f" (allowed: {', '.join(allowed)})"))
        return value

    def number(self, value, key: str, *, positive=False, minimum=None, integer=False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (integer and not isinstance(value, int)):
            self.fail(key, f"expected {'an integer' if integer else 'a number'}, "
                           f"got {_r(value)}")
        if not np.isfinite(value):
            self.fail(key, f"expected a finite number, got {_r(value)}")
        if positive and value <= 0:
            self.fail(key, f"must be > 0, got {_r(value)}")
        if minimum is not None and value < minimum:
            self.fail(key, f"must be >= {minimum}, got {_r(value)}")
        return value

    def string(self, value, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"expected a non-empty string, got {_r(value)}")
        return value

    def point(self, value, key: str) -> tuple[float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            self.fail(key, f"expected [x, y] pixels, got {_r(value)}")
        return (float(self.number(value[0], key + "[0]")), float(self.number(value[1], key + "[1]")))

    # -- sections ------------------------------------------------------------------------------
    def session(self, data) -> Session:
        if data is None:
            self.fail("", "file is empty")
        d = self.mapping(data, "", _TOP_KEYS, required=("facecap_session", "camera", "views",
                                                         "markers", "head"))
        version = d["facecap_session"]
        if version != FORMAT_VERSION:
            self.fail("facecap_session", f"unsupported format version {_r(version)} "
                                         f"(this facecap reads version {FORMAT_VERSION})")
        camera, frame_id, camera_info_path = self.camera(d["camera"])
        views = self.views(d["views"], camera)
        markers = self.markers(d["markers"], views)
        names = [m.name for m in markers]
        rigid = self.head(d["head"], names)
        rulers = self.rulers(d.get("rulers", []), names)
        return Session(
            path=self.path, name=self.string(d.get("name", self.path.stem if self.path else
                                                   "session"), "name"),
            camera=camera, camera_frame_id=frame_id, camera_info_path=camera_info_path,
            views=views, markers=markers, rigid_markers=rigid, rulers=rulers,
            source=self.source(d.get("source", {})),
            tracker=self.params(d.get("tracker", {}), "tracker", TrackerConfig),
            reconstruction=self.params(d.get("reconstruction", {}), "reconstruction",
                                       ReconstructionConfig),
            animation=self.params(d.get("animation", {}), "animation", AnimationConfig))

    def camera(self, value):
        inline = ("width", "height", "fx", "fy", "cx", "cy", "distortion")
        c = self.mapping(value, "camera", ("camera_info", "frame_id") + inline)
        frame_id = self.string(c.get("frame_id", "facecap_camera_optical"), "camera.frame_id")
        if "camera_info" in c:
            extra = [k for k in inline if k in c]
            if extra:
                self.fail(f"camera.{extra[0]}", "give either camera_info or inline intrinsics, "
                                                "not both")
            ref = self.string(c["camera_info"], "camera.camera_info")
            p = Path(ref).expanduser()
            if not p.is_absolute() and self.path is not None:
                p = self.path.parent / p
            if not p.exists():
                self.fail("camera.camera_info", f"file not found: {p}")
            try:
                return CameraIntrinsics.load(p), frame_id, p
            except SessionError as e:
                self.fail("camera.camera_info", str(e))
        missing = [k for k in inline[:6] if k not in c]
        if missing:
            self.fail(f"camera.{missing[0]}", "missing (give camera_info: FILE or inline "
                                              "width, height, fx, fy, cx, cy)")
        w = int(self.number(c["width"], "camera.width", positive=True, integer=True))
        h = int(self.number(c["height"], "camera.height", positive=True, integer=True))
        f = [float(self.number(c[k], f"camera.{k}", positive=k in ("fx", "fy")))
             for k in ("fx", "fy", "cx", "cy")]
        dist = c.get("distortion", [0.0] * 5)
        if not isinstance(dist, list) or len(dist) not in (4, 5, 8, 12, 14):
            self.fail("camera.distortion", f"expected a list of 4, 5, 8, 12 or 14 numbers, "
                                           f"got {_r(dist)}")
        D = [float(self.number(v, f"camera.distortion[{i}]")) for i, v in enumerate(dist)]
        problem = unsupported_distortion("plumb_bob", D)
        if problem:
            self.fail("camera.distortion", problem)
        return CameraIntrinsics.from_focal(w, h, *f, D=D), frame_id, None

    def views(self, value, camera: CameraIntrinsics) -> dict[str, np.ndarray]:
        v = self.mapping(value, "views", VIEWS, required=("front",))
        if not any(m in v for m in VIEWS[1:]):
            self.fail("views", "at least one mirror view (mirror_left or mirror_right) is needed")
        out = {}
        for name in VIEWS:
            if name not in v:
                continue
            key = f"views.{name}"
            poly = self.mapping(v[name], key, ("polygon",), required=("polygon",))["polygon"]
            if not isinstance(poly, list) or len(poly) < 3:
                self.fail(f"{key}.polygon", "expected a list of at least 3 [x, y] points")
            pts = np.array([self.point(p, f"{key}.polygon[{i}]") for i, p in enumerate(poly)])
            if abs(_polygon_area(pts)) < 1.0:
                self.fail(f"{key}.polygon", "polygon has no area")
            out[name] = pts
        return out

    def markers(self, value, views) -> tuple[MarkerSpec, ...]:
        if not isinstance(value, list) or not value:
            self.fail("markers", f"expected a non-empty list of markers, got {_kind(value)}")
        seen: set[str] = set()
        out = []
        for i, item in enumerate(value):
            key = f"markers[{i}]"
            m = self.mapping(item, key, ("name", "region", "colour", "initial"),
                             required=("name", "region", "colour", "initial"))
            name = self.string(m["name"], f"{key}.name")
            key = f"markers[{i}] ({shorten(name, MAX_QUOTE_CHARS // 2)})"
            if name in seen:
                self.fail(f"{key}.name", "duplicate marker name")
            seen.add(name)
            region = m["region"]
            if region not in MARKER_REGIONS:
                hint = difflib.get_close_matches(shorten(str(region)), MARKER_REGIONS, n=1)
                self.fail(f"{key}.region", f"unknown region {_r(region)}"
                          + (f" (did you mean '{hint[0]}'?)" if hint else
                             f" (one of {', '.join(MARKER_REGIONS)})"))
            init = self.mapping(m["initial"], f"{key}.initial", tuple(views))
            if not init:
                self.fail(f"{key}.initial", "the marker must be placed in at least one view")
            initial = {}
            for view, uv in init.items():
                p = self.point(uv, f"{key}.initial.{view}")
                if not _inside(views[view], p):
                    self.fail(f"{key}.initial.{view}", f"({p[0]:.1f}, {p[1]:.1f}) lies outside "
                                                       f"the {view} view polygon")
                initial[view] = p
            out.append(MarkerSpec(name, region, self.colour(m["colour"], f"{key}.colour"),
                                  initial))
        return tuple(out)

    def colour(self, value, key: str) -> tuple[int, int, int]:
        if isinstance(value, str) and _HEX.match(value):
            h = _HEX.match(value).group(1)
            return (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))
        if isinstance(value, list) and len(value) == 3 and all(
                isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value):
            return tuple(value)
        self.fail(key, f"expected '#rrggbb' or [r, g, b] (0-255), got {_r(value)}")

    def head(self, value, names) -> tuple[str, ...]:
        h = self.mapping(value, "head", ("rigid_markers",), required=("rigid_markers",))
        rigid = h["rigid_markers"]
        if not isinstance(rigid, list) or len(rigid) < 3:
            self.fail("head.rigid_markers", "need at least 3 marker names (a rigid body, "
                                            "paper section 4.2)")
        for i, n in enumerate(rigid):
            if n not in names:
                self.fail(f"head.rigid_markers[{i}]", f"no marker named {_r(n)}")
        if len(set(rigid)) != len(rigid):
            self.fail("head.rigid_markers", "names must be distinct")
        return tuple(rigid)

    def rulers(self, value, names) -> tuple[Ruler, ...]:
        if not isinstance(value, list):
            self.fail("rulers", f"expected a list, got {_kind(value)}")
        out = []
        for i, item in enumerate(value):
            key = f"rulers[{i}]"
            r = self.mapping(item, key, ("markers", "length_mm"), required=("markers", "length_mm"))
            pair = r["markers"]
            if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
                self.fail(f"{key}.markers", f"expected two distinct marker names, "
                                            f"got {_r(pair)}")
            for j, n in enumerate(pair):
                if n not in names:
                    self.fail(f"{key}.markers[{j}]", f"no marker named {_r(n)}")
            out.append(Ruler((pair[0], pair[1]),
                             float(self.number(r["length_mm"], f"{key}.length_mm", positive=True))))
        return tuple(out)

    def source(self, value) -> SourceConfig:
        s = self.mapping(value, "source", [f.name for f in fields(SourceConfig)])
        uri = s.get("uri")
        if isinstance(uri, bool) or (uri is not None and not isinstance(uri, (str, int))):
            self.fail("source.uri", f"expected a path, device or index, got {_r(uri)}")
        if isinstance(uri, str) and self.path is not None and not uri.isdigit() \
                and not uri.startswith("/dev/") and not Path(uri).is_absolute():
            uri = str(self.path.parent / uri)  # a file or folder beside the session
        return SourceConfig(
            uri=None if uri is None else str(uri),
            rate=parse_rate(s.get("rate", "realtime"), where=f"{self.where}: source.rate"),
            loop=self.boolean(s.get("loop", False), "source.loop"),
            start_frame=int(self.number(s.get("start_frame", 0), "source.start_frame",
                                        minimum=0, integer=True)))

    def boolean(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {_r(value)}")
        return value

    def params(self, value, section: str, cls):
        if value is None:
            value = {}
        names = [f.name for f in fields(cls)]
        p = self.mapping(value, section, names)
        defaults = cls()
        out = {}
        for f in fields(cls):
            if f.name not in p:
                continue
            default = getattr(defaults, f.name)
            key = f"{section}.{f.name}"
            if isinstance(default, bool):
                out[f.name] = self.boolean(p[f.name], key)
                continue
            if isinstance(default, str):
                choices = getattr(cls, "CHOICES", {}).get(f.name)
                value = p[f.name]
                if not isinstance(value, str) or (choices and value not in choices):
                    self.fail(key, f"expected {' or '.join(choices) if choices else 'a string'}"
                                   f", got {value!r}")
                out[f.name] = value
                continue
            integer = isinstance(default, int) and not isinstance(default, bool)
            out[f.name] = self.number(p[f.name], f"{section}.{f.name}", integer=integer,
                                      minimum=0)
            if not integer:
                out[f.name] = float(out[f.name])
        return cls(**out)


def parse_rate(value, where: str = "rate") -> str | float:
    """``realtime``, ``max`` or a positive frame rate in Hz (a number or a numeric string)."""
    if isinstance(value, str) and value.strip().lower() in RATE_WORDS:
        return value.strip().lower()
    try:
        hz = float(value)
    except (TypeError, ValueError):
        raise SessionError(f"{where}: expected realtime, max or a rate in Hz, "
                           f"got {_r(value)}") from None
    if not np.isfinite(hz) or hz <= 0 or isinstance(value, bool):
        raise SessionError(f"{where}: a rate in Hz must be a positive number, got {_r(value)}")
    return hz


def _join(key: str, sub: str) -> str:
    return f"{key}.{sub}" if key else sub


def _kind(value) -> str:
    return "nothing" if value is None else type(value).__name__


def _polygon_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _inside(poly: np.ndarray, p) -> bool:
    """Point in polygon (even-odd rule), points on the boundary count as inside."""
    import cv2

    return cv2.pointPolygonTest(poly.astype(np.float32), (float(p[0]), float(p[1])), False) >= 0
