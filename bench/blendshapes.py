#!/usr/bin/env python3
"""ARKit-52 blendshape solving against the synthetic rig's facial activations (issue 8).

For every rig preset (``facecap_sim.config.RIG_PRESETS``) the rig's markers are attached to the
generic face model, the solver (``facecap_animator.blendshapes``, default config) runs over the
rig's facial motion in the head frame (ground truth, no rendering), and the table reports, per
activation of the rig (jaw_open, lip_round, smile, brow_raise):

- ``r``: the Pearson correlation of the target shapes' summed weight with the activation
  (jawOpen; mouthPucker + mouthFunnel; mouthSmileLeft + mouthSmileRight; browInnerUp), target
  >= 0.9;
- cross-talk: the largest |correlation| of any *other* shape with the activation, among shapes
  whose weight reaches ``ACTIVE_WEIGHT`` (a shape that stays ~0 has no meaningful correlation),
  with that shape's name and peak weight.

Two conditions: ``truth`` (every marker, exact displacements) and ``measured-like`` (a marker
counts only in frames where at least two views see it, as the reconstruction needs, the finger
occlusion included; plus Gaussian noise of ``--noise-mm`` on every coordinate). A second table
gives the solve time per frame (process CPU time and wall time, p50/p95, BLAS on one thread).

    .venv/bin/python bench/blendshapes.py [--frames 300] [--noise-mm 0.3] [--sparsity 0]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from facecap_animator.arkit import ARKIT_NAMES, INDEX  # noqa: E402
from facecap_animator.attach import attach_markers  # noqa: E402
from facecap_animator.blendshapes import (BlendshapeConfig, BlendshapeSolver,  # noqa: E402
                                          generic_basis, marker_basis)
from facecap_animator.face_model import generic_model  # noqa: E402
from facecap_common.stages import FacialMotion  # noqa: E402
from facecap_sim.capture import Simulator  # noqa: E402
from facecap_sim.config import RIG_PRESETS, SimConfig  # noqa: E402
from facecap_sim.motion import ACTIONS  # noqa: E402

TARGETS = {"jaw_open": ("jawOpen",), "lip_round": ("mouthPucker", "mouthFunnel"),
           "smile": ("mouthSmileLeft", "mouthSmileRight"), "brow_raise": ("browInnerUp",)}
TARGET_R = 0.9
ACTIVE_WEIGHT = 0.05       # a shape counts for cross-talk once its weight reaches this
MIN_VIEWS = 2              # views a marker needs to be reconstructed


def corr(a, b) -> float:
    return float(np.corrcoef(a, b)[0, 1]) if np.std(a) > 1e-12 and np.std(b) > 1e-12 else 0.0


def run(sim: Simulator, frames: int, noise_mm: float, measured: bool, config, rng):
    head = sim.rig.head
    n = head.n
    attachment = attach_markers(generic_model(), head.neutral * 1e-3, head.regions, head.names)
    solver = BlendshapeSolver(marker_basis(generic_basis(), attachment), config)
    neutral = head.neutral * 1e-3
    truth, out, cpu, wall, missing = [], [], [], [], 0
    for i in range(frames):
        t_s = i / sim.fps
        xyz = neutral + sim.motion.displacement(t_s) * 1e-3
        if measured:
            seen = sim.truth(i).visible[:, :n].sum(axis=0) >= MIN_VIEWS
            xyz = xyz + rng.normal(0.0, noise_mm * 1e-3, xyz.shape)
            xyz[~seen] = np.nan
            missing += int((~seen & ~head.rigid).sum())
        motion = FacialMotion(i, sim.stamp_ns(i), xyz, neutral)
        c0, w0 = time.process_time(), time.perf_counter()
        b = solver.update(motion)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        out.append(b.weights)
        truth.append(sim.motion.weights(t_s))
    return (np.array(truth), np.array(out), np.array(cpu) * 1e3, np.array(wall) * 1e3,
            missing / frames, solver.stats)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--noise-mm", type=float, default=0.3)
    ap.add_argument("--sparsity", type=float, default=None,
                    help="BlendshapeConfig.sparsity_mm2 (default: the solver's default)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    config = BlendshapeConfig() if args.sparsity is None else \
        replace(BlendshapeConfig(), sparsity_mm2=args.sparsity)
    rng = np.random.default_rng(args.seed)
    print(f"solver: {config}\n")
    print("| rig | condition | activation | r (target shapes) | cross-talk: shape, r, peak |")
    print("|---|---|---|---|---|")
    timing, failed = [], 0
    for rig_name, rig in RIG_PRESETS.items():
        sim = Simulator(SimConfig(frames=args.frames, rig=rig))
        for measured in (False, True):
            cond = f"measured-like ({args.noise_mm:g} mm)" if measured else "truth"
            truth, w, cpu, wall, missing, stats = run(sim, args.frames, args.noise_mm,
                                                      measured, config, rng)
            if measured:
                cond += f", {missing:.1f} markers missing/frame"
            for k, act in enumerate(ACTIONS):
                names = TARGETS[act]
                r = corr(w[:, [INDEX[x] for x in names]].sum(axis=1), truth[:, k])
                failed += r < TARGET_R
                others = [(abs(corr(w[:, j], truth[:, k])), ARKIT_NAMES[j], w[:, j].max())
                          for j in range(len(ARKIT_NAMES))
                          if ARKIT_NAMES[j] not in names and w[:, j].max() >= ACTIVE_WEIGHT]
                x = max(others) if others else (0.0, "-", 0.0)
                print(f"| {rig_name} | {cond} | {act} | {r:.3f} ({' + '.join(names)}) | "
                      f"{x[1]} {x[0]:.2f}, peak {x[2]:.2f} |")
            timing.append((rig_name, cond, cpu, wall, stats))
    print("\n| rig | condition | CPU ms/frame p50 | p95 | wall ms/frame p50 | p95 | "
          "active-set iterations/frame | fallbacks |")
    print("|---|---|---|---|---|---|---|---|")
    for rig_name, cond, cpu, wall, stats in timing:
        print(f"| {rig_name} | {cond} | {np.median(cpu):.3f} | {np.percentile(cpu, 95):.3f} | "
              f"{np.median(wall):.3f} | {np.percentile(wall, 95):.3f} | "
              f"{stats.iterations / max(stats.frames, 1):.1f} | {stats.fallbacks} |")
    print(f"\nframes per run: {args.frames}; correlations below {TARGET_R}: {failed}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
