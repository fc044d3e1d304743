"""Fault injection (issue 10): every hostile input and fault is refused with the right exit code
and ONE line naming what is wrong, and nothing is lost or left behind.

Two kinds of cases:

- Rows of :data:`CASES` (parametrised): a command run *in this process* (``facecap`` verbs
  through ``cli.main``, nodes through their ``run(args)``: the nodes fail while starting, so no
  ROS graph is needed) against files made by a ``setup`` function, checked for exit code, one
  stderr line matching a pattern, and optionally a ``check`` of the files afterwards (an existing
  output unchanged, nothing written). A new node adds its rows here: malformed messages, wrong
  encodings, NaN points and empty clouds for the tracker, reconstructor, animator and senders
  (a runner kind per node, see :func:`run_case`).
- Functions below the table for faults that need real processes: SIGKILL of a recorder (at most
  the last flush period lost, ``facecap bag recover`` saves the rest), a full disk, SIGKILL of
  ``facecap demo`` (no orphans), SIGINT at ``rate:=max``, ``--help`` of every console script.

Guarantees tested here are documented in docs/robustness.md.
"""
from __future__ import annotations

import ast
import os
import re
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import yaml

from conftest import REPO, console_script

EXAMPLE = REPO / "docs" / "session.example.yaml"
SAMPLE = REPO / "bags" / "sample.mcap"
SAMPLE_SESSION = REPO / "bags" / "sample.session.yaml"
T0 = 1_700_000_000_000_000_000


# ------------------------------------------------------------------------------- input files
def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def session_file(tmp: Path, mutate=None, text: str | None = None, name="s.yaml") -> Path:
    path = tmp / name
    if text is None:
        data = example()
        if mutate is not None:
            mutate(data)
        text = yaml.safe_dump(data, sort_keys=False)
    path.write_text(text)
    return path


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def laughs(levels: int = 9) -> str:
    lines = ["l0: &l0 [" + ", ".join(['"lol"'] * 9) + "]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def image_folder(tmp: Path, bad_at: int | None = None, n: int = 4) -> Path:
    import cv2

    folder = tmp / "frames"
    folder.mkdir(exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    if bad_at is not None:
        (folder / f"{bad_at:03d}.png").write_bytes(b"\x89PNG garbage")
    return folder


def bag_without_images(tmp: Path) -> Path:
    from facecap_common.bag import BagWriter
    from facecap_common.wire.header import header
    from facecap_common.wire.pose import pose_to_msg

    path = tmp / "poses.mcap"
    with BagWriter(path) as w:
        for i in range(3):
            w.write("/facecap/head_pose", pose_to_msg(np.eye(3), [i, 0, 0], header(T0, "h")),
                    T0 + i)
    return path


def truncated(tmp: Path, src: Path = SAMPLE, fraction: float = 0.5) -> Path:
    data = src.read_bytes()
    path = tmp / f"cut_{src.name}"
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def head_frame(tmp: Path, neutral_mm: dict) -> Path:
    """A head_frame.yaml of the sample session's rigid set, with ``neutral_mm``."""
    rigid = {n: {"reference_mm": [float(k), 0.0, 0.0], "neutral_mm": [float(k), 0.0, 0.0],
                 "frames": 1}
             for k, n in enumerate(yaml.safe_load(SAMPLE_SESSION.read_text())["head"]
                                   ["rigid_markers"])}
    return _write(tmp / "head_frame.yaml", yaml.safe_dump(
        {"facecap_head_frame": 1, "origin_mm": [0.0, 0.0, 580.0], "neutral_mm": neutral_mm,
         "rigid": rigid}).encode())


def existing(tmp: Path, name: str = "precious.mcap") -> Path:
    path = tmp / name
    path.write_bytes(b"the user's data" * 1000)
    return path


def unchanged(path_key: str, content: bytes = b"the user's data" * 1000):
    def check(paths: dict):
        assert paths[path_key].read_bytes() == content, f"{paths[path_key]} was changed"
    return check


def absent(path_key: str):
    def check(paths: dict):
        assert not paths[path_key].exists(), f"{paths[path_key]} was written"
    return check


# ------------------------------------------------------------------------------------ the table
@dataclass
class Case:
    """One fault. ``setup(tmp) -> {name: path}`` makes the inputs; ``argv`` is formatted with
    those paths (``{name}``); ``kind`` picks the runner (``facecap``, ``frame_source``,
    ``player``, ``recorder``); ``message`` is a regex the one stderr line must match."""

    id: str
    kind: str
    argv: list
    rc: int
    message: str
    setup: Callable[[Path], dict] = lambda tmp: {}
    check: Callable[[dict], None] | None = None
    env: dict = field(default_factory=dict)
    stream: str = "err"   #: where the one line goes (``out`` for a verb's report)


def S(mutate=None, text=None):
    return lambda tmp: {"s": session_file(tmp, mutate, text)}


def _set(path: str, value):
    def mutate(d):
        *parents, last = path.split(".")
        for p in parents:
            d = d[int(p)] if p.isdigit() else d[p]
        d[int(last) if last.isdigit() else last] = value
    return mutate


def _text_edit(old: str, new: str):
    return lambda tmp: {"s": session_file(tmp, text=yaml.safe_dump(example(), sort_keys=False)
                                          .replace(old, new, 1))}


CHECK = ["check-session", "{s}"]
CASES = [
    # --- session files (facecap check-session; every loader of a session shares the rules)
    Case("session-missing", "facecap", ["check-session", "{tmp}/none.yaml"], 2,
         r"none\.yaml: session file not found"),
    Case("session-directory", "facecap", ["check-session", "{tmp}"], 2, r"is a directory"),
    Case("session-binary", "facecap", CHECK, 2, r"not a text \(UTF-8\) file",
         setup=lambda tmp: {"s": _write(tmp / "s.yaml", b"\xff\xfe\x00")}),
    Case("session-empty", "facecap", CHECK, 2, r"file is empty", setup=S(text="")),
    Case("session-syntax", "facecap", CHECK, 2, r"not valid YAML \(line 2",
         setup=S(text="a: 1\n b: [\n")),
    Case("session-alias-bomb", "facecap", CHECK, 2, r"alias bomb",
         setup=S(text=laughs() + "name: *l8\n")),
    Case("session-recursive-alias", "facecap", CHECK, 2, r"recursive alias \*r",
         setup=_text_edit("name: example-rig", "name: &r [*r]")),
    Case("session-deep-nesting", "facecap", CHECK, 2, r"nested deeper than|maximum nesting",
         setup=S(text="name: " + "[" * 100_000 + "]" * 100_000)),
    Case("session-duplicate-key", "facecap", CHECK, 2, r"duplicate key 'fx' \(first on line",
         setup=_text_edit("  fx: 800.0\n", "  fx: 800.0\n  fx: 801.0\n")),
    Case("session-too-big", "facecap", CHECK, 2, r"larger than",
         setup=S(text="name: '" + "x" * (5 << 20) + "'\n")),
    Case("session-name-not-string", "facecap", CHECK, 2, r"name: expected a non-empty string",
         setup=S(_set("name", {"a": 1}))),
    Case("session-unknown-key", "facecap", CHECK, 2,
         r"trackr: unknown key \(did you mean 'tracker'",
         setup=S(lambda d: d.update(trackr={}))),
    Case("session-version", "facecap", CHECK, 2, r"unsupported format version",
         setup=S(_set("facecap_session", 9))),
    Case("session-nan", "facecap", CHECK, 2, r"tracker\.alpha: expected a finite number",
         setup=S(_set("tracker.alpha", float("nan")))),
    Case("session-negative-width", "facecap", CHECK, 2, r"camera\.width: must be > 0",
         setup=S(_set("camera.width", -720))),
    Case("session-huge-value-shortened", "facecap", CHECK, 2, r"region: unknown region 'q{20}",
         setup=S(_set("markers.0.region", "q" * 100_000))),
    # --- frame sources (frame_source node, failing while it starts)
    Case("source-missing-device", "frame_source", ["-p", "source:=/dev/video99"], 2,
         r"/dev/video99: no such video device"),
    Case("source-missing-file", "frame_source", ["-p", "source:={tmp}/none.mkv"], 2,
         r"none\.mkv: no such file or folder"),
    Case("source-zero-byte-video", "frame_source", ["-p", "source:={v}"], 2, r"file is empty",
         setup=lambda tmp: {"v": _write(tmp / "v.mkv", b"")}),
    Case("source-garbage-video", "frame_source", ["-p", "source:={v}"], 2, r"not a decodable video",
         setup=lambda tmp: {"v": _write(tmp / "v.mkv", os.urandom(20_000))}),
    Case("source-empty-folder", "frame_source", ["-p", "source:={d}"], 2, r"no images",
         setup=lambda tmp: {"d": (tmp / "empty", (tmp / "empty").mkdir())[0]}),
    Case("source-bad-image-mid-folder", "frame_source", ["-p", "source:={d}", "-p", "rate:=max"],
         2, r"002\.png: cannot decode image", setup=lambda tmp: {"d": image_folder(tmp, 2)}),
    Case("source-bag-without-images", "frame_source", ["-p", "source:={b}"], 2, r"no image topic",
         setup=lambda tmp: {"b": bag_without_images(tmp)}),
    Case("source-truncated-bag", "frame_source", ["-p", "source:={b}"], 2,
         r"truncated.*facecap bag recover", setup=lambda tmp: {"b": truncated(tmp)}),
    Case("source-session-bomb", "frame_source", ["-p", "session:={s}"], 2, r"alias bomb",
         setup=S(text=laughs() + "name: *l8\n")),
    # --- node parameters: one line naming the parameter and the valid range
    Case("param-rate-nan", "frame_source", ["-p", "source:={d}", "-p", "rate:=nan"], 2,
         r"parameter 'rate': a rate in Hz must be a positive number",
         setup=lambda tmp: {"d": image_folder(tmp)}),
    Case("param-width-negative", "frame_source", ["-p", "source:={d}", "-p", "width:=-1"], 2,
         r"parameter 'width': -1 is out of range \(valid: >= 0\)",
         setup=lambda tmp: {"d": image_folder(tmp)}),
    Case("param-fps-negative", "frame_source", ["-p", "source:={d}", "-p", "fps:=-30.0"], 2,
         r"parameter 'fps': -30 is out of range \(valid: >= 0\)",
         setup=lambda tmp: {"d": image_folder(tmp)}),
    Case("param-jpeg-quality", "frame_source", ["-p", "source:={d}", "-p", "jpeg_quality:=0"], 2,
         r"parameter 'jpeg_quality': 0 is out of range \(valid: 1\.\.100\)",
         setup=lambda tmp: {"d": image_folder(tmp)}),
    Case("param-wrong-type", "frame_source", ["-p", "source:={d}", "-p", "loop:=maybe"], 2,
         r"parameter 'loop': expected true or false", setup=lambda tmp: {"d": image_folder(tmp)}),
    Case("param-stray-argument", "frame_source", ["RAW", "--source", "x.mkv"], 2,
         r"unexpected argument '--source'"),
    Case("param-unknown-ros-argument", "frame_source", ["--source", "x.mkv"], 2,
         r"unknown ROS arguments '--source', 'x.mkv'"),
    Case("player-no-bag", "player", [], 2, r"parameter 'bag' is required"),
    Case("player-missing-bag", "player", ["-p", "bag:={tmp}/none.mcap"], 2, r"cannot open"),
    Case("player-truncated-bag", "player", ["-p", "bag:={b}"], 2,
         r"truncated.*facecap bag recover .*cut_sample\.mcap -o FIXED\.mcap",
         setup=lambda tmp: {"b": truncated(tmp)}),
    Case("player-not-a-bag", "player", ["-p", "bag:={b}"], 2, r"not an MCAP file",
         setup=lambda tmp: {"b": session_file(tmp, name="x.mcap")}),
    Case("player-start-offset-past-end", "player",
         ["-p", f"bag:={SAMPLE}", "-p", "start_offset:=60.0"], 2,
         r"parameter 'start_offset': 60 s is past the end of the bag \(valid: 0\.\.2\.47 s\)"),
    Case("player-rate-nan", "player", ["-p", f"bag:={SAMPLE}", "-p", "rate:=.nan"], 2,
         r"parameter 'rate': expected a finite number"),
    Case("player-wait-negative", "player", ["-p", f"bag:={SAMPLE}", "-p",
                                            "wait_for_subscribers:=-3"], 2,
         r"parameter 'wait_for_subscribers': -3 is out of range \(valid: >= 0\)"),
    Case("player-unknown-topic", "player", ["-p", f"bag:={SAMPLE}", "-p", "topics:=[/nope]"], 2,
         r"has no topic /nope"),
    Case("play-verb-rate-nan", "facecap", ["play", str(SAMPLE), "--rate", "nan"], 2,
         r"parameter 'rate': expected a finite number"),
    Case("play-verb-offset-past-end", "facecap", ["play", str(SAMPLE), "--start-offset", "99"], 2,
         r"past the end of the bag"),
    # --- the reconstructor's hand-over inputs (facecap_geometry.head_frame_file, .handover)
    Case("reconstructor-head-frame-missing", "reconstructor",
         ["-p", f"session:={SAMPLE_SESSION}", "-p", "head_frame_file:={tmp}/none.yaml"], 2,
         r"none\.yaml: head frame file not found"),
    Case("reconstructor-head-frame-of-another-session", "reconstructor",
         ["-p", f"session:={SAMPLE_SESSION}", "-p", "head_frame_file:={h}"], 2,
         r"neutral_mm\.someone: not a marker of session .*another session",
         setup=lambda tmp: {"h": head_frame(tmp, {"someone": [0.0, 0.0, 0.0]})}),
    Case("reconstructor-state-dir-is-a-file", "reconstructor",
         ["-p", f"session:={SAMPLE_SESSION}", "-p", "state_dir:={f}"], 2,
         r"cannot create the state folder",
         setup=lambda tmp: {"f": _write(tmp / "a_file", b"x")}),
    # --- outputs: nothing the user owns is overwritten, nothing is left behind
    Case("recorder-existing-output", "recorder", ["-p", "output:={o}"], 2,
         r"precious\.mcap: bag exists; not overwriting it \(use -p overwrite:=true",
         setup=lambda tmp: {"o": existing(tmp)}, check=unchanged("o")),
    Case("record-verb-existing-output", "facecap", ["record", "-o", "{o}"], 2,
         r"bag exists; not overwriting it \(use --force", setup=lambda tmp: {"o": existing(tmp)},
         check=unchanged("o")),
    Case("recorder-missing-folder", "recorder", ["-p", "output:={tmp}/no/dir/x.mcap"], 2,
         r"cannot write bag .*folder .* does not exist"),
    Case("recorder-output-is-folder", "recorder", ["-p", "output:={tmp}"], 2, r"is a folder"),
    Case("recorder-bad-compression", "recorder", ["-p", "output:={tmp}/x.mcap", "-p",
                                                  "compression:=zip"], 2,
         r"parameter 'compression': 'zip' is not one of none, lz4, zstd",
         setup=lambda tmp: {"x": tmp / "x.mcap"}, check=absent("x")),
    Case("recorder-flush-period", "recorder", ["-p", "output:={tmp}/x.mcap", "-p",
                                               "flush_period:=0.0"], 2,
         r"parameter 'flush_period': 0 is out of range \(valid: >= 0\.05\)",
         setup=lambda tmp: {"x": tmp / "x.mcap"}, check=absent("x")),
    Case("bag-check-truncated", "facecap", ["bag", "check", "{b}"], 1,
         r"truncated.*can be recovered|truncated.*no complete message",
         setup=lambda tmp: {"b": truncated(tmp)}, stream="out"),
    Case("bag-recover-onto-existing", "facecap", ["bag", "recover", str(SAMPLE), "-o", "{o}"], 2,
         r"recovered bag exists; not overwriting", setup=lambda tmp: {"o": existing(tmp)},
         check=unchanged("o")),
    Case("bag-recover-not-mcap", "facecap", ["bag", "recover", "{b}", "-o", "{tmp}/f.mcap"], 2,
         r"not an MCAP file", setup=lambda tmp: {"b": session_file(tmp, name="x.mcap"),
                                                 "f": tmp / "f.mcap"}, check=absent("f")),
    Case("bag-recover-nothing-complete", "facecap",
         ["bag", "recover", "{b}", "-o", "{tmp}/f.mcap"], 2, r"no complete message to recover",
         setup=lambda tmp: {"b": truncated(tmp, fraction=0.01), "f": tmp / "f.mcap"},
         check=absent("f")),
    Case("demo-existing-outputs", "facecap", ["demo", "--out", "{tmp}"], 2,
         r"would overwrite capture\.mcap; not overwriting \(use --force",
         setup=lambda tmp: {"o": existing(tmp, "capture.mcap")}, check=unchanged("o")),
    Case("demo-bad-domain", "facecap", ["demo", "--out", "{tmp}/o"], 2, r"ROS_DOMAIN_ID='x'",
         env={"ROS_DOMAIN_ID": "x"}, setup=lambda tmp: {"o": tmp / "o"}, check=absent("o")),
]


def run_case(case: Case, tmp: Path, capfd, monkeypatch) -> tuple[int, list[str]]:
    paths = case.setup(tmp)
    fmt = {k: str(v) for k, v in paths.items()} | {"tmp": str(tmp)}
    argv = [a.format(**fmt) for a in case.argv]
    ros = [] if argv[:1] == ["RAW"] else ["--ros-args"]
    argv = argv[1:] if not ros else argv
    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.chdir(tmp)
    capfd.readouterr()
    if case.kind == "facecap":
        from facecap_bringup.cli import main
        rc = main(argv)
    elif case.kind == "frame_source":
        from facecap_common.node import run_node
        from facecap_tracker.frame_source_node import FrameSourceNode
        rc = run_node(FrameSourceNode, ["frame_source", *ros, *argv],
                      name="frame_source")
    elif case.kind == "player":
        from facecap_bringup import player_node
        rc = player_node.run(["player", *ros, *argv])
    elif case.kind == "reconstructor":
        from facecap_common.node import run_node
        from facecap_geometry.reconstructor_node import ReconstructorNode
        rc = run_node(ReconstructorNode, ["reconstructor", *ros, *argv], name="reconstructor")
    elif case.kind == "recorder":
        from facecap_bringup import recorder_node
        rc = recorder_node.run(["recorder", *ros, *argv])
    else:
        raise AssertionError(f"no runner for {case.kind}")
    captured = capfd.readouterr()
    err = captured.err if case.stream == "err" else captured.out
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[")]  # ROS logs
    return rc, lines, paths


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_fault(case, tmp_path, capfd, monkeypatch, domain_id):
    monkeypatch.setenv("ROS_DOMAIN_ID", case.env.get("ROS_DOMAIN_ID", str(domain_id)))
    before = set(tmp_path.iterdir())
    rc, lines, paths = run_case(case, tmp_path, capfd, monkeypatch)
    assert rc == case.rc, lines
    assert len(lines) == 1, lines
    assert re.search(case.message, lines[0]), lines[0]
    assert len(lines[0]) < 400, lines[0]
    assert "Traceback" not in lines[0]
    if case.check is not None:
        case.check(paths)
    made = {p.name for p in set(tmp_path.iterdir()) - before} - {Path(p).name
                                                                 for p in paths.values()}
    assert not {n for n in made if n.endswith((".mcap", ".partial", ".rrd"))}, made


# ------------------------------------------------------------------------- --help everywhere
def _console_scripts() -> list[str]:
    """Every console script of the facecap packages' setup.py files."""
    names = []
    for setup in sorted(REPO.glob("src/*/setup.py")):
        tree = ast.parse(setup.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and \
                    re.fullmatch(r"[\w-]+ = [\w.]+:\w+", node.value):
                names.append(node.value.split(" = ")[0])
    return names


def test_every_console_script_is_found():
    names = _console_scripts()
    assert {"facecap", "frame_source", "recorder", "player"} <= set(names), names


@pytest.mark.parametrize("name", _console_scripts())
def test_help_exits_0_and_writes_nothing(name, tmp_path, ros_env):
    r = subprocess.run([str(console_script(name)), "--help"], cwd=tmp_path, env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage:"), r.stdout[:200]
    assert list(tmp_path.iterdir()) == []
    if name != "facecap":
        assert "parameters" in r.stdout and "default" in r.stdout


def _verbs() -> list[str]:
    from facecap_bringup.cli import build_parser
    parser = build_parser()
    return sorted(next(a for a in parser._actions if a.dest == "verb").choices)


@pytest.mark.parametrize("verb", _verbs())
def test_every_verb_answers_help(verb, tmp_path, monkeypatch, capsys):
    from facecap_bringup.cli import main
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main([verb, "--help"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("usage: facecap " + verb)
    assert list(tmp_path.iterdir()) == []


def test_node_help_lists_ranges():
    from facecap_common.node import usage
    from facecap_tracker.frame_source_node import FrameSourceParams, SessionParam
    text = usage("frame_source", (SessionParam, FrameSourceParams))
    assert "jpeg_quality (int, default 90, valid: 1..100)" in text
    assert "width (int, default 0, valid: >= 0)" in text


def test_unknown_parameter_warns_with_the_closest_name(tmp_path, processes):
    folder = image_folder(tmp_path)
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={folder}",
                        "-p", "rate:=max", "-p", "widht:=640", "-p", "bogus:=1")
    rc, _, err = processes.stop(p, timeout=30) if p.wait(timeout=30) is not None else (None,) * 3
    assert rc == 0, err
    assert "parameter 'widht' is not a parameter of this node; ignored (did you mean 'width'?)" \
        in err
    assert "parameter 'bogus' is not a parameter of this node" in err


# ------------------------------------------------------------------------ killed processes
def _pids_of_children(pid: int) -> set[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _poll(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout:g} s waiting for {what}")


GRAPH_SCRIPT = """
import sys, time
from facecap_bringup.launch import Graph, NodeSpec
with Graph(sys.argv[1]) as g:
    g.start(NodeSpec("recorder", "facecap_bringup.recorder_node",
                     {"output": sys.argv[2], "topics": ["/facecap/image_raw/compressed"]}))
    g.start(NodeSpec("player", "facecap_bringup.player_node",
                     {"bag": sys.argv[3], "loop": True, "rate": 1.0}))
    print("started", flush=True)
    while True:
        time.sleep(1)   # the launcher idles until it is killed
"""


def _kill_launcher_and_wait_for_nodes(launcher, expected: int) -> set[int]:
    nodes: set[int] = set()

    def started():
        nodes.update(_pids_of_children(launcher.pid))
        return len(nodes) >= expected
    _poll(started, 90, f"{expected} node processes")
    launcher.send_signal(signal.SIGKILL)   # the launcher only: its nodes are in their own groups
    launcher.wait(timeout=10)
    try:
        _poll(lambda: not any(_alive(p) for p in nodes), 20, "the nodes to exit")
    finally:
        for p in nodes:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    return nodes


def test_sigkill_of_a_launcher_leaves_no_orphans_and_a_closed_bag(tmp_path, processes):
    from facecap_common.bag import BagReader
    from facecap_common.bag.recover import scan

    out = tmp_path / "rec.mcap"
    launcher = processes.start(sys.executable, "-c", GRAPH_SCRIPT, tmp_path / "run", out, SAMPLE)
    assert launcher.stdout.readline().strip() == "started"
    _poll(lambda: out.exists() and scan(out).messages >= 10, 60, "10 recorded frames")
    nodes = _kill_launcher_and_wait_for_nodes(launcher, 2)
    assert len(nodes) == 2
    assert BagReader(out).message_count >= 10   # SIGTERM from the kernel: the bag was closed


def test_sigkill_of_demo_leaves_no_orphans(tmp_path, processes):
    demo = processes.start(console_script("facecap"), "demo", "--out", tmp_path / "o",
                           "--frames", "10", "--timeout", "60")
    _kill_launcher_and_wait_for_nodes(demo, 2)
    bag = tmp_path / "o" / "capture.mcap"
    if bag.exists():   # the recorder got SIGTERM: closed and readable, if it had started
        from facecap_common.bag import BagReader
        BagReader(bag)


def _record_sample(processes, tmp_path, extra=(), loop=True, rate="30.0", preexec=None,
                   source=SAMPLE):
    """frame_source (looping the sample) -> recorder; returns (recorder, source, out, log)."""
    out = tmp_path / "rec.mcap"
    log = tmp_path / "recorder.log"
    with open(log, "w") as f:
        rec = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}",
                              "-p", "topics:=[/facecap/image_raw]", *extra, stderr=f,
                              preexec_fn=preexec)
    src = processes.start(console_script("frame_source"), "--ros-args", "-p",
                          f"source:={source}", "-p", f"loop:={str(loop).lower()}", "-p",
                          f"rate:={rate}", "-p", "wait_for_subscribers:=1",
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return rec, src, out, log


def test_sigkill_of_recorder_loses_at_most_the_last_flush(tmp_path, processes):
    from facecap_common.bag import BagReader
    from facecap_bringup.recorder_node import FLUSH_PERIOD_S
    from facecap_common.bag.recover import scan

    rec, src, out, _ = _record_sample(processes, tmp_path)
    _poll(lambda: out.exists() and scan(out).messages >= 40, 60, "40 recorded frames")
    killed_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    processes.stop(src)
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run([str(console_script("facecap")), "bag", "recover", str(out), "-o",
                        str(fixed)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    found = scan(out)
    assert f"{found.messages} messages" in r.stdout
    reader = BagReader(fixed)
    assert reader.message_count == found.messages >= 40
    assert reader.qos_profiles("/facecap/image_raw")          # channel metadata kept
    lost_s = (killed_ns - reader.end_time_ns) / 1e9
    # a flush period, plus the chunk flushed just before the kill being still in the page cache
    # counts as written; the margin covers scheduling on a loaded 2-core machine
    assert lost_s < FLUSH_PERIOD_S + 0.5, f"{lost_s:.2f} s lost"


def test_full_disk_ends_with_one_line_and_a_valid_bag(tmp_path, processes):
    from facecap_common.bag import BagReader

    disk = tmp_path / "disk"
    disk.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12m", "tmpfs", str(disk)],
                           capture_output=True)
    if mount.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (not root); the EFBIG test covers "
                    "write errors")
    try:
        tmp_disk = disk
        rec, src, _, log = _record_sample(processes, tmp_disk, rate="max",
                                          extra=("-p", "min_free_space_mb:=4.0"))
        rc = rec.wait(timeout=60)
        processes.stop(src)
        lines = [ln for ln in log.read_text().splitlines() if not ln.startswith("[")]
        assert rc == 1, lines
        assert len(lines) == 2 and "free on its file system; stopped writing" in lines[0], lines
        assert lines[1].startswith("recorder: wrote")
        reader = BagReader(tmp_disk / "rec.mcap")
        assert reader.message_count > 0
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_write_error_cuts_back_to_complete_chunks(tmp_path, processes):
    """EFBIG (a file size limit) stands for any write error: one line naming the recovery,
    and the file ends with its complete chunks."""
    from facecap_common.bag import BagReader
    from facecap_common.bag.recover import recover

    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (8 << 20, 8 << 20))
    rec, src, out, log = _record_sample(processes, tmp_path, rate="max", preexec=preexec,
                                        extra=("-p", "min_free_space_mb:=0.0"))
    rc = rec.wait(timeout=60)
    processes.stop(src)
    lines = [ln for ln in log.read_text().splitlines() if not ln.startswith("[")]
    assert rc == 1, lines
    assert len(lines) == 1 and re.search(r"cannot write bag .*\(File too large\).*facecap bag "
                                         r"recover", lines[0]), lines
    result = recover(out, tmp_path / "fixed.mcap")
    assert result.messages > 0 and result.stopped_at is None   # ends exactly after a chunk
    assert BagReader(tmp_path / "fixed.mcap").message_count == result.messages


def test_sigint_at_rate_max_prints_nothing_unexpected(tmp_path, processes):
    """SIGINT just after start-up: it used to abort 1 run in 3 ("terminate called without an
    active exception", exit -6) when it came during the constructor (a half-built node freed
    after the context's shutdown, a worker left in cv2 at exit: node._construct, start())."""
    for _ in range(6):
        src = processes.start(console_script("frame_source"), "--ros-args", "-p",
                              f"source:={SAMPLE}", "-p", "loop:=true", "-p", "rate:=max")
        line = ""
        while "publishing" not in line:
            line = src.stderr.readline()
            assert line or src.poll() is None, "frame_source ended before publishing"
        rc, out, err = processes.stop(src)
        assert rc == 0, err
        assert "never retrieved" not in err and "Traceback" not in err, err


def test_sigint_during_recorder_start_leaves_no_unreadable_bag(tmp_path, processes):
    from facecap_common.bag import BagReader

    out = tmp_path / "start.mcap"
    rec = processes.start(console_script("recorder"), "--ros-args", "-p", f"output:={out}")
    _poll(lambda: out.exists() or rec.poll() is not None, 30, "the recorder to open its bag")
    rc, _, err = processes.stop(rec)
    assert rc == 0, err
    BagReader(out)   # complete (empty) bag, not a 56-byte header

