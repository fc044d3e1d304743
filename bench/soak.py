"""Soak test (not in CI): frame_source loops bags/sample.mcap at 60 Hz into a recorder, N minutes.

Reports the resident memory (RSS) of both processes over time, its growth after warm-up (target
under 5 %), and lost frames (published by frame_source but not in the recorded bag; target 0).
The recorder records ``image_raw/compressed`` (JPEG, ~40 kB per frame) so that ten minutes fit
on a disk (raw 720x480 frames would be 60 MB/s).

    .venv/bin/python bench/soak.py --minutes 10 [--rate 60] [--out /tmp/soak]

Results are recorded in docs/robustness.md.
"""
from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "sample.mcap"
TOPIC = "/facecap/image_raw/compressed"
# RSS is compared from this long after the start: imports, DDS discovery and the first
# allocations of the frame path settle in the first seconds.
WARMUP_S = 20.0
# How often RSS is sampled.
SAMPLE_PERIOD_S = 5.0
# After frame_source ended (its frames acknowledged), time for the recorder to write the last.
DRAIN_S = 2.0


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=60.0, help="frames per second (default 60)")
    ap.add_argument("--out", default="/tmp/facecap_soak", help="run folder (bag and logs)")
    args = ap.parse_args(argv)

    from facecap_bringup.launch import Graph, NodeSpec, private_domain_id
    from facecap_common.bag import BagReader

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "soak.mcap"
    frames = int(args.minutes * 60 * args.rate)
    samples: list[tuple[float, int, int]] = []   # (t, frame_source kB, recorder kB)
    with Graph(out / "run", domain_id=private_domain_id()) as graph:
        rec = graph.start(NodeSpec("recorder", "facecap_bringup.recorder_node",
                                   {"output": str(bag), "overwrite": True, "topics": [TOPIC]}))
        src = graph.start(NodeSpec("frame_source", "facecap_tracker.frame_source_node",
                                   {"source": str(SAMPLE), "loop": True, "rate": str(args.rate),
                                    "max_frames": frames, "publish_compressed": True,
                                    "wait_for_subscribers": 1}))
        t0 = time.monotonic()
        next_sample = t0 + WARMUP_S
        while src.poll() is None:
            now = time.monotonic()
            if now >= next_sample:
                samples.append((now - t0, rss_kb(src.pid), rss_kb(rec.pid)))
                next_sample += SAMPLE_PERIOD_S
                print(f"  t={now - t0:6.0f} s  frame_source {samples[-1][1] / 1024:6.1f} MB  "
                      f"recorder {samples[-1][2] / 1024:6.1f} MB", flush=True)
            time.sleep(0.5)
        elapsed = time.monotonic() - t0
        graph.wait("frame_source", timeout=1)
        time.sleep(DRAIN_S)
        graph.stop("recorder")
        log = (out / "run" / "frame_source.log").read_text()

    m = re.search(r"published (\d+) frames in ([\d.]+) s \(mean ([\d.]+) Hz, (\d+) late\)", log)
    published, late = (int(m.group(1)), int(m.group(4))) if m else (frames, -1)
    recorded = BagReader(bag).message_counts().get(TOPIC, 0)

    def growth(col: int) -> float:
        if len(samples) < 2:
            return float("nan")
        first = samples[0][col]
        tail = sorted(s[col] for s in samples[-max(1, len(samples) // 4):])
        return 100.0 * (tail[len(tail) // 2] - first) / first

    rows = [
        ("duration", f"{elapsed:.0f} s ({args.minutes:g} min at {args.rate:g} Hz)"),
        ("frames published / recorded", f"{published} / {recorded}"),
        ("lost frames", str(published - recorded)),
        ("late frames (pacer)", str(late)),
        ("frame_source RSS after warm-up -> end",
         f"{samples[0][1] / 1024:.1f} -> {samples[-1][1] / 1024:.1f} MB "
         f"({growth(1):+.1f} %)" if samples else "n/a"),
        ("recorder RSS after warm-up -> end",
         f"{samples[0][2] / 1024:.1f} -> {samples[-1][2] / 1024:.1f} MB "
         f"({growth(2):+.1f} %)" if samples else "n/a"),
        ("bag size", f"{bag.stat().st_size / 2**20:.0f} MiB"),
    ]
    width = max(len(k) for k, _ in rows)
    print("facecap soak")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    ok = published == recorded and all(abs(growth(c)) < 5.0 for c in (1, 2))
    print(f"  {'result':<{width}}  {'ok' if ok else 'FAILED (target: no lost frames, RSS < 5 %)'}")
    bag.unlink(missing_ok=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
