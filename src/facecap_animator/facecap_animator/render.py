"""A small software rasteriser for pictures of the face mesh (docs, tests): flat Lambert shading,
painter's algorithm with OpenCV polygon filling, supersampled.

The camera looks at the head frame's origin from the front (from -z; the head frame has the
camera's axes at the neutral frame, so x is right and y is down in the picture), optionally turned
about the vertical axis by ``yaw_deg``. Back faces (the inside of the head seen through the open
mouth) are drawn dark, which is what an open mouth looks like.
"""
from __future__ import annotations

import cv2
import numpy as np

LIGHT_DIR = np.array([-0.35, -0.45, -0.82])     # toward the light: up-left, in front
AMBIENT = 0.28
INSIDE_RGB = np.array([0.22, 0.06, 0.07])       # the inside of the mouth (back faces)
BACKGROUND_RGB = (0.93, 0.93, 0.95)
SUPERSAMPLE = 3
FOCAL_PER_WIDTH = 2.6                           # default focal length / image width: a head fills
#:                                                the picture from 0.75 m
_SHIFT = 4                                      # fixed-point bits of cv2.fillConvexPoly


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def render_mesh(vertices_m: np.ndarray, triangles: np.ndarray, colours: np.ndarray,
                size: tuple[int, int] = (480, 560), distance_m: float = 0.75,
                focal_px: float | None = None, yaw_deg: float = 0.0,
                centre_m=(0.0, 0.0, -0.03)) -> np.ndarray:
    """Render a mesh: vertices (V, 3) head frame (m), triangles (T, 3), colours (V, 3) RGB in
    [0, 1]; returns a (H, W, 3) uint8 BGR image of ``size`` (W, H)."""
    W, H = size
    ss = SUPERSAMPLE
    f = (focal_px if focal_px is not None else FOCAL_PER_WIDTH * W) * ss
    R = _rot_y(yaw_deg)
    P = (np.asarray(vertices_m, float) - centre_m) @ R.T
    P[:, 2] += distance_m                      # camera at z = -distance looking along +z
    uv = np.stack([f * P[:, 0] / P[:, 2] + W * ss / 2, f * P[:, 1] / P[:, 2] + H * ss / 2], 1)
    tri = np.asarray(triangles)
    a, b, c = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    centre = (a + b + c) / 3
    facing = np.einsum("ij,ij->i", n, centre) < 0        # toward the camera
    light = LIGHT_DIR / np.linalg.norm(LIGHT_DIR)
    lambert = np.clip(np.abs(n @ light) * np.where(facing, np.sign(n @ light), 1.0), 0, 1)
    albedo = np.asarray(colours, float)[tri].mean(axis=1)
    shade = albedo * (AMBIENT + (1 - AMBIENT) * lambert[:, None])
    shade[~facing] = INSIDE_RGB * (0.6 + 0.4 * lambert[~facing, None])
    order = np.argsort(-centre[:, 2])                   # far to near
    img = np.empty((H * ss, W * ss, 3), np.uint8)
    img[:] = np.array(BACKGROUND_RGB[::-1]) * 255
    pts = np.rint(uv[tri] * (1 << _SHIFT)).astype(np.int32)
    bgr = np.rint(shade[:, ::-1] * 255).astype(int)
    for k in order:
        cv2.fillConvexPoly(img, pts[k], bgr[k].tolist(), lineType=cv2.LINE_8, shift=_SHIFT)
    return cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)


def render_model(model, vertices_m: np.ndarray | None = None, **kw) -> np.ndarray:
    """Render a :class:`~.face_model.FaceModel` (optionally with deformed vertices (V, 3))."""
    V = model.vertices if vertices_m is None else vertices_m
    return render_mesh(V, model.triangles, model.colours, **kw)


# ------------------------------------------------------------------ pictures of the rig's faces
def rig_pictures(out_dir, ground_truth=None, size=(420, 520)) -> dict:
    """Render the generic model driven by the synthetic rig's ground-truth facial motion
    (``facial_displacement_mm``, ``neutral_head_mm`` and ``facial_weights`` of a
    ``ground_truth.npz``; default: the default rig's 150 frames): the neutral face, the frame of
    widest jaw opening ('a'), of most lip rounding ('u'), and a blink. Writes PNGs into
    ``out_dir``; returns {name: (frame, path)}."""
    from pathlib import Path

    from facecap_common.session import FACE_REGIONS, AnimationConfig
    from facecap_common.stages import FacialMotion

    from .animator import Animator
    from .attach import attach_markers
    from .face_model import generic_model

    if ground_truth is None:
        from facecap_sim.capture import Simulator
        from facecap_sim.config import SimConfig

        sim = Simulator(SimConfig())
        F = sim.cfg.frames
        gt = {"facial_weights": np.array([sim.motion.weights(i / sim.fps) for i in range(F)]),
              "facial_displacement_mm": np.array([sim.motion.displacement(i / sim.fps)
                                                  for i in range(F)]),
              "neutral_head_mm": sim.rig.head.neutral, "marker_names": sim.rig.head.names,
              "marker_regions": sim.rig.head.regions,
              "stamps_ns": np.array([sim.stamp_ns(i) for i in range(F)])}
    else:
        with np.load(ground_truth) as z:
            gt = {k: z[k] for k in z.files}
    n = len(gt["neutral_head_mm"])
    regions = [str(r) for r in gt["marker_regions"][:n]]
    names = [str(r) for r in gt["marker_names"][:n]]
    neutral = gt["neutral_head_mm"] / 1000.0
    model = generic_model()
    att = attach_markers(model, neutral, regions, names)
    an = Animator(model, att, AnimationConfig(blink_period_s=0.0))
    w = gt["facial_weights"]
    frames = {"neutral": 0, "jaw_open_a": int(np.argmax(w[:, 0])),
              "lip_round_u": int(np.argmax(w[:, 1]))}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, f in frames.items():
        xyz = neutral + gt["facial_displacement_mm"][f] / 1000.0
        mesh = an.update(FacialMotion(f, int(gt["stamps_ns"][f]), xyz, neutral))
        path = out / f"face_{name}.png"
        cv2.imwrite(str(path), np.hstack([render_model(model, mesh.vertices_m, size=size),
                                          render_model(model, mesh.vertices_m, size=size,
                                                       yaw_deg=35.0)]))
        written[name] = (f, path)
    ctrl = an.control_displacements(FacialMotion(0, int(gt["stamps_ns"][0]) + 1, neutral,
                                                 neutral))
    path = out / "face_blink.png"
    cv2.imwrite(str(path), np.hstack([render_model(model, an.deform(ctrl, c), size=size)
                                      for c in (0.0, 0.5, 1.0)]))
    written["blink"] = (0, path)
    col = np.array([_REGION_RGB[FACE_REGIONS[r]] for r in model.region])
    path = out / "face_regions.png"
    cv2.imwrite(str(path), np.hstack([render_mesh(model.vertices, model.triangles, col,
                                                  size=size, yaw_deg=y) for y in (0.0, 35.0)]))
    written["regions"] = (0, path)
    return written


_REGION_RGB = {"jaw": (0.55, 0.55, 0.85), "lower_mouth": (0.95, 0.75, 0.35),
               "lower_lip": (0.85, 0.25, 0.25), "upper_lip": (0.95, 0.45, 0.55),
               "upper_mouth": (0.60, 0.85, 0.45), "left_cheek": (0.45, 0.75, 0.90),
               "right_cheek": (0.30, 0.60, 0.80), "nose": (0.90, 0.90, 0.40),
               "left_eye": (0.70, 0.50, 0.90), "right_eye": (0.55, 0.40, 0.80),
               "forehead": (0.80, 0.80, 0.80)}


def main(argv=None) -> int:
    """``python -m facecap_animator.render --out docs``: the pictures of docs/animation.md."""
    import argparse

    ap = argparse.ArgumentParser(description=rig_pictures.__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="docs", help="folder for the PNGs")
    ap.add_argument("--ground-truth", help="a rig's ground_truth.npz (default: the default rig)")
    args = ap.parse_args(argv)
    for name, (frame, path) in rig_pictures(args.out, args.ground_truth).items():
        print(f"{path}: {name} (frame {frame})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
