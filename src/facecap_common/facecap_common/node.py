"""The process entry point shared by every facecap node, and declared-parameter helpers.

A node's ``main`` is one line::

    def main(args=None):
        sys.exit(run_node(FrameSourceNode, args, name="frame_source"))

:func:`run_node` applies the DDS profile (:mod:`facecap_common.dds`), initialises rclpy, builds
the node, spins it and shuts down cleanly. A :class:`~facecap_common.errors.FacecapError` raised
while the node is built (bad parameter, missing device or file) is printed as ONE line
``<name>: error: <message>`` on stderr with exit code 2, never a traceback.

Every node executable answers ``--help`` (or ``-h``) with its usage and parameters and exits 0
before anything starts (no ROS, no files): pass the node's parameter dataclasses,
``run_node(FrameSourceNode, args, name="frame_source", parameters=(SessionParam,
FrameSourceParams))``; the text is built from the fields' defaults and :func:`param` metadata
(description, valid range). Any other argument outside ``--ros-args`` is refused with exit 2
(parameters are ``--ros-args -p name:=value``), and a ``-p`` parameter the node did not declare
gets a warning naming the closest declared one.

Parameters declared with :func:`declare_parameters` are validated like the session file: the
type, finite numbers, and the range or choices given to :func:`param` (``minimum``, ``maximum``,
``choices``); a bad value is refused with ONE line naming the parameter and the valid range.

Before rclpy starts, the node module's ``warm_up()`` (if it has one) imports and loads what the
node needs (the tracker: numba, scipy and its compiled search; the animator: the face model),
so that a node visible in the ROS graph is never halfway through an import when a launcher
stops it with SIGINT.

**Warm spare.** With ``FACECAP_STANDBY=1`` in its environment a node process is a warm spare:
it has run its ``warm_up()``, initialises rclpy (its DDS participant is discovered meanwhile,
but the node is not in the ROS graph: only a hidden, never-spun ``_<name>_standby`` whose
readers subscribe ahead to the node's inputs, ``STANDBY_INPUTS``), prints ``<name>: standby:
ready`` and waits (on a signal wake-up pipe) for SIGUSR1 (become the node: construct it and
spin, as a cold start would, but without the imports and the DDS discovery) or SIGINT /
SIGTERM (exit 0).
``facecap launch`` keeps one per restartable stage and activates it when the stage dies.

A node that can finish on its own (frame_source at the end of a file) exposes ``self.done``, an
``rclpy.task.Future``: its worker sets a result (the exit code) or an exception, and
:func:`run_node` stops spinning. An exception that is a ``FacecapError`` is printed as one line
with exit code 1, or 2 when it is bad input (``SourceError``, ``SessionError``: e.g. a corrupt
image in the middle of a folder), like every input error found at start.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import gc
import math
import os
import sys
import time
from typing import Any, Callable, Iterable

from .dds import ensure_dds_profile
from .errors import FacecapError, SessionError, SourceError

EXIT_OK = 0
EXIT_RUNTIME_ERROR = 1
EXIT_USAGE_ERROR = 2

# How long one executor turn may block waiting for work: bounds how late run_node notices that the
# node's ``done`` future completed or that the context was shut down.
SPIN_TIMEOUT_S = 0.1
# After an exception from spin_once: how long the context may take to report a shutdown under
# way (SIGINT's), polled every SHUTDOWN_POLL_S, before the exception counts as the node's fault.
SHUTDOWN_RACE_S = 0.5
SHUTDOWN_POLL_S = 0.01
# How long run_node waits for the executor's callbacks to finish when shutting it down.
EXECUTOR_SHUTDOWN_TIMEOUT_S = 1.0
# The executor of every node: rclpy's EventsExecutor (C++; the installed rclpy 7.1 has it as
# experimental) takes a message for ~0.4 ms of CPU where the SingleThreadedExecutor, which
# rebuilds its wait set in Python twice per message, takes ~2 ms (docs/performance.md, "Node
# overhead"). FACECAP_EXECUTOR=single selects the SingleThreadedExecutor.
EXECUTOR_ENV = "FACECAP_EXECUTOR"
# A node process started with this variable set waits as a warm spare (module docstring).
STANDBY_ENV = "FACECAP_STANDBY"
#: The line a warm spare prints once it is ready, and the one when it is activated.
STANDBY_READY = "standby: ready"
STANDBY_ACTIVATED = "standby: activated"
# Publisher.wait_for_all_acked holds the GIL while it blocks (rclpy 7.1): wait_for_acks waits in
# slices this long so that the executor thread (timers, services, signal handling) keeps running.
ACK_POLL_S = 0.05


def print_error(name: str, message) -> None:
    """The one-line error format of every facecap command."""
    text = " ".join(str(message).split()) or type(message).__name__
    print(f"{name}: error: {text}", file=sys.stderr, flush=True)


def run_node(node_factory: Callable[[], Any] | Iterable[Callable[[], Any]], args=None, *,
             name: str, parameters: Iterable[type] | None = None,
             description: str | None = None) -> int:
    """Run one node in this process until it finishes or is interrupted; returns the exit code.

    ``node_factory`` may also be a list: the nodes are *composed* in this process (built in
    that order, producers first, so that :mod:`facecap_common.intra` serves their stage topics
    in-process), spun by one executor and destroyed in the same order. A composed node that
    finishes cleanly (a file source at its end) leaves the others running; one that fails ends
    the process with its exit code.

    ``args``: the command line including the program name (``sys.argv`` when ``None``), as
    ``rclpy.init`` takes it. ``parameters``: the node's parameter dataclasses, for ``--help``
    (default: the dataclasses of the factory's module whose fields were all made with
    :func:`param`); ``description``: the help's first paragraph (default: the first paragraph
    of the factory's module docstring).
    """
    factories = list(node_factory) if isinstance(node_factory, (list, tuple)) \
        else [node_factory]
    argv = list(sys.argv if args is None else args)   # argv[0]: the program, as for rcl
    user_args = _non_ros_args(argv[1:])
    if any(a in ("-h", "--help") for a in user_args):
        if parameters is None:
            parameters = [c for f in factories for c in _module_parameter_classes(f)]
        print(usage(name, parameters, description or _module_summary(factories[0])))
        return EXIT_OK
    if user_args:
        print_error(name, f"unexpected argument {user_args[0]!r}: parameters are given as "
                          f"--ros-args -p NAME:=VALUE (see {name} --help)")
        return EXIT_USAGE_ERROR
    try:
        ensure_dds_profile()
    except FacecapError as e:
        print_error(name, e)
        return EXIT_USAGE_ERROR
    standby = os.environ.get(STANDBY_ENV, "").strip() not in ("", "0")
    try:
        # the node's heavy preparation before it joins the ROS graph: a node a launcher sees
        # in the graph is one that a SIGINT stops cleanly, never one halfway through an import
        for factory in factories:
            _warm_up(factory)
    except KeyboardInterrupt:
        return EXIT_OK

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        # a warm spare joins DDS now (its participant is discovered while it waits), with
        # rclpy's signal handlers only once it is the node
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO if standby
                   else None)
    except Exception as e:  # e.g. malformed --ros-args: rcl reports it as one RCLError
        if type(e).__name__ == "UnknownROSArgsError":
            print_error(name, f"unknown ROS arguments {str(e).strip('[]')} (parameters are "
                              f"--ros-args -p NAME:=VALUE; see {name} --help)")
        else:
            print_error(name, f"cannot initialise ROS: {e}")
        return EXIT_USAGE_ERROR
    primer = None
    if standby:
        primer = _prime_inputs(factories, name)
        if not _standby(name):
            primer.destroy_node()
            rclpy.try_shutdown()
            return EXIT_OK
        rclpy.signals.install_signal_handlers(SignalHandlerOptions.ALL)

    nodes: list = []
    watched: list = []      # the nodes with a ``done`` future
    ended = executor = None
    try:
        try:
            for factory in factories:
                nodes.append(_construct(factory))
        except FacecapError as e:
            print_error(name, e)
            return EXIT_USAGE_ERROR
        # a node's own threads start only now that it is in ``nodes``: a SIGINT during a
        # constructor (KeyboardInterrupt below) then never leaves a worker running in C++ code
        # (cv2, rclpy) at interpreter exit, where it aborts the process ("terminate called
        # without an active exception", exit -6); destroy_node below stops a started one
        if primer is not None:     # the node's own subscriptions exist now
            primer.destroy_node()
            primer = None
        for node in nodes:
            start = getattr(node, "start", None)
            if callable(start):
                start()
        executor = make_executor()
        for node in nodes:
            warn_unknown_parameters(node)
            executor.add_node(node)
        watched[:] = [n for n in nodes if getattr(n, "done", None) is not None]
        while rclpy.ok() and ended is None:
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except Exception:  # noqa: BLE001 - only a shutdown race is swallowed
                if not _shutting_down(rclpy):
                    raise
                break   # SIGINT/SIGTERM shut the context down under a take: a clean stop
            for n in [n for n in watched if n.done.done()]:
                watched.remove(n)
                if len(nodes) == 1 or n.done.exception() is not None or n.done.result():
                    ended = n
                else:   # composed: a source at the end of its file; the others go on
                    n.get_logger().info(f"{n.get_name()} has finished; the other nodes of "
                                        f"this process keep running (Ctrl-C stops them)")
        if ended is None:
            return EXIT_OK  # context shut down (SIGINT / SIGTERM)
        error = ended.done.exception()
        if isinstance(error, (SessionError, SourceError)):
            print_error(name, error)   # bad input found while running (a corrupt image)
            return EXIT_USAGE_ERROR
        if isinstance(error, FacecapError):
            print_error(name, error)
            return EXIT_RUNTIME_ERROR
        if error is not None:
            raise error
        result = ended.done.result()
        return EXIT_OK if result is None else int(result)
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        if primer is not None:
            primer.destroy_node()
        if executor is not None:
            # the executor lets go of the nodes' entities while they exist, and is freed (the
            # EventsExecutor is C++) before they are destroyed: freed after them, it crashed
            # once (SIGSEGV) after a SIGINT at a recorder's start, whose subscriptions come and
            # go as topics are discovered (rclpy's EventsExecutor and entity teardown:
            # ros2/rclpy#1644)
            for node in nodes:
                try:
                    executor.remove_node(node)
                except Exception:  # noqa: BLE001 - a context SIGINT already shut down
                    pass
            executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN_TIMEOUT_S)
            executor = None
            gc.collect()
        for node in nodes:      # upstream first: no new input reaches a stopped stage
            node.destroy_node()
            done = getattr(node, "done", None)
            if done is not None and done.done():
                # A worker that failed while the context was shutting down (e.g. "publisher's
                # context is invalid" after SIGINT at rate max) sets an exception nobody needs:
                # fetch it so that rclpy does not print "exception was never retrieved".
                done.exception()
        # the nodes freed while the context is still up, not at this frame's exit after
        # try_shutdown
        ended = primer = None
        nodes.clear()
        watched.clear()
        gc.collect()
        rclpy.try_shutdown()


def _shutting_down(rclpy) -> bool:
    """Whether the context is shut down, or is within :data:`SHUTDOWN_RACE_S`: an exception
    from ``spin_once`` while SIGINT's shutdown is under way (the EventsExecutor raised
    "Unable to convert call argument '0'" once in ~18 stops, a few ms before ``rclpy.ok()``
    turned false) is that shutdown, not a fault of the node. Called only after an exception."""
    deadline = time.monotonic() + SHUTDOWN_RACE_S
    while rclpy.ok():
        if time.monotonic() > deadline:
            return False
        time.sleep(SHUTDOWN_POLL_S)
    return True


def _warm_up(node_factory) -> None:
    """Run the node module's ``warm_up()`` if it has one (imports and caches the node would
    otherwise load while it is built: the tracker's numba and scipy, the animator's model)."""
    warm_up = getattr(_module_of(node_factory), "warm_up", None)
    if callable(warm_up):
        warm_up()


def _prime_inputs(factories, name: str):
    """A warm spare's hidden node (``_<name>_standby``, never spun) with a best-effort,
    depth-1 raw subscription to each topic of its modules' ``STANDBY_INPUTS`` ((message type,
    topic) pairs: what the node will subscribe to), destroyed once the node is built.

    Measured (docs/launch.md, "Warm spares"): a subscription created after the node it
    replaces was SIGKILLed got its first frame only 1-3.5 s later (the publisher still had the
    dead reader matched: shared memory and UDP alike), while one created in a participant that
    already had a reader of the topic got it at once (0.08-0.15 s after the kill). The spare's
    own readers make its participant such a one; unspun, they cost no Python."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from . import topics

    # not remapped by the command line's ``-r __node:=<name>``: it must not be that node
    node = rclpy.create_node(f"_{name}_standby", namespace=topics.NAMESPACE,
                             use_global_arguments=False)
    profile = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    for factory in factories:
        module = _module_of(factory)
        for msg_type, topic in getattr(module, "STANDBY_INPUTS", ()):
            node.create_subscription(msg_type, topic, _ignore, profile, raw=True)
    return node


def _ignore(_msg) -> None:
    """The callback of a subscription that is never spun."""


def _module_of(factory):
    factory = factory.func if isinstance(factory, functools.partial) else factory
    return sys.modules.get(getattr(factory, "__module__", ""), None)


def _standby(name: str) -> bool:
    """Wait as a warm spare (module docstring); True when activated (SIGUSR1), False when told
    to exit (SIGINT, SIGTERM: also what a dying launcher sends)."""
    import signal

    import select

    got: list[int] = []
    waited = (signal.SIGUSR1, signal.SIGTERM)      # and SIGINT: Python's KeyboardInterrupt
    # handlers (process-wide, whichever thread the kernel picks) before "ready" is printed: a
    # SIGUSR1 sent on that line must not meet its default action, which kills the process
    old = {s: signal.signal(s, lambda signum, _frame: got.append(signum)) for s in waited}
    # the wait: select on the wake-up pipe the C-level handler writes to as the signal lands,
    # so a signal between the check of ``got`` and the wait is not missed (signal.pause is)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    old_fd = signal.set_wakeup_fd(wake_w)
    try:
        # rclpy's first log call finds its caller's module by scanning every loaded module's
        # file (inspect.getmodule, ~0.13 s with numba and scipy loaded): fill that cache now
        import inspect
        inspect.getframeinfo(sys._getframe())
        print(f"{name}: {STANDBY_READY}", flush=True)
        while not got:
            select.select([wake_r], [], [])
            os.read(wake_r, 64)
    except KeyboardInterrupt:
        return False
    finally:
        signal.set_wakeup_fd(old_fd)
        os.close(wake_r)
        os.close(wake_w)
        for s, handler in old.items():
            signal.signal(s, handler)
        signal.signal(signal.SIGUSR1, signal.SIG_IGN)     # a second activation changes nothing
    if got[0] != signal.SIGUSR1:
        return False
    print(f"{name}: {STANDBY_ACTIVATED}", flush=True)
    return True


def make_executor(context=None):
    """The executor :func:`run_node` spins a node with: the EventsExecutor when this rclpy has
    it (and ``FACECAP_EXECUTOR`` is not ``single``), else the SingleThreadedExecutor."""
    if os.environ.get(EXECUTOR_ENV, "").strip().lower() != "single":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def _construct(factory):
    """The node made by ``factory`` (a node class, a ``functools.partial`` of one, or any
    callable). For a class, what its constructor built is destroyed when the constructor
    raises (a bad session, or SIGINT's KeyboardInterrupt halfway): left to the garbage
    collector, its rcl handles would be freed after the context's shutdown, and rclpy aborts
    in their destructors ("terminate called without an active exception", exit -6)."""
    cls, args, kwargs = factory, (), {}
    if isinstance(factory, functools.partial):
        cls, args, kwargs = factory.func, factory.args, factory.keywords
    if not isinstance(cls, type):
        return factory()
    node = cls.__new__(cls)
    try:
        node.__init__(*args, **kwargs)
    except BaseException:
        _destroy_partial(node)
        raise
    return node


def _destroy_partial(node) -> None:
    """Destroy a node whose constructor raised: its own ``destroy_node`` if it can run on the
    half-built object, else rclpy's."""
    from rclpy.node import Node
    for destroy in (getattr(node, "destroy_node", None), lambda: Node.destroy_node(node)):
        try:
            destroy()
            return
        except Exception:  # noqa: BLE001 - half-built: attributes may be missing
            continue


def _non_ros_args(argv: list[str]) -> list[str]:
    """The arguments outside ``--ros-args ... [--]`` blocks (rcl's own syntax)."""
    out, in_ros = [], False
    for a in argv:
        if a == "--ros-args":
            in_ros = True
        elif in_ros and a == "--":
            in_ros = False
        elif not in_ros:
            out.append(a)
    return out


def _module_parameter_classes(factory) -> list[type]:
    """The parameter dataclasses defined in the factory's module (fields made with param())."""
    module = sys.modules.get(getattr(factory, "__module__", ""), None)
    found = []
    for obj in vars(module).values() if module is not None else ():
        if isinstance(obj, type) and dataclasses.is_dataclass(obj) and \
                obj.__module__ == module.__name__ and dataclasses.fields(obj) and \
                all("description" in f.metadata for f in dataclasses.fields(obj)):
            found.append(obj)
    return found


def _module_summary(factory) -> str:
    module = sys.modules.get(getattr(factory, "__module__", ""), None)
    doc = (getattr(module, "__doc__", None) or "").strip()
    return doc.split("\n\n")[0]


def usage(name: str, parameters: Iterable[type], description: str = "") -> str:
    """The ``--help`` text of a node: synopsis, description and one entry per parameter."""
    lines = [f"usage: {name} [--help] [--ros-args [-p NAME:=VALUE]... [--params-file FILE] "
             f"[-r __ns:=NAMESPACE] [-r __node:=NAME]]", ""]
    if description:
        lines += [description, ""]
    params = [f for cls in parameters for f in dataclasses.fields(cls)]
    if params:
        lines.append("parameters (-p NAME:=VALUE, or a ros__parameters YAML file):")
        for f in params:
            default = _field_default(f)
            kind = {bool: "bool", int: "int", float: "float", str: "string",
                    list: "string list"}.get(type(default), type(default).__name__)
            shown = "''" if default == "" else ("[]" if default == [] else
                                                str(default).lower() if isinstance(default, bool)
                                                else str(default))
            valid = _valid_range(f.metadata)
            lines.append(f"  {f.name} ({kind}, default {shown}{', ' + valid if valid else ''})")
            text = " ".join(f.metadata.get("description", "").split())
            lines += _wrap(text, "      ")
    else:
        lines.append("parameters: none")
    return "\n".join(lines)


def _wrap(text: str, indent: str, width: int = 99) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width=width, initial_indent=indent, subsequent_indent=indent)


def _field_default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def warn_unknown_parameters(node) -> list[str]:
    """Log a warning for every parameter given to ``node`` (``-p``, a params file or
    ``parameter_overrides``) that it did not declare, naming the closest declared one. Returns
    the unknown names."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    existing = getattr(node, "_parameters", {})
    declared = [n for n in existing if n not in _ROS_OWN_PARAMETERS]
    unknown = [n for n in overrides if n not in existing and not n.startswith("qos_overrides.")]
    for n in unknown:
        hint = difflib.get_close_matches(n, declared, n=1)
        node.get_logger().warning(
            f"parameter '{n}' is not a parameter of this node; ignored"
            + (f" (did you mean '{hint[0]}'?)" if hint else
               f" (known: {', '.join(declared)})"))
    return unknown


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
# Parameters rclpy declares on every node by itself (not worth listing to a user).
_ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")

def param(default, description: str, *, minimum=None, maximum=None, choices=None,
          exclusive_minimum: bool = False):
    """A field of a parameter dataclass: its default, the description the node declares and,
    optionally, its valid range (``minimum``/``maximum`` inclusive, ``exclusive_minimum`` makes
    the minimum a strict bound) or ``choices`` (the allowed values), which
    :func:`declare_parameters` enforces and ``--help`` shows."""
    metadata = {"description": description}
    if minimum is not None:
        metadata["minimum"] = minimum
        metadata["exclusive_minimum"] = exclusive_minimum
    if maximum is not None:
        metadata["maximum"] = maximum
    if choices is not None:
        metadata["choices"] = tuple(choices)
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _valid_range(metadata) -> str:
    """``"valid: >= 0"``, ``"valid: 1..100"``, ``"one of: lz4, zstd, none"`` or ``""``."""
    if "choices" in metadata:
        return "one of: " + ", ".join(str(c) for c in metadata["choices"])
    lo, hi = metadata.get("minimum"), metadata.get("maximum")
    if lo is not None and hi is not None:
        return f"valid: {lo:g}..{hi:g}"
    if lo is not None:
        return f"valid: {'>' if metadata.get('exclusive_minimum') else '>='} {lo:g}"
    if hi is not None:
        return f"valid: <= {hi:g}"
    return ""


def check_parameter(name: str, value, metadata) -> None:
    """:class:`FacecapError` naming the parameter and its valid range when ``value`` (already
    coerced) is not finite, out of range or not one of the choices."""
    if isinstance(value, float) and not math.isfinite(value):
        raise FacecapError(f"parameter '{name}': expected a finite number, got {value!r}"
                           + (f" ({_valid_range(metadata)})" if _valid_range(metadata) else ""))
    choices = metadata.get("choices")
    if choices is not None:
        probe = value.lower() if isinstance(value, str) else value
        if probe not in choices:
            raise FacecapError(f"parameter '{name}': {value!r} is not one of "
                               f"{', '.join(str(c) for c in choices)}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    lo, hi = metadata.get("minimum"), metadata.get("maximum")
    strict = metadata.get("exclusive_minimum", False)
    if (lo is not None and (value <= lo if strict else value < lo)) or \
            (hi is not None and value > hi):
        raise FacecapError(f"parameter '{name}': {value:g} is out of range "
                           f"({_valid_range(metadata)})")


def declare_parameters(node, defaults):
    """Declare one ROS parameter per field of the dataclass instance ``defaults``.

    Field values are the defaults, ``metadata["description"]`` the description, and the range
    or choices of :func:`param` are checked (:func:`check_parameter`). Values are taken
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
        check_parameter(f.name, values[f.name], f.metadata)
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
