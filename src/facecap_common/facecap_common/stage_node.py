"""The skeleton every stage node shares (tracker, reconstructor, animator).

A stage node (ros2/demos style: a few dozen lines that wire topics to a core) subclasses
:class:`StageNode`, which gives it

- its parameters (a dataclass of :func:`~facecap_common.node.param` fields, one of them
  ``session``, which is required and loaded; ``diagnostics_period``),
- optionally a :class:`~facecap_common.worker.LatestWorker` for the heavy step (``start_worker``:
  a subscription callback hands it the newest message, drops are counted),
- :meth:`refuse`: a malformed message is counted and logged once per cause, and the node goes on,
- :meth:`published`, and a ``/diagnostics`` status every ``diagnostics_period`` with the rate,
  the published / refused / dropped counts, who is connected (``subscribers <topic>`` for each
  output under /facecap, ``publishers <topic>`` for each input: the DDS endpoints matched, plus
  the in-process ones) and the values of the subclass's :meth:`status`,
- a clean ``destroy_node`` (the worker stopped first).
"""
from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from . import intra, topics
from .errors import FacecapError
from .node import declare_parameters
from .refusals import Refusals
from .session import load_session
from .worker import LatestWorker
from .wire.diagnostics import OK, WARN, status_to_msg

# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10


class StageNode(Node):
    """Base of the stage nodes; see the module docstring. ``what`` names the stage in the
    diagnostics status (e.g. "marker tracking")."""

    def __init__(self, name: str, params, what: str):
        super().__init__(name, namespace=topics.NAMESPACE)
        p = self.params = declare_parameters(self, params)
        if not p.session:
            raise FacecapError("parameter 'session': a session file is required "
                               "(-p session:=session.yaml)")
        self.session = load_session(p.session)
        self.what = what
        self.worker: LatestWorker | None = None
        self._stage_subscriptions: list = []
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_DEPTH)
        self._lock = threading.Lock()
        self._published = 0
        self.refusals = Refusals(self.get_logger().error)
        self._window = (time.monotonic(), 0)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)

    # -- for subclasses ------------------------------------------------------------------------
    def start_worker(self, process, depth: int = 1) -> LatestWorker:
        """A worker thread running ``process(msg)`` on the messages handed to
        ``self.worker.submit`` (a subscription callback), at most ``depth`` waiting (1: only the
        newest); an exception it raises is refused."""
        self.worker = LatestWorker(process, name=self.get_name(), depth=depth,
                                   on_error=self._worker_failed)
        return self.worker

    def subscribe_stage(self, msg_type, topic: str, callback, qos):
        """The subscription of the stage's serialised input (the callback gets the bytes): from a
        publisher of this process when one publishes ``topic`` (nodes composed in one process,
        :mod:`facecap_common.intra`), else from DDS."""
        sub = intra.create_subscription(self, msg_type, topic, callback, qos)
        self._stage_subscriptions.append(sub)
        return sub

    def _worker_failed(self, error: BaseException) -> None:
        if not self.context.ok():
            return      # SIGINT/SIGTERM shut the context down under a publish: not an input fault
        self.refuse(type(error).__name__, f"{self.what} failed: {error}")

    def refuse(self, cause: str, problem: str) -> None:
        """Count a refused input; log ``problem`` the first time of each ``cause``."""
        self.refusals.refuse(cause, f"{problem} (further inputs like it are counted in "
                                    f"/diagnostics)")

    def published(self, n: int = 1) -> None:
        """Count ``n`` outputs (frames) published."""
        with self._lock:
            self._published += n

    @property
    def published_count(self) -> int:
        with self._lock:
            return self._published

    def status(self, frames: int) -> tuple[str, dict, bool]:
        """The stage's own part of the diagnostics over the last period (``frames`` published):
        a short message, extra key/values and whether it is a warning. Override."""
        return "", {}, False

    # -- diagnostics ---------------------------------------------------------------------------
    def connections(self) -> dict[str, int]:
        """The endpoints matched to the node's /facecap topics: ``subscribers <topic>`` for each
        output (DDS readers the writer has matched, plus subscriptions of this process) and
        ``publishers <topic>`` for each input. A stage that nobody reads or nothing feeds shows
        0; a test waits on the writer's own count before it sends what must arrive."""
        prefix = topics.NAMESPACE + "/"
        values = {}
        for pub in self.publishers:
            if pub.topic_name.startswith(prefix):
                values[f"subscribers {pub.topic_name}"] = (pub.get_subscription_count()
                                                           + intra.TOPICS.count(pub.topic_name))
        for sub in self.subscriptions:
            if sub.topic_name.startswith(prefix):
                values[f"publishers {sub.topic_name}"] = sub.get_publisher_count()
        for sub in self._stage_subscriptions:
            if isinstance(sub, intra.LocalSubscription):
                values[f"publishers {sub.topic_name}"] = 1     # this process's publisher
        return values

    def _publish_diagnostics(self) -> None:
        with self._lock:
            published = self._published
        refused = self.refusals.count
        t_prev, n_prev = self._window
        now = time.monotonic()
        self._window = (now, published)
        frames = published - n_prev
        rate = frames / (now - t_prev) if now > t_prev else 0.0
        message, extra, warn = self.status(frames)
        values = {"frames_received": self.worker.submitted if self.worker else published + refused,
                  "frames_published": published, "rate_hz": f"{rate:.2f}",
                  "frames_dropped": self.worker.dropped if self.worker else 0,
                  "frames_refused": refused, **self.connections(), **extra}
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: {self.what}",
            f"{rate:.1f} Hz" + (f", {message}" if message else ""), values,
            self.get_clock().now().nanoseconds, level=WARN if refused or warn else OK,
            hardware_id=self.session.name))

    def destroy_node(self):
        intra.destroy_local(*self._stage_subscriptions)
        if self.worker is not None:
            self.worker.stop()
        with self._lock:
            published = self._published
        refused = self.refusals.count
        dropped = self.worker.dropped if self.worker else 0
        received = self.worker.submitted if self.worker else published + refused
        summary = (f"{self.what}: {received} inputs, {published} published, {refused} "
                   f"refused, {dropped} dropped")
        if self.context.ok():
            self.get_logger().info(summary)
        else:
            # SIGINT / SIGTERM shut the context down first: the logger's rosout publisher is
            # gone (rcl would add "Failed to publish log message to rosout"), the console is not
            print(f"[INFO] [{time.time():.9f}] [{self.get_logger().name}]: {summary}",
                  file=sys.stderr, flush=True)
        return super().destroy_node()
