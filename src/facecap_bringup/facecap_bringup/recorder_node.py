"""``recorder``: records topics into a rosbag2-compatible ``.mcap`` (see facecap_common.bag).

Parameters (``recorder --help`` lists them with defaults and ranges):
  output       path of the bag to write (default ``facecap.mcap``); an existing file is refused
               unless ``overwrite:=true``
  topics       topics to record (default: every ``/facecap/...`` topic that appears)
  compression  ``lz4`` (default), ``zstd`` or ``none``: the writer thread's CPU per 1080p
               frame is ~12-24 ms with lz4, ~22-58 ms with zstd (too slow for 1080p30 on a busy
               machine), ~9-23 ms uncompressed (quiet - loaded 2-core machine, docs/performance.md);
               720x480 frames cost a sixth of that
  queue_size_mb  bound of the messages received but not yet written; a message that would
               exceed it is dropped, counted (``/diagnostics``, the summary line) and logged
               once; its last 10 % takes only small messages (images are dropped first)
  flush_period every this many seconds the chunk in progress is written out: a recorder killed
               with SIGKILL loses at most that much, plus what still waited in the queue
               (normally nothing; ``facecap bag recover`` saves the rest)
  min_free_space_mb  recording stops (one line, exit 1, a closed valid bag) before the disk
               has less free space than this; a write error anyway (EFBIG, EIO) cuts the bag back
               to its last flush and names ``facecap bag recover``
  drain_timeout  on SIGINT / SIGTERM, how long the queue may take to be written before the rest
               is dropped (counted) and the bag is closed

Subscriptions are raw (serialised CDR is written as received, any message type), created as soon
as a topic shows up in the graph, with the QoS its publishers offer (reliable / transient local
only when all of them offer it, as ``ros2 bag record`` does); the offered profiles are stored in
the bag so that ``player`` and ``ros2 bag play`` restore them. ``log_time`` is the receive time,
``publish_time`` the message's ``header.stamp`` when it has one.

Threads (image_pipeline's rule: callbacks enqueue, a worker does the heavy work): subscription
callbacks only take the receive time and queue the bytes; one writer thread
(:class:`~facecap_common.worker.LatestWorker`) owns the :class:`~facecap_common.bag.BagWriter`
and does the stamps, compression, flushes and the close, so a 1080p frame never blocks the
executor. SIGINT / SIGTERM: the subscriptions go, the queue is written (at most
``drain_timeout``), the bag is closed and one summary line printed
(``recorder: wrote N messages to PATH[, M dropped ...]``).

When the last publisher of a recorded topic leaves the graph (e.g. the player finished), the
recorder logs ``<topic>: no publisher left, <N> messages recorded``. ``/diagnostics`` (every
``diagnostics_period``): messages received / written / dropped, the queue's size and peak.
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import threading

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from facecap_common import qos, topics
from facecap_common.bag import BagWriter
from facecap_common.bag.qos import request_qos
from facecap_common.bag.reader import message_class
from facecap_common.bag.writer import Compression
from facecap_common.errors import BagError
from facecap_common.node import declare_parameters, param, print_error, resolve_topics, run_node
from facecap_common.outputs import check_output
from facecap_common.topics import NAMESPACE
from facecap_common.wire.diagnostics import OK, WARN, status_to_msg
from facecap_common.wire.header import stamp_ns_from_cdr
from facecap_common.worker import LatestWorker

_IGNORED = ("/rosout", "/parameter_events")
# Shortest accepted discovery_period: each look at the graph costs a few ms of the executor.
MIN_DISCOVERY_PERIOD_S = 0.05
# Default flush period: what a SIGKILL can lose (issue 10: at most the last second). Each flush
# ends an lz4/zstd chunk, so much shorter periods cost compression ratio.
FLUSH_PERIOD_S = 0.5
# Shortest accepted flush_period.
MIN_FLUSH_PERIOD_S = 0.05
# Default free-space reserve: more than the summary of a long bag (~100 bytes per chunk) plus the
# data of one flush period of 1080p60 raw frames.
MIN_FREE_SPACE_MB = 64.0
# Default queue bound: ~85 raw 1080p frames, a writer (disk) stall of ~2.8 s at 1080p30 or a
# burst of every stage topic replayed far faster than real time; live, the writer keeps up
# (12 ms per 1080p frame) and the queue stays near empty.
QUEUE_SIZE_MB = 512.0
# Smallest accepted queue bound (one 720x480 bgr8 frame is ~1 MB).
MIN_QUEUE_SIZE_MB = 1.0
# The last SMALL_MESSAGE_RESERVE of the queue bound takes only messages smaller than
# LARGE_MESSAGE_BYTES: when images fill the queue (a slow disk, a starved writer) the stage
# topics (<= ~100 kB a message, qos.BURST_QOS) are still recorded; images are dropped first.
LARGE_MESSAGE_BYTES = 256 * 1024
SMALL_MESSAGE_RESERVE = 0.1
# What one queued message costs besides its bytes (the Python objects of the queue entry): so
# that the bound also caps a flood of tiny messages.
MESSAGE_OVERHEAD_BYTES = 256
# Default drain_timeout: below the launcher's grace between SIGINT and SIGKILL (launch.Graph,
# 5 s), leaving time for the close; the default queue of 1080p frames takes ~1 s to write.
DRAIN_TIMEOUT_S = 3.0
# How long the close waits for the writer after the drain timed out (the rest of the queue is
# skipped, so only a write hanging in the OS can take that long).
CLOSE_TIMEOUT_S = 2.0
# History depth of the /diagnostics publisher (one message per period: a few suffice).
DIAGNOSTICS_DEPTH = 10

# Control items on the writer's queue (the messages are tuples).
_FLUSH = "flush"
_CLOSE = "close"


@dataclasses.dataclass
class RecorderParams:
    output: str = param("facecap.mcap", "path of the .mcap bag to write")
    overwrite: bool = param(False, "replace an existing output file")
    topics: list = param([], f"topics to record; empty: every {NAMESPACE}/... topic discovered")
    compression: str = param("lz4", "chunk compression", choices=[c.value for c in Compression])
    discovery_period: float = param(0.25, "seconds between looks at the ROS graph",
                                    minimum=MIN_DISCOVERY_PERIOD_S)
    flush_period: float = param(FLUSH_PERIOD_S, "seconds between chunk flushes (what a kill "
                                "can lose)", minimum=MIN_FLUSH_PERIOD_S)
    min_free_space_mb: float = param(MIN_FREE_SPACE_MB, "stop recording (closing a valid bag) "
                                     "before less than this is free on the disk (0: never)",
                                     minimum=0)
    queue_size_mb: float = param(QUEUE_SIZE_MB, "MiB of received messages waiting for the "
                                 "writer thread; beyond it messages are dropped and counted",
                                 minimum=MIN_QUEUE_SIZE_MB)
    drain_timeout: float = param(DRAIN_TIMEOUT_S, "seconds the queue may take to be written at "
                                 "shutdown (the rest is dropped and counted)", minimum=0)
    diagnostics_period: float = param(1.0, "seconds between /diagnostics statuses",
                                      minimum=0.05)


def _stamp_reader(type_name: str):
    """A function CDR bytes -> header stamp in ns, for types whose first field is a Header."""
    cls = message_class(type_name)
    fields = list(cls.get_fields_and_field_types().items())
    if not fields or fields[0] != ("header", "std_msgs/Header"):
        return None
    return stamp_ns_from_cdr


@dataclasses.dataclass(frozen=True)
class _Topic:
    """What the writer thread needs of a recorded topic."""
    name: str
    type_name: str
    stamp: object            # CDR bytes -> stamp ns, or None (no header)
    offered: list            # the publishers' QoS profiles, stored in the bag


class RecorderNode(Node):
    def __init__(self, parameter_overrides: dict | None = None):
        overrides = [Parameter(k, value=v) for k, v in (parameter_overrides or {}).items()]
        super().__init__("recorder", parameter_overrides=overrides)
        p = self.params = declare_parameters(self, RecorderParams())
        self._wanted = resolve_topics(self, p.topics)
        self._subs = {}
        self._counts: dict[str, int] = {}       # messages queued for writing, per topic
        self._publisher_counts: dict[str, int] = {}  # per recorded topic, at the last look
        self._waiting_logged: set[str] = set()
        self.done = Future()   # set with the error that ended the recording (disk full)
        self.bag = None
        self.worker: LatestWorker | None = None
        # queue accounting: callbacks (executor thread) add, the writer thread subtracts
        self._lock = threading.Lock()
        self._queue_bound = int(p.queue_size_mb * 2**20)
        self._large_bound = int(self._queue_bound * (1.0 - SMALL_MESSAGE_RESERVE))
        self._queued_bytes = 0
        self._queue_peak = 0
        self._received = 0
        self._dropped: dict[str, int] = {}      # per topic: the queue was full
        self._unwritten = 0                     # queued, then skipped: write stopped / drain
        self._drop_logged = False
        self._flush_pending = False
        self._stopped = threading.Event()       # write error / full disk: record nothing more
        self._abandon = threading.Event()       # drain timed out: skip what is still queued
        self._closed = threading.Event()        # the writer thread closed the bag
        self._close_error: BagError | None = None
        check_output(p.output, p.overwrite, "bag", flag="-p overwrite:=true")
        self.bag = BagWriter(p.output, compression=p.compression,
                             reserve_bytes=int(p.min_free_space_mb * 2**20))
        try:  # from here on the bag is closed whatever happens (SIGINT during start included)
            # the bytes bound is the real one; the worker's own depth (messages) is never reached
            self.worker = LatestWorker(self._write, name="recorder writer",
                                       on_error=lambda e: self._stop_recording(
                                           BagError(f"cannot write bag '{p.output}': {e}")),
                                       depth=self._queue_bound // MESSAGE_OVERHEAD_BYTES + 2)
            self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                  DIAGNOSTICS_DEPTH)
            self.get_logger().info(
                f"recording {', '.join(self._wanted) if self._wanted else NAMESPACE + '/*'} "
                f"to {p.output}")
            self._discover()
            self._timer = self.create_timer(p.discovery_period, self._discover)
            self._flush_timer = self.create_timer(p.flush_period, self._request_flush)
            self._diag_timer = self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        except BaseException:
            self._close_bag(timeout=0.0)
            raise

    def _wants(self, topic: str) -> bool:
        if self._wanted:
            return topic in self._wanted
        return topic.startswith(NAMESPACE + "/") and topic not in _IGNORED

    # -- executor thread: discovery, callbacks, timers -------------------------------------------
    def _discover(self) -> None:
        self._check_publishers()
        if self._stopped.is_set():
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or not self._wants(topic) or not types:
                continue
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if not offered:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            type_name = types[0]
            try:
                cls = message_class(type_name)
                stamp = _stamp_reader(type_name)
            except BagError as e:
                if topic not in self._waiting_logged:
                    self._waiting_logged.add(topic)
                    self.get_logger().error(f"cannot record '{topic}': {e}")
                continue
            self._counts[topic] = 0
            self._dropped.setdefault(topic, 0)
            self._subs[topic] = self.create_subscription(
                cls, topic, self._callback(_Topic(topic, type_name, stamp, offered)),
                request_qos(offered, min_depth=qos.BURST_QOS.depth), raw=True)
            self._publisher_counts[topic] = len(offered)
            self.get_logger().info(f"recording {topic} ({type_name})")

    def _check_publishers(self) -> None:
        """Log once when the last publisher of a recorded topic goes away."""
        for topic, before in self._publisher_counts.items():
            now = self.count_publishers(topic)
            if before and not now:
                self.get_logger().info(f"{topic}: no publisher left, {self._counts[topic]} "
                                       f"messages recorded")
            self._publisher_counts[topic] = now

    def _callback(self, topic: _Topic):
        clock = self.get_clock()

        def record(data: bytes) -> None:
            """Only the receive time and a place in the queue (or a counted drop)."""
            if self._stopped.is_set():
                return
            now = clock.now().nanoseconds
            size = len(data) + MESSAGE_OVERHEAD_BYTES
            bound = self._large_bound if size >= LARGE_MESSAGE_BYTES else self._queue_bound
            with self._lock:
                self._received += 1
                full = self._queued_bytes + size > bound
                if full:
                    self._dropped[topic.name] += 1
                    first, self._drop_logged = not self._drop_logged, True
                else:
                    self._queued_bytes += size
                    self._queue_peak = max(self._queue_peak, self._queued_bytes)
            if full:
                if first:
                    self.get_logger().warning(
                        f"write queue full ({self.params.queue_size_mb:g} MiB, parameter "
                        f"queue_size_mb): dropping messages, first on {topic.name} (further "
                        f"drops are counted in /diagnostics and the summary)")
                return
            self._counts[topic.name] += 1
            self.worker.submit((topic, data, now, size))
        return record

    def _request_flush(self) -> None:
        """Every flush_period: one flush on the writer's queue (never a second while one waits,
        so a stalled writer does not collect them)."""
        with self._lock:
            if self._flush_pending or self._stopped.is_set():
                return
            self._flush_pending = True
        self.worker.submit(_FLUSH)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            received, queued, peak = self._received, self._queued_bytes, self._queue_peak
            dropped, unwritten = sum(self._dropped.values()), self._unwritten
            per_topic = {f"dropped {t}": n for t, n in self._dropped.items() if n}
        written = self.bag.message_count if self.bag is not None else 0
        self.pub_diag.publish(status_to_msg(
            f"{self.get_fully_qualified_name()}: recording",
            f"{written} written, {dropped} dropped" if dropped else f"{written} written",
            {"messages_received": received, "messages_written": written,
             "messages_dropped": dropped, "messages_unwritten": unwritten,
             "queue_mb": f"{queued / 2**20:.1f}",
             "queue_peak_mb": f"{peak / 2**20:.1f}",
             "queue_size_mb": f"{self.params.queue_size_mb:g}", **per_topic},
            self.get_clock().now().nanoseconds, level=WARN if dropped else OK,
            hardware_id=self.params.output))

    # -- writer thread: owns self.bag -------------------------------------------------------------
    def _write(self, item) -> None:
        if item is _FLUSH:
            with self._lock:
                self._flush_pending = False
            if not self._stopped.is_set():
                self._guard(self.bag.flush)
            return
        if item is _CLOSE:
            try:
                self.bag.close()
            except BagError as e:
                self._close_error = e
            finally:
                self._closed.set()
            return
        topic, data, now, size = item
        try:
            if self._stopped.is_set() or self._abandon.is_set():
                with self._lock:
                    self._unwritten += 1
                return
            published = topic.stamp(data) if topic.stamp is not None else None
            self._guard(lambda: self.bag.write_serialized(topic.name, topic.type_name, data, now,
                                                          published, qos=topic.offered))
        finally:
            with self._lock:
                self._queued_bytes -= size

    def _guard(self, write) -> None:
        try:
            write()
        except BagError as e:
            self._stop_recording(e)

    def _stop_recording(self, error: BagError) -> None:
        """A full disk or a write error: record nothing more; run_node ends the process with
        the one-line error (and destroy_node closes what can be closed)."""
        self._stopped.set()
        if not self.done.done():
            self.done.set_exception(error)

    # -- shutdown ---------------------------------------------------------------------------------
    def destroy_node(self):
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        self._close_bag(timeout=self.params.drain_timeout)
        return super().destroy_node()

    def _close_bag(self, timeout: float) -> None:
        """Write what is queued (at most ``timeout`` s, the rest is dropped), close the bag on
        the writer thread and print the summary line."""
        if self.bag is None:
            return
        bag = self.bag
        if self.worker is None:   # interrupted before the writer thread started
            self.bag = None
            self._finish(bag, closed=self._close_here(bag))
            return
        self.worker.submit(_CLOSE)
        if not self._closed.wait(timeout):
            self._abandon.set()   # skip the rest of the queue (counted as dropped)
            self._closed.wait(CLOSE_TIMEOUT_S)
        self.worker.stop()
        self.bag = None
        if not self._closed.is_set():
            print_error("recorder", f"bag '{bag.name}' not closed: its writer is stuck in a "
                                    f"write (make it readable with: facecap bag recover "
                                    f"{bag.name} -o FIXED.mcap)")
            return
        self._finish(bag, closed=self._close_error is None)

    def _close_here(self, bag) -> bool:
        try:
            bag.close()
        except BagError as e:
            self._close_error = e
            return False
        return True

    def _finish(self, bag, closed: bool) -> None:
        # the context may be shut down already (SIGINT): no ROS logging here
        if not closed:
            print_error("recorder", self._close_error)
            return
        if getattr(bag, "_broken", None) is not None:
            return   # the write error was the one line already
        with self._lock:
            dropped, unwritten = sum(self._dropped.values()), self._unwritten
        line = f"recorder: wrote {bag.message_count} messages to {bag.name}"
        if dropped:
            line += f", {dropped} dropped (write queue of {self.params.queue_size_mb:g} MiB full)"
        if unwritten:
            line += (f", {unwritten} received but not written (the writing stopped, or "
                     f"drain_timeout {self.params.drain_timeout:g} s ran out)")
        print(line, file=sys.stderr, flush=True)


def run(args=None, parameters: dict | None = None) -> int:
    """Run the node in this process (``parameters`` override the declared defaults)."""
    return run_node(functools.partial(RecorderNode, parameters), args, name="recorder",
                    parameters=(RecorderParams,), description=__doc__.split("\n\n")[0])


def main(args=None):
    sys.exit(run(args))


if __name__ == "__main__":
    main()
