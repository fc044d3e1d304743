"""``recorder``: records topics into a rosbag2-compatible ``.mcap`` (see facecap_common.bag).

Parameters:
  output       path of the bag to write (default ``facecap.mcap``; an existing file is replaced)
  topics       topics to record (default: every ``/facecap/...`` topic that appears)
  compression  ``lz4`` (default), ``zstd`` or ``none``. Writing happens in the subscription
               callback: per 1080p frame ~12 ms with lz4, ~22 ms with zstd (too slow for 60 Hz),
               ~9 ms uncompressed; 720x480 frames cost a sixth of that.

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

from facecap_common.bag import BagWriter
from facecap_common.bag.qos import request_qos
from facecap_common.bag.reader import message_class
from facecap_common.errors import BagError
from facecap_common.node import declare_parameters, param, print_error, resolve_topics, run_node
from facecap_common.topics import NAMESPACE
from facecap_common.wire.header import stamp_ns_from_cdr

_IGNORED = ("/rosout", "/parameter_events")
# Shortest accepted discovery_period: each look at the graph costs a few ms of the executor.
MIN_DISCOVERY_PERIOD_S = 0.05


@dataclasses.dataclass
class RecorderParams:
    output: str = param("facecap.mcap", "path of the .mcap bag to write")
    topics: list = dataclasses.field(default_factory=list, metadata={
        "description": f"topics to record; empty: every {NAMESPACE}/... topic discovered"})
    compression: str = param("lz4", "chunk compression: lz4, zstd or none")
    discovery_period: float = param(0.25, "seconds between looks at the ROS graph")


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
        self.bag = BagWriter(p.output, compression=p.compression)
        self.get_logger().info(
            f"recording {', '.join(self._wanted) if self._wanted else NAMESPACE + '/*'} "
            f"to {p.output}")
        self._discover()
        self._timer = self.create_timer(max(MIN_DISCOVERY_PERIOD_S, p.discovery_period),
                                        self._discover)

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
                request_qos(offered), raw=True)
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
            now = clock.now().nanoseconds
            published = stamp(data) if stamp is not None else None
            self.bag.write_serialized(topic, type_name, data, now, published, qos=offered)
            self._counts[topic] += 1
        return record

    def destroy_node(self):
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        try:
            self.bag.close()
        except BagError as e:
            print_error("recorder", e)
        else:  # the context may be shut down already (SIGINT): no ROS logging here
            print(f"recorder: wrote {self.bag.message_count} messages to {self.bag.name}",
                  file=sys.stderr, flush=True)
        return super().destroy_node()


def run(args=None, parameters: dict | None = None) -> int:
    """Run the node in this process (``parameters`` override the declared defaults)."""
    return run_node(lambda: RecorderNode(parameters), args, name="recorder")


def main(args=None):
    sys.exit(run(args))


if __name__ == "__main__":
    main()
