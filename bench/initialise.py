"""Initialisation mid-take: the seeds-only start against the registered one (docs/tracking.md).

A tracker started at frame S (a restart, a live camera, ``--start-frame S``) initialised from the
session's first-frame positions (``tracker.initialise: seeds``) or by registering that layout to
the dots of frame S (``register``, :mod:`facecap_tracker.initialise`), against a tracker started
at frame 0 over the same frames. Per start: the share of the visible seeded marker-views measured
within ``INIT_TOL_PX`` of the truth in the first frame (worst view, and per view), the wrong
ones (measured further), then the RMS (px) and coverage of frames S..end.

    .venv/bin/python bench/initialise.py                 # bags/sample.mcap and profile90
    .venv/bin/python bench/initialise.py --only sample   # the bag only (seconds)
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
STARTS = (20, 40, 60)
INIT_TOL_PX = 1.5
#: Frames rendered of the synthetic rig (frame 0 for the frame-0 tracker, up to the last start
#: plus the tracked stretch).
RIG_FRAMES = 75


def sample_capture():
    """bags/sample.mcap: (images, truth uv (F, V, N, 2), visible (F, V, N), session)."""
    from facecap_common.bag import BagReader
    from facecap_common.session import load_session
    from facecap_common.topics import GT_MARKERS_2D, IMAGE_COMPRESSED, NAMESPACE
    from facecap_common.wire.image import compressed_from_msg
    from facecap_common.wire.markers import markers_2d_from_msg

    session = load_session(REPO / "bags" / "sample.session.yaml")
    n = len(session.markers)
    images, uv, vis = [], [], []
    topics = [f"{NAMESPACE}/{IMAGE_COMPRESSED}", f"{NAMESPACE}/{GT_MARKERS_2D}"]
    for topic, msg, _, _ in BagReader(REPO / "bags" / "sample.mcap").messages(topics=topics):
        if topic.endswith(IMAGE_COMPRESSED):
            images.append(compressed_from_msg(msg))
        else:
            m = markers_2d_from_msg(msg, n)
            uv.append(m.uv)
            vis.append(m.measured)
    return images, np.stack(uv), np.stack(vis), session


def rig_capture(rig: str, frames: int = RIG_FRAMES):
    """A synthetic capture of the rig preset ``rig`` (every artefact on): as sample_capture."""
    from facecap_common.session import parse_session
    from facecap_sim.capture import Simulator, session_dict
    from facecap_sim.config import RIG_PRESETS, SimConfig

    sim = Simulator(SimConfig(frames=frames, rig=RIG_PRESETS[rig]))
    truths = [sim.truth(i) for i in range(frames)]
    sd = session_dict(sim, truths[0], "camera_info.yaml")
    K = sim.rig.K
    sd["camera"] = {"width": sim.rig.camera.width, "height": sim.rig.camera.height,
                    "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                    "cy": float(K[1, 2])}
    images = [sim.image(i) for i in range(frames)]
    return (images, np.stack([t.uv for t in truths]), np.stack([t.visible for t in truths]),
            parse_session(sd))


def track(session, images, start: int, mode: str) -> tuple:
    """Markers2D of a tracker started at frame ``start`` with ``tracker.initialise: mode`` up
    to the last frame, and the milliseconds of its first update (the initialisation)."""
    from facecap_tracker.tracker import MarkerTracker

    tracker = MarkerTracker(session, replace(session.tracker, initialise=mode),
                            at_reference=start == 0)
    t = time.perf_counter()
    out = [tracker.update(images[start], start)]
    ms = 1e3 * (time.perf_counter() - t)
    return out + [tracker.update(images[f], f) for f in range(start + 1, len(images))], ms


def initial_share(m, uv, visible, seeded) -> tuple:
    """Per view: share of the visible seeded marker-views measured within INIT_TOL_PX of the
    truth ``uv`` (V, N, 2), and the count measured further (wrong)."""
    e = np.linalg.norm(m.uv - uv, axis=2)
    vis = visible & seeded
    good = (vis & m.measured & (e < INIT_TOL_PX)).sum(axis=1)
    wrong = (vis & m.measured & (e >= INIT_TOL_PX)).sum(axis=1)
    return good / np.maximum(vis.sum(axis=1), 1), wrong


def accuracy(markers, uv, visible, first: int) -> tuple:
    """(RMS px, coverage) of ``markers`` (frames first, first + 1, ...) against the truth."""
    errors, seen, measured = [], 0, 0
    for i, m in enumerate(markers):
        t, v = uv[first + i], visible[first + i]
        ok = v & m.measured
        seen += int(v.sum())
        measured += int(ok.sum())
        errors.append(np.linalg.norm(m.uv[ok] - t[ok], axis=1))
    e = np.concatenate(errors)
    return float(np.sqrt(np.mean(e ** 2))), measured / max(seen, 1)


def rows(name, capture, starts=STARTS) -> list:
    images, uv, visible, session = capture
    seeded = np.isfinite(session.initial_positions()[..., 0])
    ref, _ = track(session, images, 0, "seeds")
    out = []
    for s in starts:
        share0, wrong0 = initial_share(ref[s], uv[s], visible[s], seeded)
        out.append((name, s, "frame 0", share0, wrong0, *accuracy(ref[s:], uv, visible, s),
                    float("nan")))
        for mode in ("seeds", "register"):
            got, ms = track(session, images, s, mode)
            share, wrong = initial_share(got[0], uv[s], visible[s], seeded)
            out.append((name, s, mode, share, wrong, *accuracy(got, uv, visible, s), ms))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("sample", "profile90"), default=None)
    args = ap.parse_args(argv)
    table = []
    if args.only in (None, "sample"):
        table += rows("sample.mcap", sample_capture())
    if args.only in (None, "profile90"):
        table += rows("profile90", rig_capture("profile90"))
    print(f"{'capture':12} {'start':>5} {'init':9} {'<1.5px worst':>12} {'per view':>17} "
          f"{'wrong':>8} {'RMS px':>7} {'cover':>6} {'init ms':>8}")
    for name, s, mode, share, wrong, rms, cov, ms in table:
        per = " ".join(f"{x:.2f}" for x in share)
        print(f"{name:12} {s:5d} {mode:9} {share.min():12.2f} {per:>17} "
              f"{'/'.join(str(int(w)) for w in wrong):>8} {rms:7.3f} {cov:6.3f} {ms:8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
