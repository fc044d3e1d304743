"""Start facecap nodes as separate processes and always reap them (``launch`` is not on PyPI).

Each node runs as ``python -m <module> --ros-args --params-file <yaml>`` in its own process group,
with parameters written as a standard ``ros__parameters`` file so a user can rerun any node by
hand with the same file. The graph gets its own ``ROS_DOMAIN_ID`` unless one is set.

No orphans: every node is started with ``prctl(PR_SET_PDEATHSIG, SIGTERM)``
(:func:`die_with_parent`), so the kernel sends it SIGTERM (a clean shutdown: the recorder closes
its bag) when the launcher dies, however it dies (SIGKILL included); :meth:`Graph.close` (and
the context manager) stops the nodes with SIGINT, then SIGKILL, when the launcher ends normally.
The death signal is tied to the launcher *thread* that started the node: start nodes from the
thread that lives as long as the graph (the main thread).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from facecap_common.errors import FacecapError
from facecap_common.node import STANDBY_ENV

# Self-contained runs pick a domain in 101..200 (clear of the default 0 and of the tests' 1..230
# spread only by chance); Fast DDS on localhost accepts ids up to 232.
PRIVATE_DOMAIN_BASE = 101
PRIVATE_DOMAIN_SPAN = 100
MAX_DOMAIN_ID = 232
# linux/prctl.h
PR_SET_PDEATHSIG = 1
# What a node gets when its launcher dies: SIGTERM shuts rclpy down cleanly (bags are closed).
PARENT_DEATH_SIGNAL = signal.SIGTERM

# libc is loaded before any fork: the function run between fork and exec must not import.
_LIBC = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True) \
    if sys.platform.startswith("linux") else None


def die_with_parent(parent_pid: int, sig: int = PARENT_DEATH_SIGNAL):
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child receives ``sig`` when the
    thread that started it exits (its launcher dies, SIGKILL included). Linux only (elsewhere a
    no-op). If the launcher is already gone by the time the child runs, the child signals itself."""
    def preexec() -> None:
        if _LIBC is None:
            return
        _LIBC.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent_pid:   # the launcher died between fork and prctl
            os.kill(os.getpid(), sig)
    return preexec


@dataclass
class NodeSpec:
    name: str                      #: node name (also the log and params file name)
    module: str                    #: python module with a ``main()``
    parameters: dict = field(default_factory=dict)
    namespace: str = "/facecap"
    #: for a container (:mod:`facecap_bringup.container`): the nodes it composes, passed as its
    #: arguments; each keeps its own name (no ``__node`` remap)
    composes: tuple[str, ...] = ()


class GraphError(FacecapError):
    """A node of the graph failed to start or exited with an error."""


class Graph:
    """Processes of one node graph; a context manager that kills whatever is left on exit."""

    def __init__(self, run_dir: Path, *, domain_id: int | None = None):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ)
        if domain_id is not None:
            self.env["ROS_DOMAIN_ID"] = str(domain_id)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["PYTHONUNBUFFERED"] = "1"
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, object] = {}

    def start(self, spec: NodeSpec, *, params_file: Path | None = None,
              pipe: bool = False, spare: bool = False) -> subprocess.Popen:
        """Start (or restart) a node. ``params_file``: a ``--params-file`` shared by the graph
        (default: one written for ``spec.parameters``). ``pipe``: the node's stdout+stderr go to
        ``Popen.stdout`` (text lines) for the caller to read, not to the node's log file.
        ``spare``: a warm spare of the node (:mod:`facecap_common.node`: it waits for SIGUSR1
        to become the node), not entered in :attr:`procs` (needs ``pipe``)."""
        params = Path(params_file) if params_file is not None else \
            self.run_dir / f"{spec.name}.params.yaml"
        if params_file is None:
            params.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}},
                                             sort_keys=False))
        rename = [] if spec.composes else ["-r", f"__node:={spec.name}"]
        cmd = [sys.executable, "-m", spec.module, *spec.composes, "--ros-args", *rename,
               "-r", f"__ns:={spec.namespace}", "--params-file", str(params)]
        env = dict(self.env, **{STANDBY_ENV: "1"}) if spare else self.env
        if spare and not pipe:
            raise ValueError("a spare's output is piped")
        if pipe:
            out, text = subprocess.PIPE, {"text": True, "errors": "replace", "bufsize": 1}
        else:
            if spec.name in self._logs:
                self._logs[spec.name].close()
            out, text = open(self.run_dir / f"{spec.name}.log", "w"), {}
            self._logs[spec.name] = out
        p = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT,
                             start_new_session=True, preexec_fn=die_with_parent(os.getpid()),
                             **text)
        if not spare:
            self.procs[spec.name] = p
        return p

    def wait(self, name: str, timeout: float) -> int:
        """Wait for a node to exit by itself; raises :class:`GraphError` on timeout or failure."""
        p = self.procs[name]
        try:
            rc = p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise GraphError(f"node '{name}' did not finish within {timeout:.0f} s "
                             f"(log: {self.run_dir / (name + '.log')})") from None
        if rc != 0:
            raise GraphError(f"node '{name}' exited with code {rc}: {self.last_line(name)}")
        return rc

    def stop(self, name: str, timeout: float = 10.0) -> int:
        """SIGINT (a clean shutdown, e.g. the recorder closes its file), then SIGKILL."""
        p = self.procs[name]
        if p.poll() is None:
            signal_group(p, signal.SIGINT)
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                signal_group(p, signal.SIGKILL)
                p.wait()
        return p.returncode

    def alive(self, name: str) -> bool:
        return self.procs[name].poll() is None

    def last_line(self, name: str) -> str:
        if name in self._logs:
            self._logs[name].flush()
        lines = (self.run_dir / f"{name}.log").read_text(errors="replace").strip().splitlines()
        return lines[-1] if lines else "(no output)"

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name, timeout=5.0)
        for log in self._logs.values():
            log.close()

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def wait_for_subscriptions(domain_id: int, wanted: dict[str, int], timeout: float,
                           alive=lambda: True) -> bool:
    """Until every topic of ``wanted`` has at least its number of subscriptions in the ROS
    graph of ``domain_id`` (the consumers of a graph are up before its source starts), at most
    ``timeout`` s, or until ``alive()`` says the graph died; returns whether they all are."""
    import rclpy

    from facecap_common.dds import ensure_dds_profile

    ensure_dds_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node("facecap_graph_probe", context=ctx)
        try:
            return wait_until(lambda: not alive() or all(
                node.count_subscribers(t) >= n for t, n in wanted.items()), timeout) \
                and alive()
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def private_domain_id() -> int:
    """A domain id for a self-contained run (demo, process) unless the user chose one."""
    value = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not value:
        return PRIVATE_DOMAIN_BASE + os.getpid() % PRIVATE_DOMAIN_SPAN
    if not value.isdigit() or not 0 <= int(value) <= MAX_DOMAIN_ID:
        raise GraphError(f"ROS_DOMAIN_ID={value!r}: expected an integer 0..{MAX_DOMAIN_ID}")
    return int(value)


def signal_group(p: subprocess.Popen, sig) -> None:
    """Send ``sig`` to the process group of ``p`` (started with ``start_new_session=True``);
    a group that is already gone is not an error."""
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass
