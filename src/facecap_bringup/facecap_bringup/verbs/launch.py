"""``facecap launch``: run the node graph as separate, supervised processes from a session.

Starts the recorder (``--record``), the rerun viewer (``--rerun``), the requested senders,
animator, reconstructor and tracker, waits until each is visible in the ROS graph and the
tracker's and the reconstructor's outputs are read (their writers matched the launched readers:
``graph_spec.STAGE_READERS``), then starts frame_source (it holds its first frame until the
tracker, the recorder and the viewer subscribed). Every node gets ONE ``--params-file``
(``RUN/facecap.params.yaml``; ``--write-params FILE`` writes it and exits, ``--params-file FILE``
starts from an edited one). Each node's output is forwarded prefixed with ``[name]`` (and kept in
``RUN/<name>.log``). A node that dies is restarted with a doubling back-off
(:mod:`facecap_bringup.supervisor`); a node that exits 0 by itself (frame_source at the end of a
file) has finished. Ctrl-C / SIGTERM: SIGINT to every node, SIGKILL after a timeout, the recorder
and the viewer last so the bag and the .rrd are closed complete; exit 0.

Warm spares (``--spares``, default the tracker, reconstructor and animator): once the graph is
up, each of those stages gets a second process that has imported and loaded everything and
waits outside the ROS graph (:mod:`facecap_common.node`, ``FACECAP_STANDBY``). When the stage
dies, its spare is told (SIGUSR1) to become the node at once, instead of a cold start after the
back-off; a new spare is started after the back-off. A stage with no spare ready restarts cold.
"""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from datetime import datetime
from pathlib import Path

from facecap_common.errors import FacecapError
from facecap_common.node import EXIT_RUNTIME_ERROR, EXIT_USAGE_ERROR, STANDBY_READY
from facecap_common.outputs import check_output

from .. import graph_spec
from ..graph_spec import LaunchOptions, NodeEntry
from ..launch import Graph, NodeSpec, signal_group
from ..supervisor import (DEFAULT_BACKOFF_CAP_S, DEFAULT_BACKOFF_S, DEFAULT_MAX_FAILURES,
                          DEFAULT_STABLE_S, Action, RestartPolicy, exit_description)

PREFIX = "facecap launch"
#: Seconds every node may take to appear in the ROS graph (2 busy cores: rclpy start ~1-3 s).
DEFAULT_STARTUP_TIMEOUT_S = 60.0
#: How often the ROS graph is looked at while waiting for nodes to appear (s).
GRAPH_POLL_S = 0.1
#: After SIGINT, how long each node may take to shut down before SIGKILL (s).
SHUTDOWN_TIMEOUT_S = 10.0
#: The recorder may take longer: it writes its last chunk and the summary.
RECORDER_SHUTDOWN_TIMEOUT_S = 20.0
#: Stopped last, once the nodes they record are gone (the viewer logs its queue, closes its .rrd).
CLOSE_LAST = ("recorder", "viewer")
#: How long the launcher waits for a dead node's last output lines before quoting them (s).
READER_DRAIN_TIMEOUT_S = 2.0
PARAMS_NAME = "facecap.params.yaml"
#: The run folder's folder of the stateful nodes' hand-over folders (graph_spec.give_state_dir)
STATE_DIR_NAME = "state"
#: Seconds the frame source waits for the stage links to match (:meth:`Launcher._wait_linked`;
#: a stage's diagnostics come every second, matching takes well under one).
DEFAULT_LINK_TIMEOUT_S = 10.0
#: The stages that get a warm spare unless ``--spares`` says otherwise: the processing chain,
#: whose cold start (imports, numba, scipy, the face model) is what a restart waits for.
DEFAULT_SPARES = ("tracker", "reconstructor", "animator")
#: A new spare is started this long (at least the back-off) after its predecessor took over:
#: its imports would take the cores the activated node needs to catch up (s).
SPARE_START_DELAY_S = 5.0
#: The spares of a starting graph are started this far apart (s).
SPARE_STAGGER_S = 2.0
#: A spare that died while waiting is replaced this much later (s).
SPARE_RETRY_S = 10.0


def add_parser(sub) -> None:
    p = sub.add_parser("launch", help="run the node graph (camera/file/bag -> avatar) supervised",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--session", required=True, help="session YAML (facecap check-session)")
    p.add_argument("--source", default="", help="camera device (/dev/video0 or an index), "
                   "video file, image folder or .mcap bag (default: the session's source)")
    p.add_argument("--loop", action="store_true", help="replay a file or bag source forever")
    p.add_argument("--record", default="", metavar="OUT.mcap",
                   help="record every stage topic and the compressed frames into this bag")
    p.add_argument("--force", action="store_true", help="replace an existing --record file")
    p.add_argument("--vmc", default="", metavar="HOST:PORT",
                   help=f"stream VMC (OSC) to an avatar app (port default "
                        f"{graph_spec.DEFAULT_VMC_PORT})")
    p.add_argument("--livelink", default="", metavar="HOST:PORT",
                   help=f"stream Live Link Face to Unreal (port default "
                        f"{graph_spec.DEFAULT_LIVELINK_PORT})")
    p.add_argument("--rerun", action="store_true",
                   help="show the graph live in a spawned rerun viewer (needs a display; see "
                        "facecap view for serving a web viewer)")
    p.add_argument("--rerun-rrd", default="", metavar="OUT.rrd",
                   help="log the graph's rerun view into this .rrd instead (implies --rerun)")
    p.add_argument("--face-joints", default="", metavar="RETARGET.yaml",
                   help="publish face_joint_commands for a robot face")
    p.add_argument("--params-file", default="", metavar="FILE",
                   help="an edited parameter file (from --write-params): its values win")
    p.add_argument("--write-params", default="", metavar="FILE",
                   help="write the graph's parameter file for these options and exit")
    p.add_argument("--run-dir", default="", help="folder for the logs and the parameter file "
                   "(default: out/launch-<time>)")
    p.add_argument("--no-restart", action="store_true", help="leave a node that dies dead")
    p.add_argument("--restart-backoff", type=float, default=DEFAULT_BACKOFF_S, metavar="S",
                   help=f"seconds before the first restart, doubled per death in a row up to "
                        f"{DEFAULT_BACKOFF_CAP_S:g} (default {DEFAULT_BACKOFF_S:g})")
    p.add_argument("--max-restarts", type=int, default=DEFAULT_MAX_FAILURES, metavar="N",
                   help=f"give a node up after N restarts in a row (default "
                        f"{DEFAULT_MAX_FAILURES})")
    p.add_argument("--startup-timeout", type=float, default=DEFAULT_STARTUP_TIMEOUT_S,
                   metavar="S", help="seconds every node may take to come up")
    p.add_argument("--spares", default=None, metavar="NODES",
                   help="stages kept with a warm spare process that takes over at once when "
                        "the stage dies ('none': cold restarts only; default "
                        f"{','.join(DEFAULT_SPARES)}, none with --compose)")
    p.add_argument("--compose", action="store_true",
                   help="run frame_source, tracker, reconstructor and animator in one "
                        "process (a component container): the stage topics go between them "
                        "in-process, the lowest latency (docs/launch.md); the container "
                        "restarts as one unit")
    p.set_defaults(func=run)


# ------------------------------------------------------------------------------ the options
def options_from_args(args) -> LaunchOptions:
    """The checked options; anything wrong is one-line FacecapError (exit 2), nothing started."""
    from facecap_common.session import load_session

    session = Path(args.session).expanduser()
    if not session.is_file():
        raise FacecapError(f"--session {args.session}: no such file")
    load_session(session)   # SessionError: one line naming the key
    source = args.source
    if source and not graph_spec.is_device(source):
        if not Path(source).expanduser().exists():
            raise FacecapError(f"--source {source}: no such file, folder or device")
        source = str(Path(source).expanduser().resolve())
    record = ""
    if args.record:
        record = str(check_output(args.record, args.force, "--record bag").resolve())
    rerun_rrd = ""
    if args.rerun_rrd:
        rerun_rrd = str(check_output(args.rerun_rrd, args.force, "--rerun-rrd file").resolve())
    elif args.rerun:
        from ..rerun_log import check_spawn
        check_spawn()          # no display: one line now, not a viewer dying at start
    if args.face_joints and not Path(args.face_joints).expanduser().is_file():
        raise FacecapError(f"--face-joints {args.face_joints}: no such retarget file")
    if args.restart_backoff <= 0 or args.max_restarts < 0 or args.startup_timeout <= 0:
        raise FacecapError("--restart-backoff and --startup-timeout must be > 0, "
                           "--max-restarts >= 0")
    return LaunchOptions(
        session=str(session.resolve()), source=source, loop=bool(args.loop), record=record,
        overwrite=bool(args.force),
        vmc=graph_spec.parse_host_port(args.vmc, "--vmc", graph_spec.DEFAULT_VMC_PORT)
        if args.vmc else None,
        livelink=graph_spec.parse_host_port(args.livelink, "--livelink",
                                            graph_spec.DEFAULT_LIVELINK_PORT)
        if args.livelink else None,
        face_joints=str(Path(args.face_joints).expanduser().resolve()) if args.face_joints
        else "", rerun=bool(args.rerun), rerun_rrd=rerun_rrd)


def build_graph(args) -> tuple[LaunchOptions, list[NodeEntry]]:
    opt = options_from_args(args)
    nodes = graph_spec.graph(opt)
    if args.params_file:
        nodes = graph_spec.merge_params_file(nodes, args.params_file, opt)
    return opt, nodes


def run(args) -> int:
    opt, nodes = build_graph(args)
    compose = args.compose
    spares_text = args.spares if args.spares is not None else \
        "none" if compose else ",".join(DEFAULT_SPARES)
    spares = spare_names(spares_text, nodes) if not args.no_restart else set()
    if compose and spares & set(graph_spec.COMPOSABLE):
        raise FacecapError(f"--spares {spares_text}: with --compose, "
                           f"{', '.join(sorted(spares & set(graph_spec.COMPOSABLE)))} run in the "
                           f"container, which has no spare (it restarts cold)")
    if args.write_params:
        out = check_output(args.write_params, args.force, "--write-params file")
        out.write_text(graph_spec.dump_params(nodes, f"# facecap launch --session "
                                                     f"{opt.session}: keep and edit; use with "
                                                     f"--params-file\n"))
        print(f"{PREFIX}: wrote {out} ({len(nodes)} nodes); launch with --params-file {out}")
        return 0
    run_dir = Path(args.run_dir or Path("out") / datetime.now().strftime("launch-%Y%m%d-%H%M%S"))
    run_dir.mkdir(parents=True, exist_ok=True)
    graph_spec.give_state_dir(nodes, run_dir / STATE_DIR_NAME)
    params = run_dir / PARAMS_NAME
    params.write_text(graph_spec.dump_params(nodes))
    if compose:      # the file keeps one section per node; the container reads theirs
        nodes = graph_spec.compose(nodes)
    policy = RestartPolicy(restart=not args.no_restart, backoff_s=args.restart_backoff,
                           stable_s=DEFAULT_STABLE_S, max_failures=args.max_restarts)
    return Launcher(nodes, run_dir, params, policy, args.startup_timeout, spares).run()


def spare_names(text: str, nodes: list[NodeEntry]) -> set[str]:
    """The ``--spares`` list checked against the graph: restartable stages that are not the
    frame source (a file source that restarts plays from the start). A stage the graph does
    not run (the animator of a graph without one) is skipped; anything else is one line."""
    names = {n.strip() for n in text.split(",") if n.strip()}
    if names in ({"none"}, set()):
        return set()
    by_name = {n.name: n for n in nodes}
    known = set(graph_spec.EXECUTABLES)
    for name in sorted(names):
        if name not in known:
            raise FacecapError(f"--spares {text}: {name!r} is not a facecap node (one of "
                               f"{', '.join(sorted(known))})")
        entry = by_name.get(name)
        if entry is not None and (entry.source or not entry.restart):
            raise FacecapError(f"--spares {text}: {name} cannot have a spare (a frame "
                               f"source, or a node that is never restarted)")
    return {n for n in names if n in by_name}


# ------------------------------------------------------------------------------ the launcher
class StartError(FacecapError):
    """A node exited before it came up; a node's bad input (its exit 2) is the launcher's."""

    def __init__(self, message: str, returncode: int):
        super().__init__(message)
        self.returncode = returncode


class Launcher:
    """Starts, watches, restarts and stops the nodes. Runs in the main thread: a node's death
    signal (PR_SET_PDEATHSIG) is tied to the thread that started it. Waits in ``select`` on one
    wake-up pipe that the signal handlers (``signal.set_wakeup_fd``) and the per-node reader
    threads (a node's output ended: it exited) write to."""

    def __init__(self, nodes: list[NodeEntry], run_dir: Path, params: Path,
                 policy: RestartPolicy, startup_timeout: float, spares: set[str] = frozenset()):
        self.nodes = {n.name: n for n in nodes}
        self.run_dir, self.params, self.policy = run_dir, params, policy
        self.startup_timeout = startup_timeout
        self.link_timeout = DEFAULT_LINK_TIMEOUT_S
        self.graph = Graph(run_dir)
        self.started_at: dict[str, float] = {}
        self.finished: set[str] = set()          # done or given up
        self.restart_due: dict[str, float] = {}
        self.exits: deque = deque()               # (name, Popen) whose output ended
        self.print_lock = threading.Lock()
        self.stop_signal: int | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        os.set_blocking(self._wake_r, False)
        self._ros = None
        self.readers: dict[str, threading.Thread] = {}
        self.up: set[str] = set()                # seen in the ROS graph once
        self.spare_names = set(spares)
        self.spares: dict[str, subprocess.Popen] = {}   # the waiting spare of each stage
        self.spare_ready: set[str] = set()               # ... that said it is ready
        self.spare_due: dict[str, float] = {}            # a new spare is started then
        self.labels: dict[int, str] = {}                 # pid -> the prefix of its lines
        self._stopped_spares: list[subprocess.Popen] = []  # reaped at shutdown

    # -- output ----------------------------------------------------------------------------
    def say(self, text: str) -> None:
        with self.print_lock:
            print(f"{PREFIX}: {text}", flush=True)

    def _forward(self, name: str, p: subprocess.Popen) -> None:
        """Reader thread: the node's lines to the terminal and its log; then report the exit.
        A spare's lines are prefixed ``[name spare]`` until it is activated."""
        ready = f"{name}: {STANDBY_READY}"
        with open(self.run_dir / f"{name}.log", "a") as log:
            for line in p.stdout:
                line = line.rstrip("\n")
                label = self.labels.get(p.pid, name)
                log.write(line + "\n" if label == name else f"[spare] {line}\n")
                log.flush()
                with self.print_lock:
                    print(f"[{label}] {line}", flush=True)
                if line == ready and self.spares.get(name) is p:
                    self.spare_ready.add(name)
        p.wait()
        self.exits.append((name, p))
        self._wake()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except BlockingIOError:
            pass   # the pipe is full: the main loop is already due to wake up

    def _on_signal(self, signum, _frame) -> None:
        self.stop_signal = signum    # the wake-up fd makes select return

    # -- processes -------------------------------------------------------------------------
    def _start(self, name: str) -> subprocess.Popen:
        n = self.nodes[name]
        p = self.graph.start(NodeSpec(n.name, n.module, n.parameters, composes=n.composes),
                             params_file=self.params, pipe=True)
        self.started_at[name] = time.monotonic()
        reader = self.readers[name] = threading.Thread(
            target=self._forward, args=(name, p), name=f"log-{name}", daemon=True)
        reader.start()
        return p

    def _start_spare(self, name: str) -> None:
        n = self.nodes[name]
        p = self.graph.start(NodeSpec(n.name, n.module, n.parameters), params_file=self.params,
                             pipe=True, spare=True)
        self.labels[p.pid] = f"{name} spare"
        self.spares[name] = p
        self.say(f"{name} spare started (pid {p.pid})")
        threading.Thread(target=self._forward, args=(name, p), name=f"log-{name}-spare",
                         daemon=True).start()

    def _activate_spare(self, name: str) -> subprocess.Popen | None:
        """The stage's ready spare, told to become the node (None: none is ready)."""
        p = self.spares.get(name)
        if p is None or name not in self.spare_ready or p.poll() is not None:
            return None
        del self.spares[name]
        self.spare_ready.discard(name)
        os.kill(p.pid, signal.SIGUSR1)
        self.labels[p.pid] = name
        self.graph.procs[name] = p
        self.started_at[name] = time.monotonic()
        return p

    def _visible(self) -> set[str]:
        return {f"{ns.rstrip('/')}/{n}" for n, ns in self._ros.get_node_names_and_namespaces()}

    def _wait(self, timeout: float | None) -> None:
        try:
            select.select([self._wake_r], [], [], timeout)
        except InterruptedError:
            pass
        try:
            while os.read(self._wake_r, 4096):
                pass
        except BlockingIOError:
            pass

    def _wait_up(self, names: list[str]) -> bool:
        """Wait until every node of ``names`` is in the ROS graph. False if interrupted; raises
        FacecapError (after the caller's shutdown) when one exits or the timeout passes."""
        deadline = time.monotonic() + self.startup_timeout
        want = {fqn: n for n in names for fqn in self.nodes[n].fqns}
        while True:
            if self.stop_signal is not None:
                return False
            for name in names:
                p = self.graph.procs[name]
                if p.poll() is not None:
                    self.readers[name].join(READER_DRAIN_TIMEOUT_S)   # its last line logged
                    raise StartError(f"{name} {exit_description(p.returncode)} while starting: "
                                     f"{self.graph.last_line(name)}", p.returncode)
            visible = self._visible()
            self.up.update(n for fqn, n in want.items() if fqn in visible)
            missing = [fqn.rsplit("/", 1)[-1] for fqn in want if fqn not in visible]
            if not missing:
                return True
            if time.monotonic() > deadline:
                raise FacecapError(f"{', '.join(missing)} not in the ROS graph after "
                                   f"{self.startup_timeout:g} s (logs: {self.run_dir})")
            self._wait(GRAPH_POLL_S)

    def _wait_linked(self) -> bool:
        """Wait until the writer of each of :data:`graph_spec.STAGE_READERS`' topics has
        matched its launched readers (the producer's ``/diagnostics``), so that the frame source
        starts into a connected graph: a node in the ROS graph is not yet a matched reader.
        False if interrupted; past ``link_timeout`` it says which link is missing and goes on."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from facecap_common import topics
        from facecap_common.wire.diagnostics import status_values

        want = {}                       # (producer fqn, diagnostics key) -> readers expected
        for topic, (producer, readers) in graph_spec.STAGE_READERS.items():
            count = sum(r in self.nodes for r in readers)
            if producer in self.nodes and not self.nodes[producer].composes and count:
                want[(self.nodes[producer].fqn, f"subscribers {topic}")] = count
        if not want:
            return True
        seen: dict = {}

        def on_status(msg):
            for name, values in status_values(msg).items():
                for fqn, key in want:
                    if name.startswith(fqn + ":") and key in values:
                        seen[(fqn, key)] = int(values[key])

        sub = self._ros.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_status, 50)
        executor = SingleThreadedExecutor(context=self._ros.context)
        executor.add_node(self._ros)
        deadline = time.monotonic() + self.link_timeout
        try:
            while True:
                missing = [(k, n) for k, n in want.items() if seen.get(k, 0) < n]
                if not missing:
                    self.say("stage links matched: " + ", ".join(
                        f"{key.split(' ', 1)[1]} read by {seen[(fqn, key)]}"
                        for fqn, key in want))
                    return True
                if self.stop_signal is not None:
                    return False
                if time.monotonic() > deadline:
                    self.say("starting the source although " + "; ".join(
                        f"{fqn.rsplit('/', 1)[-1]}'s {key.split(' ', 1)[1]} has "
                        f"{seen.get((fqn, key), 0)} of {n} readers matched"
                        for (fqn, key), n in missing) + f" after {self.link_timeout:g} s")
                    return True
                executor.spin_once(timeout_sec=GRAPH_POLL_S)
        finally:
            executor.remove_node(self._ros)
            executor.shutdown()
            self._ros.destroy_subscription(sub)

    # -- the run ---------------------------------------------------------------------------
    def run(self) -> int:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from facecap_common.dds import ensure_dds_profile

        ensure_dds_profile()
        self.graph.env.update(os.environ)   # the profile's variables reach the nodes
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        old_fd = signal.set_wakeup_fd(self._wake_w)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        self._ros = rclpy.create_node("facecap_launch", namespace=graph_spec.NAMESPACE,
                                      context=ctx)
        code = 0
        try:
            code = self._supervise()
        except FacecapError as e:
            print(f"{PREFIX}: error: {' '.join(str(e).split())}", file=sys.stderr, flush=True)
            code = EXIT_USAGE_ERROR if getattr(e, "returncode", None) == EXIT_USAGE_ERROR \
                else EXIT_RUNTIME_ERROR
        finally:
            self._shutdown()
            self._ros.destroy_node()
            rclpy.try_shutdown(context=ctx)
            signal.set_wakeup_fd(old_fd)
            for s, h in old.items():
                signal.signal(s, h)
        return code

    def _supervise(self) -> int:
        self.say(f"run folder {self.run_dir} (parameters: {self.params}, logs: <node>.log)")
        first = [n for n, e in self.nodes.items() if not e.source]
        sources = [n for n, e in self.nodes.items() if e.source]
        for stage in (first, sources):
            for name in stage:
                self._start(name)
            if not self._wait_up(stage):
                return 0
            if stage is first and not self._wait_linked():
                return 0
        self.say("every node is up: " + ", ".join(
            f"{n} (pid {self.graph.procs[n].pid})" for n in self.nodes))
        self._print_outputs()
        # one after another, the tracker's first: three processes importing numba, scipy and
        # the face model at once would take the cores from the graph that just started
        order = [n for n in DEFAULT_SPARES if n in self.spare_names] + \
            sorted(self.spare_names - set(DEFAULT_SPARES))
        for i, name in enumerate(order):
            self.spare_due[name] = time.monotonic() + i * SPARE_STAGGER_S
        while self.stop_signal is None:
            now = time.monotonic()
            due = [n for n, t in self.restart_due.items() if t <= now]
            for name in due:
                del self.restart_due[name]
                p = self._start(name)
                self.say(f"{name} restarted (pid {p.pid})")
            for name in [n for n, t in self.spare_due.items() if t <= now]:
                del self.spare_due[name]
                if name not in self.finished:
                    self._start_spare(name)
            while self.exits:
                self._on_exit(*self.exits.popleft())
            if self.stop_signal is not None:
                break
            if len(self.finished) == len(self.nodes):
                self.say("every node has finished")
                return 0
            due_times = list(self.restart_due.values()) + list(self.spare_due.values())
            timeout = max(0.0, min(due_times) - time.monotonic()) if due_times else None
            self._wait(timeout)
        self.say(f"{signal.Signals(self.stop_signal).name}: stopping every node")
        return 0

    def _on_exit(self, name: str, p: subprocess.Popen) -> None:
        if self.stop_signal is not None:
            return
        if self.spares.get(name) is p:            # a spare died while waiting: replace it
            del self.spares[name]
            self.spare_ready.discard(name)
            self.say(f"{name} spare {exit_description(p.returncode)}; a new one in "
                     f"{SPARE_RETRY_S:g} s")
            self.spare_due[name] = time.monotonic() + SPARE_RETRY_S
            return
        if self.graph.procs.get(name) is not p:
            return
        uptime = time.monotonic() - self.started_at[name]
        d = self.policy.on_exit(name, p.returncode, uptime, self.nodes[name].restart)
        spare = self._activate_spare(name) if d.action is Action.RESTART else None
        if spare is not None:
            self.say(f"{name} {exit_description(p.returncode)}; its warm spare takes over "
                     f"(death {d.failures} in a row)")
            self.say(f"{name} restarted (pid {spare.pid}, warm spare)")
            self.spare_due[name] = time.monotonic() + max(d.delay_s, SPARE_START_DELAY_S)
            return
        self.say(d.describe(name, p.returncode))
        if d.action is Action.RESTART:
            self.restart_due[name] = time.monotonic() + d.delay_s
        else:
            self.finished.add(name)
            self._stop_spare(name)
            if d.action is Action.GIVE_UP:
                self.say(f"{name}: last line: {self.graph.last_line(name)}")

    def _stop_spare(self, name: str) -> None:
        p = self.spares.pop(name, None)
        self.spare_ready.discard(name)
        self.spare_due.pop(name, None)
        if p is not None:
            self._stopped_spares.append(p)
            if p.poll() is None:
                signal_group(p, signal.SIGTERM)     # a waiting spare exits 0 at once

    def _print_outputs(self) -> None:
        n = self.nodes
        lines = [f"topics under {graph_spec.NAMESPACE}/ (image_raw, markers_2d, markers_3d, "
                 f"head_pose, face_mesh, blendshapes, ...); /diagnostics"]
        if "recorder" in n:
            lines.append(f"recording to {n['recorder'].parameters.get('output')}")
        for sender, what in (("vmc_sender", "VMC (OSC/UDP)"),
                             ("livelink_sender", "Live Link Face (UDP)")):
            if sender in n:
                prm = n[sender].parameters
                lines.append(f"{what} to {prm.get('host')}:{prm.get('port')}")
        if "face_joints" in n:
            lines.append(f"robot face joints on {graph_spec.NAMESPACE}/face_joint_commands")
        if "viewer" in n:
            prm = n["viewer"].parameters
            lines.append(f"rerun view into {prm.get('rrd')}" if prm.get("mode") == "rrd"
                         else f"rerun view: {prm.get('mode')} (viewer log: {self.run_dir}/"
                              f"viewer.log)")
        lines.append("Ctrl-C stops everything")
        for line in lines:
            self.say(line)

    def _shutdown(self) -> None:
        """SIGINT to every node (the recorder last, once the others are gone), then SIGKILL.
        A node never seen in the ROS graph (still importing: it has nothing to close) is
        killed at once, which spares the terminal its KeyboardInterrupt traceback."""
        self.restart_due.clear()
        for name in list(self.spares):
            self._stop_spare(name)
        procs = self.graph.procs
        others = [n for n in procs if n not in CLOSE_LAST]
        for group, timeout in ((others, SHUTDOWN_TIMEOUT_S),
                               ([n for n in procs if n in CLOSE_LAST],
                                RECORDER_SHUTDOWN_TIMEOUT_S)):
            for name in group:
                if procs[name].poll() is None:
                    signal_group(procs[name], signal.SIGINT if name in self.up or
                                 name in CLOSE_LAST else signal.SIGKILL)
            deadline = time.monotonic() + timeout
            for name in group:
                p = procs[name]
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.say(f"{name} did not stop within {timeout:g} s: SIGKILL")
                    signal_group(p, signal.SIGKILL)
                    p.wait()
                signal_group(p, signal.SIGKILL)   # anything the node left in its group
        for p in self._stopped_spares:
            try:
                p.wait(timeout=SHUTDOWN_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                signal_group(p, signal.SIGKILL)
                p.wait()
        self.say("stopped")
