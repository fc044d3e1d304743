"""Ground truth of the synthetic rig for the geometry tests (shared helpers, no tests here)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from facecap_common.session import parse_session
from facecap_common.stages import Markers2D
from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import PRESETS, SimConfig


@lru_cache(maxsize=4)
def simulator(preset: str = "default", distortion: bool = False, facial: bool = True,
              rigid: bool = True) -> Simulator:
    from dataclasses import replace
    cfg: SimConfig = PRESETS[preset]
    cfg = replace(cfg, distortion=distortion,
                  motion=replace(cfg.motion, facial=facial, rigid=rigid))
    return Simulator(cfg)


def session_for(sim: Simulator, **reconstruction):
    """The rig's session with the camera inline (no camera_info file needed)."""
    d = session_dict(sim, sim.truth(0), "camera_info.yaml")
    cam = sim.rig.camera
    d["camera"] = {"width": cam.width, "height": cam.height, "fx": float(cam.K[0, 0]),
                   "fy": float(cam.K[1, 1]), "cx": float(cam.K[0, 2]), "cy": float(cam.K[1, 2]),
                   "distortion": [float(v) for v in cam.D]}
    d["reconstruction"] = dict(reconstruction)
    return parse_session(d)


@lru_cache(maxsize=16)
def truths(sim: Simulator, frames: tuple):
    return [sim.truth(i) for i in frames]


def observations(sim: Simulator, frames, sigma_px: float = 0.0, seed: int = 0):
    """(F, V, N, 2) raw pixels (NaN where not visible) with Gaussian noise, and (F, N, 3) truth
    in metres."""
    T = truths(sim, tuple(frames))
    uv = np.stack([np.where(t.visible[..., None], t.uv, np.nan) for t in T])
    uv = uv + np.random.default_rng(seed).normal(0.0, sigma_px, uv.shape)
    return uv, np.stack([t.X for t in T]) / 1000.0


def markers_2d(sim: Simulator, frames, sigma_px: float = 0.0, seed: int = 0):
    uv, _ = observations(sim, frames, sigma_px, seed)
    T = truths(sim, tuple(frames))
    return [Markers2D.from_truth(u, t.visible, frame=f, stamp_ns=sim.stamp_ns(f))
            for f, u, t in zip(frames, uv, T)]


def rms_mm(a: np.ndarray, b: np.ndarray) -> float:
    """RMS 3D distance (mm) over the points finite in both (metres in)."""
    d = np.linalg.norm(a - b, axis=-1)
    return 1000.0 * float(np.sqrt(np.nanmean(d * d)))


def bag_truth_3d(bag, n_markers: int) -> dict[int, np.ndarray]:
    """The ground-truth 3D markers a sim bag records (``/facecap/ground_truth/markers_3d``), by
    header stamp (ns): (n_markers, 3) metres, NaN where the truth has no point."""
    from facecap_common.bag import BagReader
    from facecap_common.wire.markers import markers_3d_from_msg

    truth = {}
    for _, msg, _, _ in BagReader(bag).messages(topics=["/facecap/ground_truth/markers_3d"]):
        q = markers_3d_from_msg(msg)
        X = np.full((n_markers, 3), np.nan)
        X[q["marker"].astype(int)] = np.stack([q["x"], q["y"], q["z"]], 1)
        truth[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = X
    return truth
