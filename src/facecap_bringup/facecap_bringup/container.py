"""``container``: several facecap nodes composed in one process (a ROS 2 component container).

    container frame_source tracker reconstructor animator --ros-args --params-file P.yaml

Each named node is the same node class its own executable runs, with its own name, parameters
(its section of the params file) and topics; they share one process, one rclpy context and one
executor. The stage topics between them (``image_raw``, ``markers_2d``, ``facial_motion``) go
from publisher to subscription in-process (:mod:`facecap_common.intra`): no DDS hop, no
executor wake-up, no copy, which is what the latency path between separate Python processes
spends most of its time on (docs/performance.md, "Composed"). Everything is still published on
DDS for the recorder, the viewer, the senders and any other subscriber.

The nodes are built producers first (the order of :data:`COMPOSE_ORDER`, whatever the order
named), so a consumer finds its producer's publisher. The process ends on SIGINT / SIGTERM, or
when a node fails; a frame source at the end of its file leaves the others running. A node
that dies takes the others with it: ``facecap launch --compose`` restarts the container as
one unit.
"""
from __future__ import annotations

import importlib
import sys

from facecap_common.errors import FacecapError
from facecap_common.node import EXIT_USAGE_ERROR, print_error, run_node

from .graph_spec import EXECUTABLES, START_ORDER

NAME = "container"
#: Build order: producers before their consumers (the reverse of the launcher's start order).
COMPOSE_ORDER = tuple(reversed(START_ORDER))


def node_class(name: str):
    """The rclpy node class of facecap node ``name`` (one of :func:`composed`'s names: the
    one its module's ``main`` runs)."""
    module = importlib.import_module(EXECUTABLES[name][2])
    from rclpy.node import Node

    classes = [obj for obj in vars(module).values() if isinstance(obj, type)
               and issubclass(obj, Node) and obj.__module__ == module.__name__]
    if len(classes) != 1:
        raise FacecapError(f"{module.__name__}: expected one node class, found {len(classes)}")
    return classes[0]


def composed(names) -> list[str]:
    """``names`` in build order, each once; FacecapError for an unknown or repeated name."""
    names = list(names)
    for n in names:
        if n not in EXECUTABLES:
            raise FacecapError(f"unknown node {n!r} (known: {', '.join(COMPOSE_ORDER)})")
    if len(set(names)) != len(names):
        raise FacecapError(f"a node is named twice: {' '.join(names)}")
    return sorted(names, key=COMPOSE_ORDER.index)


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    ros = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names, ros_args = argv[1:ros], argv[ros:]
    helps = [a for a in names if a in ("-h", "--help")]
    names = [a for a in names if a not in helps]
    if not names:
        print(f"usage: {NAME} NODE [NODE...] [--ros-args ...]\n\n"
              + __doc__.strip().split("\n\n", 2)[2].split("\n\n")[0]
              + f"\n\nnodes: {', '.join(COMPOSE_ORDER)}\n\nparameters: each node's own, from "
                f"its section of the --params-file (its default otherwise); `{NAME} NODE... "
                f"--help` lists those of the nodes named")
        return 0 if helps else EXIT_USAGE_ERROR
    try:
        factories = [node_class(n) for n in composed(names)]
    except FacecapError as e:
        print_error(NAME, e)
        return EXIT_USAGE_ERROR
    return run_node(factories, [argv[0]] + helps[:1] + ros_args, name=NAME)


if __name__ == "__main__":
    sys.exit(main())
