#!/usr/bin/env python3
"""Deformations per second of the generic face model on one core (paper section 5, issue 7).

Drives the animator with the synthetic rig's ground-truth facial motion and times, per frame:

- ``deform``: the precomputed path, vertices = neutral + W @ control displacements (+ lids);
- ``update``: the whole stage core (missing markers, jaw rule, blink, deform) -> FaceMesh;
- ``update, 5 markers missing``: the same with 5 lip markers lost every frame (cached mask);
- ``naive region solves``: what a frame costs without the factorisation: each region's
  (n + 1 + k) system of eq. 17 solved and its kernel evaluated at the region's vertices;
- ``naive global solve``: one dense eq. 17 over every control point and every vertex.

BLAS is limited to one thread before numpy loads. Prints a markdown table.

    .venv/bin/python bench/animator.py [--frames 300]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from facecap_animator.animator import Animator  # noqa: E402
from facecap_animator.attach import attach_markers  # noqa: E402
from facecap_animator.face_model import generic_model  # noqa: E402
from facecap_animator.rbf import RBFInterpolator  # noqa: E402
from facecap_common.session import AnimationConfig  # noqa: E402
from facecap_common.stages import FacialMotion  # noqa: E402
from facecap_sim.capture import Simulator  # noqa: E402
from facecap_sim.config import SimConfig  # noqa: E402


def _time(fn, items, repeat_min_s=0.5) -> float:
    """Seconds per call of fn(item), cycling through items for at least repeat_min_s."""
    n, t0 = 0, time.perf_counter()
    while True:
        for it in items:
            fn(it)
            n += 1
        dt = time.perf_counter() - t0
        if dt >= repeat_min_s:
            return dt / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="rig frames of facial motion")
    args = ap.parse_args()

    sim = Simulator(SimConfig(frames=args.frames))
    head = sim.rig.head
    names, regions = sim.rig.marker_names, sim.rig.marker_regions
    neutral = np.full((len(names), 3), np.nan)
    neutral[: head.n] = head.neutral / 1000
    model = generic_model()
    t0 = time.perf_counter()
    att = attach_markers(model, neutral, regions, names)
    t_attach = time.perf_counter() - t0
    t0 = time.perf_counter()
    an = Animator(model, att, AnimationConfig())
    t_factor = time.perf_counter() - t0

    motions = []
    for i in range(args.frames):
        xyz = neutral.copy()
        xyz[: head.n] += sim.motion.displacement(i / sim.fps) / 1000
        motions.append(FacialMotion(i, sim.stamp_ns(i), xyz, neutral))
    lost = [names.index(n) for n in ("lip_contour_01", "lip_contour_07", "lip_surface_02",
                                     "lip_surface_08", "mouth_05")]
    motions_lost = []
    for m in motions:
        xyz = m.xyz_m.copy()
        xyz[lost] = np.nan
        motions_lost.append(FacialMotion(m.frame, m.stamp_ns, xyz, neutral))
    ctrl = [an.control_displacements(m) for m in motions]

    rows = []
    rows.append(("deform (W @ d, precomputed)", _time(lambda c: an.deform(c, 0.5), ctrl)))
    an2 = Animator(model, att, AnimationConfig())
    rows.append(("update (whole core)", _time(an2.update, motions)))
    an3 = Animator(model, att, AnimationConfig())
    rows.append(("update, 5 markers missing", _time(an3.update, motions_lost)))

    # naive: no factorisation, every frame solves eq. 17 again
    V = model.vertices
    member = an.membership
    regs = np.unique(an.control_region)
    all_d = [np.vstack([c, np.zeros((len(an.control_m) - len(c), 3))]) for c in ctrl]

    def naive_regions(d):
        out = np.zeros_like(V)
        for r in regs:
            k = np.flatnonzero(an.control_region == r)
            rows_ = np.flatnonzero(member[:, r] > 0)
            rbf = RBFInterpolator(an.control_m[k], an.config.rbf_scale_mm)
            out[rows_] += member[rows_, r, None] * (rbf.weights(V[rows_]) @ d[k])
        return out

    uniq, first = np.unique(an.control_m, axis=0, return_index=True)

    def naive_global(d):
        return RBFInterpolator(uniq, an.config.rbf_scale_mm).weights(V) @ d[first]

    rows.append(("naive region solves per frame", _time(naive_regions, all_d[:20], 1.0)))
    rows.append(("naive global solve per frame", _time(naive_global, all_d[:10], 1.0)))

    print(f"generic model: {model.n_vertices} vertices, {model.n_triangles} triangles; "
          f"{an.n_feature} feature + {an.n_jaw} jaw hypothetical + "
          f"{len(an.control_m) - an.n_feature - an.n_jaw} fixed control points; "
          f"W is {an.W.shape[0]} x {an.W.shape[1]}")
    print(f"one-off: attach markers {t_attach * 1e3:.0f} ms, factor eq. 17 + blend "
          f"{t_factor * 1e3:.0f} ms (one core)\n")
    print("| per frame | ms | frames/s |")
    print("|---|---:|---:|")
    for name, s in rows:
        print(f"| {name} | {s * 1e3:.3f} | {1 / s:,.0f} |")


if __name__ == "__main__":
    main()
