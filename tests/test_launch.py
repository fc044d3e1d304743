"""``facecap launch``: the supervised graph of node processes, its restart policy, its parameter
file and the ``launch_ros`` description in ros_ws/ that names the same graph.

The two process tests run the real launcher on bags/sample.mcap in the test's own ROS domain and
wait on its output lines (every node up, a node finished / restarted) and on messages.
"""
from __future__ import annotations

import ast
import os
import re
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import REPO, console_script
from output_lines import OutputLines
from facecap_bringup import graph_spec
from facecap_bringup.supervisor import Action, RestartPolicy

SAMPLE = REPO / "bags" / "sample.mcap"
SESSION = REPO / "bags" / "sample.session.yaml"
LAUNCH_FILE = REPO / "ros_ws" / "launch" / "facecap.launch.py"
PARAMS_FILE = REPO / "ros_ws" / "config" / "facecap.params.yaml"
UP = re.compile(r"every node is up: (.*)$")
PID = re.compile(r"(\w+) \(pid (\d+)\)")


# ------------------------------------------------------------------------------ the launcher
def _launch(processes, tmp_path, *args) -> tuple[subprocess.Popen, OutputLines, dict[str, int]]:
    p = processes.start(console_script("facecap"), "launch", "--session", SESSION,
                        "--source", SAMPLE, "--run-dir", tmp_path / "run", *args,
                        stderr=subprocess.STDOUT)
    out = OutputLines(p.stdout)
    pids = {name: int(pid) for name, pid in PID.findall(out.wait_for(UP.pattern, 60).group(1))}
    return p, out, pids


def _spare_pids(out: OutputLines) -> list[int]:
    """Every warm spare the launcher started (its "<node> spare started (pid N)" lines)."""
    return [int(m.group(1)) for line in out.lines
            if (m := re.search(r"\w+ spare started \(pid (\d+)\)", line or ""))]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def test_launch_plays_the_bag_to_its_end_records_and_stops_cleanly(tmp_path, processes,
                                                                   ros_node):
    from sensor_msgs.msg import PointCloud2

    from facecap_common.bag import BagReader
    from facecap_common.qos import DATA_QOS

    got_3d: list = []
    ros_node.create_subscription(PointCloud2, "/facecap/markers_3d",
                                 lambda m: got_3d.append(m), DATA_QOS)
    bag = tmp_path / "take.mcap"
    # as the demo: the tracker takes every frame (live it takes the newest: on 2 busy cores
    # fewer than the reconstructor's 30 plane frames, and no markers_3d would ever come)
    params = tmp_path / "params.yaml"
    params.write_text("/facecap/tracker:\n  ros__parameters: {queue_depth: 100}\n")
    p, out, pids = _launch(processes, tmp_path, "--record", bag, "--params-file", params)
    assert set(pids) == {"recorder", "animator", "reconstructor", "tracker", "frame_source"}
    assert out.wait_for(r"recording to (.*)$", 5).group(1) == str(bag)
    # the end of the file is the source finishing, not a death: it is not restarted
    out.wait_for(r"frame_source finished \(exit code 0\)", 60)
    assert not any("frame_source restarted" in (line or "") for line in out.lines)
    assert out.wait_for(r"\[tracker\] .*tracking", 1)            # node lines are forwarded
    # the reconstructor publishes once it has estimated the mirror planes from the first frames
    assert ros_node.spin_until(lambda: got_3d, 30), out.text()
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=40) == 0, out.text()
    out.join(5)
    assert "facecap launch: stopped" in out.lines
    assert [pid for pid in pids.values() if _alive(pid)] == []   # no process of the run left
    reader = BagReader(bag)                                      # closed with its summary
    counts: dict[str, int] = {}
    first: dict[str, int] = {}                                   # each topic's first stamp
    for topic, msg, *_ in reader.messages():
        counts[topic] = counts.get(topic, 0) + 1
        if hasattr(msg, "header"):
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            first[topic] = min(first.get(topic, stamp), stamp)
    assert counts.get("/facecap/image_raw/compressed") == 75
    # the source started once the tracker's and the reconstructor's writers had matched their
    # readers (the recorder and the next stage): every frame reaches them, from the first
    assert out.wait_for(r"stage links matched: /facecap/markers_2d read by 2, "
                        r"/facecap/facial_motion read by 2", 1)
    # (the reconstructor's first frames come out once its planes are estimated; at SIGINT it
    # may still be behind, so the check is on the first frame, not the count)
    assert counts.get("/facecap/markers_2d") == 75, counts
    assert first["/facecap/markers_3d"] == first["/facecap/facial_motion"] \
        == first["/facecap/markers_2d"] == first["/facecap/image_raw/compressed"], first
    # the run folder holds the one parameter file every node was given, and each node's log
    run = tmp_path / "run"
    doc = yaml.safe_load((run / "facecap.params.yaml").read_text())
    assert set(doc) == {f"/facecap/{n}" for n in pids}
    assert all((run / f"{n}.log").read_text() for n in pids)


@pytest.mark.parametrize("spare", [True, False], ids=["warm-spare", "cold-restart"])
def test_a_killed_tracker_is_restarted_and_markers_3d_resume(tmp_path, processes, ros_node,
                                                              spare):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    from facecap_common.qos import DATA_QOS

    arrivals: dict[str, list[float]] = {"markers_2d": [], "markers_3d": []}
    for name, times in arrivals.items():
        ros_node.create_subscription(PointCloud2, f"/facecap/{name}",
                                     lambda m, t=times: t.append(time.monotonic()), DATA_QOS)
    tracker_status: list[str] = []           # for the failure message: what the tracker saw
    ros_node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: tracker_status.extend(
        f"{s.message} {[(v.key, v.value) for v in s.values]}" for s in m.status
        if "tracker" in s.name), 50)
    started = time.monotonic()
    p, out, pids = _launch(processes, tmp_path, "--loop", "--restart-backoff", "0.2",
                           *(() if spare else ("--spares", "none")))
    print(f"\nlaunch -> every node up {time.monotonic() - started:.2f} s")
    assert ros_node.spin_until(lambda: len(arrivals["markers_3d"]) >= 3, 30), out.text()
    if spare:   # the tracker's spare has loaded everything and waits outside the ROS graph
        assert ros_node.spin_until(lambda: any(
            "[tracker spare] tracker: standby: ready" in (line or "") for line in out.lines),
            60), out.text()
        names = ros_node.get_node_names()
        assert names.count("tracker") == 1, names
    mark = len(out.lines)
    killed = time.monotonic()
    os.kill(pids["tracker"], signal.SIGKILL)
    # spinning meanwhile delivers what the killed tracker had sent: later messages are new
    assert ros_node.spin_until(lambda: any("tracker restarted" in (line or "")
                                           for line in out.lines[mark:]), 10), out.text()
    out.wait_for(r"tracker killed by SIGKILL; its warm spare takes over" if spare else
                 r"tracker killed by SIGKILL; restarting in 0\.2 s", 1, start=mark)
    new_pid = int(out.wait_for(r"tracker restarted \(pid (\d+)" + (", warm spare\\)" if spare
                                                                    else r"\)"),
                               1, start=mark).group(1))
    assert new_pid != pids["tracker"]
    restarted = time.monotonic()
    assert ros_node.spin_until(lambda: all(sum(t > restarted for t in times) >= 3
                                           for times in arrivals.values()), 20), \
        out.text() + "\ntracker diagnostics:\n" + "\n".join(tracker_status[-4:])
    first = {name: min(t for t in times if t > restarted) - killed
             for name, times in arrivals.items()}
    print(f"\n{'warm spare' if spare else 'cold restart'}: kill -> restart line "
          f"{restarted - killed:.2f} s, -> first markers_2d {first['markers_2d']:.2f} s, "
          f"markers_3d {first['markers_3d']:.2f} s (back-off 0.2 s)")
    if spare:   # and a new spare is started after the back-off
        assert ros_node.spin_until(lambda: sum(
            "[tracker spare] tracker: standby: ready" in (line or "")
            for line in out.lines) >= 2, 60), out.text()
    assert not any("frame_source finished" in (line or "") for line in out.lines)  # it loops
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=40) == 0, out.text()
    assert not any(_alive(pid) for pid in [*pids.values(), new_pid, *_spare_pids(out)])


def test_a_killed_reconstructor_hands_its_planes_and_head_frame_to_its_spare(tmp_path, processes,
                                                                           ros_node):
    """The reconstructor killed mid-take: its warm spare takes over the planes and the head frame
    the launcher's hand-over folder holds (facecap_geometry.handover), so the facial motion
    goes on against the same neutral face (a new neutral frame needs three ears in 3D: in the
    sample, only its first frames have them)."""
    from sensor_msgs.msg import PointCloud2

    from facecap_common.qos import DATA_QOS
    from facecap_common.session import load_session
    from facecap_common.wire.markers import facial_motion_from_msg

    n = len(load_session(SESSION).markers)
    motion: list = []
    ros_node.create_subscription(
        PointCloud2, "/facecap/facial_motion",
        lambda m: motion.append((time.monotonic(), facial_motion_from_msg(m, n).neutral_m)),
        DATA_QOS)
    p, out, pids = _launch(processes, tmp_path, "--loop", "--restart-backoff", "0.2")
    assert ros_node.spin_until(lambda: len(motion) >= 3, 40), out.text()
    assert ros_node.spin_until(lambda: any(
        "[reconstructor spare] reconstructor: standby: ready" in (line or "")
        for line in out.lines), 60), out.text()
    state = tmp_path / "run" / "state" / "reconstructor"
    assert (state / "mirrors.yaml").exists() and (state / "head_frame.yaml").exists()
    neutral = motion[-1][1]
    mark = len(out.lines)
    os.kill(pids["reconstructor"], signal.SIGKILL)
    out.wait_for(r"reconstructor restarted \(pid \d+, warm spare\)", 1, start=mark)
    restarted = time.monotonic()
    assert ros_node.spin_until(lambda: sum(t > restarted for t, _ in motion) >= 5, 30), \
        out.text()
    took = out.wait_for(r"\[reconstructor\] .*taken over from the previous reconstructor: "
                        r"(.*)$", 1, start=mark).group(1)
    assert took == "the mirror planes; the head frame", out.text()
    after = [m for t, m in motion if t > restarted]
    assert all(np.allclose(m, neutral, equal_nan=True, atol=1e-7) for m in after)
    assert not any("estimating the mirror planes" in (line or "") for line in out.lines[mark:]
                   if "[reconstructor]" in (line or ""))
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=40) == 0, out.text()


def test_compose_runs_the_chain_in_one_container_process(tmp_path, processes, ros_node):
    from sensor_msgs.msg import PointCloud2

    from facecap_common.qos import DATA_QOS

    got_3d: list = []
    ros_node.create_subscription(PointCloud2, "/facecap/markers_3d",
                                 lambda m: got_3d.append(m), DATA_QOS)
    p, out, pids = _launch(processes, tmp_path, "--compose", "--loop")
    assert set(pids) == {"container"}, out.text()     # one process for the four nodes
    # ... each of them in the ROS graph under its own name
    assert ros_node.spin_until(lambda: {"frame_source", "tracker", "reconstructor",
                                        "animator"} <= set(ros_node.get_node_names()), 10)
    assert ros_node.spin_until(lambda: got_3d, 40), out.text()
    assert out.wait_for(r"\[container\] .*\[facecap\.tracker\]: .*in-process", 1)
    assert not any("spare" in (line or "") for line in out.lines)   # none by default
    doc = yaml.safe_load((tmp_path / "run" / "facecap.params.yaml").read_text())
    assert set(doc) == {f"/facecap/{n}" for n in graph_spec.COMPOSABLE}   # their own sections
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=40) == 0, out.text()
    assert not _alive(pids["container"])


def test_sigkill_of_the_launcher_leaves_no_node_behind(tmp_path, processes):
    from facecap_bringup.launch import wait_until

    p, out, pids = _launch(processes, tmp_path, "--loop")
    out.wait_for(r"animator spare started", 30)       # the spares too (the animator's last)
    spares = _spare_pids(out)
    assert len(spares) == 3, out.text()
    p.send_signal(signal.SIGKILL)            # no handler runs: the kernel's death signal does it
    p.wait(timeout=10)
    left = [*pids.values(), *spares]
    assert wait_until(lambda: not any(_alive(pid) for pid in left), 20), \
        [pid for pid in left if _alive(pid)]


# ------------------------------------------------------------------------------ bad input
def _facecap(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(console_script("facecap")), "launch", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("case", ["no_session", "bad_session", "bad_vmc", "vmc_port",
                                  "existing_record", "record_folder", "missing_source",
                                  "bad_params_section", "unknown_spare", "source_spare",
                                  "composed_spare"])
def test_bad_input_is_one_line_and_exit_2_before_anything_starts(tmp_path, capsys, case):
    from facecap_bringup.cli import main

    existing = tmp_path / "take.mcap"
    existing.write_bytes(b"x")
    bad_session = tmp_path / "bad.yaml"
    bad_session.write_text("version: 1\ncamera: 3\n")
    params = tmp_path / "p.yaml"
    params.write_text("/facecap/trackr:\n  ros__parameters: {session: x}\n")
    extra = {"no_session": ["--session", tmp_path / "none.yaml"],
             "bad_session": ["--session", bad_session],
             "bad_vmc": ["--vmc", "localhost:port"],
             "vmc_port": ["--vmc", "127.0.0.1:70000"],
             "existing_record": ["--record", existing],
             "record_folder": ["--record", tmp_path / "no" / "take.mcap"],
             "missing_source": ["--source", tmp_path / "nothing.mkv"],
             "bad_params_section": ["--params-file", params],
             "unknown_spare": ["--spares", "tracker,trakcer"],
             "source_spare": ["--spares", "frame_source"],
             "composed_spare": ["--compose", "--spares", "tracker"]}[case]
    args = ["launch", "--session", SESSION, "--run-dir", tmp_path / "run"]
    code = main([str(a) for a in args + extra])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("facecap launch: error: "), err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()   # nothing started
    if case == "existing_record":
        assert existing.read_bytes() == b"x" and "--force" in err


def test_a_node_refusing_its_parameters_stops_the_launch_with_its_line(tmp_path, processes):
    params = tmp_path / "edited.yaml"
    params.write_text("/facecap/vmc_sender:\n  ros__parameters: {host: 127.0.0.1, port: 0}\n")
    p = processes.start(console_script("facecap"), "launch", "--session", SESSION,
                        "--params-file", params, "--run-dir", tmp_path / "run")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2, err
    errors = [line for line in err.splitlines() if line.startswith("facecap launch: error")]
    assert errors == ["facecap launch: error: vmc_sender exited with code 2 while starting: "
                      "vmc_sender: error: parameter 'port': 0 is out of range (valid: 1..65535)"]
    assert "Traceback" not in out + err          # nodes still importing were killed quietly
    assert "facecap launch: stopped" in out


# ------------------------------------------------------------------------------ the policy
def test_restart_backoff_doubles_to_the_cap_resets_when_stable_and_gives_up():
    pol = RestartPolicy(backoff_s=1.0, backoff_cap_s=5.0, stable_s=10.0, max_failures=5)
    delays = [pol.on_exit("tracker", -9, uptime_s=0.5) for _ in range(5)]
    assert [d.action for d in delays] == [Action.RESTART] * 5
    assert [d.delay_s for d in delays] == [1.0, 2.0, 4.0, 5.0, 5.0]
    gave_up = pol.on_exit("tracker", 1, uptime_s=0.5)
    assert gave_up.action is Action.GIVE_UP and "giving up" in gave_up.describe("tracker", 1)
    # a node that stayed up for stable_s starts again at the first back-off
    assert pol.on_exit("animator", 1, 0.1).delay_s == 1.0
    assert pol.on_exit("animator", 1, 0.1).delay_s == 2.0
    assert pol.on_exit("animator", 1, 12.0).delay_s == 1.0
    # a clean exit is finished (a file source at its end), not restarted
    done = pol.on_exit("frame_source", 0, 2.0)
    assert done.action is Action.DONE and done.describe("frame_source", 0) == \
        "frame_source finished (exit code 0)"
    # the recorder (not restartable) and --no-restart give up at the first death
    assert pol.on_exit("recorder", -9, 30.0, restartable=False).action is Action.GIVE_UP
    assert RestartPolicy(restart=False).on_exit("tracker", -9, 1.0).action is Action.GIVE_UP
    assert "killed by SIGKILL" in delays[0].describe("tracker", -9)


# ------------------------------------------------------------------------------ one graph
def _stub_launch_modules(monkeypatch) -> dict:
    """Stand-ins for launch / launch_ros (not installed here) that record what is built."""
    made: dict = {"nodes": [], "arguments": {}}

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    class DeclareLaunchArgument:
        def __init__(self, name, default_value="", description=""):
            made["arguments"][name] = default_value

    class OpaqueFunction:
        def __init__(self, function):
            self.function = function

    class Node:
        def __init__(self, **kw):
            made["nodes"].append(kw)

    mods = {"launch": types.ModuleType("launch"),
            "launch.actions": types.ModuleType("launch.actions"),
            "launch.substitutions": types.ModuleType("launch.substitutions"),
            "launch_ros": types.ModuleType("launch_ros"),
            "launch_ros.actions": types.ModuleType("launch_ros.actions")}
    mods["launch"].LaunchDescription = list
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.actions"].OpaqueFunction = OpaqueFunction
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Node
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return made


def _entry_points() -> dict[str, str]:
    """console script -> module, from every package's setup.py."""
    found = {}
    for setup in (REPO / "src").glob("*/setup.py"):
        for text in re.findall(r'"(\w+ = [\w.]+:main)"', setup.read_text()):
            name, target = (s.strip() for s in text.split("="))
            found[name] = target.split(":")[0]
    return found


def _launch_file_nodes(monkeypatch, **arguments) -> tuple[list[dict], dict]:
    made = _stub_launch_modules(monkeypatch)
    namespace: dict = {"__file__": str(LAUNCH_FILE), "__name__": "facecap_launch_file"}
    exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec"), namespace)
    description = namespace["generate_launch_description"]()
    context = {**made["arguments"], **arguments}
    for action in description:
        if hasattr(action, "function"):
            action.function(context)
    return made["nodes"], made["arguments"]


def _pop_state_dir(launched: dict, kept: dict) -> None:
    """The reconstructor's hand-over folder (graph_spec.give_state_dir) is the launch's own, a
    fresh empty folder, and not in a parameter file the user keeps (it would hand one take's
    head frame to the next)."""
    own = launched["/facecap/reconstructor"]["ros__parameters"].pop("state_dir")
    assert Path(own).is_dir() and not any(Path(own).iterdir())
    assert "state_dir" not in kept["/facecap/reconstructor"]["ros__parameters"]


@pytest.mark.parametrize("options", [
    {},
    {"record": "take.mcap", "vmc": "127.0.0.1:39539", "livelink": "10.0.0.2:11111",
     "face_joints": "retarget.yaml", "loop": True, "source": "/dev/video0"}])
def test_the_launch_file_names_the_same_executables_and_parameters_as_the_verb(
        tmp_path, monkeypatch, capsys, options):
    from facecap_bringup.cli import main

    ast.parse(LAUNCH_FILE.read_text())
    (tmp_path / "retarget.yaml").write_text("{}\n")
    monkeypatch.chdir(tmp_path)
    session = str(SESSION)
    args = ["launch", "--session", session, "--write-params", "graph.yaml"]
    for key, value in options.items():
        args += [f"--{key.replace('_', '-')}"] + ([] if value is True else [value])
    assert main(args) == 0, capsys.readouterr().err
    verb = yaml.safe_load((tmp_path / "graph.yaml").read_text())

    # the verb resolves paths; the launch file gets them as the user typed them, resolved here
    launch_args = {"session": session, **{k: str(v).lower() if v is True else str(v)
                                          for k, v in options.items()}}
    for key in ("record", "face_joints"):
        if key in launch_args:
            launch_args[key] = str(tmp_path / launch_args[key])
    nodes, declared = _launch_file_nodes(monkeypatch, **launch_args)
    assert set(declared) >= {"session", "source", "record", "vmc", "livelink", "face_joints",
                             "params_file", "loop"}
    from_file = {f"{n['namespace']}/{n['name']}": {"ros__parameters": n["parameters"][0]}
                 for n in nodes}
    _pop_state_dir(from_file, verb)
    assert from_file == verb
    scripts = _entry_points()
    for n in nodes:   # every executable exists, in the package that installs it
        package, executable, module = graph_spec.EXECUTABLES[n["name"]]
        assert (n["package"], n["executable"]) == (package, executable)
        assert scripts[executable] == module
        assert (REPO / "src" / package / "setup.py").read_text().count(f'"{executable} = ')
        console_script(executable)
    respawned = {n["name"] for n in nodes if n["respawn"]}
    assert "recorder" not in respawned and "tracker" in respawned
    assert ("frame_source" in respawned) == (options.get("source") == "/dev/video0")


def test_the_launch_file_composes_the_chain_as_the_verb_does(tmp_path, monkeypatch, capsys):
    from facecap_bringup.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["launch", "--session", str(SESSION), "--record", "take.mcap",
                 "--write-params", "graph.yaml"]) == 0, capsys.readouterr().err
    verb = yaml.safe_load((tmp_path / "graph.yaml").read_text())
    nodes, declared = _launch_file_nodes(monkeypatch, session=str(SESSION), compose="true",
                                         record=str(tmp_path / "take.mcap"))
    assert declared["compose"] == "false"                     # separate processes by default
    containers = [n for n in nodes if n["executable"] == graph_spec.CONTAINER]
    assert len(containers) == 1
    c = containers[0]
    assert "name" not in c                                   # each composed node keeps its own
    assert c["package"] == "facecap_bringup" and c["respawn"]
    assert set(c["arguments"]) == set(graph_spec.COMPOSABLE)   # built producers first
    composed = yaml.safe_load(Path(c["parameters"][0]).read_text())
    _pop_state_dir(composed, verb)
    assert composed == {k: v for k, v in verb.items()
                        if k.rsplit("/", 1)[1] in graph_spec.COMPOSABLE}
    others = {f"{n['namespace']}/{n['name']}": {"ros__parameters": n["parameters"][0]}
              for n in nodes if n is not c}
    assert others == {k: v for k, v in verb.items() if k not in composed}   # the recorder
    assert _entry_points()[graph_spec.CONTAINER] == graph_spec.CONTAINER_MODULE


def test_an_edited_params_file_adds_its_nodes_and_its_values_win(tmp_path, capsys):
    from facecap_bringup.cli import main

    written = tmp_path / "mine.yaml"
    assert main(["launch", "--session", str(SESSION), "--vmc", "127.0.0.1:39539",
                 "--write-params", str(written)]) == 0
    doc = yaml.safe_load(written.read_text())
    doc["/facecap/vmc_sender"]["ros__parameters"]["port"] = 40000
    doc["/facecap/tracker"]["ros__parameters"]["diagnostics_period"] = 2.0
    written.write_text(yaml.safe_dump(doc))
    again = tmp_path / "again.yaml"
    assert main(["launch", "--session", str(SESSION), "--params-file", str(written),
                 "--write-params", str(again)]) == 0
    out = yaml.safe_load(again.read_text())
    assert out["/facecap/vmc_sender"]["ros__parameters"]["port"] == 40000
    assert out["/facecap/tracker"]["ros__parameters"]["diagnostics_period"] == 2.0
    assert list(out) == list(doc)   # the same nodes in the start order, frame_source last
    assert list(out)[-1] == "/facecap/frame_source"


def test_the_default_params_file_in_ros_ws_is_the_graph_spec():
    assert PARAMS_FILE.read_text() == graph_spec.default_params_text()
    doc = yaml.safe_load(PARAMS_FILE.read_text())
    assert {k.rsplit("/", 1)[1] for k in doc} == set(graph_spec.EXECUTABLES)
