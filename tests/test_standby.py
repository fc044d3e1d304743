"""A node process started with FACECAP_STANDBY=1 is a warm spare (facecap_common.node): it loads
everything, stays out of the ROS graph, becomes the node on SIGUSR1 and exits 0 on SIGINT or
SIGTERM (what a dying launcher sends). ``facecap launch`` uses it (tests/test_launch.py)."""
from __future__ import annotations

import signal
import subprocess

import pytest

from conftest import REPO, console_script
from output_lines import OutputLines
from facecap_common.node import STANDBY_ACTIVATED, STANDBY_ENV, STANDBY_READY

SESSION = REPO / "bags" / "sample.session.yaml"


def _spare(processes, ros_env) -> tuple[subprocess.Popen, OutputLines]:
    # as facecap launch starts it: the node's name remapped on the command line
    p = processes.start(console_script("tracker"), "--ros-args", "-r", "__node:=tracker",
                        "-p", f"session:={SESSION}",
                        env=dict(ros_env, **{STANDBY_ENV: "1"}), stderr=subprocess.STDOUT)
    out = OutputLines(p.stdout)
    out.wait_for(f"tracker: {STANDBY_READY}", 120)
    return p, out


def test_a_spare_stays_out_of_the_graph_until_sigusr1_makes_it_the_node(processes, ros_env,
                                                                         ros_node):
    p, out = _spare(processes, ros_env)
    # a ready spare has no node: a launch-side probe sees no tracker (its own node, and a
    # marker of discovery having run, is there)
    assert ros_node.spin_until(lambda: "facecap_test" in ros_node.get_node_names(), 10)
    # ... only its hidden primer, which reads the frames ahead (its name not remapped)
    assert ros_node.spin_until(lambda: "_tracker_standby" in ros_node.get_node_names(), 10)
    assert ros_node.spin_until(
        lambda: ros_node.count_subscribers("/facecap/image_raw") == 1, 10)
    assert "tracker" not in ros_node.get_node_names()
    p.send_signal(signal.SIGUSR1)
    out.wait_for(f"tracker: {STANDBY_ACTIVATED}", 10)
    assert ros_node.spin_until(lambda: "tracker" in ros_node.get_node_names(), 30), out.text()
    assert ros_node.spin_until(                      # the primer is gone, the node reads
        lambda: ros_node.count_subscribers("/facecap/image_raw") == 1
        and "_tracker_standby" not in ros_node.get_node_names(), 30), out.text()
    p.send_signal(signal.SIGUSR1)                    # a second activation changes nothing
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=20) == 0, out.text()
    assert "Traceback" not in out.text()
    # its summary line, on the console only: the context (and rosout) went first
    assert "marker tracking: 0 inputs" in out.text(), out.text()
    assert "Failed to publish log message to rosout" not in out.text(), out.text()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_waiting_spare_exits_0_at_once_when_told_to(processes, ros_env, sig):
    p, out = _spare(processes, ros_env)
    p.send_signal(sig)
    assert p.wait(timeout=10) == 0, out.text()
    assert "Traceback" not in out.text() and STANDBY_ACTIVATED not in out.text()
