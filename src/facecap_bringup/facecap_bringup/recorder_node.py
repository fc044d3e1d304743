"""``recorder``: records topics into a rosbag2-compatible ``.mcap`` (see facecap_common.bag).

Parameters (``recorder --help`` lists them with defaults and ranges):
  output       path of the bag to write (default ``facecap.mcap``); an existing file is refused
               unless ``overwrite:=true``
  topics       topics to record (default: every ``/facecap/...`` topic that appears)
  compression  ``lz4`` (default), ``zstd`` or ``none``. Writing happens in the subscription
               callback: per 1080p frame ~12 ms with lz4, ~22 ms with zstd (too slow for 60 Hz),
               ~9 ms uncompressed; 720x480 frames cost a sixth of that.
  flush_period every this many seconds the chunk in progress is written out: a recorder killed
               with SIGKILL loses at most that much (``facecap bag recover`` saves the rest)
  min_free_space_mb  recording stops (one line, exit 1, a closed valid bag) before the disk
               has less free space than this; a write error anyway (EFBIG, EIO) cuts the bag back
               to its last flush and names ``facecap bag recover``

Subscriptions are raw (serialised CDR is written as received, any message type), created as soon
as a topic shows up in the graph, with the QoS its publishers offer (reliable / transient local
only when all of them offer it, as ``ros2 bag record`` does); the offered profiles are stored in
the bag so that ``player`` and ``ros2 bag play`` restore them. ``log_time`` is the receive time,
``publish_time`` the message's ``header.stamp`` when it has one. SIGINT / SIGTERM finishes the file.

When the last publisher of a recorded topic leaves the graph (e.g. the player finished), the
recorder logs ``<topic>: no publisher left, <N> messages recorded``.
"""
from __future__ import annotations

import dataclasses
import sys

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from facecap_common import qos
from facecap_common.bag import BagWriter
from facecap_common.bag.qos import request_qos
from facecap_common.bag.reader import message_class
from facecap_common.bag.writer import Compression
from facecap_common.errors import BagError
from facecap_common.node import declare_parameters, param, print_error, resolve_topics, run_node
from facecap_common.outputs import check_output
from facecap_common.topics import NAMESPACE
from facecap_common.wire.header import stamp_ns_from_cdr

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


def _stamp_reader(type_name: str):
    """A function CDR bytes -> header stamp in ns, for types whose first field is a Header."""
    cls = message_class(type_name)
    fields = list(cls.get_fields_and_field_types().items())
    if not fields or fields[0] != ("header", "std_msgs/Header"):
        return None
    return stamp_ns_from_cdr


class RecorderNode(Node):
    def __init__(self, parameter_overrides: dict | None = None):
        overrides = [Parameter(k, value=v) for k, v in (parameter_overrides or {}).items()]
        super().__init__("recorder", parameter_overrides=overrides)
        p = declare_parameters(self, RecorderParams())
        self._wanted = resolve_topics(self, p.topics)
        self._types: dict[str, str] = {}
        self._subs = {}
        self._counts: dict[str, int] = {}       # messages recorded per topic
        self._publisher_counts: dict[str, int] = {}  # per recorded topic, at the last look
        self._waiting_logged: set[str] = set()
        self.done = Future()   # set with the error that ended the recording (disk full)
        self.bag = None
        check_output(p.output, p.overwrite, "bag", flag="-p overwrite:=true")
        self.bag = BagWriter(p.output, compression=p.compression,
                             reserve_bytes=int(p.min_free_space_mb * 2**20))
        try:  # from here on the bag is closed whatever happens (SIGINT during start included)
            self.get_logger().info(
                f"recording {', '.join(self._wanted) if self._wanted else NAMESPACE + '/*'} "
                f"to {p.output}")
            self._discover()
            self._timer = self.create_timer(p.discovery_period, self._discover)
            self._flush_timer = self.create_timer(p.flush_period, self._flush)
        except BaseException:
            self._close_bag()
            raise

    def _wants(self, topic: str) -> bool:
        if self._wanted:
            return topic in self._wanted
        return topic.startswith(NAMESPACE + "/") and topic not in _IGNORED

    def _discover(self) -> None:
        self._check_publishers()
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
            self._subs[topic] = self.create_subscription(
                cls, topic, self._callback(topic, type_name, stamp, offered),
                request_qos(offered, min_depth=qos.BURST_QOS.depth), raw=True)
            self._counts[topic] = 0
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

    def _callback(self, topic, type_name, stamp, offered):
        clock = self.get_clock()

        def record(data: bytes) -> None:
            if self.done.done():
                return
            now = clock.now().nanoseconds
            published = stamp(data) if stamp is not None else None
            try:
                self.bag.write_serialized(topic, type_name, data, now, published, qos=offered)
            except BagError as e:
                self._stop_recording(e)
                return
            self._counts[topic] += 1
        return record

    def _flush(self) -> None:
        if self.done.done():
            return
        try:
            self.bag.flush()
        except BagError as e:
            self._stop_recording(e)

    def _stop_recording(self, error: BagError) -> None:
        """A full disk or a write error: record nothing more; run_node ends the process with
        the one-line error (and destroy_node closes what can be closed)."""
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        if not self.done.done():
            self.done.set_exception(error)

    def destroy_node(self):
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        self._close_bag()
        return super().destroy_node()

    def _close_bag(self) -> None:
        if self.bag is None:
            return
        bag, self.bag = self.bag, None
        try:
            bag.close()
        except BagError as e:
            print_error("recorder", e)
        else:  # the context may be shut down already (SIGINT): no ROS logging here
            if getattr(bag, "_broken", None) is None:
                print(f"recorder: wrote {bag.message_count} messages to {bag.name}",
                      file=sys.stderr, flush=True)


def run(args=None, parameters: dict | None = None) -> int:
    """Run the node in this process (``parameters`` override the declared defaults)."""
    return run_node(lambda: RecorderNode(parameters), args, name="recorder",
                    parameters=(RecorderParams,), description=__doc__.split("\n\n")[0])


def main(args=None):
    sys.exit(run(args))


if __name__ == "__main__":
    main()
