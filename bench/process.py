"""Offline speed of ``facecap process``: fixed costs against the per-frame cost of each stage.

Runs ``facecap process CAPTURE --out TMP --quiet`` (every output: CSVs, capture.mcap,
facecap.rrd, markers.c3d, face.glb, report.json) as a command, timed from outside, on the
sample (75 frames) and on longer captures of the sample played forward and back
(``bench/graph.py``'s ``make_capture``, cached in ``out/bench_process/``). Prints

1. per run: frames, wall time, x real time, and report.json's ``timing`` (written by
   ``facecap process``): each stage's ms/frame (reading, core, writing) and each fixed cost
   (start-up = the interpreter and the imports, opening the files, the face model, the
   attachment, the mirror-plane estimate, the exports, the close);
2. the fit over the runs' lengths of wall = fixed + frames x per-frame (least squares): what a
   long take costs per frame, measured without trusting the in-process clocks.

    .venv/bin/python bench/process.py                       # 75 and 300 frames
    .venv/bin/python bench/process.py --frames 75,150,450 --repeat 2
    .venv/bin/python bench/process.py --pythonpath /tmp/old/src   # another tree's sources
    .venv/bin/python bench/process.py --rerun-modes     # RerunLog: log calls against columns

``--pythonpath ROOT`` runs the ``facecap_*`` packages under ROOT (e.g. ``git archive`` of an older
commit) instead of the venv's, for before/after tables (an old tree has no ``timing`` in its
report: only wall and the fit). ``--repeat N`` keeps each length's fastest run (the machine is
shared: the minimum is the least disturbed). CPU time (user + system of the command, all its
threads) depends less on the other jobs of a shared machine than wall time.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_FRAMES = 75
REAL_TIME_FPS = 30.0         # the sample's rate
CACHE = REPO / "out" / "bench_process"
TARGET_X_REAL_TIME = 10.0    # issue 9: process at least 10x real time


def capture_of(frames: int) -> Path:
    """The sample itself, or a capture of ``frames`` frames (the sample forward and back)."""
    if frames == SAMPLE_FRAMES:
        return SAMPLE
    sys.path.insert(0, str(Path(__file__).parent))
    from graph import make_capture
    return make_capture("720x480", frames, CACHE)[0]


def run_once(capture: Path, pythonpath: str | None, extra: list[str]) -> dict:
    """One ``facecap process`` command: wall time (outside), its report."""
    out = Path(tempfile.mkdtemp(prefix="facecap_bench_process_"))
    env = dict(os.environ)
    if pythonpath:
        roots = sorted(str(p) for p in Path(pythonpath).glob("facecap_*") if p.is_dir())
        env["PYTHONPATH"] = os.pathsep.join(roots + [env.get("PYTHONPATH", "")])
    try:
        cmd = [sys.executable, "-m", "facecap_bringup.cli", "process", str(capture),
               "--out", str(out / "o"), "--quiet", *extra]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        if r.returncode != 0:
            raise RuntimeError(f"facecap process failed: {r.stderr.strip()[-500:]}")
        report = json.loads((out / "o" / "report.json").read_text())
        frames = int(report["frames"])
        core_s = frames * float(report.get("core_ms_per_frame") or 0.0) / 1000.0
        return {"frames": frames, "wall_s": wall, "cpu_s": cpu,
                "tracker_core_s": core_s, "not_tracker_s": wall - core_s,
                "timing": report.get("timing"),
                "stages_s": {"tracking": report.get("elapsed_s"),
                             "reconstruction": (report.get("reconstruction") or {}).get(
                                 "elapsed_s"),
                             "animation": (report.get("animation") or {}).get("elapsed_s")}}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def fit(runs: list[dict], key: str = "wall_s") -> tuple[float, float] | None:
    """(fixed s, per-frame ms) of ``key`` (wall or CPU s) = fixed + frames * per_frame over
    runs of 2+ lengths."""
    n = np.array([r["frames"] for r in runs], float)
    if len(set(n)) < 2:
        return None
    A = np.stack([np.ones_like(n), n], axis=1)
    (fixed, slope), *_ = np.linalg.lstsq(A, np.array([r[key] for r in runs]), rcond=None)
    return float(fixed), 1000.0 * float(slope)


def table(runs: list[dict]) -> list[str]:
    """Markdown rows: one column per run, rows of report.json ``timing``."""
    head = "| | " + " | ".join(f"{r['frames']} frames" for r in runs) + " |"
    lines = [head, "|---" * (len(runs) + 1) + "|"]

    def row(name, values):
        lines.append(f"| {name} | " + " | ".join(values) + " |")
    row("wall s (outside)", [f"{r['wall_s']:.2f}" for r in runs])
    row("CPU s (user + system, all threads)", [f"{r['cpu_s']:.2f}" for r in runs])
    row("x real time", [f"{r['frames'] / REAL_TIME_FPS / r['wall_s']:.3f}" for r in runs])
    row("tracker core s (report.json core_ms_per_frame)",
        [f"{r['tracker_core_s']:.2f}" for r in runs])
    row("wall minus the tracker core s", [f"{r['not_tracker_s']:.2f}" for r in runs])
    timings = [r["timing"] or {} for r in runs]
    if not any(timings):
        row("stage s (tracking / reconstruction / animation)",
            [" / ".join(str(v) for v in r["stages_s"].values()) for r in runs])
        return lines
    keys = []
    for t in timings:
        for stage, parts in t.get("per_frame_ms", {}).items():
            for part in (parts if isinstance(parts, dict) else {}):
                if (stage, part) not in keys:
                    keys.append((stage, part))
    for stage, part in keys:
        row(f"{stage} {part} ms/frame",
            [f"{t['per_frame_ms'].get(stage, {}).get(part, float('nan')):.2f}" for t in timings])
    row("**per frame ms**", [f"**{t['per_frame_ms']['total']:.2f}**" for t in timings])
    fixed = []
    for t in timings:
        fixed += [k for k in t.get("fixed_s", {}) if k not in fixed]
    for k in fixed:
        row(f"{k} s", [f"{t['fixed_s'].get(k, float('nan')):.3f}" for t in timings])
    row("**fixed s**", [f"**{t['fixed_total_s']:.2f}**" for t in timings])
    row("long-take x real time (per frame only)",
        [f"{t['steady_x_real_time']:.3f}" for t in timings])
    return lines


def rerun_modes(frames: int = SAMPLE_FRAMES, rounds: int = 4) -> dict:
    """In this process: ``RerunLog`` writing a synthetic take with the sample's sizes (57
    markers in 3 views measured / predicted / lost at random, a 40 kB JPEG, the 8288-vertex
    mesh, the head pose, the plotted weights) one ``log`` per entity per frame (as before) and
    as columns, alternately ``rounds`` times; {mode: (best wall ms/frame, best CPU ms/frame)},
    the close (flush, .rrd footer) included."""
    from facecap_animator.face_model import generic_model
    from facecap_bringup.rerun_log import RerunLog
    from facecap_common.bag.session import session_from_bag
    from facecap_common.stages import Blendshapes, Markers2D

    session = session_from_bag(SAMPLE)
    model = generic_model()
    rng = np.random.default_rng(0)
    V, N = 3, len(session.markers)
    take = []
    for f in range(frames):
        status = rng.choice([0, 1, 2], size=(V, N), p=[0.75, 0.1, 0.15]).astype(np.uint8)
        uv = np.where(status[..., None] == 2, np.nan, rng.uniform(0, 480, (V, N, 2)))
        xyz = rng.normal(0, 0.05, (N, 3)) + [0, 0, 0.5]
        m2 = Markers2D(f, f * 33_333_333, uv, status, np.full((V, N), np.nan),
                       np.full((V, N), np.nan))
        mesh = model.vertices + rng.normal(0, 1e-3, model.vertices.shape)
        names = ("jawOpen", "mouthFunnel", "mouthPucker", "browInnerUp")
        take.append((m2, xyz, np.eye(3), mesh, Blendshapes(f, m2.stamp_ns, names,
                                                            rng.random(len(names)))))
    jpeg = rng.integers(0, 256, 40_000, dtype=np.uint8).tobytes()

    def write(columns: bool) -> tuple[float, float]:
        out = Path(tempfile.mkdtemp(prefix="facecap_bench_rrd_"))
        try:
            w0, c0 = time.perf_counter(), time.process_time()
            with RerunLog(session, save=out / "x.rrd", columns=columns) as log:
                for m2, xyz, R, mesh, b in take:
                    log.set_frame(m2.frame, m2.stamp_ns)
                    log.log_image(jpeg=jpeg)
                    log.log_markers_2d(m2)
                    log.log_markers_3d(xyz)
                    log.log_head_pose(R, xyz[0])
                    log.log_face_mesh(mesh, model.triangles)
                    log.log_blendshapes(b)
            return (1000 * (time.perf_counter() - w0) / frames,
                    1000 * (time.process_time() - c0) / frames)
        finally:
            shutil.rmtree(out, ignore_errors=True)

    write(False)       # warm-up: imports, rerun's threads
    runs: dict = {"log": [], "columns": []}
    for _ in range(rounds):
        runs["log"].append(write(False))
        runs["columns"].append(write(True))
    return {mode: (min(w for w, _ in r), min(c for _, c in r)) for mode, r in runs.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", default=f"{SAMPLE_FRAMES},300",
                    help="capture lengths, comma separated (75 = the sample itself)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per length (fastest kept)")
    ap.add_argument("--pythonpath", metavar="ROOT",
                    help="run the facecap_* packages under ROOT instead of the venv's")
    ap.add_argument("--json", metavar="FILE", help="also write the runs as JSON")
    ap.add_argument("--rerun-modes", action="store_true",
                    help="only time RerunLog per-call logging against columns, in-process")
    ap.add_argument("extra", nargs="*", help="more facecap process options (after --)")
    a = ap.parse_args(argv)
    if a.rerun_modes:
        load = " ".join(f"{v:.1f}" for v in os.getloadavg())
        print(f"RerunLog, {SAMPLE_FRAMES} synthetic frames of the sample's sizes (load average "
              f"{load}); best of 4, close included\n")
        print("| mode | wall ms/frame | CPU ms/frame (all threads) |\n|---|---|---|")
        for mode, (wall, cpu) in rerun_modes().items():
            print(f"| {mode} | {wall:.2f} | {cpu:.2f} |")
        return 0
    runs = []
    for frames in (int(f) for f in a.frames.split(",")):
        capture = capture_of(frames)
        best = min((run_once(capture, a.pythonpath, a.extra) for _ in range(a.repeat)),
                   key=lambda r: r["wall_s"])
        runs.append(best)
        print(f"{frames} frames: {best['wall_s']:.2f} s", file=sys.stderr, flush=True)
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"facecap process ({a.pythonpath or 'this tree'}; load average {load}; "
          f"{os.cpu_count()} cores)")
    print()
    print("\n".join(table(runs)))
    f = fit(runs)
    if f is not None:
        fixed, per_frame = f
        x = 1000.0 / REAL_TIME_FPS / per_frame
        print()
        print(f"fit over the lengths: wall = {fixed:.2f} s + frames x {per_frame:.2f} ms; a long "
              f"take runs at {x:.3f}x real time (target {TARGET_X_REAL_TIME:g}x: "
              f"{1000.0 / REAL_TIME_FPS / TARGET_X_REAL_TIME:.1f} ms/frame in all)")
        cpu_fixed, cpu_per_frame = fit(runs, "cpu_s")
        print(f"the same fit of the CPU time: {cpu_fixed:.2f} s + frames x {cpu_per_frame:.2f} ms")
        rest_fixed, rest_per_frame = fit(runs, "not_tracker_s")
        print(f"... of the wall time minus the tracker core (everything else): "
              f"{rest_fixed:.2f} s + frames x {rest_per_frame:.2f} ms")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "fit": f}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
