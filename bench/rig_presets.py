"""The rig presets side by side, and the sweep the near-profile mirrors were chosen from.

    .venv/bin/python bench/rig_presets.py [--frames 45] [--no-sweep]

Table 1, per preset over frames 0..F-1 (truth only, artefacts off): the mirror viewing angle
(face frontal direction vs the direction to each mirror's virtual camera, 2 d u), the mean angle
at which the mirrors see the face markers they show, face markers per view, ruler dots seen by
front and mirror together (scale needs two per mirror), ear markers seen in front plus a mirror,
and the self-test (dot centroid vs projected truth) at frames 0 and 40.

Table 2 (profile90 around its design point, frame 0): mirror angle, offset and pivot depth
against the viewing angle, head markers the mirrors show, markers the glass cuts off (facing
the virtual camera but outside the glass) and the clearance between the mirror regions and the
front-view markers. Results are recorded in docs/sim-rigs.md.
"""
from __future__ import annotations

import argparse
import itertools
from dataclasses import replace

import numpy as np

from facecap_sim.capture import Simulator
from facecap_sim.config import RIG_PRESETS, ArtefactConfig, SimConfig
from facecap_sim.selftest import check_centroids

SELF_TEST_FRAMES = (0, 40)
SWEEP = {"mirror_angle_deg": (36.0, 40.0, 44.0), "mirror_offset_mm": (130.0, 150.0, 170.0),
         "mirror_depth_mm": (-80.0, -60.0, -40.0)}


def _sim(rig, frames: int) -> Simulator:
    return Simulator(SimConfig(frames=frames, rig=rig, artefacts=ArtefactConfig().clean()))


def mirror_angles(sim: Simulator, truth) -> np.ndarray:
    """(2,) degrees between the face's frontal direction and each virtual camera."""
    out = []
    for m in sim.rig.mirrors:
        to_cam = 2.0 * m.d * m.u - truth.t
        out.append(np.degrees(np.arccos(-truth.R[:, 2] @ to_cam / np.linalg.norm(to_cam))))
    return np.array(out)


def preset_row(name: str, frames: int) -> str:
    sim = _sim(RIG_PRESETS[name], frames)
    regions = np.array(sim.rig.marker_regions)
    face = ~np.isin(regions, ("ear", "ruler"))
    ruler, ear = regions == "ruler", regions == "ear"
    truths = [sim.truth(i) for i in range(frames)]
    ang = np.array([mirror_angles(sim, t) for t in truths])
    vis = np.stack([t.visible for t in truths])
    va = np.stack([t.view_angle for t in truths])
    marker_ang = va[:, 1:, face][vis[:, 1:, face]].mean()
    per_view = vis[:, :, face].sum(2).mean(0)
    rul = min(((vis[:, 0] & vis[:, v])[:, ruler].sum(1)).min() for v in (1, 2))
    ears = (vis[:, 0, ear] & (vis[:, 1, ear] | vis[:, 2, ear])).all(0).sum()
    worst = max(check_centroids(sim.cfg, f).worst_px for f in SELF_TEST_FRAMES if f < frames)
    return (f"| {name} | {ang.mean():.1f} ({ang.min():.1f}-{ang.max():.1f}) | {marker_ang:.1f} | "
            f"{per_view[0]:.0f} / {per_view[1]:.1f} / {per_view[2]:.1f} | {rul} | "
            f"{ears}/{ear.sum()} | {worst:.3f} |")


def sweep_rows() -> list[str]:
    base = RIG_PRESETS["profile90"]
    rows = []
    for a, off, dep in itertools.product(*SWEEP.values()):
        rig = replace(base, mirror_angle_deg=a, mirror_offset_mm=off, mirror_depth_mm=dep)
        sim = _sim(rig, 1)
        r, tr, sc = sim.rig, sim.truth(0), sim.scene(0)
        cut = 0
        for v in (1, 2):
            c, n = sc.marker_discs(v, r.mirrors)
            facing = -np.einsum("ij,ij->i", n, c) / np.linalg.norm(c, axis=1) \
                > r.cfg.min_facing_cos
            cut += int((facing & ~tr.visible[v]).sum())
        polys = r.view_polygons()
        front = tr.uv[0][tr.visible[0]]
        clear = min(front[:, 0].min() - polys["mirror_left"][:, 0].max(),
                    polys["mirror_right"][:, 0].min() - front[:, 0].max())
        head = ~np.isin(np.array(r.marker_regions), ("ruler",))
        mark = " (profile90)" if (a, off, dep) == (base.mirror_angle_deg, base.mirror_offset_mm,
                                                   base.mirror_depth_mm) else ""
        rows.append(f"| {a:.0f} | {off:.0f} | {dep:.0f} | {mirror_angles(sim, tr).mean():.1f} | "
                    f"{int(tr.visible[1:, head].sum())} | {cut} | {clear:.1f}{mark} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=45)
    ap.add_argument("--no-sweep", action="store_true")
    args = ap.parse_args()
    print(f"Rig presets, frames 0..{args.frames - 1}, artefacts off\n")
    print("| rig | mirror view angle, deg (range) | face markers in mirrors seen at, deg | "
          "face markers front / left / right | ruler dots front+mirror (min) | ears "
          "front+mirror | self-test worst px |")
    print("|---|---|---|---|---|---|---|")
    for name in RIG_PRESETS:
        print(preset_row(name, args.frames))
    if not args.no_sweep:
        print("\nprofile90 sweep, frame 0\n")
        print("| angle deg | offset mm | depth mm | view angle deg | head markers in mirrors | "
              "cut by glass | front clearance px |")
        print("|---|---|---|---|---|---|---|")
        print("\n".join(sweep_rows()))


if __name__ == "__main__":
    main()
