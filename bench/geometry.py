#!/usr/bin/env python3
"""Accuracy and speed of the geometry stage on the synthetic rig (paper section 4.3, fig. 6).

For every rig preset of ``facecap_sim.config.RIG_PRESETS``:

(a) RMS 3D error (camera frame, no registration) against the pixel noise sigma, for the
    paper's linear mirror method, the refined method (bundle adjustment + multi-view
    triangulation) and the general-purpose R, t route (findEssentialMat with OpenCV's default
    RANSAC, and with USAC_MAGSAC). Planes / poses from the first ``CAL_FRAMES`` frames, errors
    over the next ``EVAL_FRAMES`` frames with fresh noise; mean over ``--seeds`` noise draws.
(b) the same against the number of calibration points (markers of one frame, the ruler always
    among them) at sigma = 1 px.
(c) the head pose error (refined, sigma 0.5 px) and the per-frame time of the stage with the
    planes fixed (undistortion, triangulation, head pose).
(c') the head-pose table: the pose error of the rigid set of the paper (the four ear markers),
    with the reference shape refined over the frames (``HeadMotion(refine=True)``), and of a rig
    with rigid headband dots (``RigConfig.headband``), on the same reconstructed 3D points of
    each capture, and beside them the best a perfect per-frame method could reach (the
    Cramer-Rao bound of the pose from the rigid markers' images, :func:`pose_bound`)
    (``--only pose``: this table alone, in two minutes);
(d) the static dummy-head experiment of paper section 6: a motionless head rendered with the
    camera artefacts, dots measured in the images (facecap_tracker.dots), planes and points from
    those measurements; the error of each marker's mean position (the paper: 1.95 mm RMS,
    2.94 mm max on real video with a laser-scanned reference).

Prints markdown tables and draws the fig. 6 plot with OpenCV (no matplotlib):

    .venv/bin/python bench/geometry.py [--seeds 3] [--plot docs/geometry.png] [--quick]
                                       [--only pose]
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import cv2
import numpy as np

from facecap_common.session import ReconstructionConfig, parse_session
from facecap_common.stages import Markers2D
from facecap_geometry.baseline_rt import RtRig
from facecap_geometry.head_pose import HeadMotion
from facecap_geometry.planes import Ruler3D
from facecap_geometry.projection import undistort_normalised
from facecap_geometry.reconstructor import Reconstructor, reconstruct_frames
from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import RIG_PRESETS, SimConfig

CAL_FRAMES = ReconstructionConfig().plane_frames   # the calibration window (450: the ruler's scale)
EVAL_FRAMES = 30
POSE_FRAMES = 60            # (c') the pose errors of the take's first 60 frames, and of all
SIGMAS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0)
POINTS = (6, 8, 10, 15, 20, 30, 57)
PLANE_FRAMES = (10, 30, 60, 150, 300, 450)   # (a') the ruler scale converges with them
POINTS_SIGMA = 1.0
POINTS_EVAL_FIRST = 30      # (b) planes from frame 0 alone; errors over frames 30-59 (the ears
#                             seen: later in the take the head turns them away, no neutral frame)
POSE_SIGMA = 0.5
STATIC_FRAMES = 20
DOT_WINDOW_PX = 4           # half-size of the window a dot is measured in (dots are ~4 px wide)
DOT_NOISE_FLOOR_DN = 12.0   # colour differences below this (sensor noise, JPEG) weigh nothing
METHODS = ("linear", "refined", "rt_ransac", "rt_magsac")
LABELS = {"linear": "linear mirror (paper)", "refined": "refined (BA)",
          "rt_ransac": "R,t (RANSAC)", "rt_magsac": "R,t (MAGSAC)"}
COLOURS = {"linear": (200, 120, 0), "refined": (40, 160, 40), "rt_ransac": (40, 40, 220),
           "rt_magsac": (160, 40, 160)}


#: (c') rows of the head-pose table: label, rig with the headband, HeadMotion keywords
RIGID_OUTLIER_M = 0.002      # HeadMotion(outlier_m=): a rigid dot this far off is left out
POSE_ROWS = (("ears only (paper)", False, {}),
             ("ears + refined reference", False, {"refine": True}),
             ("headband", True, {}),
             ("headband + refined reference", True, {"refine": True}),
             ("headband + refined + outliers out (2 mm)", True,
              {"refine": True, "outlier_m": RIGID_OUTLIER_M}),
             # None: the reconstructor's own poses (the session's defaults: refined reference,
             # outliers out, the pose refined on the rigid markers' images, and posed from
             # the images alone when fewer than three are reconstructed); NO_IMAGES_POSE: the
             # same with that last step off (those frames held)
             ("ears: the reconstructor, no pose from images alone", False, "no images pose"),
             ("ears: the reconstructor (+ refined on the images, + pose from them alone)", False,
              None),
             ("headband: the reconstructor, no pose from images alone", True, "no images pose"),
             ("headband: the reconstructor (+ refined on the images, + pose from them alone)",
              True, None))
#: (c'') the same variants on the tracker's points: `facecap process` on a rendered capture
TRACKED_PRESET = "sample"    # 75 frames, every artefact on (facecap_sim.config.PRESETS)
TRACKED_ROWS = (("ears only (paper)", False, {}),
                ("ears: the reconstructor, no pose from images alone", False, "no images pose"),
                ("ears: the reconstructor (session defaults)", False, None),
                ("ears + refined + outliers out", False,
                 {"refine": True, "outlier_m": RIGID_OUTLIER_M}),
                ("headband", True, {}),
                ("headband + refined reference", True, {"refine": True}),
                ("headband + outliers out (2 mm)", True, {"outlier_m": RIGID_OUTLIER_M}),
                ("headband + refined + outliers out", True,
                 {"refine": True, "outlier_m": RIGID_OUTLIER_M}),
                ("headband: the reconstructor, no pose from images alone", True,
                 "no images pose"),
                ("headband: the reconstructor (session defaults)", True, None))
#: the reconstructor's own poses with ``images_pose`` off (a row's variant "no images pose")
NO_IMAGES_POSE = {"images_pose": False}


# ------------------------------------------------------------------------------- the rig
def make_sim(rig_name: str, frames: int, static: bool = False, artefacts: bool = False,
             headband: bool = False):
    cfg = SimConfig(frames=frames, rig=replace(RIG_PRESETS[rig_name], headband=headband))
    if static:
        cfg = replace(cfg, motion=replace(cfg.motion, facial=False, rigid=False))
    art = cfg.artefacts if artefacts else cfg.artefacts.clean()
    return Simulator(replace(cfg, artefacts=replace(art, occlusion=False)))


def make_session(sim: Simulator, **reconstruction):
    d = session_dict(sim, sim.truth(0), "camera_info.yaml")
    cam = sim.rig.camera
    d["camera"] = {"width": cam.width, "height": cam.height, "fx": float(cam.K[0, 0]),
                   "fy": float(cam.K[1, 1]), "cx": float(cam.K[0, 2]),
                   "cy": float(cam.K[1, 2]), "distortion": [float(v) for v in cam.D]}
    d["reconstruction"] = reconstruction
    return parse_session(d)


class Truth:
    """Truth of frames 0 .. n-1: uv (F, V, N, 2), visible (F, V, N), X (F, N, 3) m, R, t."""

    def __init__(self, sim: Simulator, n: int):
        T = [sim.truth(i) for i in range(n)]
        self.uv = np.stack([t.uv for t in T])
        self.visible = np.stack([t.visible for t in T])
        self.X = np.stack([t.X for t in T]) / 1000.0
        self.R = np.stack([t.R for t in T])
        self.t = np.stack([t.t for t in T]) / 1000.0
        self.stamps = [sim.stamp_ns(i) for i in range(n)]
        self.mirrors = sim.rig.mirrors            # u, d (mm) of the true planes

    def markers(self, frames, sigma, rng, keep=None) -> list[Markers2D]:
        out = []
        for f in frames:
            vis = self.visible[f] if keep is None else self.visible[f] & keep[None]
            uv = self.uv[f] + rng.normal(0.0, sigma, self.uv[f].shape)
            out.append(Markers2D.from_truth(uv, vis, frame=f, stamp_ns=self.stamps[f]))
        return out


def rms_mm(a, b) -> float:
    d = np.linalg.norm(a - b, axis=-1)
    return 1000.0 * float(np.sqrt(np.nanmean(d * d))) if np.isfinite(d).any() else math.nan


def _uv_stack(frames: list[Markers2D]) -> np.ndarray:
    return np.stack([np.where(m.measured[..., None], m.uv, np.nan) for m in frames])


# ---------------------------------------------------------------------------- one experiment
def errors(sim, session, truth, cal: list[Markers2D], ev: list[Markers2D]) -> dict:
    """RMS 3D error (mm) over the evaluation frames ``ev`` of each method calibrated on
    ``cal``."""
    out = {}
    ev_frames = [m.frame for m in ev]
    for method in ("linear", "refined"):
        cfg = replace(session.reconstruction, plane_frames=len(cal), method=method)
        try:
            rec = Reconstructor(session, config=cfg)
            for m in cal:
                rec.update(m)
            rec.drain()
            X = np.stack([rec.update(m).markers_3d.xyz_m for m in ev])
            out[method] = rms_mm(X, truth.X[ev_frames])
        except Exception:  # noqa: BLE001 - too few points for this method: no value
            out[method] = math.nan
    rulers = [Ruler3D(session.marker_index(r.markers[0]), session.marker_index(r.markers[1]),
                      r.length_mm / 1000.0) for r in session.rulers]
    xy_cal = undistort_normalised(_uv_stack(cal), session.camera)
    xy_ev = undistort_normalised(_uv_stack(ev), session.camera)
    for name, flag in (("rt_ransac", cv2.RANSAC), ("rt_magsac", cv2.USAC_MAGSAC)):
        try:
            rt = RtRig.estimate(xy_cal, rulers, method=flag)
            X = np.stack([rt.reconstruct(x) for x in xy_ev])
            out[name] = rms_mm(X, truth.X[ev_frames])
        except Exception:  # noqa: BLE001
            out[name] = math.nan
    return out


def fig6a(sim, session, truth, seeds):
    rows = {}
    for sigma in SIGMAS:
        acc = []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            cal = truth.markers(range(CAL_FRAMES), sigma, rng)
            ev = truth.markers(range(CAL_FRAMES, CAL_FRAMES + EVAL_FRAMES), sigma, rng)
            acc.append(errors(sim, session, truth, cal, ev))
        rows[sigma] = {m: float(np.nanmean([a[m] for a in acc])) if any(
            np.isfinite(a[m]) for a in acc) else math.nan for m in METHODS}
    return rows


def plane_frames_sweep(session, truth, seeds, sigma=POSE_SIGMA):
    """Refined and linear RMS (mm) and the relative error of d against the plane frames."""
    rows = {}
    planes_true = [np.append(m.u, m.d) for m in truth.mirrors]
    for n in PLANE_FRAMES:
        acc = {"linear": [], "refined": [], "d_err_pct": []}
        for seed in range(seeds):
            rng = np.random.default_rng(200 + seed)
            cal = truth.markers(range(n), sigma, rng)
            ev = truth.markers(range(n, n + EVAL_FRAMES), sigma, rng)
            for method in ("linear", "refined"):
                cfg = replace(session.reconstruction, plane_frames=n, method=method)
                rec = Reconstructor(session, config=cfg)
                for m in cal:
                    rec.update(m)
                X = np.stack([rec.update(m).markers_3d.xyz_m for m in ev])
                acc[method].append(rms_mm(X, truth.X[[m.frame for m in ev]]))
                if method == "refined":
                    acc["d_err_pct"].append(100.0 * max(
                        abs(m.d_m / (p[3] / 1000.0) - 1.0)
                        for m, p in zip(rec.mirrors, planes_true)))
        rows[n] = {k: float(np.mean(v)) for k, v in acc.items()}
    return rows


def fig6b(sim, session, truth, seeds):
    rows = {}
    ruler = np.isin(np.array(session.marker_names), [n for r in session.rulers
                                                     for n in r.markers])
    n = len(session.marker_names)
    for k in POINTS:
        acc = []
        for seed in range(seeds):
            rng = np.random.default_rng(1000 + seed)
            others = rng.permutation(np.nonzero(~ruler)[0])[:max(0, k - ruler.sum())]
            keep = ruler.copy()
            keep[others] = True
            cal = truth.markers([0], POINTS_SIGMA, rng, keep=keep)
            ev = truth.markers(range(POINTS_EVAL_FIRST, POINTS_EVAL_FIRST + EVAL_FRAMES),
                               POINTS_SIGMA, rng)
            acc.append(errors(sim, session, truth, cal, ev))
        rows[min(k, n)] = {m: float(np.nanmean([a[m] for a in acc])) if any(
            np.isfinite(a[m]) for a in acc) else math.nan for m in METHODS}
    return rows


def pose_and_speed(session, truth, seeds):
    from scipy.spatial.transform import Rotation

    ang, trans, rms3d, held, total = [], [], [], 0, 0
    for seed in range(seeds):
        rng = np.random.default_rng(50 + seed)
        frames = truth.markers(range(CAL_FRAMES + EVAL_FRAMES), POSE_SIGMA, rng)
        res, rec = reconstruct_frames(session, frames, config=replace(
            session.reconstruction, plane_frames=CAL_FRAMES))
        for r in res:
            f = r.frame
            if r.head_pose.held:      # fewer than three rigid markers: the last pose, flagged
                held += 1
                continue
            ang.append(np.degrees(Rotation.from_matrix(r.head_pose.R.T @ truth.R[f])
                                  .magnitude()))
            trans.append(1000.0 * np.linalg.norm(r.head_pose.t_m - truth.t[f]))
        total += len(res)
        rms3d.append(rms_mm(np.stack([r.markers_3d.xyz_m for r in res]),
                            truth.X[[r.frame for r in res]]))
    # the per-frame path, planes fixed: update() = checks, undistortion, triangulation, pose;
    # CPU time of this process (the machine is shared: wall time also counts other work)
    loops = 10
    t0, w0 = time.process_time(), time.perf_counter()
    for _ in range(loops):
        for m in frames[CAL_FRAMES:]:
            rec.update(m)
    ms = 1000.0 * (time.process_time() - t0) / (loops * EVAL_FRAMES)
    wall = 1000.0 * (time.perf_counter() - w0) / (loops * EVAL_FRAMES)
    ang, trans = np.array(ang), np.array(trans)
    return {"rot_rms_deg": float(np.sqrt(np.mean(ang ** 2))), "rot_max_deg": float(ang.max()),
            "t_rms_mm": float(np.sqrt(np.mean(trans ** 2))), "t_max_mm": float(trans.max()),
            "rms3d_mm": float(np.mean(rms3d)), "ms_per_frame": ms, "wall_ms": wall,
            "held": held, "frames": total,
            "markers": len(session.markers)}


def pose_errors(poses, truth, rigid, xyz0) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray]:
    """Rotation (deg) and translation (mm) errors of the HeadPose list ``poses`` (frame order,
    from frame 0, the neutral one) against the truth, and of the translation relative to the
    neutral frame (t_f - t_0: the head's own motion, free of the camera-frame error of the
    reconstruction, e.g. its ruler scale); and which frames were held (their errors are the
    held pose's). The estimator's head
    frame has its origin at the centroid of the rigid markers ``rigid`` reconstructed in the
    neutral frame (``xyz0`` finite rows): its true pose is the sim's head frame moved there."""
    from scipy.spatial.transform import Rotation

    seen = rigid[np.isfinite(xyz0[rigid]).all(1)]
    o = truth.X[0][seen].mean(0) - truth.t[0]        # head frame of the sim (R_0 = I)
    ang, tr, rel, held = [], [], [], []
    for p in poses:
        f = p.frame
        t_true = truth.R[f] @ o + truth.t[f]
        held.append(p.held)
        ang.append(np.degrees(Rotation.from_matrix(p.R.T @ truth.R[f]).magnitude()))
        tr.append(1000.0 * np.linalg.norm(p.t_m - t_true))
        rel.append(1000.0 * np.linalg.norm((p.t_m - poses[0].t_m)
                                           - (t_true - truth.t[0] - o)))
    return np.array(ang), np.array(tr), np.array(rel), np.array(held, bool)


def head_pose_table(rig_name: str, seeds: int, last_frame: int | None = POSE_FRAMES) -> dict:
    """(c') {row label: rot RMS / max (deg), trans RMS / max (mm), relative-translation RMS,
    held frames, frames}: per capture (with or without the headband) and noise draw, the 3D
    points are reconstructed once (sigma POSE_SIGMA, refined planes) and each head-pose variant
    runs on the same points."""
    n = CAL_FRAMES + EVAL_FRAMES
    points = {}
    for headband in (False, True):
        sim = make_sim(rig_name, n, headband=headband)
        session = make_session(sim)
        truth = Truth(sim, n)
        runs = []
        for seed in range(seeds):
            rng = np.random.default_rng(50 + seed)
            frames = truth.markers(range(n), POSE_SIGMA, rng)
            runs.append(_reconstructor_poses(session, frames, plane_frames=CAL_FRAMES))
        points[headband] = (session, truth, runs)
    tables = {}
    for last in (last_frame, None):
        rows = _pose_rows(POSE_ROWS, points, last)
        for headband, (session, truth, _) in points.items():
            b = pose_bound(session, truth, range(n if last is None else last))
            rows[f"{'headband' if headband else 'ears'}: the bound (Cramer-Rao, per frame, "
                 f"all else exact)"] = {
                "rot_rms_deg": b["rot_rms_deg"], "rot_max_deg": np.nan,
                "t_rms_mm": b["t_rms_mm"], "t_max_mm": np.nan, "t_rel_rms_mm": np.nan,
                "rot_all_rms_deg": b["rot_rms_deg"], "held": b["unposable"],
                "frames": b["frames"] + b["unposable"], "rigid": b["rigid"]}
        tables[last] = rows
    return tables


def pose_bound(session, truth, frames, sigma_px: float = POSE_SIGMA) -> dict:
    """(c') The best a perfect per-frame method could reach: the Cramer-Rao bound of the head
    pose from the images of the rigid markers in every view that sees them (noise ``sigma_px``),
    the rigid shape, the neutral frame, the camera and the planes known exactly (each of which
    a real method estimates: it can only do worse), as RMS over ``frames`` of the bound's
    rotation (deg, about the rigid centroid) and translation (mm) standard errors. A method with
    a prior on the motion between frames (the reconstructor's pose from images) is not bound by
    it; one that poses each frame alone is."""
    from facecap_geometry.head_pose import pose_jacobian
    from facecap_geometry.mirror import MirrorPlane
    from facecap_geometry.projection import view_transforms

    A, b = view_transforms([MirrorPlane(np.asarray(m.u, float), m.d / 1000.0)
                            for m in truth.mirrors])
    focal = float(np.mean(np.diag(session.camera.K)[:2]))
    rigid = session.rigid_indices()
    rot, trans = [], []
    for f in frames:
        X, seen = truth.X[f][rigid], truth.visible[f][:, rigid]          # (R, 3), (V, R)
        v, k = np.nonzero(seen)
        # the pose about the rigid centroid, with camera axes (a turn moves a point by w x d)
        c = X.mean(0)
        _, J = pose_jacobian(np.eye(3), c, X[k] - c, A[v], b[v])
        J = focal * J.reshape(-1, 6)
        fisher = J.T @ J / sigma_px ** 2
        if np.linalg.matrix_rank(fisher) < 6:
            continue                                # no pose from these images at all
        cov = np.linalg.inv(fisher)
        rot.append(np.trace(cov[:3, :3]))
        trans.append(np.trace(cov[3:, 3:]))
    return {"rot_rms_deg": float(np.degrees(np.sqrt(np.mean(rot)))),
            "t_rms_mm": float(1000.0 * np.sqrt(np.mean(trans))), "frames": len(rot),
            "unposable": len(frames) - len(rot), "rigid": len(rigid)}


def _reconstructor_poses(session, frames, **config) -> tuple[list, dict]:
    """The reconstructor on the Markers2D ``frames`` with the session's reconstruction settings
    (``config`` replacing some), and again with NO_IMAGES_POSE: (the first run's Markers3D list,
    {None: its HeadPose list, "no images pose": the second's})."""
    poses, points = {}, None
    for variant, overrides in ((None, {}), ("no images pose", NO_IMAGES_POSE)):
        res, _ = reconstruct_frames(session, frames, config=replace(
            session.reconstruction, **config, **overrides))
        poses[variant] = [r.head_pose for r in res]
        points = points or [r.markers_3d for r in res]
    return points, poses


def _pose_rows(rows, points, last_frame=None) -> dict:
    """Each row's HeadMotion over the runs of ``points[headband]`` = (session, truth, runs),
    a run = (Markers3D list, the reconstructor's HeadPose lists by variant: None the session's
    defaults, "no images pose" without the pose from images alone), errors summed over the
    runs (over the frames before ``last_frame``; None: all). A row whose keywords are None or
    a variant's name takes the reconstructor's poses. The errors are those of the frames
    posed; "rot RMS, held included" adds the held frames' (the pose a user gets there)."""
    out = {}
    for label, headband, kw in rows:
        session, truth, runs = points[headband]
        rigid = session.rigid_indices()
        acc = ([], [], [], [], 0)
        for m3, own in runs:
            if kw is None or isinstance(kw, str):
                poses = own[kw]
            else:
                hm = HeadMotion(rigid, len(session.markers), **kw)
                poses = [p if p is None else p[0] for p in (hm.update(m) for m in m3)]
            first = next(i for i, p in enumerate(poses) if p is not None)   # the neutral frame
            poses = poses[first:]
            poses = [p for p in poses if last_frame is None or p.frame < last_frame]
            a, t, r, h = pose_errors(poses, truth, rigid, m3[first].xyz_m)
            acc = (acc[0] + [a], acc[1] + [t], acc[2] + [r], acc[3] + [h], acc[4] + len(poses))
        a_all, t, r, held = (np.concatenate(x) for x in acc[:4])
        a, t, r = a_all[~held], t[~held], r[~held]
        empty = not len(a)
        out[label] = {"rot_rms_deg": np.nan if empty else float(np.sqrt(np.mean(a ** 2))),
                      "rot_max_deg": np.nan if empty else float(a.max()),
                      "t_rms_mm": np.nan if empty else float(np.sqrt(np.mean(t ** 2))),
                      "t_max_mm": np.nan if empty else float(t.max()),
                      "t_rel_rms_mm": np.nan if empty else float(np.sqrt(np.mean(r ** 2))),
                      "rot_all_rms_deg": float(np.sqrt(np.mean(a_all ** 2))),
                      "held": int(held.sum()), "frames": acc[4], "rigid": len(rigid)}
    return out


def tracked_pose_table(rig_name: str) -> dict:
    """(c'') The head-pose variants on the tracker's 3D points: the TRACKED_PRESET capture of the
    rig rendered with every artefact (with and without the headband), ``facecap process`` on it
    (tracker and reconstructor as a user runs them), then each variant on its markers_3d.csv,
    and the reconstructor itself on its markers_2d.csv (the session's defaults, and without the
    pose from images alone)."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from facecap_common.csvfiles import read_markers_2d, read_points_3d
    from facecap_common.session import load_session
    from facecap_common.stages import Markers3D
    from facecap_sim.capture import simulate
    from facecap_sim.config import PRESETS

    points = {}
    with tempfile.TemporaryDirectory(prefix="facecap-pose-") as tmp:
        for headband in (False, True):
            cfg = replace(PRESETS[TRACKED_PRESET],
                          rig=replace(RIG_PRESETS[rig_name], headband=headband))
            d = Path(tmp) / f"band{int(headband)}"
            simulate(cfg, d)
            subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "process",
                            str(d / "capture.mkv"), "--session", str(d / "session.yaml"),
                            "--out", str(d / "out"), "--no-bag", "--no-rrd", "--quiet"],
                           check=True, stdout=subprocess.DEVNULL)
            session = load_session(d / "session.yaml")
            truth = Truth(Simulator(cfg), cfg.frames)
            _, X = read_points_3d(d / "out" / "markers_3d.csv", session.marker_names)
            n = len(session.markers)
            X = np.concatenate([X, np.full((cfg.frames - len(X), n, 3), np.nan)])
            frames_2d = read_markers_2d(d / "out" / "markers_2d.csv", session.marker_names)
            _, own = _reconstructor_poses(session, frames_2d)
            runs = [([Markers3D(f, truth.stamps[f], X[f], np.zeros(n), np.zeros(n, np.uint8))
                      for f in range(cfg.frames)], own)]
            points[headband] = (session, truth, runs)
    return _pose_rows(TRACKED_ROWS, points)


def _pose_tables(tables: dict) -> str:
    """The head-pose tables of :func:`head_pose_table`: frames before N, and the whole take."""
    return "\n\n".join((f"frames 0-{n - 1}:" if n else f"all {CAL_FRAMES + EVAL_FRAMES} frames:")
                       + "\n\n" + _pose_table(rows) for n, rows in tables.items())


def _pose_table(rows: dict) -> str:
    lines = ["| rigid set | rigid markers | rot RMS (deg) | rot max (deg) | trans RMS (mm) | "
             "trans max (mm) | trans from neutral RMS (mm) | held frames | rot RMS, held "
             "included (deg) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['rigid']} | {r['rot_rms_deg']:.3f} | {r['rot_max_deg']:.3f}"
                     f" | {r['t_rms_mm']:.3f} | {r['t_max_mm']:.3f} | {r['t_rel_rms_mm']:.3f} | "
                     f"{r['held']} of {r['frames']} | {r['rot_all_rms_deg']:.3f} |")
    return "\n".join(lines)


def exact_pose(session, truth):
    """Head pose error with exact correspondences (the method's own error, no noise)."""
    from scipy.spatial.transform import Rotation

    frames = truth.markers(range(CAL_FRAMES + EVAL_FRAMES), 0.0, np.random.default_rng(0))
    res, _ = reconstruct_frames(session, frames, config=replace(session.reconstruction,
                                                                plane_frames=CAL_FRAMES))
    res = [r for r in res if not r.head_pose.held]
    ang = [np.degrees(Rotation.from_matrix(r.head_pose.R.T @ truth.R[r.frame]).magnitude())
           for r in res]
    tr = [1000.0 * np.linalg.norm(r.head_pose.t_m - truth.t[r.frame]) for r in res]
    return float(np.max(ang)), float(np.max(tr))


def measure_dots(image: np.ndarray, uv: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Sub-pixel centres (V, N, 2) of the dots near their true positions uv (V, N, 2): the
    centroid of each pixel's colour distance from the window's border median (a plain
    measurement, not the tracker), NaN where not visible or not found."""
    img = image.astype(np.float64)
    h, w = img.shape[:2]
    r = DOT_WINDOW_PX
    out = np.full(uv.shape, np.nan)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    border = (np.abs(yy) == r) | (np.abs(xx) == r)
    for v, i in zip(*np.nonzero(visible)):
        cx, cy = np.rint(uv[v, i]).astype(int)
        if not (r <= cx < w - r and r <= cy < h - r):
            continue
        patch = img[cy - r:cy + r + 1, cx - r:cx + r + 1]
        bg = np.median(patch[border], axis=0)
        wgt = np.linalg.norm(patch - bg, axis=2)
        wgt = np.clip(wgt - DOT_NOISE_FLOOR_DN, 0.0, None)
        if wgt.sum() <= 0:
            continue
        out[v, i] = (cx + (wgt * xx).sum() / wgt.sum(), cy + (wgt * yy).sum() / wgt.sum())
    return out


def dummy_head(rig_name: str, headband: bool = False):
    """Paper section 6 on the rig: static head, dots measured in the rendered images."""
    sim = make_sim(rig_name, STATIC_FRAMES, static=True, artefacts=True, headband=headband)
    session = make_session(sim, plane_frames=STATIC_FRAMES)
    truth = Truth(sim, 1)
    frames, errs_px = [], []
    for f in range(STATIC_FRAMES):
        uv = measure_dots(sim.image(f), truth.uv[0], truth.visible[0])
        vis = np.isfinite(uv).all(-1)
        errs_px.append(np.linalg.norm(uv - truth.uv[0], axis=-1)[vis])
        frames.append(Markers2D.from_truth(np.nan_to_num(uv), vis, frame=f,
                                           stamp_ns=sim.stamp_ns(f)))
    errs_px = np.concatenate(errs_px)
    res, _ = reconstruct_frames(session, frames)
    X = np.stack([r.markers_3d.xyz_m for r in res])
    ok = np.isfinite(X).all(-1)                                   # (F, N)
    count = ok.sum(0)
    total = np.where(ok[..., None], X, 0.0).sum(0)
    mean = np.where((count > 0)[:, None], total / np.maximum(count, 1)[:, None], np.nan)
    d = 1000.0 * np.linalg.norm(mean - truth.X[0], axis=1)
    per_frame = rms_mm(X, truth.X[0][None])
    measured = np.isfinite(d)
    worst = int(np.nanargmax(d))
    return {"rms_mm": float(np.sqrt(np.nanmean(d ** 2))), "max_mm": float(np.nanmax(d)),
            "worst": session.marker_names[worst], "per_frame_rms_mm": per_frame,
            "markers": int(measured.sum()), "of": len(d),
            "px_error_median": float(np.median(errs_px)), "frames": STATIC_FRAMES}


# ------------------------------------------------------------------------------------ plot
def plot(results: dict, path: str) -> None:
    """Fig. 6 per rig preset: (a) RMS vs sigma, (b) RMS vs calibration points; log10 y."""
    pw, ph, m = 560, 380, 70
    names = list(results)
    img = np.full((ph * len(names) + 20, 2 * pw, 3), 255, np.uint8)
    for row, rig in enumerate(names):
        for col, (key, xs, xlabel) in enumerate((("a", SIGMAS, "pixel noise sigma (px)"),
                                                 ("b", POINTS, "calibration points "
                                                               f"(sigma {POINTS_SIGMA:g} px)"))):
            data = {x: r for x, r in results[rig][key].items() if x > 0}   # log axes
            x0, y0 = col * pw + m, row * ph + 30
            w, h = pw - m - 20, ph - 90
            vals = [v for r in data.values() for v in r.values() if np.isfinite(v) and v > 0]
            lo = math.floor(math.log10(min(vals))) if vals else -2
            hi = math.ceil(math.log10(max(vals))) if vals else 2
            hi = max(hi, lo + 1)
            xv = list(data)
            xmin, xmax = min(xv), max(xv)
            xlog = True

            def px(x, y):
                fx = (math.log10(x) - math.log10(xmin)) / (math.log10(xmax) - math.log10(xmin)) \
                    if xlog else (x - xmin) / (xmax - xmin)
                fy = (math.log10(y) - lo) / (hi - lo)
                return int(x0 + fx * w), int(y0 + h - fy * h)

            cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)
            for e in range(lo, hi + 1):
                yy = px(xmin, 10.0 ** e)[1]
                cv2.line(img, (x0, yy), (x0 + w, yy), (225, 225, 225), 1)
                cv2.putText(img, f"{10.0 ** e:g}", (x0 - 52, yy + 4), cv2.FONT_HERSHEY_SIMPLEX,
                            0.4, (0, 0, 0), 1, cv2.LINE_AA)
            for x in xv:
                xx = px(x, 10.0 ** lo)[0]
                cv2.line(img, (xx, y0 + h), (xx, y0 + h + 4), (0, 0, 0), 1)
                cv2.putText(img, f"{x:g}", (xx - 10, y0 + h + 18), cv2.FONT_HERSHEY_SIMPLEX,
                            0.4, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(img, xlabel, (x0 + w // 2 - 90, y0 + h + 38), cv2.FONT_HERSHEY_SIMPLEX,
                        0.45, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(img, f"({key}) {rig}: RMS 3D error (mm, log)", (x0, y0 - 10),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
            for k, method in enumerate(METHODS):
                pts = [px(x, data[x][method]) for x in xv
                       if np.isfinite(data[x][method]) and data[x][method] > 0]
                for a, b in zip(pts, pts[1:]):
                    cv2.line(img, a, b, COLOURS[method], 2, cv2.LINE_AA)
                for p in pts:
                    cv2.circle(img, p, 3, COLOURS[method], -1, cv2.LINE_AA)
                ly = (y0 + h - 12 - 16 * (len(METHODS) - 1 - k)) if key == "a" \
                    else (y0 + 14 + 16 * k)             # legend where the curves are not
                cv2.line(img, (x0 + w - 170, ly - 4), (x0 + w - 150, ly - 4), COLOURS[method],
                         2)
                cv2.putText(img, LABELS[method], (x0 + w - 145, ly), cv2.FONT_HERSHEY_SIMPLEX,
                            0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(path, img)


# ------------------------------------------------------------------------------------ main
def _table(title: str, key: str, data: dict) -> str:
    lines = [f"| {title} | " + " | ".join(LABELS[m] for m in METHODS) + " |",
             "|---|" + "---|" * len(METHODS)]
    for x, row in data.items():
        lines.append(f"| {x:g} | " + " | ".join("fail" if not np.isfinite(row[m])
                                                  else f"{row[m]:.3f}" for m in METHODS) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    global SIGMAS, POINTS, PLANE_FRAMES
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="noise draws per cell")
    ap.add_argument("--plot", default="", help="write the fig. 6 PNG here")
    ap.add_argument("--rigs", default=",".join(RIG_PRESETS), help="rig presets")
    ap.add_argument("--quick", action="store_true", help="fewer cells (a smoke run)")
    ap.add_argument("--headband", action="store_true",
                    help="the rigs with the headband (RigConfig.headband): six more rigid "
                         "markers high on the forehead and temples")
    ap.add_argument("--only", choices=("pose", "pose-tracked"),
                    help="only this part: pose = the head-pose table (c'), seconds; "
                         "pose-tracked = (c'') on the tracker's points (renders and runs "
                         "facecap process, ~1 min per rig)")
    args = ap.parse_args(argv)
    if args.quick:
        SIGMAS, POINTS, PLANE_FRAMES = (0.0, 0.5), (10, 57), (10, 30)
    if args.only == "pose":
        for rig in args.rigs.split(","):
            t0 = time.perf_counter()
            tables = head_pose_table(rig, args.seeds)
            print(f"\n## rig {rig}: head pose (sigma {POSE_SIGMA:g} px, {args.seeds} seeds, "
                  f"{time.perf_counter() - t0:.0f} s)\n\n" + _pose_tables(tables))
        return 0
    if args.only == "pose-tracked":
        for rig in args.rigs.split(","):
            t0 = time.perf_counter()
            rows = tracked_pose_table(rig)
            print(f"\n## rig {rig}: head pose through the tracker (facecap process on the "
                  f"'{TRACKED_PRESET}' capture, artefacts on, "
                  f"{time.perf_counter() - t0:.0f} s)\n\n" + _pose_table(rows))
        return 0
    results = {}
    for rig in args.rigs.split(","):
        t0 = time.perf_counter()
        n_truth = max(PLANE_FRAMES) + EVAL_FRAMES
        sim = make_sim(rig, n_truth, headband=args.headband)
        session = make_session(sim)
        truth = Truth(sim, n_truth)
        res = {"a": fig6a(sim, session, truth, args.seeds),
               "b": fig6b(sim, session, truth, args.seeds),
               "frames": plane_frames_sweep(session, truth, args.seeds),
               "pose": pose_and_speed(session, truth, args.seeds),
               "exact_pose": exact_pose(session, truth),
               "pose_table": head_pose_table(rig, args.seeds),
               "dummy": dummy_head(rig, args.headband)}
        results[rig] = res
        band = ", with the headband" if args.headband else ""
        print(f"\n## rig {rig}{band} ({time.perf_counter() - t0:.0f} s)\n")
        print(_table("sigma (px)", "a", res["a"]) + "\n")
        print(_table(f"points (sigma {POINTS_SIGMA:g})", "b", res["b"]) + "\n")
        print(f"| plane frames (sigma {POSE_SIGMA:g}) | linear | refined | refined: max error "
              f"of d (%) |\n|---|---|---|---|")
        for n, row in res["frames"].items():
            print(f"| {n} | {row['linear']:.3f} | {row['refined']:.3f} | "
                  f"{row['d_err_pct']:.3f} |")
        print()
        p = res["pose"]
        a05 = res["a"].get(0.5)
        if a05:
            ratio = a05["rt_ransac"] / a05["refined"]
            ratio_m = a05["rt_magsac"] / a05["refined"]
            print(f"sigma 0.5 px: refined {a05['refined']:.3f} mm; R,t RANSAC / refined = "
                  f"{ratio:.1f}x, R,t MAGSAC / refined = {ratio_m:.2f}x\n")
        print(f"head pose (refined, sigma {POSE_SIGMA:g} px, {p['frames'] - p['held']} of "
              f"{p['frames']} frames posed; {p['held']} held): rotation RMS "
              f"{p['rot_rms_deg']:.3f} deg, "
              f"max {p['rot_max_deg']:.3f} deg; translation RMS {p['t_rms_mm']:.3f} mm, max "
              f"{p['t_max_mm']:.3f} mm; exact correspondences: max {res['exact_pose'][0]:.2e} "
              f"deg, {res['exact_pose'][1]:.2e} mm")
        print("\n" + _pose_tables(res["pose_table"]) + "\n")
        print(f"per-frame path (planes fixed, {p['markers']} markers): "
              f"{p['ms_per_frame']:.3f} ms/frame CPU ({p['wall_ms']:.3f} ms wall on a shared "
              f"machine)")
        d = res["dummy"]
        print(f"static dummy head (dots centred in {d['frames']} rendered frames with "
              f"artefacts, median 2D error {d['px_error_median']:.2f} px): {d['markers']}/"
              f"{d['of']} markers, mean position RMS {d['rms_mm']:.2f} mm, max {d['max_mm']:.2f} "
              f"mm ({d['worst']}); per-frame RMS {d['per_frame_rms_mm']:.2f} mm "
              f"(paper: 1.95 mm RMS, 2.94 mm max)")
    if args.plot:
        plot(results, args.plot)
        print(f"\nplot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
