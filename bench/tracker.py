#!/usr/bin/env python3
"""Accuracy and speed of the marker tracker (issue 5 section 4; results in docs/tracking.md).

For each rig preset (``facecap_sim.config.RIG_PRESETS``) a capture with every artefact on
(noise, interlace, JPEG, glare, occlusion) is rendered in-process, and on the same frames:

- ``tracker/frames``: :class:`MarkerTracker` with ``interlace: 1`` (per frame, measurement moved
  back a quarter frame); ``tracker/fields``: ``interlace: 2`` (the two fields tracked
  separately); ``exhaustive``: eq. 3 at every candidate (``search_candidates: 0``);
  ``quadratic``: sub-pixel from the cost surface's vertex instead of the dot's centroid;
  ``no correction``: ``interlace: 0`` on the interlaced frames;
- ``floor``: a colour-segmented centroid in a small window around each marker's TRUE position
  (perfect identity, single frame, no filtering);
- ``detector, perfect labels`` (``--detector``): the dots ``facecap detect`` finds in each
  frame afresh, each visible marker given the nearest one of its colour within 2 px of its
  true position: perfect identity, single frame, the true position used only to label;
- ``perfect report`` (``--perfect-report``): the first tracker variant's estimates of every
  track (its reports, and the filter's positions of the tracks it reports predicted, tentative
  or LOST) reported measured exactly where they lie within 1.5 px of the truth: the coverage a
  perfect judge of what to report would reach with this tracker;
- ``lk``: OpenCV pyramidal Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) from the session's
  initial points, frame to frame; a point is lost when LK's status says so.

Columns: 2D RMS error against the ground truth over measured visible marker-views (all, per view,
by viewing angle = angle between the disc normal and the (virtual) camera ray), p99, max,
gross errors (> 3 px, and those within 60 deg of facing the view), coverage (measured share of
visible marker-views), ms per frame of the core (decoding and rendering excluded, one process,
one thread). With ``--seeds N`` (N > 1) a second table pools every method over all captures.
A speed table then times the core on 55 x 3 and 300 x 3 synthetic tracks against LK, in wall
time and in the main thread's CPU time (steadier on a shared machine), with the compiled search
(``tracker.kernel: compiled``, the default where numba is installed) and the NumPy one;
``--sections`` then times each part of a compiled step (the search kernel, each compiled
stretch of the step between the searches).

    .venv/bin/python bench/tracker.py [--frames 90] [--rigs triple24,profile90] [--cache DIR]
        [--seeds N] [--first-seed K] [--variants 'tracker/frames;tracker/frames, exhaustive']
        [--profile] [--sections] [--gross] [--detector] [--perfect-report]
"""
from __future__ import annotations

import os

# one core, as the targets say: no BLAS or OpenCV worker threads (they also distort timings
# on a shared machine, where idle-spinning BLAS threads cost more than they save)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import pstats  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from facecap_common.session import VIEWS, parse_session  # noqa: E402
from facecap_common.stages import MarkerStatus  # noqa: E402
from facecap_sim.capture import Simulator, session_dict  # noqa: E402
from facecap_sim.config import RIG_PRESETS, ArtefactConfig, SimConfig  # noqa: E402
from facecap_tracker.tracker import MarkerTracker  # noqa: E402

cv2.setNumThreads(1)

GROSS_PX = 3.0
FACING_DEG = 60.0
ANGLE_BINS_DEG = (0, 30, 45, 60, 75, 90)
FLOOR_WINDOW_PX = 2          # floor centroid window half-size (dots are ~4 px across)
FLOOR_MIN_WEIGHT = 1.0       # summed coverage (px) below which the floor finds no dot
DETECTOR_MATCH_PX = 2.0      # --detector: a detected dot this near the truth is the marker's
PERFECT_REPORT_PX = 1.5      # --perfect-report: an estimate this near the truth is reported
LK_WINDOW = (9, 9)
#: The tracker runs of the table: label, MarkerTracker keyword / TrackerConfig overrides.
TRACKER_VARIANTS = (
    ("tracker/frames", {"interlace": 1}),
    ("tracker/frames, no line search", {"interlace": 1, "line_search_px": 0.0}),
    ("tracker/frames (numpy search)", {"interlace": 1, "kernel": "numpy"}),
    ("tracker/fields", {"interlace": 2}),
    ("tracker/frames, exhaustive", {"interlace": 1, "search_candidates": 0}),
    ("tracker/frames, quadratic", {"interlace": 1, "subpixel": "quadratic"}),
    ("tracker/frames, no correction", {"interlace": 0}),
)
LK_LEVELS = 2
#: Runs of each speed-table row; the fastest is printed (CPU time still grows when the 2 shared
#: cores are busy: caches and the other hyperthread)
SPEED_RUNS = 3


def sim_version() -> str:
    """A short hash of the facecap_sim package's source files."""
    import hashlib

    import facecap_sim
    h = hashlib.sha1()
    for f in sorted(Path(facecap_sim.__file__).parent.glob("*.py")):
        h.update(f.read_bytes())
    return h.hexdigest()[:8]


def render(rig_name: str, frames: int, cache: Path | None, seed: int = 0) -> dict:
    """Frames, truth and session of one capture with every artefact on (cached as .npz);
    ``seed`` another realisation of the capture (noise, motion)."""
    tag = f"{rig_name}_s{seed}" if seed else rig_name
    # keyed by the renderer's source too: a changed rig must not reuse stale renders
    path = cache / f"{tag}_{frames}_{sim_version()}.npz" if cache else None
    if path is not None and path.exists():
        z = np.load(path, allow_pickle=True)
        return {k: z[k] for k in z.files} | {"session": z["session"].item()}
    cfg = SimConfig(frames=frames, rig=RIG_PRESETS[rig_name], artefacts=ArtefactConfig(),
                    seed=seed)
    sim = Simulator(cfg)
    images, uv, vis, angle = [], [], [], []
    truths = []
    for i in range(frames):
        images.append(sim.image(i))
        tr = sim.truth(i)
        truths.append(tr)
        uv.append(tr.uv)
        vis.append(tr.visible)
        sc = sim.scene(i)
        ang = []
        for v in range(len(VIEWS)):
            c, n = sc.marker_discs(v, sim.rig.mirrors)
            cosang = -np.einsum("ij,ij->i", n, c) / np.linalg.norm(c, axis=1)
            ang.append(np.degrees(np.arccos(np.clip(cosang, -1, 1))))
        angle.append(ang)
    sd = session_dict(sim, truths[0], "camera_info.yaml")
    K = sim.rig.K
    sd["camera"] = {"width": sim.rig.camera.width, "height": sim.rig.camera.height,
                    "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                    "cy": float(K[1, 2])}
    out = {"images": np.stack(images), "uv": np.stack(uv), "visible": np.stack(vis),
           "angle": np.stack(angle), "session": sd}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **{k: v for k, v in out.items() if k != "session"},
                 session=np.array(sd, dtype=object))
    return out


def run_tracker(session, images, profile: bool = False, subpixel: str = "centroid",
                estimates: list | None = None, **config):
    """The tracker's reports on ``images``: uv (F, V, N, 2), measured (F, V, N), the seconds
    a frame, the profile; with ``estimates`` (a list) each frame's (V, N, 2) estimate of every
    track is appended to it: the reported measurement where measured, else the filter's
    position (predicted, tentative or LOST tracks' too; NaN where never started)."""
    cfg = replace(session.tracker, **config)
    tr = MarkerTracker(session, cfg, subpixel=subpixel)
    uv, status = [], []
    prof = cProfile.Profile() if profile else None
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    for i, img in enumerate(images):
        m = tr.update(img, i)
        uv.append(m.uv)
        status.append(m.status)
        if estimates is not None:
            own = np.where(tr._active[:, None], tr.kf.position, np.nan).reshape(m.uv.shape)
            estimates.append(np.where((m.status == MarkerStatus.MEASURED)[..., None], m.uv,
                                      own))
    if prof:
        prof.disable()
    dt = (time.perf_counter() - t0) / len(images)
    return np.stack(uv), np.stack(status) == MarkerStatus.MEASURED, dt, prof


def perfect_report(estimates, uv_true):
    """``--perfect-report``: the tracker's estimates (F, V, N, 2) of :func:`run_tracker`
    reported measured exactly where they lie within ``PERFECT_REPORT_PX`` of the truth: what a
    perfect judge of this tracker's reports (which of its estimates are on their dot) would
    cover, the bound of any step that only decides what to report."""
    with np.errstate(invalid="ignore"):
        good = np.linalg.norm(estimates - uv_true, axis=-1) <= PERFECT_REPORT_PX
    return estimates, good


def run_floor(images, uv_true, visible, colours_bgr):
    """Colour-segmented centroid around the TRUE positions: projection of each pixel's colour
    difference to the local skin onto the marker colour's, clipped to [0, 1], centroid."""
    F, V, N = visible.shape
    out = np.full((F, V, N, 2), np.nan)
    r = FLOOR_WINDOW_PX
    off = np.arange(-r, r + 1)
    t0 = time.perf_counter()
    for f in range(F):
        img = images[f].astype(np.float32)
        v_idx, m_idx = np.nonzero(visible[f])
        c = np.rint(uv_true[f, v_idx, m_idx]).astype(int)
        ys = np.clip(c[:, 1, None] + np.arange(-r - 2, r + 3), 0, img.shape[0] - 1)
        xs = np.clip(c[:, 0, None] + np.arange(-r - 2, r + 3), 0, img.shape[1] - 1)
        big = img[ys[:, :, None], xs[:, None, :]]
        ring = np.concatenate([big[:, :2].reshape(len(c), -1, 3),
                               big[:, -2:].reshape(len(c), -1, 3),
                               big[:, 2:-2, :2].reshape(len(c), -1, 3),
                               big[:, 2:-2, -2:].reshape(len(c), -1, 3)], axis=1)
        bg = np.median(ring, axis=1)
        d = colours_bgr[m_idx] - bg
        p = big[:, 2:-2, 2:-2] - bg[:, None, None]
        w = np.clip(np.einsum("mijc,mc->mij", p, d) / np.einsum("mc,mc->m", d, d)[:, None, None],
                    0, 1)
        tot = w.sum(axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            pos = c + np.stack([(w * off[None, None, :]).sum((1, 2)),
                                (w * off[None, :, None]).sum((1, 2))], 1) / tot[:, None]
        pos[tot < FLOOR_MIN_WEIGHT] = np.nan
        out[f, v_idx, m_idx] = pos
    dt = (time.perf_counter() - t0) / F
    return out, np.isfinite(out[..., 0]), dt


def run_detector(images, uv_true, visible, session):
    """``--detector``: the dots ``facecap detect`` finds (:func:`facecap_tracker.dots.detect_dots`,
    every frame afresh) labelled perfectly: each visible marker takes the nearest detected dot
    of its colour within DETECTOR_MATCH_PX of its true position (a dot at most one marker, the
    nearest pairs first). What a per-frame detector with perfect identity reaches, without
    being given the true position (the floor is)."""
    from facecap_tracker.dots import detect_dots

    F, V, N = visible.shape
    out = np.full((F, V, N, 2), np.nan)
    t0 = time.perf_counter()
    for f in range(F):
        dots = detect_dots(images[f], session)
        for v, view in enumerate(VIEWS):
            if view not in dots.views or not len(dots[view]):
                continue
            d, idx = dots[view], np.flatnonzero(visible[f, v])
            dist = np.linalg.norm(uv_true[f, v, idx][:, None] - d.uv[None], axis=2)
            dist[dots.marker_colour[idx][:, None] != d.colour[None]] = np.inf
            taken = np.zeros(len(d), bool)
            for flat in np.argsort(dist, axis=None):
                i, j = np.unravel_index(flat, dist.shape)
                if dist[i, j] > DETECTOR_MATCH_PX:
                    break
                if np.isnan(out[f, v, idx[i], 0]) and not taken[j]:
                    out[f, v, idx[i]], taken[j] = d.uv[j], True
    dt = (time.perf_counter() - t0) / F
    return out, np.isfinite(out[..., 0]), dt


def run_lk(images, initial):
    """Pyramidal LK on grey frames from the session's initial points (V, N, 2)."""
    V, N = initial.shape[:2]
    ok0 = np.isfinite(initial[..., 0]).reshape(-1)
    pts = initial.reshape(-1, 2)[ok0].astype(np.float32).reshape(-1, 1, 2)
    alive = np.ones(len(pts), bool)
    grey = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
    out = np.full((len(images), V * N, 2), np.nan)
    out[0, ok0] = pts[:, 0]
    t0 = time.perf_counter()
    for f in range(1, len(images)):
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(grey[f - 1], grey[f], pts, None, winSize=LK_WINDOW,
                                              maxLevel=LK_LEVELS)
        alive &= st[:, 0] == 1
        pts = nxt
        cur = np.where(alive[:, None], pts[:, 0], np.nan)
        out[f, ok0] = cur
    dt = (time.perf_counter() - t0) / max(len(images) - 1, 1)
    out = out.reshape(len(images), V, N, 2)
    return out, np.isfinite(out[..., 0]), dt


def metrics(uv, measured, uv_true, visible, angle, velocity=None) -> dict:
    """The columns of the table for one method on frames (F, V, N); ``velocity`` (F, V, N, 2)
    of the truth (default: its gradient over the frames; give it for captures pooled end to
    end)."""
    err = np.linalg.norm(uv - uv_true, axis=-1)
    m = measured & visible
    e = err[m]
    row = {"rms": float(np.sqrt(np.mean(e ** 2))) if e.size else np.nan,
           "p99": float(np.percentile(e, 99)) if e.size else np.nan,
           "max": float(e.max()) if e.size else np.nan,
           "gross%": 100.0 * float((e > GROSS_PX).mean()) if e.size else np.nan,
           "gross<60": int(((err > GROSS_PX) & m & (angle <= FACING_DEG)).sum()),
           "coverage": float(m.sum() / max(visible.sum(), 1))}
    # bias along the motion: mean signed error along the true velocity (markers moving over
    # 1 px/frame, gross errors left out); interlace without correction lags here
    vel = np.gradient(uv_true, axis=0) if velocity is None else velocity
    speed = np.linalg.norm(vel, axis=-1)
    along = np.einsum("...i,...i->...", uv - uv_true, vel / np.maximum(speed, 1e-9)[..., None])
    moving = m & (speed > 1.0) & (err <= GROSS_PX)
    row["bias"] = float(np.mean(along[moving])) if moving.any() else np.nan
    for v, name in enumerate(VIEWS):
        ev = err[:, v][m[:, v]]
        row[name] = float(np.sqrt(np.mean(ev ** 2))) if ev.size else np.nan
    for lo, hi in zip(ANGLE_BINS_DEG[:-1], ANGLE_BINS_DEG[1:]):
        sel = m & (angle >= lo) & (angle < hi)
        row[f"{lo}-{hi}"] = float(np.sqrt(np.mean(err[sel] ** 2))) if sel.any() else np.nan
    return row


def print_table(rows: list[tuple[str, dict]]) -> None:
    keys = ["rms", *VIEWS, *[f"{lo}-{hi}" for lo, hi in zip(ANGLE_BINS_DEG[:-1],
                                                           ANGLE_BINS_DEG[1:])],
            "p99", "max", "gross%", "gross<60", "bias", "coverage", "ms/frame"]
    print("| capture | method | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for name, r in rows:
        cells = []
        for k in keys:
            v = r.get(k, np.nan)
            cells.append(str(v) if isinstance(v, (int, np.integer)) else
                         ("-" if not np.isfinite(v) else f"{v:.3f}" if k != "ms/frame"
                          else f"{v:.2f}"))
        print(f"| {name} | " + " | ".join(cells) + " |")


def replicated_session(session, n: int):
    """The session with n markers per view, drawn from its placed markers (repeated, the copies
    jittered by 0.3 px): the speed table's load."""
    base = session.initial_positions()
    ok = np.isfinite(base[..., 0])
    rng = np.random.default_rng(n)
    markers = []
    for i in range(n):
        src = i % len(session.markers)
        markers.append(replace(session.markers[src], name=f"m{i}", initial={
            VIEWS[v]: tuple(base[v, src] + (rng.normal(0, 0.3, 2) if i >= len(session.markers)
                                             else 0))
            for v in range(len(VIEWS)) if ok[v, src]}))
    return replace(session, markers=tuple(markers), rigid_markers=session.rigid_markers)


def speed_table(images, session, n_markers_list=(55, 300), frames: int = 60) -> None:
    """Core time per frame for synthetic sessions of n markers x 3 views on real rig frames:
    markers are placed on a grid over the image (the rig's own dots, replicated); the fastest of
    SPEED_RUNS runs, for LK too."""
    print("\n| tracks | search | tracker ms/frame | frames/s | LK ms/frame | ratio tracker/LK | "
          "tracker cpu ms/frame | frames/s (cpu) | LK cpu ms/frame | cpu ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in n_markers_list:
        s = replicated_session(session, n)
        init = s.initial_positions()
        pts = init[np.isfinite(init[..., 0])].astype(np.float32).reshape(-1, 1, 2)
        grey = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images[:frames]]
        dlk = clk = np.inf
        for _ in range(SPEED_RUNS):
            t0, c0 = time.perf_counter(), time.thread_time()
            p = pts
            for i in range(1, len(grey)):
                p, _, _ = cv2.calcOpticalFlowPyrLK(grey[i - 1], grey[i], p, None,
                                                   winSize=LK_WINDOW, maxLevel=LK_LEVELS)
            dlk = min(dlk, (time.perf_counter() - t0) / (len(grey) - 1))
            clk = min(clk, (time.thread_time() - c0) / (len(grey) - 1))
        for kernel in ("compiled", "numpy"):
            dt = ct = np.inf
            for _ in range(SPEED_RUNS):      # the fastest run: others share the cores
                tracker = MarkerTracker(s, replace(s.tracker, interlace=1, kernel=kernel))
                tracker.update(images[0], 0)
                t0, c0 = time.perf_counter(), time.thread_time()
                for i in range(1, frames):
                    tracker.update(images[i % len(images)], i)
                dt = min(dt, (time.perf_counter() - t0) / (frames - 1))
                ct = min(ct, (time.thread_time() - c0) / (frames - 1))
            print(f"| {len(pts)} ({n} x views) | {kernel} | {dt * 1e3:.2f} | {1 / dt:.0f} | "
                  f"{dlk * 1e3:.2f} | {dt / dlk:.1f} | {ct * 1e3:.2f} | {1 / ct:.0f} | "
                  f"{clk * 1e3:.2f} | {ct / clk:.1f} |")


#: The parts of a step timed by ``--sections``: (owner, attribute, label); the compiled step
#: calls the search and each stretch between the searches through these names.
SECTION_PARTS = (
    ("search_kernel", "search", "search kernel (search_kernel.search)"),
    ("tracker", "_search", "search calls (with the Python around the kernel)"),
    ("step_kernel", "track_terms", "the searched tracks' rows (track_terms)"),
    ("step_kernel", "search_result", "the matches' positions and flags (search_result)"),
    ("step_kernel", "gate", "predict, gate, polygons (gate)"),
    ("step_kernel", "retry_centres", "retry centres (retry_centres)"),
    ("step_kernel", "accept", "acceptance, one dot per track (accept)"),
    ("step_kernel", "held_dots", "held dots of the third search (held_dots)"),
    ("step_kernel", "finish", "filter update, neighbours, status (finish)"),
    ("templates", "adapt_compiled", "template adaptation (adapt_compiled)"),
    ("step_kernel", "result", "Markers2D (result)"),
    ("tracker", "_step", "the whole step"),
    ("tracker", "update", "the whole update"),
)


def section_profile(images, session, n: int = 55, frames: int = 60, runs: int = 5) -> None:
    """CPU of each part of a compiled step (SECTION_PARTS; the fastest of ``runs`` per part) on
    the speed table's load of ``n`` markers x views, ms per frame."""
    from facecap_tracker import search_kernel, step_kernel, tracker as tracker_mod
    from facecap_tracker.templates import Templates

    owners = {"search_kernel": search_kernel, "step_kernel": step_kernel,
              "tracker": tracker_mod.MarkerTracker, "templates": Templates}
    spent: dict[str, int] = {}
    saved = []

    def timed(fn, label):
        def call(*args, **kw):
            t0 = time.thread_time_ns()
            try:
                return fn(*args, **kw)
            finally:
                spent[label] = spent.get(label, 0) + time.thread_time_ns() - t0
        return call

    for owner, name, label in SECTION_PARTS:
        obj = owners[owner]
        saved.append((obj, name, getattr(obj, name)))
        setattr(obj, name, timed(getattr(obj, name), label))
    s = replicated_session(session, n)
    best: dict[str, float] = {}
    try:
        for _ in range(runs):
            tr = MarkerTracker(s, replace(s.tracker, interlace=1))
            tr.update(images[0], 0)
            spent.clear()
            for i in range(1, frames):
                tr.update(images[i % len(images)], i)
            for label, ns in spent.items():
                best[label] = min(best.get(label, np.inf), ns / 1e6 / (frames - 1))
    finally:
        for obj, name, fn in saved:
            setattr(obj, name, fn)
    print(f"\nParts of a compiled step, {n} markers x views, CPU ms per frame (fastest of {runs}; "
          f"the timers add ~1 us a call)\n")
    print("| part | ms/frame |\n|---|---|")
    for _, _, label in SECTION_PARTS:
        if label in best:
            print(f"| {label} | {best[label]:.3f} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--rigs", default=",".join(RIG_PRESETS))
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder for rendered captures (rendering is ~0.25 s/frame)")
    ap.add_argument("--profile", action="store_true", help="print the tracker's profile")
    ap.add_argument("--sections", action="store_true",
                    help="also time each part of a compiled step on the 55 x 3 load")
    ap.add_argument("--seeds", type=int, default=1,
                    help="captures per rig preset (seeds 0..N-1): single threshold decisions "
                         "change whole tracks, so compare settings over several")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seed of the first capture per preset (seeds K..K+N-1; the held-out "
                         "sets of docs/tracking.md are --first-seed 6 and 9 with --seeds 3)")
    ap.add_argument("--detector", action="store_true",
                    help="also the dots facecap detect finds in every frame, labelled "
                         "perfectly (slow: ~0.25 s a frame)")
    ap.add_argument("--perfect-report", action="store_true",
                    help="also the first variant's estimates (reported or not, predicted and "
                         "lost tracks' too) reported exactly where within 1.5 px of the truth")
    ap.add_argument("--gross", action="store_true",
                    help="also list, per track, the gross errors on markers facing the view "
                         "within 60 deg of each method (where they start, and whose dot)")
    ap.add_argument("--variants", default=None,
                    help="semicolon-separated labels of TRACKER_VARIANTS to run (default: "
                         "all); labels contain commas")
    args = ap.parse_args(argv)
    variants = [v for v in TRACKER_VARIANTS
                if args.variants is None
                or v[0] in [x.strip() for x in args.variants.split(";")]]
    if args.variants is not None and not variants:
        ap.error(f"--variants: none of {args.variants!r} is one of "
                 f"{'; '.join(v[0] for v in TRACKER_VARIANTS)}")
    rows = []
    pools: dict[str, list] = {}     # label -> per capture (uv, measured, truth, visible, angle)
    first = None
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    gross: list[str] = []
    for rig, seed in [(r, k) for r in args.rigs.split(",") for k in seeds]:
        cap = render(rig, args.frames, args.cache, seed)
        name = f"{rig} s{seed}" if args.seeds > 1 or args.first_seed else rig
        session = parse_session(cap["session"])
        images, uv_t, vis, ang = cap["images"], cap["uv"], cap["visible"], cap["angle"]
        profile_here = args.profile and first is None     # the first capture's first run
        first = first or (images, session)
        def add(label, uv, meas, dt):
            """One method's row of this capture, and its part of the pooled row."""
            r = metrics(uv, meas, uv_t, vis, ang)
            r["ms/frame"] = dt * 1e3
            rows.append((f"{name} / {label}", r))
            pools.setdefault(label, []).append((uv, meas, uv_t, vis, ang, dt))

        for label, kw in variants:
            own = [] if args.perfect_report and label == variants[0][0] else None
            uv, meas, dt, prof = run_tracker(session, images, profile_here
                                             and label == variants[0][0], estimates=own, **kw)
            add(label, uv, meas, dt)
            if own is not None:
                add(f"{label}, perfect report", *perfect_report(np.stack(own), uv_t), dt)
            if args.gross:
                names = [m.name for m in session.markers]
                gross += [f"| {name} | {label} | {row} |"
                          for row in gross_tracks(uv, meas, uv_t, vis, ang, names)]
            if prof:
                s = io.StringIO()
                pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(12)
                print(s.getvalue())
        colours = session.marker_colours()[:, ::-1].astype(np.float32)
        add("floor (true position)", *run_floor(images, uv_t, vis, colours))
        if args.detector:
            add("detector, perfect labels", *run_detector(images, uv_t, vis, session))
        add("LK", *run_lk(images, session.initial_positions()))
    print(f"\n{args.frames} frames per capture, every artefact on; errors in px; angle bins in "
          f"degrees between disc normal and (virtual) camera ray\n")
    print_table(rows)
    if len(next(iter(pools.values()), [])) > 1:
        print(f"\nPooled over the {len(next(iter(pools.values())))} captures (errors of all "
              f"captures together; gross<60 summed)\n")
        print_table(pooled_rows(pools))
    if args.gross:
        print("\nGross errors (> 3 px) on markers facing the view within 60 deg, per track "
              "(frames: the first one .. the last one; on: the marker whose true image lies "
              "within 2.5 px of the reported one, the error's most frequent)\n")
        print("| capture | method | marker | view | frames | first .. last | on |\n"
              "|---|---|---|---|---|---|---|")
        print("\n".join(gross) if gross else "| none | | | | | | |")
    speed_table(*first)
    if args.sections:
        section_profile(*first)


def gross_tracks(uv, measured, uv_true, visible, angle, names) -> list[str]:
    """Table cells (marker | view | frames | first .. last | on) of each track with gross errors
    on a facing marker (:func:`metrics`' gross<60), most first; "on" names the marker whose true
    image lies within 2.5 px of the reported position in most of those frames ("-": none, a
    slide onto skin or a silhouette)."""
    err = np.linalg.norm(uv - uv_true, axis=-1)
    bad = (err > GROSS_PX) & measured & visible & (angle <= FACING_DEG)
    rows = []
    for v, n in zip(*np.nonzero(bad.any(axis=0))):
        frames = np.flatnonzero(bad[:, v, n])
        d = np.linalg.norm(uv_true[frames, v] - uv[frames, v, n][:, None], axis=-1)  # (f, N)
        d[:, n] = np.inf
        d[~visible[frames, v]] = np.inf
        near = np.where(d.min(axis=1) < 2.5, d.argmin(axis=1), -1)
        ids, counts = np.unique(near, return_counts=True)
        on = ids[np.argmax(counts)]
        rows.append((len(frames), f"{names[n]} | {VIEWS[v]} | {len(frames)} | {frames[0]} .. "
                                  f"{frames[-1]} | {names[on] if on >= 0 else '-'}"))
    return [r for _, r in sorted(rows, key=lambda r: -r[0])]


def pooled_rows(pools: dict) -> list[tuple[str, dict]]:
    """One row per method over all its captures, end to end (single captures are chaotic:
    one threshold decision changes a whole track, docs/tracking.md)."""
    rows = []
    for label, caps in pools.items():
        if len({c[0].shape[1:] for c in caps}) != 1:
            continue                                  # captures of different layouts
        cat = [np.concatenate([c[i] for c in caps]) for i in range(5)]
        vel = np.concatenate([np.gradient(c[2], axis=0) for c in caps])
        r = metrics(*cat, velocity=vel)
        r["ms/frame"] = 1e3 * float(np.mean([c[5] for c in caps]))
        rows.append((f"pooled / {label}", r))
    return rows


if __name__ == "__main__":
    main()
