"""Orchestration of a synthetic capture and its output files.

``simulate(cfg, out_dir)`` writes, in ``out_dir``:

- ``capture.mkv``      the video (FFV1, lossless: the artefacts are the configured ones only)
- ``session.yaml``     the session file a user would write for it (docs/session.example.yaml),
                       with initial marker positions carrying a small user click error
- ``camera_info.yaml`` the intrinsics (ROS camera_info YAML)
- ``ground_truth.npz`` per-frame truth, see :data:`GROUND_TRUTH_ARRAYS`
- ``markers_3d.csv``   ``frame,stamp_ns,marker,x_mm,y_mm,z_mm`` (camera optical frame), the
                       format of ``facecap process`` so the two can be diffed
and optionally an image folder (PNG per frame). Other outputs (the MCAP bag of
``facecap_bringup.sim_bag``) are *frame sinks* that :func:`simulate` feeds, so this package
needs no ROS messages: objects with ``write_frame(stamp_ns, image, truth)`` per frame, then
``write_session(session)`` once with the self-contained session mapping (camera inline, no
source: :func:`session_dict` with ``camera_info_name=None, source_uri=None``), then ``close()``
(also after an error).
"""
from __future__ import annotations

import io
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from facecap_common.csvfiles import Points3DWriter
from facecap_common.errors import FacecapError
from facecap_common.topics import CAMERA_FRAME
from facecap_common.session import VIEWS

from . import artefacts
from .config import SimConfig
from .motion import ACTIONS, make_motion
from .render import render
from .rig import Rig, build_rig
from .scene import Scene, make_scene
from .truth import views_truth

STAMP0_NS = 1_767_225_600 * 1_000_000_000      # 2026-01-01T00:00:00Z: first frame stamp
VIDEO_NAME = "capture.mkv"
VIDEO_FOURCC = "FFV1"

GROUND_TRUTH_ARRAYS = {
    "frame": "(F,) int64 frame index",
    "stamps_ns": "(F,) int64 frame stamps (ns); with interlace, the even field's instant",
    "field_offset_ns": "() int64 delay of the odd rows (0 without interlace)",
    "markers_3d_m": "(F, N, 3) float64 marker positions, camera optical frame, metres",
    "head_R": "(F, 3, 3) float64 head pose rotation, head frame -> camera frame",
    "head_t_m": "(F, 3) float64 head pose translation (metres); frame 0: R = I",
    "uv": "(F, 3, N, 2) float64 raw (distorted) pixel position per view (VIEWS order)",
    "visible": "(F, 3, N) bool visible in that view",
    "occluded": "(F, 3, N) bool hidden by the occlusion artefact (finger) in that view",
    "glare": "(F, 3, N) bool under the specular glare core (still counted visible)",
    "view_angle_deg": "(F, 3, N) float64 angle between the marker's normal and its direction "
                      "to the (virtual) camera of the view: 0 facing it, 90 edge-on (beads: 0)",
    "facial_weights": "(F, 4) float64 motion activations in [0, 1] of ACTIONS (jaw_open, "
                      "lip_round, smile, brow_raise): the facial motion is their weighted sum "
                      "of per-marker bases; the blendshape bench correlates its output with "
                      "these",
    "facial_displacement_mm": "(F, N, 3) float64 facial motion in the head frame (mm)",
    "neutral_head_mm": "(N, 3) float64 neutral marker positions in the head frame (mm)",
    "mirror_planes": "(2, 4) float64 (a, b, c, d): u . x = d, |u| = 1, c < 0, d in metres; "
                     "rows mirror_left, mirror_right",
    "K": "(3, 3) float64 camera matrix", "D": "(5,) float64 plumb_bob distortion",
    "image_size": "(2,) int64 width, height",
    "marker_names": "(N,) str", "marker_regions": "(N,) str", "views": "(3,) str",
    "actions": "(4,) str names of the facial_weights columns", "fps": "() float64",
    "rig_name": "() str the rig preset (RigConfig.name, facecap sim --rig)",
}


class SimError(FacecapError):
    """The synthetic capture cannot be written (bad option or output path)."""


@dataclass
class FrameTruth:
    """Ground truth of one frame: X (N, 3) mm camera frame, R (3, 3), t (3,) mm, uv (3, N, 2),
    visible / occluded / glare (3, N) bool, weights (4,) activations of ACTIONS, displacement
    (N_head, 3) mm, view_angle (3, N) degrees (see :data:`GROUND_TRUTH_ARRAYS`)."""

    X: np.ndarray
    R: np.ndarray
    t: np.ndarray
    uv: np.ndarray
    visible: np.ndarray
    occluded: np.ndarray
    glare: np.ndarray
    weights: np.ndarray
    displacement: np.ndarray
    view_angle: np.ndarray


class Simulator:
    """Renders the frames of one capture configuration (pure numpy/OpenCV)."""

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        self.rig: Rig = build_rig(cfg.rig, distortion=cfg.distortion)
        self.motion = make_motion(self.rig.head, cfg.motion, self.rig.head_origin, cfg.seed)
        head = self.rig.head
        lips = np.array([g in ("lip_contour", "lip_surface") for g in head.groups])
        self.mouth_centre = head.neutral[lips].mean(axis=0)
        fps = cfg.motion.fps
        self.fps = fps
        face = ~head.rigid
        X0 = head.neutral[face] + self.rig.head_origin
        uv0 = self.rig.project(X0)
        self._face_px = uv0.mean(axis=0)
        self._face_radius_px = float(np.linalg.norm(uv0 - self._face_px, axis=1).max())

    def stamp_ns(self, frame: int) -> int:
        return STAMP0_NS + int(round(frame * 1e9 / self.fps))

    def scene(self, frame: float, occluder: bool = True) -> Scene:
        """The scene at (possibly fractional) frame index ``frame``."""
        t_s = frame / self.fps
        R, t = self.motion.pose(t_s)
        occ = artefacts.finger(self.cfg.artefacts, frame, self.fps, self.mouth_centre, R, t) \
            if occluder else ()
        return make_scene(self.rig, R, t, self.motion.displacement(t_s), occ)

    def truth(self, frame: int) -> FrameTruth:
        sc = self.scene(frame)
        uv, vis = views_truth(sc, self.rig)
        occluded = np.zeros_like(vis)
        if sc.occluders:
            _, vis_clear = views_truth(self.scene(frame, occluder=False), self.rig)
            occluded = vis_clear & ~vis
        glare = np.zeros_like(vis)
        if self.cfg.artefacts.glare:
            c = self._glare_centre(frame)
            glare[0] = np.linalg.norm(uv[0] - c, axis=1) <= self.cfg.artefacts.glare_radius_px
        t_s = frame / self.fps
        return FrameTruth(sc.markers, sc.R, sc.t, uv, vis, occluded, glare,
                          self.motion.weights(t_s), self.motion.displacement(t_s),
                          view_angles(sc, self.rig))

    def _glare_centre(self, frame: int) -> np.ndarray:
        return artefacts.glare_centre(self.cfg.artefacts, frame, self.fps, self.cfg.seed,
                                      self._face_px, self._face_radius_px)

    def image(self, frame: int) -> np.ndarray:
        """The camera image (H, W, 3) uint8 BGR of frame ``frame``, artefacts applied."""
        a = self.cfg.artefacts
        if a.interlace:
            img = artefacts.interlace(render(self.scene(frame), self.rig, rows=slice(0, None, 2)),
                                      render(self.scene(frame + 0.5), self.rig,
                                             rows=slice(1, None, 2)))
        else:
            img = render(self.scene(frame), self.rig)
        if a.glare:
            img = artefacts.add_glare(img, self._glare_centre(frame), a.glare_radius_px)
        u8 = np.rint(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
        if a.noise:
            u8 = artefacts.add_noise(u8, a.noise_sigma_dn, self.cfg.seed, frame)
        if a.jpeg:
            u8 = artefacts.jpeg_roundtrip(u8, a.jpeg_quality)
        return u8


def view_angles(scene: Scene, rig: Rig) -> np.ndarray:
    """(3, N) degrees between each marker's disc normal and its direction to the (virtual)
    camera of each view (0: facing the camera, 90: edge-on; over 90: seen from behind)."""
    out = np.empty((len(VIEWS), len(scene.markers)))
    for v in range(len(VIEWS)):
        centres, normals = scene.marker_discs(v, rig.mirrors)
        cos = -np.einsum("ij,ij->i", normals, centres) / np.linalg.norm(centres, axis=1)
        out[v] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def _hex(bgr) -> str:
    b, g, r = (int(v) for v in bgr)
    return f"#{r:02x}{g:02x}{b:02x}"


def _camera_inline(rig: Rig) -> dict:
    """The session's ``camera`` section with the intrinsics inline (no camera_info file)."""
    K = rig.K
    return {"width": int(rig.camera.width), "height": int(rig.camera.height),
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
            "cy": float(K[1, 2]), "distortion": [float(v) for v in rig.D],
            "frame_id": CAMERA_FRAME}


def session_dict(sim: Simulator, truth0: FrameTruth, camera_info_name: str | None,
                 source_uri: str | None = VIDEO_NAME) -> dict:
    """The session file for the capture (docs/session.example.yaml), with the initial positions
    a user would click in frame 0: the truth plus ``click_sigma_px`` Gaussian error.

    ``camera_info_name``: the camera_info file the session names, or ``None`` for the camera
    inline; ``source_uri``: the source it names, or ``None`` for none (a bag's own session)."""
    rig = sim.rig
    rng = np.random.default_rng([sim.cfg.seed, 0x636c69])       # click stream ("cli")
    markers = []
    for i, name in enumerate(rig.marker_names):
        initial = {}
        for v, view in enumerate(VIEWS):
            if truth0.visible[v, i]:
                uv = truth0.uv[v, i] + rng.normal(0, rig.cfg.click_sigma_px, 2)
                initial[view] = [round(float(uv[0]), 1), round(float(uv[1]), 1)]
        markers.append({"name": name, "region": rig.marker_regions[i],
                        "colour": _hex(rig.marker_colours[i]), "initial": initial})
    polys = rig.view_polygons()
    return {
        "facecap_session": 1,
        "name": f"sim-seed{sim.cfg.seed}",
        "camera": ({"camera_info": camera_info_name, "frame_id": CAMERA_FRAME}
                   if camera_info_name is not None else _camera_inline(rig)),
        "views": {v: {"polygon": [[float(x), float(y)] for x, y in polys[v]]} for v in VIEWS},
        "markers": markers,
        "head": {"rigid_markers": [n for n, r in zip(rig.head.names, rig.head.rigid) if r]},
        "rulers": [{"markers": ["ruler_left", "ruler_centre"],
                    "length_mm": float(rig.cfg.ruler_spacing_mm)},
                   {"markers": ["ruler_centre", "ruler_right"],
                    "length_mm": float(rig.cfg.ruler_spacing_mm)},
                   # the outer pair too: a mirror that sees the centre dot edge-on still scales
                   {"markers": ["ruler_left", "ruler_right"],
                    "length_mm": 2.0 * float(rig.cfg.ruler_spacing_mm)}],
        "source": ({"uri": source_uri} if source_uri is not None else {})
        | {"rate": "realtime", "loop": False, "start_frame": 0},
        # the rig's camera is interlaced like the paper's DV camera: say so to the tracker
        "tracker": {"interlace": 1} if sim.cfg.artefacts.interlace else {},
        "reconstruction": {},
        "animation": {},
    }


def session_text(session: dict, header: str = "") -> str:
    """The YAML text of a session mapping, after the ``# ...`` comment lines of ``header``."""
    return header + yaml.safe_dump(session, sort_keys=False, default_flow_style=None, width=100)


#: The files :func:`simulate` writes in its output folder (checked before a run overwrites any).
OUTPUT_NAMES = (VIDEO_NAME, "session.yaml", "camera_info.yaml", "ground_truth.npz",
                "markers_3d.csv")


def frame_png_name(frame: int) -> str:
    """Name of frame ``frame``'s PNG in the optional frames folder."""
    return f"frame_{frame:06d}.png"


def save_npz_deterministic(path: Path, arrays: dict) -> None:
    """Like ``np.savez_compressed`` but with fixed zip timestamps, so equal arrays give equal
    bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def simulate(cfg: SimConfig, out_dir, frames_dir=None, sinks=(), log=None) -> dict:
    """Render the capture of ``cfg`` and write every output file; returns a summary dict
    (frames, ms_per_frame, paths)."""
    if cfg.frames < 1:
        raise SimError(f"--frames must be at least 1, got {cfg.frames}")
    if cfg.motion.fps <= 0:
        raise SimError(f"--fps must be positive, got {cfg.motion.fps}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SimError(f"{out}: cannot create output directory ({e.strerror})") from None
    if frames_dir is not None:
        frames_dir = Path(frames_dir)
        try:
            frames_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SimError(f"{frames_dir}: cannot create frames directory ({e.strerror})") \
                from None
    sim = Simulator(cfg)
    rig = sim.rig
    video_path = out / VIDEO_NAME
    writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*VIDEO_FOURCC),
                             float(sim.fps), (rig.camera.width, rig.camera.height))
    if not writer.isOpened():
        raise SimError(f"{video_path}: cannot open an {VIDEO_FOURCC} video writer")
    truths, stamps, render_s = [], [], 0.0
    try:
        for i in range(cfg.frames):
            t0 = time.perf_counter()
            img = sim.image(i)
            render_s += time.perf_counter() - t0
            tr = sim.truth(i)
            stamp = sim.stamp_ns(i)
            writer.write(img)
            if frames_dir is not None:
                png = frames_dir / frame_png_name(i)
                if not cv2.imwrite(str(png), img):
                    raise SimError(f"{png}: cannot write frame")
            for sink in sinks:
                sink.write_frame(stamp, img, tr)
            truths.append(tr)
            stamps.append(stamp)
            if log is not None and (i % 25 == 0 or i == cfg.frames - 1):
                log(f"frame {i + 1}/{cfg.frames}")
        if sinks:
            carried = session_dict(sim, truths[0], camera_info_name=None, source_uri=None)
            for sink in sinks:
                sink.write_session(carried)
    finally:
        writer.release()
        for sink in sinks:
            sink.close()

    names = rig.marker_names
    X_mm = np.stack([t.X for t in truths])
    field_offset = int(round(0.5e9 / sim.fps)) if cfg.artefacts.interlace else 0
    arrays = {
        "frame": np.arange(cfg.frames, dtype=np.int64),
        "stamps_ns": np.array(stamps, np.int64),
        "field_offset_ns": np.int64(field_offset),
        "markers_3d_m": X_mm / 1000.0,
        "head_R": np.stack([t.R for t in truths]),
        "head_t_m": np.stack([t.t for t in truths]) / 1000.0,
        "uv": np.stack([t.uv for t in truths]),
        "visible": np.stack([t.visible for t in truths]),
        "occluded": np.stack([t.occluded for t in truths]),
        "glare": np.stack([t.glare for t in truths]),
        "view_angle_deg": np.stack([t.view_angle for t in truths]),
        "facial_weights": np.stack([t.weights for t in truths]),
        "facial_displacement_mm": np.stack([t.displacement for t in truths]),
        "neutral_head_mm": rig.head.neutral,
        "mirror_planes": np.array([np.append(m.u, m.d / 1000.0) for m in rig.mirrors]),
        "K": rig.K, "D": np.asarray(rig.D, float),
        "image_size": np.array([rig.camera.width, rig.camera.height], np.int64),
        "marker_names": np.array(names), "marker_regions": np.array(rig.marker_regions),
        "views": np.array(VIEWS), "actions": np.array(ACTIONS), "fps": np.float64(sim.fps),
        "rig_name": np.array(rig.cfg.name),
    }
    save_npz_deterministic(out / "ground_truth.npz", arrays)
    with Points3DWriter(out / "markers_3d.csv", names) as csv_3d:
        for i, (stamp, X) in enumerate(zip(stamps, X_mm)):
            csv_3d.write(i, stamp, X / 1000.0)
    rig.camera.save(out / "camera_info.yaml")
    session = session_dict(sim, truths[0], "camera_info.yaml")
    header = (f"# facecap session written by `facecap sim` (seed {cfg.seed}, {cfg.frames} frames)"
              f"\n# initial positions: ground truth of frame 0 plus a simulated click error\n")
    (out / "session.yaml").write_text(session_text(session, header))
    return {"frames": cfg.frames, "ms_per_frame": 1000.0 * render_s / cfg.frames,
            "out": str(out)}
