#!/usr/bin/env python3
"""How fast a killed stage comes back under ``facecap launch``: warm spare against cold restart.

Runs ``facecap launch`` on ``bags/sample.mcap`` (looping) in its own ``ROS_DOMAIN_ID``, and a
bench-side subscriber notes when each ``markers_2d`` and ``markers_3d`` arrives. Then, ``--kills``
times, SIGKILLs the node named by ``--node`` (its current pid, from the launcher's
"<node> restarted (pid N...)" lines) once its warm spare is ready (or, with ``--spares none``,
once the previous restart answered), and measures the time from the kill to the first message
of the new process on each topic. Prints one table per mode with every kill and the median.

    .venv/bin/python bench/restart.py [--kills 5] [--node tracker] [--modes warm,cold]

Issue 9's target: markers_3d resumes within 2 s of killing the tracker.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FACECAP = REPO / ".venv" / "bin" / "facecap"
TOPICS = ("markers_2d", "markers_3d")
#: a kill waits this long after the previous recovery, so each starts from a steady graph (s)
SETTLE_S = 3.0
RESTARTED = re.compile(r"(\w+) restarted \(pid (\d+)")


class Lines:
    """The launcher's output lines, with their arrival times, read on a thread."""

    def __init__(self, stream):
        self.lines: list[tuple[float, str]] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            with self.cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self.cond.notify_all()

    def wait(self, pattern: str, start: int = 0, timeout: float = 90.0) -> re.Match:
        return self.wait_line(pattern, start, timeout)[0]

    def wait_line(self, pattern: str, start: int = 0, timeout: float = 90.0
                  ) -> tuple[re.Match, int]:
        """The first match of ``pattern`` in a line from index ``start`` on, and its index."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self.cond:
            i = start
            while True:
                for i in range(i, len(self.lines)):
                    m = rx.search(self.lines[i][1])
                    if m:
                        return m, i
                i = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SystemExit(f"bench/restart: no {pattern!r} in {timeout:g} s:\n"
                                     + "\n".join(t for _, t in self.lines[-20:]))
                self.cond.wait(left)


def run_mode(mode: str, node: str, kills: int, domain: int) -> list[dict]:
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from facecap_common.dds import ensure_dds_profile
    from facecap_common.qos import DATA_QOS

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ensure_dds_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    ros = rclpy.create_node("bench_restart", context=ctx)
    arrivals = {t: [] for t in TOPICS}
    for t in TOPICS:
        ros.create_subscription(PointCloud2, f"/facecap/{t}",
                                lambda m, a=arrivals[t]: a.append(time.monotonic()), DATA_QOS)
    stop = threading.Event()

    def spin():
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(ros)
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    run_dir = Path(f"/tmp/facecap-bench-restart-{os.getpid()}-{mode}")
    cmd = [str(FACECAP), "launch", "--session", str(REPO / "bags" / "sample.session.yaml"),
           "--source", str(REPO / "bags" / "sample.mcap"), "--loop", "--restart-backoff",
           "0.2", "--run-dir", str(run_dir)] + (["--spares", "none"] if mode == "cold" else [])
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    out = Lines(p.stdout)
    rows = []
    try:
        up = out.wait(r"every node is up: (.*)$").group(1)
        pid = int(re.search(rf"{node} \(pid (\d+)\)", up).group(1))
        after_ready = 0          # where the next spare's "ready" line is looked for
        for k in range(kills):
            if mode == "warm":       # the spare for this kill is ready
                _, i = out.wait_line(rf"\[{node} spare\] {node}: standby: ready", after_ready)
                after_ready = i + 1
            time.sleep(SETTLE_S)
            mark = len(out.lines)
            killed = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            pid = int(out.wait(rf"{node} restarted \(pid (\d+)", start=mark).group(1))
            with out.cond:      # what arrives after the launcher said so is the new process's
                cutoff = max([t for t, line in out.lines[mark:]
                              if re.search(rf"{node} restarted", line)][0], killed + 0.05)
            deadline = time.monotonic() + 30
            first = {}
            while len(first) < len(TOPICS) and time.monotonic() < deadline:
                for t in TOPICS:
                    later = [a for a in list(arrivals[t]) if a > cutoff]
                    if later and t not in first:
                        first[t] = later[0] - killed
                time.sleep(0.05)
            rows.append(first)
            print(f"  {mode} kill {k + 1}: " + ", ".join(f"{t} {v:.2f} s"
                                                         for t, v in first.items()),
                  flush=True)
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
        stop.set()
        spinner.join(2)
        ros.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--node", default="tracker")
    ap.add_argument("--modes", default="warm,cold")
    args = ap.parse_args(argv)
    results = {}
    for i, mode in enumerate(args.modes.split(",")):
        results[mode] = run_mode(mode, args.node, args.kills, 150 + os.getpid() % 40 + i)
    print(f"\n| {args.node} killed | " + " | ".join(f"{t}: median (min-max) s"
                                                  for t in TOPICS) + " |")
    print("|---|" + "---|" * len(TOPICS))
    for mode, rows in results.items():
        cells = []
        for t in TOPICS:
            v = [r[t] for r in rows if t in r]
            cells.append(f"{statistics.median(v):.2f} ({min(v):.2f}-{max(v):.2f})" if v
                         else "none")
        label = "warm spare" if mode == "warm" else "cold restart"
        print(f"| {label}, {len(rows)} kills | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
