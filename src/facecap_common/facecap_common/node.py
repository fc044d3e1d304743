"""The process entry point shared by every facecap node, and declared-parameter helpers.

A node's ``main`` is one line::

    def main(args=None):
        sys.exit(run_node(FrameSourceNode, args, name="frame_source"))

:func:`run_node` applies the DDS profile (:mod:`facecap_common.dds`), initialises rclpy, builds
the node, spins it and shuts down cleanly. A :class:`~facecap_common.errors.FacecapError` raised
while the node is built (bad parameter, missing device or file) is printed as ONE line
``<name>: error: <message>`` on stderr with exit code 2, never a traceback.

A node that can finish on its own (frame_source at the end of a file) exposes ``self.done``, an
``rclpy.task.Future``: its worker sets a result (the exit code) or an exception, and
:func:`run_node` stops spinning. An exception that is a ``FacecapError`` is printed as one line
with exit code 1.
"""
from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable

from .dds import ensure_dds_profile
from .errors import FacecapError

EXIT_OK = 0
EXIT_RUNTIME_ERROR = 1
EXIT_USAGE_ERROR = 2


def print_error(name: str, message) -> None:
    """The one-line error format of every facecap command."""
    text = " ".join(str(message).split()) or type(message).__name__
    print(f"{name}: error: {text}", file=sys.stderr, flush=True)


def run_node(node_factory: Callable[[], Any], args=None, *, name: str) -> int:
    """Run one node in this process until it finishes or is interrupted; returns the exit code."""
    try:
        ensure_dds_profile()
    except FacecapError as e:
        print_error(name, e)
        return EXIT_USAGE_ERROR

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    try:
        rclpy.init(args=args)
    except Exception as e:  # e.g. malformed --ros-args: rcl reports it as one RCLError
        print_error(name, f"cannot initialise ROS: {e}")
        return EXIT_USAGE_ERROR

    node = None
    executor = None
    try:
        try:
            node = node_factory()
        except FacecapError as e:
            print_error(name, e)
            return EXIT_USAGE_ERROR
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        done = getattr(node, "done", None)
        while rclpy.ok() and not (done is not None and done.done()):
            executor.spin_once(timeout_sec=0.1)
        if done is None or not done.done():
            return EXIT_OK  # context shut down (SIGINT / SIGTERM)
        error = done.exception()
        if isinstance(error, FacecapError):
            print_error(name, error)
            return EXIT_RUNTIME_ERROR
        if error is not None:
            raise error
        result = done.result()
        return EXIT_OK if result is None else int(result)
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


# ------------------------------------------------------------------------------ parameters
def param(default, description: str):
    """A field of a parameter dataclass: its default and the description the node declares."""
    return dataclasses.field(default=default, metadata={"description": description})


def declare_parameters(node, defaults):
    """Declare one ROS parameter per field of the dataclass instance ``defaults``.

    Field values are the defaults, ``metadata["description"]`` the description. Values are taken
    as given on the command line and coerced to the default's type (an int where a float is
    expected, a number where a string is: ``-p rate:=30``); a value of the wrong type raises
    :class:`FacecapError` naming the parameter. Returns a new instance with the values in effect.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for f in dataclasses.fields(defaults):
        default = getattr(defaults, f.name)
        desc = ParameterDescriptor(description=f.metadata.get("description", ""),
                                   dynamic_typing=True)
        value = node.declare_parameter(f.name, default, desc).value
        values[f.name] = coerce_parameter(f.name, value, default)
    return dataclasses.replace(defaults, **values)


def coerce_parameter(name: str, value, default):
    """``value`` converted to the type of ``default``; :class:`FacecapError` when impossible."""
    if value is None:
        return default
    kind = type(default)
    if kind is bool:
        if isinstance(value, bool):
            return value
        expected = "true or false"
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        expected = "an integer"
    elif kind is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        expected = "a number"
    elif kind is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        expected = "a string"
    else:
        return value
    raise FacecapError(f"parameter '{name}': expected {expected}, got {value!r}")
