#!/usr/bin/env python3
"""Mirror proposals from the front view (``facecap_tracker.detect.propose_mirrors``) against the
rig's truth (results in docs/detect.md).

For each rig preset, seed and frame, the rig's frame is rendered with every artefact on (noise,
interlace, JPEG, glare; the finger's occlusion from frame 45) and the user's path of the set-up
page is replayed: every marker visible in the front view clicked 1.6 px off its dot and
snapped (``label_dots``), nothing placed in the mirrors, then ``propose_mirrors``. Columns per
mirror view and pooled: proposals made; correct (within CORRECT_PX of the marker's projected dot
centre); accepted (confidence at or above the page's accept threshold, 0.6) and of those the
confident wrong ones (more than WRONG_PX off: the page would pre-select them); proposals of
markers the mirror does not see (the rig's truth: facing away or hidden).

    .venv/bin/python bench/proposals.py [--rigs triple24,profile90] [--seeds 0,1,2]
        [--frames 0,20,40] [--list]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from facecap_common.session import VIEWS, parse_session
from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import RIG_PRESETS, SimConfig
from facecap_tracker.detect import label_dots, propose_mirrors
from facecap_tracker.dots import detect_dots

#: The set-up page's accept threshold (facecap_bringup.label.setup_app.ACCEPT_CONFIDENCE) and
#: facecap detect's default --min-confidence.
ACCEPT_CONFIDENCE = 0.6
#: A proposal this close to the truth is right (the snap tolerance of the page).
CORRECT_PX = 1.5
#: A proposal further than this from the truth is wrong.
WRONG_PX = 3.0
#: The user's click offset on the front view (px), as tests/test_label_browser.py.
CLICK_OFFSET_PX = (1.3, -1.0)


def run_case(rig: str, seed: int, frame: int):
    """Per mirror view: (proposed, correct, accepted, accepted_correct, confident_wrong,
    not_visible) counts and the list of confident wrong proposals."""
    sim = Simulator(SimConfig(frames=frame + 1, seed=seed, rig=RIG_PRESETS[rig]))
    truth = sim.truth(frame)
    session = parse_session(session_dict(sim, sim.truth(0), None, source_uri=None))
    dots = detect_dots(sim.image(frame), session)
    pos = np.full((len(VIEWS), len(session.markers), 2), np.nan)
    seen = truth.visible[0]
    pos[0, seen] = truth.uv[0, seen] + CLICK_OFFSET_PX
    t0 = time.perf_counter()
    lab, _ = propose_mirrors(dots, session, label_dots(dots, session, pos))
    ms = 1e3 * (time.perf_counter() - t0)
    rows, bad = {}, []
    for v, view in enumerate(VIEWS[1:], 1):
        made = np.flatnonzero(lab.proposed[v] & (lab.dot[v] >= 0))
        err = np.linalg.norm(lab.uv[v, made] - truth.uv[v, made], axis=1)
        conf = lab.confidence[v, made]
        acc = conf >= ACCEPT_CONFIDENCE
        wrong = acc & (err > WRONG_PX)
        rows[view] = np.array([len(made), np.sum(err <= CORRECT_PX), acc.sum(),
                               np.sum(acc & (err <= CORRECT_PX)), wrong.sum(),
                               np.sum(~truth.visible[v, made])])
        for i, e, c in zip(made[wrong], err[wrong], conf[wrong]):
            bad.append(f"{rig} seed {seed} frame {frame} {view} {session.markers[i].name}: "
                       f"{e:.1f} px off, confidence {c:.2f}, view angle "
                       f"{truth.view_angle[v, i]:.1f} deg, visible {bool(truth.visible[v, i])}")
    return rows, bad, ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", default=",".join(sorted(RIG_PRESETS)))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--frames", default="0,20,40")
    ap.add_argument("--list", action="store_true", help="list the confident wrong proposals")
    a = ap.parse_args()
    cols = ("proposed", "correct", "accepted", "acc. correct", "confident wrong",
            "not visible")
    print(f"| rig | view | captures | {' | '.join(cols)} | ms |")
    print("|---|---|---|" + "---|" * (len(cols) + 1))
    everything, listing = np.zeros(len(cols), int), []
    for rig in a.rigs.split(","):
        total = {v: np.zeros(len(cols), int) for v in VIEWS[1:]}
        times, n = [], 0
        for seed in map(int, a.seeds.split(",")):
            for frame in map(int, a.frames.split(",")):
                rows, bad, ms = run_case(rig, seed, frame)
                for view, r in rows.items():
                    total[view] += r
                listing += bad
                times.append(ms)
                n += 1
        for view, r in total.items():
            everything += r
            print(f"| {rig} | {view} | {n} | {' | '.join(map(str, r))} | "
                  f"{np.median(times):.0f} |")
    print(f"| all | both | | {' | '.join(map(str, everything))} | |")
    if a.list:
        print("\n".join(listing) or "no confident wrong proposal")


if __name__ == "__main__":
    main()
