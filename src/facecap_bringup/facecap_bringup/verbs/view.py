"""``facecap view``: the ``viewer`` node in this process: a running graph (or a replayed bag) in rerun.

    facecap view --session S --rrd OUT.rrd           # log into a file (Ctrl-C closes it)
    facecap view --session S --spawn                 # a native rerun viewer (needs a display)
    facecap view --session S --serve [--port P]      # rerun's gRPC server + web viewer (URL)
    facecap view --session S --connect URL           # a viewer already running

Without ``--session``, the session of the running graph is used: the ``session`` parameter of its
tracker (or reconstructor, or animator), asked through the node's parameter service. Everything
is checked before ROS starts (one line, exit 2): the session, the output file, a
display for ``--spawn``. The viewer is a separate process from the graph's nodes: it cannot
slow them (see :mod:`facecap_bringup.viewer_node`).
"""
from __future__ import annotations

import json

PREFIX = "facecap view"
#: the stage nodes whose ``session`` parameter is the graph's, asked in this order
SESSION_NODES = ("tracker", "reconstructor", "animator")
#: how long a running graph may take to answer (discovery takes ~0.5 s)
SESSION_LOOKUP_TIMEOUT_S = 5.0
#: how often the services' readiness is looked at meanwhile (s)
GRAPH_POLL_S = 0.1


def add_parser(sub) -> None:
    from ..viewer_node import DEFAULT_BLENDSHAPES, DEFAULT_URL, IMAGE_TRANSPORTS
    from ..rerun_log import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT

    p = sub.add_parser("view", help="show a running graph (or a replayed bag) in rerun: camera "
                                    "with tracks, 3D markers, head, mirrors, face, blendshapes",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--session", default="", help="the session YAML of the graph (default: "
                   "the running graph's, from its tracker's parameter)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--rrd", default="", metavar="OUT.rrd",
                      help="log into this .rrd file (the default: view.rrd)")
    mode.add_argument("--spawn", action="store_true", help="spawn a native rerun viewer")
    mode.add_argument("--serve", action="store_true",
                      help="serve over gRPC with rerun's web viewer and print its URL")
    mode.add_argument("--connect", default="", metavar="URL",
                      help=f"stream to a running viewer (e.g. {DEFAULT_URL})")
    p.add_argument("--port", type=int, default=DEFAULT_GRPC_PORT,
                   help=f"gRPC port of --serve / --spawn (default {DEFAULT_GRPC_PORT})")
    p.add_argument("--web-port", type=int, default=DEFAULT_WEB_PORT,
                   help=f"web viewer port of --serve (default {DEFAULT_WEB_PORT})")
    p.add_argument("--force", action="store_true", help="replace an existing --rrd file")
    p.add_argument("--image", choices=IMAGE_TRANSPORTS, default="auto",
                   help="frames from image_raw, image_raw/compressed, or auto (compressed once "
                        "seen)")
    p.add_argument("--blendshapes", default=",".join(DEFAULT_BLENDSHAPES), metavar="A,B,...",
                   help="blendshape weights to plot (default: %(default)s)")
    p.add_argument("--model", default="", help="the animator's face model, if not the generic")
    p.set_defaults(func=run)


def parameters(args) -> dict:
    """The viewer node's parameters for ``args``; bad input is one-line FacecapError."""
    from pathlib import Path

    from facecap_common.errors import FacecapError
    from facecap_common.outputs import check_output
    from facecap_common.session import load_session

    from ..rerun_log import check_spawn

    session = Path(args.session or graph_session()).expanduser()
    if not session.is_file():
        raise FacecapError(f"--session {session}: no such file")
    load_session(session)
    for flag, port in (("--port", args.port), ("--web-port", args.web_port)):
        if not 1 <= port <= 65535:
            raise FacecapError(f"{flag} {port}: expected a port in 1..65535")
    if args.model and not Path(args.model).expanduser().is_file():
        raise FacecapError(f"--model {args.model}: no such file")
    shapes = [n.strip() for n in args.blendshapes.split(",") if n.strip()]
    if not shapes:
        raise FacecapError("--blendshapes: give at least one name (e.g. jawOpen)")
    params = {"session": str(session.resolve()), "image": args.image, "blendshapes": shapes,
              "grpc_port": args.port, "web_port": args.web_port,
              "model": str(Path(args.model).expanduser().resolve()) if args.model else ""}
    if args.spawn:
        check_spawn()
        params["mode"] = "spawn"
    elif args.serve:
        params["mode"] = "serve"
    elif args.connect:
        if not args.connect.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise FacecapError(f"--connect {args.connect}: expected a rerun URL such as "
                               f"rerun+http://127.0.0.1:9876/proxy")
        params.update(mode="connect", url=args.connect)
    else:
        rrd = check_output(args.rrd or "view.rrd", args.force, "--rrd file")
        params.update(mode="rrd", rrd=str(rrd.resolve()), overwrite=bool(args.force))
    return params


def graph_session(timeout_s: float = SESSION_LOOKUP_TIMEOUT_S) -> str:
    """The ``session`` parameter of the running graph's first stage node that answers; one-line
    FacecapError when none does within ``timeout_s``."""
    import time

    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    from facecap_common.dds import ensure_dds_profile
    from facecap_common.errors import FacecapError
    from facecap_common.topics import NAMESPACE

    ensure_dds_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = None
    try:
        node = rclpy.create_node("facecap_view_session", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        clients = [node.create_client(GetParameters, f"{NAMESPACE}/{n}/get_parameters")
                   for n in SESSION_NODES]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for client in clients:
                if not client.service_is_ready():
                    continue
                future = client.call_async(GetParameters.Request(names=["session"]))
                executor.spin_until_future_complete(future, timeout_sec=max(
                    GRAPH_POLL_S, deadline - time.monotonic()))
                values = future.result().values if future.done() and future.result() else []
                if values and values[0].string_value:
                    return values[0].string_value
            clients[0].wait_for_service(timeout_sec=GRAPH_POLL_S)   # discovery in progress
        raise FacecapError(f"--session not given and no running facecap graph answered within "
                           f"{timeout_s:g} s ({NAMESPACE}/{SESSION_NODES[0]} 'session' "
                           f"parameter; check ROS_DOMAIN_ID): give --session SESSION.yaml")
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def run(args) -> int:
    from .. import viewer_node

    params = parameters(args)
    ros_args = ["--ros-args"]
    for name, value in params.items():   # JSON is YAML: strings quoted, lists as flow lists
        ros_args += ["-p", f"{name}:={json.dumps(value)}"]
    from facecap_common.node import run_node

    return run_node(viewer_node.ViewerNode, [PREFIX, *ros_args], name=PREFIX)
