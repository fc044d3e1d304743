"""The facecap node graph for ``ros2 launch`` (a full ROS 2 Jazzy install with ros_ws built).

The same graph as ``facecap launch``: the nodes, executables and parameters come from
``facecap_bringup.graph_spec`` (one description for both launchers)::

    cd ros_ws && colcon build --symlink-install && source install/setup.bash
    ros2 launch launch/facecap.launch.py session:=/path/my.session.yaml \\
        source:=/dev/video0 vmc:=127.0.0.1:39539 [record:=take.mcap] [params_file:=my.yaml] \\
        [rerun:=true | rerun_rrd:=view.rrd] [compose:=true]

Nodes are respawned when they exit (``respawn_delay`` = the launcher's first back-off); not
the recorder (a new one would replace its bag) nor a file or bag frame source (it ends). ``facecap launch`` adds what launch_ros does
not: the doubling back-off, giving up on a node that keeps dying, and the recorder stopped last.
"""
import tempfile
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from facecap_bringup import graph_spec
from facecap_bringup.supervisor import DEFAULT_BACKOFF_S

#: launch argument -> (default, description)
ARGUMENTS = {
    "session": ("", "session YAML (required)"),
    "source": ("", "camera device, video file, image folder or .mcap (default: the session's)"),
    "loop": ("false", "replay a file or bag source forever"),
    "record": ("", "record every stage topic into this .mcap (empty: no recorder)"),
    "overwrite": ("false", "replace an existing record file"),
    "vmc": ("", "HOST:PORT of a VMC receiver (empty: no vmc_sender)"),
    "livelink": ("", "HOST:PORT of a Live Link receiver (empty: no livelink_sender)"),
    "face_joints": ("", "retarget YAML for face_joints (empty: no face_joints node)"),
    "rerun": ("false", "the rerun viewer node, spawning a native rerun viewer"),
    "rerun_rrd": ("", "the rerun viewer node, logging into this .rrd (empty: no file)"),
    "params_file": ("", "an edited parameter file (facecap launch --write-params): its values win"),
    "compose": ("false", "frame_source, tracker, reconstructor and animator in one container "
                         "process (stage topics in-process; facecap launch --compose)"),
}


def _options(context) -> graph_spec.LaunchOptions:
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    if not arg["session"]:
        raise RuntimeError("facecap.launch.py: the session:=FILE argument is required")
    flag = lambda v: str(v).strip().lower() in ("1", "true", "yes")  # noqa: E731
    return graph_spec.LaunchOptions(
        session=arg["session"], source=arg["source"], loop=flag(arg["loop"]),
        record=arg["record"], overwrite=flag(arg["overwrite"]),
        vmc=graph_spec.parse_host_port(arg["vmc"], "vmc:=", graph_spec.DEFAULT_VMC_PORT)
        if arg["vmc"] else None,
        livelink=graph_spec.parse_host_port(arg["livelink"], "livelink:=",
                                            graph_spec.DEFAULT_LIVELINK_PORT)
        if arg["livelink"] else None,
        face_joints=arg["face_joints"], rerun=flag(arg["rerun"]), rerun_rrd=arg["rerun_rrd"])


def _nodes(context, *_, **__):
    opt = _options(context)
    nodes = graph_spec.graph(opt)
    params_file = LaunchConfiguration("params_file").perform(context)
    if params_file:
        nodes = graph_spec.merge_params_file(nodes, params_file, opt)
    # a respawned reconstructor takes over its planes and head frame (facecap_geometry.handover)
    graph_spec.give_state_dir(nodes, Path(tempfile.mkdtemp(prefix="facecap_state_")))
    actions = []
    if str(LaunchConfiguration("compose").perform(context)).strip().lower() in ("1", "true",
                                                                                "yes"):
        # one process for the chain; its nodes keep their names, so the container gets the
        # parameter file with one section per node (a dict would apply to all of them)
        inside = [n for n in nodes if n.name in graph_spec.COMPOSABLE]
        container = graph_spec.compose(inside)[0]
        path = Path(tempfile.mkdtemp(prefix="facecap_launch_")) / "composed.params.yaml"
        path.write_text(graph_spec.dump_params(inside))
        actions.append(Node(package=container.package, executable=container.executable,
                            namespace=graph_spec.NAMESPACE, arguments=list(container.composes),
                            parameters=[str(path)], output="screen", emulate_tty=True,
                            respawn=True, respawn_delay=DEFAULT_BACKOFF_S))
        nodes = [n for n in nodes if n.name not in graph_spec.COMPOSABLE]
    return [Node(package=n.package, executable=n.executable, name=n.name,
                 namespace=graph_spec.NAMESPACE, parameters=[n.parameters], output="screen",
                 emulate_tty=True, respawn=graph_spec.respawn(n, opt), respawn_delay=DEFAULT_BACKOFF_S)
            for n in nodes] + actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
