"""Shared fixtures: isolated ROS domains, processes that are always reaped, a test-side rclpy node.

Every integration test gets its own ``ROS_DOMAIN_ID`` (unique per test within a run; the base is
derived from the pid so two concurrent runs rarely collide) and discovery limited to localhost.
"""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from facecap_bringup.launch import die_with_parent, signal_group

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")

_DOMAINS = itertools.count(1 + (os.getpid() % 20) * 10)


@pytest.fixture
def domain_id() -> int:
    """A ROS domain id of this test's own (1..230, valid for Fast DDS on localhost)."""
    return next(_DOMAINS) % 230 + 1


@pytest.fixture
def ros_env(domain_id) -> dict:
    """Environment for node processes started by a test."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Processes:
    """Starts commands in their own process groups and kills whatever is left at teardown."""

    def __init__(self, env: dict):
        self.env = env
        self.procs: list[subprocess.Popen] = []

    def start(self, *cmd, **kw) -> subprocess.Popen:
        kw.setdefault("env", self.env)
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        kw.setdefault("text", True)
        # the child dies with the test process however that ends (a killed pytest reaps nothing)
        kw.setdefault("preexec_fn", die_with_parent(os.getpid()))
        p = subprocess.Popen([str(c) for c in cmd], start_new_session=True, **kw)
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, timeout: float = 10.0):
        """SIGINT (the way a user stops a node), then SIGKILL; returns (rc, stdout, stderr)."""
        if p.poll() is None:
            signal_group(p, signal.SIGINT)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            signal_group(p, signal.SIGKILL)
            out, err = p.communicate()
        return p.returncode, out, err

    def reap(self):
        for p in self.procs:
            if p.poll() is None:
                signal_group(p, signal.SIGKILL)
            try:
                p.communicate(timeout=5)
            except Exception:
                pass


@pytest.fixture
def processes(ros_env):
    procs = Processes(ros_env)
    yield procs
    procs.reap()


@pytest.fixture
def ros_node(domain_id):
    """A test-side rclpy node in its own context on this test's domain; spun with ``spin_until``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from facecap_common.dds import ensure_dds_profile

    ensure_dds_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("facecap_test", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)

    def spin_until(predicate, timeout: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    node.spin_until = spin_until
    yield node
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def console_script(name: str) -> Path:
    """Path of a console script installed in the venv (``make venv``)."""
    path = BIN / name
    if not path.exists():  # ament_python installs console scripts in lib/<package>/
        path = next(Path(sys.prefix, "lib").glob(f"facecap_*/{name}"), path)
    if not path.exists():
        pytest.fail(f"console script '{name}' is not installed in {BIN}: run `make venv`")
    return path
