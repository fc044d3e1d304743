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
import time
from typing import Any, Callable

from .dds import ensure_dds_profile
from .errors import FacecapError

EXIT_OK = 0
EXIT_RUNTIME_ERROR = 1
EXIT_USAGE_ERROR = 2

# How long one executor turn may block waiting for work: bounds how late run_node notices that the
# node's ``done`` future completed or that the context was shut down.
SPIN_TIMEOUT_S = 0.1
# How long run_node waits for the executor's callbacks to finish when shutting it down.
EXECUTOR_SHUTDOWN_TIMEOUT_S = 1.0
# Publisher.wait_for_all_acked holds the GIL while it blocks (rclpy 7.1): wait_for_acks waits in
# slices this long so that the executor thread (timers, services, signal handling) keeps running.
ACK_POLL_S = 0.05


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
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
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
            executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN_TIMEOUT_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def wait_for_acks(publishers, timeout: float, stop=None) -> bool:
    """Wait until the reliable subscribers of every publisher acknowledged all it published.

    At most ``timeout`` seconds in all; returns early (``False``) once the ``threading.Event``
    ``stop`` is set. Waits in :data:`ACK_POLL_S` slices: ``Publisher.wait_for_all_acked`` does
    not release the GIL. Best-effort subscribers (and no subscriber at all) count as acknowledged.
    Returns whether everything was acknowledged.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + max(0.0, timeout)
    pending = [p for p in publishers if p is not None]
    while pending:
        left = deadline - time.monotonic()
        wait = Duration(nanoseconds=int(max(0.0, min(ACK_POLL_S, left)) * 1e9))
        pending = [p for p in pending if not p.wait_for_all_acked(wait)]
        if not pending:
            return True
        if left <= 0 or (stop is not None and stop.is_set()):
            return False
    return True


def resolve_topics(node, names, parameter: str = "topics") -> list[str]:
    """The fully qualified names of ``names`` (relative ones in the node's namespace).

    An invalid name raises :class:`FacecapError` naming the parameter, the topic and the reason.
    """
    resolved = []
    for name in names:
        try:
            resolved.append(node.resolve_topic_name(name))
        except Exception as e:  # rclpy raises RCLError (a RuntimeError) with rcl's message
            reason = str(e).split("failed to resolve name: ", 1)[-1].split(", at ", 1)[0]
            raise FacecapError(f"parameter '{parameter}': invalid topic name {name!r} "
                               f"({reason})") from None
    return resolved


# ------------------------------------------------------------------------------ parameters
def param(default, description: str):
    """A field of a parameter dataclass: its default and the description the node declares."""
    return dataclasses.field(default=default, metadata={"description": description})


def declare_parameters(node, defaults):
    """Declare one ROS parameter per field of the dataclass instance ``defaults``.

    Field values are the defaults, ``metadata["description"]`` the description. Values are taken
    as given on the command line and coerced to the default's type (an int where a float is
    expected, a number where a string is: ``-p rate:=30``; a list default takes a list of strings
    or one string of comma/space separated items); a value of the wrong type raises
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
    elif kind is list:
        if isinstance(value, str):
            return [item for item in value.replace(",", " ").split() if item]
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return list(value)
        expected = "a list of strings"
    else:
        return value
    if not isinstance(value, (bool, int, float, str)):  # rclpy gives number arrays as array.array
        try:
            value = list(value)
        except TypeError:
            pass
    raise FacecapError(f"parameter '{name}': expected {expected}, got {value!r}")
