"""End-to-end 3D accuracy of `facecap process` on a bag with ground truth, and where it comes
from (issue 6's "end to end" target; results in docs/geometry.md).

Prints: the 3D RMS against the bag's truth by stamp over the marker-frames the truth sees in two
views or more, the share of those reconstructed; the same after the best single scale about the
camera (what an error of the ruler scale d explains) and after the mean offset; and the 2D bias
(mean error) of each ruler marker in each view, which sets that scale.

    .venv/bin/python bench/end_to_end.py                      # runs facecap process on the sample
    .venv/bin/python bench/end_to_end.py --out DIR            # reads an existing process output
    .venv/bin/python bench/end_to_end.py --floor [--out NEW]  # the best a 2D method could give

``--floor``: instead of the tracker, the floor of bench/tracker.py (a colour-segmented centroid
in a small window around each marker's TRUE position in each image: perfect identity, one
frame) is written as markers_2d.csv and reconstructed by ``facecap reconstruct``: the share and
RMS a tracker that never loses or swaps a dot would reach on the same images.
``--detector``: the dots ``facecap detect`` finds in each image (bench/tracker.py
``run_detector``), each given to the marker of its colour whose true position is within 2 px:
perfect identity, but the dots found, not given.

    .venv/bin/python bench/end_to_end.py --detector [--out NEW]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def read_truth(bag: Path, n: int) -> tuple[dict, dict, dict]:
    """Per stamp: truth 3D (N, 3) mm, seen in >= 2 views (N,), and the truth Markers2D."""
    from facecap_common.bag import BagReader
    from facecap_common.topics import GT_MARKERS_2D, GT_MARKERS_3D, NAMESPACE
    from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_from_msg

    xyz, two_views, uv = {}, {}, {}
    topics = [f"{NAMESPACE}/{GT_MARKERS_3D}", f"{NAMESPACE}/{GT_MARKERS_2D}"]
    for topic, msg, _, _ in BagReader(bag).messages(topics=topics):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if topic.endswith(GT_MARKERS_3D):
            p = markers_3d_from_msg(msg)
            x = np.full((n, 3), np.nan)
            x[p["marker"].astype(int)] = 1000.0 * np.stack([p["x"], p["y"], p["z"]], 1)
            xyz[stamp] = x
        else:
            m = markers_2d_from_msg(msg, n)
            uv[stamp], two_views[stamp] = m, m.measured.sum(0) >= 2
    return xyz, two_views, uv


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bag", type=Path, default=REPO / "bags" / "sample.mcap")
    ap.add_argument("--session", type=Path, default=REPO / "bags" / "sample.session.yaml")
    ap.add_argument("--out", type=Path, default=None, help="an existing facecap process output")
    ap.add_argument("--floor", action="store_true",
                    help="reconstruct the floor's 2D (centroids at the true positions) instead "
                         "of the tracker's")
    ap.add_argument("--detector", action="store_true",
                    help="reconstruct the dots facecap detect finds in each image, labelled "
                         "perfectly (the true positions only name them)")
    ap.add_argument("--sim-preset", default="sample",
                    help="the facecap_sim capture preset the bag was rendered from (its truth "
                         "viewing angles break the coverage down; '' to skip)")
    args = ap.parse_args(argv)
    from facecap_common.csvfiles import read_markers_2d, read_points_3d
    from facecap_common.session import VIEWS, load_session

    out = args.out
    reference = "floor" if args.floor else "detector" if args.detector else None
    if reference:
        if out is not None and out.exists() and any(out.iterdir()):
            ap.error(f"--{reference} --out {out}: the folder is not empty (the run writes "
                     f"markers_2d.csv and the reconstruction there)")
        out = out or Path(tempfile.mkdtemp(prefix=f"facecap-e2e-{reference}-"))
        reference_run(args.bag, args.session, out, reference)
    elif out is None:
        out = Path(tempfile.mkdtemp(prefix="facecap-e2e-"))
        subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "process", str(args.bag),
                        "--session", str(args.session), "--out", str(out), "--force",
                        "--quiet"], check=True)
    session = load_session(args.session)
    names = [m.name for m in session.markers]
    n = len(names)
    xyz, two_views, uv = read_truth(args.bag, n)
    stamps, points = read_points_3d(out / "markers_3d.csv", names)      # (F,), (F, N, 3) m
    got = dict(zip(stamps.tolist(), 1000.0 * points))
    g_all, x_all, visible = [], [], 0
    for stamp, x in xyz.items():
        seen = two_views[stamp] & np.isfinite(x[:, 0])
        visible += int(seen.sum())
        g = got.get(stamp)
        if g is None:
            continue
        ok = seen & np.isfinite(g[:, 0])
        g_all.append(g[ok])
        x_all.append(x[ok])
    g_all, x_all = np.concatenate(g_all), np.concatenate(x_all)
    d = g_all - x_all
    scale = float((g_all * x_all).sum() / (g_all * g_all).sum())
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))      # noqa: E731
    print(f"\n{out}: {len(g_all)} of {visible} truth marker-frames seen in >= 2 views "
          f"reconstructed ({len(g_all) / visible:.1%})\n")
    print("| measure | mm |\n|---|---|")
    print(f"| 3D RMS | {rms(d):.3f} |")
    print(f"| median error | {np.median(np.linalg.norm(d, axis=1)):.3f} |")
    print(f"| RMS after the best scale about the camera ({scale:.5f}) | "
          f"{rms(scale * g_all - x_all):.3f} |")
    print(f"| RMS after removing the mean offset {np.round(d.mean(0), 3).tolist()} | "
          f"{rms(d - d.mean(0)):.3f} |")
    tracked = {m.stamp_ns: m for m in read_markers_2d(out / "markers_2d.csv", names)}
    if args.sim_preset:
        coverage_by_angle(args.sim_preset, xyz, two_views, got, tracked)
    print("\n| ruler marker | view | frames | mean 2D error x, y (px) | RMS (px) |")
    print("|---|---|---|---|---|")
    for i, name in enumerate(names):
        if not any(name in ruler.markers for ruler in session.rulers):
            continue
        for v, view in enumerate(VIEWS):
            e = [m.uv[v, i] - uv[s].uv[v, i] for s, m in tracked.items()
                 if s in uv and m.measured[v, i] and uv[s].measured[v, i]]
            if e:
                e = np.array(e)
                print(f"| {name} | {view} | {len(e)} | {e[:, 0].mean():+.3f}, "
                      f"{e[:, 1].mean():+.3f} | {np.sqrt((e ** 2).sum(1).mean()):.3f} |")


def reference_run(bag: Path, session_path: Path, out: Path, method: str = "floor") -> None:
    """``out/markers_2d.csv`` of a reference 2D method of bench/tracker.py on each image of
    ``bag``, then ``facecap reconstruct`` of it into ``out``: ``floor`` (``run_floor``: the
    centroid of each marker's colour around its true position) or ``detector``
    (``run_detector``: the dots facecap detect finds, labelled perfectly)."""
    import importlib.util

    from facecap_common.csvfiles import Markers2DWriter
    from facecap_common.session import load_session
    from facecap_common.stages import Markers2D, MarkerStatus
    from facecap_tracker.sources import open_source

    spec = importlib.util.spec_from_file_location("bench_tracker", REPO / "bench" / "tracker.py")
    bench_tracker = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_tracker)
    session = load_session(session_path)
    names = [m.name for m in session.markers]
    colours = session.marker_colours()[:, ::-1].astype(np.float32)
    _, _, truth = read_truth(bag, len(names))
    out.mkdir(parents=True, exist_ok=True)
    with Markers2DWriter(out / "markers_2d.csv", names) as writer, open_source(str(bag)) as src:
        for frame in src:
            t = truth.get(frame.stamp_ns)
            if t is None:
                continue
            if method == "floor":
                uv, found, _ = bench_tracker.run_floor([frame.image], t.uv[None],
                                                       t.measured[None], colours)
            else:
                uv, found, _ = bench_tracker.run_detector([frame.image], t.uv[None],
                                                          t.measured[None], session)
            status = np.where(found[0], MarkerStatus.MEASURED, MarkerStatus.LOST)
            zero = np.where(found[0], 0.0, np.nan)
            writer.write(Markers2D(frame.index, frame.stamp_ns, uv[0], status.astype(np.uint8),
                                   zero, zero + session.tracker.sigma_base_px))
    subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "reconstruct",
                    str(out / "markers_2d.csv"), "--session", str(session_path), "--out",
                    str(out), "--force"], check=True)


#: viewing-angle bins (deg) of a marker-frame's second-best view (the one triangulation needs)
ANGLE_BINS = (0.0, 45.0, 60.0, 75.0, 90.0)


def coverage_by_angle(preset: str, xyz: dict, two_views: dict, got: dict, tracked: dict) -> None:
    """The share reconstructed of the marker-frames the truth sees in >= 2 views, by the
    viewing angle of their second-best view (disc normal to camera ray, from the rig's truth),
    and why the others have no point: the tracker measured them in fewer than two views, or
    the reconstruction dropped them."""
    from facecap_sim.capture import Simulator
    from facecap_sim.config import PRESETS

    sim = Simulator(PRESETS[preset])
    rows = {b: [0, 0, 0] for b in range(len(ANGLE_BINS) - 1)}   # seen, reconstructed, tracked
    for frame, stamp in enumerate(sorted(xyz)):
        truth = sim.truth(frame)
        angle = np.where(truth.visible, truth.view_angle, np.inf)        # (3, N)
        second = np.sort(angle, axis=0)[1]                                # (N,)
        seen = two_views[stamp] & np.isfinite(xyz[stamp][:, 0])
        g, m = got.get(stamp), tracked.get(stamp)
        done = seen & (np.isfinite(g[:, 0]) if g is not None else False)
        two_tracked = seen & ((m.measured & truth.visible).sum(0) >= 2 if m is not None
                              else False)
        b = np.clip(np.digitize(second, ANGLE_BINS) - 1, 0, len(ANGLE_BINS) - 2)
        for k in rows:
            sel = seen & (b == k)
            rows[k][0] += int(sel.sum())
            rows[k][1] += int((done & sel).sum())
            rows[k][2] += int((two_tracked & sel).sum())
    print("\n| second-best view angle | marker-frames | reconstructed | tracked in >= 2 views |")
    print("|---|---|---|---|")
    for k, (n, r, t) in rows.items():
        if n:
            print(f"| {ANGLE_BINS[k]:.0f}-{ANGLE_BINS[k + 1]:.0f} deg | {n} | {r / n:.1%} | "
                  f"{t / n:.1%} |")


if __name__ == "__main__":
    main()
