"""The facecap node graph as data: which nodes run, from which executables, with which parameters.

One description, two launchers: ``facecap launch`` (:mod:`facecap_bringup.verbs.launch`, processes
of the venv) and ``ros_ws/launch/facecap.launch.py`` (``launch_ros``, a full ROS install) both
call :func:`graph` and :func:`merge_params_file`, so they cannot drift apart. No rclpy here.

The parameter file is the ROS ``--params-file`` format with one section per node, keyed by the
node's fully qualified name (``/facecap/tracker: {ros__parameters: {...}}``); every node is given
the same file and reads only its own section (a ``/**`` section applies to every node).
"""
from __future__ import annotations

import copy
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from facecap_common import topics
from facecap_common.errors import FacecapError

NAMESPACE = topics.NAMESPACE

#: node name -> (ROS package, console script / ``ros2 run`` executable, python module)
EXECUTABLES = {
    "frame_source": ("facecap_tracker", "frame_source", "facecap_tracker.frame_source_node"),
    "tracker": ("facecap_tracker", "tracker", "facecap_tracker.tracker_node"),
    "reconstructor": ("facecap_geometry", "reconstructor",
                      "facecap_geometry.reconstructor_node"),
    "animator": ("facecap_animator", "animator", "facecap_animator.animator_node"),
    "vmc_sender": ("facecap_animator", "vmc_sender", "facecap_animator.vmc_sender_node"),
    "livelink_sender": ("facecap_animator", "livelink_sender",
                        "facecap_animator.livelink_sender_node"),
    "face_joints": ("facecap_animator", "face_joints", "facecap_animator.face_joints_node"),
    "recorder": ("facecap_bringup", "recorder", "facecap_bringup.recorder_node"),
    "viewer": ("facecap_bringup", "viewer", "facecap_bringup.viewer_node"),
}

#: The order :func:`graph` starts nodes in: the recorder and the rerun viewer first (they catch
#: everything), consumers before producers, the frame source last.
START_ORDER = ("recorder", "viewer", "face_joints", "livelink_sender", "vmc_sender", "animator",
               "reconstructor", "tracker", "frame_source")

#: What the recorder of a launched graph records: every stage topic and the compressed frames
#: (raw bgr8 frames would be ~31 MB/s at 720x480x30; the jpeg stream is what a bag replays).
#: face_mesh (the TRIANGLE_LIST Marker, ~1.2 MB a frame: 36 MB/s) is left out: it is the
#: recorded face_mesh/vertices expanded by the model's fixed triangles.
RECORDED_TOPICS = [f"{NAMESPACE}/{t}" for t in (
    topics.IMAGE_COMPRESSED, topics.CAMERA_INFO, topics.MARKERS_2D, topics.MARKERS_3D,
    topics.HEAD_POSE, topics.FACIAL_MOTION, topics.MIRRORS,
    topics.FACE_MESH_VERTICES, topics.BLENDSHAPES, topics.FACE_JOINT_COMMANDS)] \
    + [topics.DIAGNOSTICS]

#: The stage topics whose first messages matter, their producer and the launched nodes that
#: read them: a reader matched after the first frames misses them (the reconstructor its plane
#: frames and its neutral frame, which the paper's ear markers may not give again; the bag
#: the take's start). ``facecap launch`` starts the frame source once each producer's writer
#: has matched these readers (its ``/diagnostics``: ``subscribers <topic>``).
STAGE_READERS = {
    f"{NAMESPACE}/{topics.MARKERS_2D}": ("tracker", ("reconstructor", "recorder", "viewer")),
    f"{NAMESPACE}/{topics.FACIAL_MOTION}": ("reconstructor", ("animator", "recorder")),
}

#: Port of each sender when ``--vmc``/``--livelink`` gives a host only (the receivers' defaults).
DEFAULT_VMC_PORT = 39539
DEFAULT_LIVELINK_PORT = 11111

#: Session, source and output placeholders of the default parameter file in ros_ws/config.
PLACEHOLDER_SESSION = "my.session.yaml"


@dataclass(frozen=True)
class LaunchOptions:
    """What the user asked for (``facecap launch`` options / launch file arguments)."""

    session: str
    source: str = ""                      #: empty: the session's source
    loop: bool = False
    record: str = ""                      #: output .mcap; empty: no recorder
    overwrite: bool = False
    vmc: tuple[str, int] | None = None
    livelink: tuple[str, int] | None = None
    face_joints: str = ""                 #: retarget YAML; empty: no face_joints node
    rerun: bool = False                   #: the rerun viewer node, spawning a native viewer
    rerun_rrd: str = ""                   #: the rerun viewer node, into this .rrd instead

    @property
    def viewer(self) -> bool:
        return self.rerun or bool(self.rerun_rrd)


@dataclass
class NodeEntry:
    """One node of the graph."""

    name: str
    package: str
    executable: str
    module: str
    parameters: dict = field(default_factory=dict)
    restart: bool = True     #: restart when it dies (not the recorder: it would replace its bag)
    source: bool = False     #: the frame source: started last, once its consumers are up
    #: a container (:func:`compose`): the nodes it runs in its one process
    composes: tuple[str, ...] = ()

    @property
    def fqn(self) -> str:
        return f"{NAMESPACE}/{self.name}"

    @property
    def fqns(self) -> list[str]:
        """The ROS nodes this process shows in the graph (a container: each composed node)."""
        return [f"{NAMESPACE}/{n}" for n in self.composes] if self.composes else [self.fqn]


def _entry(name: str, parameters: dict, **kw) -> NodeEntry:
    package, executable, module = EXECUTABLES[name]
    return NodeEntry(name, package, executable, module, parameters, **kw)


def graph(opt: LaunchOptions) -> list[NodeEntry]:
    """The nodes for ``opt`` in start order: recorder first (it catches everything), consumers
    before producers, frame_source last."""
    session = opt.session
    nodes: list[NodeEntry] = []
    if opt.record:
        nodes.append(_entry("recorder", {"output": opt.record, "overwrite": opt.overwrite,
                                         "topics": list(RECORDED_TOPICS)}, restart=False))
    if opt.viewer:
        # the frames it can have without costing the source anything: jpeg when recording
        view = {"session": session, "mode": "rrd" if opt.rerun_rrd else "spawn",
                "image": "compressed" if opt.record else "raw"}
        if opt.rerun_rrd:
            view.update(rrd=opt.rerun_rrd, overwrite=opt.overwrite)
        # a restarted viewer would replace its .rrd, as a recorder its bag
        nodes.append(_entry("viewer", view, restart=not opt.rerun_rrd))
    if opt.face_joints:
        nodes.append(_entry("face_joints", {"retarget_file": opt.face_joints}))
    if opt.livelink:
        nodes.append(_entry("livelink_sender", {"host": opt.livelink[0],
                                                "port": opt.livelink[1]}))
    if opt.vmc:
        nodes.append(_entry("vmc_sender", {"host": opt.vmc[0], "port": opt.vmc[1]}))
    nodes.append(_entry("animator", {"session": session}))
    nodes.append(_entry("reconstructor", {"session": session}))
    nodes.append(_entry("tracker", {"session": session}))
    # The source holds its first frame until the tracker (and the recorder's compressed-image
    # subscription) are there, so a file or bag is tracked and recorded from its first frame.
    source = {"session": session, "source": opt.source, "loop": opt.loop,
              "publish_compressed": bool(opt.record),
              "wait_for_subscribers": 1 + (1 if opt.record else 0) + (1 if opt.viewer else 0)}
    nodes.append(_entry("frame_source", source, source=True))
    return nodes


#: The nodes ``facecap launch --compose`` runs in one process: the processing chain, whose stage
#: topics then go from node to node in-process (:mod:`facecap_common.intra`).
COMPOSABLE = ("frame_source", "tracker", "reconstructor", "animator")
#: The container: its name in the launcher and its console script, package and module.
CONTAINER = "container"
CONTAINER_PACKAGE = "facecap_bringup"
CONTAINER_MODULE = "facecap_bringup.container"


def compose(nodes: list[NodeEntry]) -> list[NodeEntry]:
    """``nodes`` with those of :data:`COMPOSABLE` replaced by one container entry (started
    where the frame source was: last). Parameters stay the nodes' own (the parameter file is
    written from ``nodes`` before this; each composed node reads its own section). The
    container is restarted as one unit when it dies."""
    inside = tuple(n.name for n in nodes if n.name in COMPOSABLE)
    if not inside:
        return list(nodes)
    container = NodeEntry(CONTAINER, CONTAINER_PACKAGE, CONTAINER, CONTAINER_MODULE, {},
                          restart=True, source=any(n.source for n in nodes if n.name in inside),
                          composes=inside)
    return [n for n in nodes if n.name not in COMPOSABLE] + [container]


def is_device(source: str) -> bool:
    """A camera (``/dev/videoN`` or an index), as opposed to a file, folder or bag."""
    return source.isdigit() or source.startswith("/dev/")


def respawn(node: NodeEntry, opt: LaunchOptions) -> bool:
    """Whether a launcher that restarts on any exit (launch_ros ``respawn``) may restart
    ``node``: not the recorder, and not a file or bag frame source, whose clean exit at the end
    would start the replay again (``facecap launch`` tells a clean exit from a death)."""
    if node.name == "frame_source":
        return node.restart and is_device(opt.source)
    return node.restart


#: The nodes that keep a hand-over folder (``state_dir``) for a restarted instance of themselves.
STATEFUL = ("reconstructor",)


def give_state_dir(nodes: list[NodeEntry], folder: Path) -> None:
    """Give each node of :data:`STATEFUL` whose parameters name none the ``state_dir``
    ``folder``/<name>, emptied first: it is for restarts within this run (a previous run's
    planes and head frame would be another take's). A folder the user's parameters name is
    theirs, kept as it is."""
    for n in nodes:
        if n.name in STATEFUL and not n.parameters.get("state_dir"):
            own = Path(folder) / n.name
            shutil.rmtree(own, ignore_errors=True)
            own.mkdir(parents=True, exist_ok=True)
            n.parameters["state_dir"] = str(own.resolve())


def params_document(nodes: list[NodeEntry]) -> dict:
    """The ``--params-file`` document of ``nodes``: one section per node."""
    return {n.fqn: {"ros__parameters": copy.deepcopy(n.parameters)} for n in nodes}


def dump_params(nodes: list[NodeEntry], header: str = "") -> str:
    text = yaml.safe_dump(params_document(nodes), sort_keys=False, default_flow_style=False)
    return (header + text) if header else text


def read_params_file(path) -> dict[str, dict]:
    """A ``--params-file`` document as ``{node name or '**': parameters}``; a section that is
    not a facecap node (or malformed) is one-line :class:`FacecapError` naming the file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise FacecapError(f"--params-file {path}: cannot read it ({' '.join(str(e).split())})"
                           ) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise FacecapError(f"--params-file {path}: expected a mapping of node names to "
                           f"{{ros__parameters: ...}}")
    out: dict[str, dict] = {}
    for key, section in data.items():
        name = str(key)
        for prefix in (NAMESPACE + "/", "/"):
            if name.startswith(prefix):
                name = name[len(prefix):]
                break
        if name not in EXECUTABLES and name != "**":
            raise FacecapError(f"--params-file {path}: section '{key}' is not a facecap node "
                               f"(known: {', '.join(EXECUTABLES)})")
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise FacecapError(f"--params-file {path}: section '{key}' needs a "
                               f"'ros__parameters' mapping")
        out.setdefault(name, {}).update(params)
    return out


def merge_params_file(nodes: list[NodeEntry], path, opt: LaunchOptions) -> list[NodeEntry]:
    """``nodes`` with the values of an edited parameter file over theirs; a node the file has a
    section for is added to the graph (so a file written with ``--vmc`` starts the sender)."""
    sections = read_params_file(path)
    everyone = sections.pop("**", {})
    have = {n.name for n in nodes}
    # not restarted: the recorder and the viewer (mode rrd by default) would replace their file
    extra = [_entry(name, {}, restart=name not in ("recorder", "viewer")) for name in EXECUTABLES
             if name in sections and name not in have]
    merged = sorted(extra + [copy.deepcopy(n) for n in nodes],
                    key=lambda n: START_ORDER.index(n.name))
    for n in merged:
        n.parameters.update(everyone)
        n.parameters.update(sections.get(n.name, {}))
        n.source = n.name == "frame_source"
    return merged


def default_params_text() -> str:
    """ros_ws/config/facecap.params.yaml: every node of a full graph with the parameters the
    launcher sets (placeholders for the session and the outputs)."""
    nodes = graph(LaunchOptions(session=PLACEHOLDER_SESSION, source="/dev/video0",
                                record="facecap.mcap", vmc=("127.0.0.1", DEFAULT_VMC_PORT),
                                livelink=("127.0.0.1", DEFAULT_LIVELINK_PORT),
                                face_joints="retarget.yaml", rerun_rrd="facecap.rrd"))
    return dump_params(nodes, DEFAULT_PARAMS_HEADER)


DEFAULT_PARAMS_HEADER = """\
# facecap: every node of the launched graph with the parameters `facecap launch` sets
# (ROS --params-file format; one section per node; each node's --help lists all of its
# parameters: add any of them to its section). Generated by
# facecap_bringup.graph_spec.default_params_text(); `facecap launch ... --write-params FILE`
# writes the same for your own options. Use it with
#   facecap launch --session my.session.yaml --params-file facecap.params.yaml
#   ros2 launch ros_ws/launch/facecap.launch.py session:=my.session.yaml params_file:=...
"""


def parse_host_port(value: str, option: str, default_port: int) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST``) -> (host, port); a bad one is one-line FacecapError."""
    host, sep, port = value.rpartition(":")
    if not sep:
        host, port = value, str(default_port)
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535 or any(
            c.isspace() for c in host):
        raise FacecapError(f"{option} {value!r}: expected HOST:PORT with a port in 1..65535 "
                           f"(e.g. 127.0.0.1:{default_port})")
    return host, int(port)
