#!/usr/bin/env python3
"""The compiled search alone (facecap_tracker.search_kernel; results in docs/tracking.md, "The
compiled search").

Records every call the tracker makes to ``search_kernel.search`` while tracking a rig capture
with n markers x 3 views (the speed table's load of bench/tracker.py, interlace 1 by default),
then replays those calls: the kernel's CPU time per frame (the fastest of ``--runs`` replays),
with ``--parts`` the time of each part of a track's search (the ``# [part]`` comments of the
kernel's source, timed by a copy of it with a clock read at each; ~25 ns a read), and with
``--reference FILE`` (another version of search_kernel.py, e.g. ``git show
REV:src/facecap_tracker/facecap_tracker/search_kernel.py > /tmp/old.py``) whether every output
of every call is bit-identical to that version's, and its time.

    .venv/bin/python bench/search_kernel.py [--markers 55] [--frames 60] [--interlace 1]
        [--rig triple24] [--cache DIR] [--runs 15] [--parts] [--reference FILE]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import ctypes  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tracker import render, replicated_session  # noqa: E402  (bench/tracker.py)

from facecap_common.session import parse_session  # noqa: E402
from facecap_tracker import search_kernel  # noqa: E402
from facecap_tracker import tracker as tracker_module  # noqa: E402

#: The kernel's part markers: a comment line ``# [part] NAME`` starts part NAME (``end``: the
#: track's search ends).
PART = re.compile(r"^( *)# \[part\] (\w+)$", re.M)


def record(session, images, frames: int, interlace: int) -> list[tuple]:
    """Every search_kernel.search call (its arguments, copied) of a tracking run."""
    calls = []
    real = search_kernel.search

    def recorder(*args):
        calls.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        return real(*args)

    tr = tracker_module.MarkerTracker(session, replace(session.tracker, interlace=interlace,
                                                       kernel="compiled"))
    search_kernel.search = recorder
    try:
        for i in range(frames):
            tr.update(images[i % len(images)], i)
    finally:
        search_kernel.search = real
    return calls


def load_module(path: Path, name: str, parts: bool = False) -> tuple:
    """A copy of a search_kernel.py as module ``name`` (relative imports made absolute; with
    ``parts`` a clock read at each part marker, adding into its ``TIMES``); and the part names."""
    src = path.read_text()
    src = src.replace("from . import", "from facecap_tracker import")
    src = src.replace("from .", "from facecap_tracker.")
    names = []
    if parts:
        names = [m.group(2) for m in PART.finditer(src) if m.group(2) != "end"]

        def timer(m):
            ind, part = m.group(1), m.group(2)
            close = (f"{ind}_t1 = _now(_ts)\n{ind}times[_part] += _t1 - _t0\n{ind}_t0 = _t1\n")
            if part == names[0]:
                return f"{ind}_t0 = _now(_ts)\n{ind}_part = 0"
            if part == "end":
                return close.rstrip("\n")
            return close + f"{ind}_part = {names.index(part)}"
        src = PART.sub(timer, src)
        src = src.replace("unique_radius_px, centroid_half):",
                          "unique_radius_px, centroid_half, times):", 1)
        src = src.replace("    for t in range(k):\n        if not (np.isfinite(centres",
                          "    _ts = np.zeros(2, np.int64)\n    _t0 = 0.0\n    _part = 0\n"
                          "    for t in range(k):\n        if not (np.isfinite(centres", 1)
        src = src.replace("@_jit\ndef search(", '''@_jit
def _now(ts):
    _clock_gettime(1, ts.ctypes.data)          # CLOCK_MONOTONIC
    return ts[0] * 1e9 + ts[1]


@_jit
def search(''', 1)
        src = src.replace("cache=True", "cache=False")
    module = types.ModuleType(name)
    module.__file__ = str(path)
    if parts:
        clock = ctypes.CDLL(None).clock_gettime
        clock.argtypes = [ctypes.c_int, ctypes.c_void_p]
        clock.restype = ctypes.c_int
        module._clock_gettime = clock
    sys.modules[name] = module
    exec(compile(src, str(path), "exec"), module.__dict__)
    return module, names


def replay(fn, calls, runs: int, *extra) -> float:
    """The fastest of ``runs`` replays of ``calls`` (CPU seconds)."""
    best = np.inf
    for _ in range(runs):
        c0 = time.thread_time()
        for c in calls:
            fn(*c, *extra)
        best = min(best, time.thread_time() - c0)
    return best


def identical(a: tuple, b: tuple) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--markers", type=int, default=55, help="markers per view")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--interlace", type=int, default=1, choices=(0, 1, 2))
    ap.add_argument("--rig", default="triple24")
    ap.add_argument("--cache", type=Path, default=None, help="folder of rendered captures")
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--parts", action="store_true", help="time each part of a track's search")
    ap.add_argument("--reference", type=Path, default=None,
                    help="another search_kernel.py to compare outputs and time with")
    args = ap.parse_args(argv)
    cap = render(args.rig, max(args.frames, 2), args.cache, 0)
    session = replicated_session(parse_session(cap["session"]), args.markers)
    search_kernel.compile_now()
    calls = record(session, cap["images"], args.frames, args.interlace)
    stepped = args.frames - 1                       # frame 0 initialises: no search
    tracks = sum(len(c[2]) for c in calls)
    print(f"{len(calls)} searches of {tracks / stepped:.1f} tracks a frame over {stepped} "
          f"frames ({args.rig}, {args.markers} markers x 3 views, interlace {args.interlace})\n")
    print("| kernel | cpu ms/frame | us/track |")
    print("|---|---|---|")
    mine = replay(search_kernel.search, calls, args.runs)
    print(f"| {Path(search_kernel.__file__).name} | {mine / stepped * 1e3:.3f} | "
          f"{mine / tracks * 1e6:.2f} |")
    if args.reference is not None:
        ref, _ = load_module(args.reference, "_reference_kernel")
        t = replay(ref.search, calls, args.runs)
        same = sum(identical(search_kernel.search(*c), ref.search(*c)) for c in calls)
        print(f"| {args.reference} | {t / stepped * 1e3:.3f} | {t / tracks * 1e6:.2f} |")
        print(f"\nbit-identical outputs (best, centroid, cost, margin, rim): {same} of "
              f"{len(calls)} calls")
    if args.parts:
        timed, names = load_module(Path(search_kernel.__file__), "_timed_kernel", parts=True)
        times = np.zeros(len(names))
        least = np.full(len(names), np.inf)
        for _ in range(args.runs):
            times[:] = 0.0
            for c in calls:
                timed.search(*c, times)
            least = np.minimum(least, times)
        print("\n| part | cpu ms/frame | share |")
        print("|---|---|---|")
        for name, ns in zip(names, least):
            print(f"| {name} | {ns / stepped / 1e6:.3f} | {ns / least.sum():.0%} |")
        print(f"| (sum) | {least.sum() / stepped / 1e6:.3f} | |")


if __name__ == "__main__":
    main()
