"""``player``: replays an ``.mcap`` bag onto its recorded topics.

Parameters:
  bag                   path of the bag (required)
  rate                  replay speed factor: 1.0 real time, 2.0 twice as fast, 0 as fast as possible
  loop                  start again at the end (never exits by itself)
  topics                topics to replay (default: all of the bag's)
  start_offset          seconds into the bag to start from (latched topics such as camera_info
                        first get their last message before that point)
  wait_for_subscribers  before starting, wait until every replayed topic has at least this many
                        subscribers (discovery takes ~0.5 s; messages published earlier are lost)
  wait_timeout          seconds to wait for them; then replay anyway, with a warning

Each topic is published with its recorded type and the QoS restored from the bag's
``offered_qos_profiles``; messages go out as the recorded CDR bytes (no deserialisation), at
``first + (log_time - t0) / rate``. The node exits 0 at the end of the bag unless looping, after
the reliable subscribers acknowledged the last messages (at most ``FINAL_ACK_TIMEOUT_S``).
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import threading
import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.task import Future

from facecap_common.bag import BagReader
from facecap_common.bag.qos import playback_qos
from facecap_common.bag.reader import message_class
from facecap_common.errors import BagError, FacecapError
from facecap_common.node import declare_parameters, param, resolve_topics, run_node, wait_for_acks

# Once every replayed topic has its subscribers, wait this long before the first message: the
# graph shows a subscriber before its reader has finished the reliable handshake, and a message
# published in between is lost.
HANDSHAKE_SETTLE_S = 0.2
# Poll period of the subscriber count while waiting for subscribers.
SUBSCRIBER_POLL_S = 0.05
# At the end, how long reliable subscribers get to acknowledge the last messages before exit.
FINAL_ACK_TIMEOUT_S = 3.0
# Longest single sleep while waiting for a message's due time (bounds the reaction to a stop).
MAX_SLEEP_S = 0.1
# How long destroy_node waits for the worker thread to notice the stop.
WORKER_JOIN_TIMEOUT_S = 2.0


@dataclasses.dataclass
class PlayerParams:
    bag: str = param("", "path of the .mcap bag to replay (required)")
    rate: float = param(1.0, "replay speed factor; 0 = as fast as possible", minimum=0)
    loop: bool = param(False, "replay again from the start at the end")
    topics: list = param([], "topics to replay; empty: all")
    start_offset: float = param(0.0, "seconds into the bag to start from (less than the bag's "
                                     "duration)", minimum=0)
    wait_for_subscribers: int = param(1, "subscribers every replayed topic needs before "
                                         "starting (0: start at once)", minimum=0)
    wait_timeout: float = param(10.0, "seconds to wait for subscribers, then replay anyway",
                                minimum=0)


class PlayerNode(Node):
    def __init__(self, parameter_overrides: dict | None = None):
        overrides = [Parameter(k, value=v) for k, v in (parameter_overrides or {}).items()]
        super().__init__("player", parameter_overrides=overrides)
        p = declare_parameters(self, PlayerParams())
        if not p.bag:
            raise FacecapError("parameter 'bag' is required (-p bag:=capture.mcap)")
        self.params = p
        self.reader = BagReader(p.bag)
        if p.start_offset > 0 and p.start_offset * 1e9 > self.reader.duration_ns:
            raise FacecapError(f"parameter 'start_offset': {p.start_offset:g} s is past the end "
                               f"of the bag (valid: 0..{self.reader.duration:.2f} s)")
        available = self.reader.topics()
        topics = resolve_topics(self, p.topics)
        if topics:
            missing = [t for t in topics if t not in available]
            if missing:
                raise BagError(f"bag '{p.bag}' has no topic {', '.join(missing)} "
                               f"(it has {', '.join(available) or 'none'})")
            self.topics = list(topics)
        else:
            self.topics = list(available)
        if not self.topics:
            raise BagError(f"bag '{p.bag}' has no topics")
        self.publishers_by_topic = {}
        for topic in self.topics:
            try:
                cls = message_class(available[topic])
            except BagError as e:
                raise BagError(f"bag '{p.bag}': topic '{topic}': {e}") from None
            qos = playback_qos(self.reader.qos_profiles(topic))
            self.publishers_by_topic[topic] = self.create_publisher(cls, topic, qos)
        self.done = Future()
        self.published = 0
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, name="player", daemon=True)
        self.get_logger().info(
            f"playing {p.bag} ({self.reader.message_count} messages, "
            f"{self.reader.duration:.2f} s) at rate {p.rate:g}{' in a loop' if p.loop else ''}")

    def start(self) -> None:
        """Start publishing (:func:`~facecap_common.node.run_node` calls it once the node is
        constructed)."""
        self._worker.start()

    # --- worker thread -------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._wait_for_subscribers()
            while not self._stop.is_set():
                self._play_once()
                if not self.params.loop:
                    break
            self._wait_for_acks()
            self.get_logger().info(f"done: published {self.published} messages")
            if not self.done.done():
                self.done.set_result(0)
        except BagError as e:
            if not self.done.done():
                self.done.set_exception(e)
        except Exception as e:  # after shutdown rclpy raises from publish; end quietly then
            if not self._stop.is_set() and self.context.ok() and not self.done.done():
                self.done.set_exception(BagError(f"replay failed: {type(e).__name__}: {e}"))

    def _wait_for_subscribers(self) -> None:
        need = self.params.wait_for_subscribers
        if need <= 0:
            return
        deadline = time.monotonic() + self.params.wait_timeout
        while not self._stop.is_set():
            lacking = [t for t, pub in self.publishers_by_topic.items()
                       if pub.get_subscription_count() < need]
            if not lacking:
                time.sleep(HANDSHAKE_SETTLE_S)  # let the matched readers finish the handshake
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    f"no subscriber on {', '.join(lacking)} after {self.params.wait_timeout:g} s; "
                    f"replaying anyway")
                return
            time.sleep(SUBSCRIBER_POLL_S)

    def _wait_for_acks(self, timeout: float = FINAL_ACK_TIMEOUT_S) -> None:
        """Reliable subscribers acknowledge the last messages before the process exits."""
        if not wait_for_acks(self.publishers_by_topic.values(), timeout, stop=self._stop):
            if not self._stop.is_set():
                self.get_logger().warning(f"the last messages were not acknowledged by every "
                                          f"subscriber within {timeout:g} s")

    def _play_once(self) -> None:
        start_ns = self.reader.start_time_ns + int(self.params.start_offset * 1e9)
        if start_ns > self.reader.start_time_ns:
            self._publish_latched_before(start_ns)
        rate = self.params.rate
        t0 = None
        wall0 = time.monotonic()
        for m in self.reader.raw_messages(self.topics, start_ns=start_ns):
            if self._stop.is_set():
                return
            if t0 is None:
                t0 = m.log_time_ns
                wall0 = time.monotonic()
            if rate > 0:
                due = wall0 + (m.log_time_ns - t0) / 1e9 / rate
                while (delay := due - time.monotonic()) > 0:
                    if self._stop.wait(min(delay, MAX_SLEEP_S)):
                        return
            self.publishers_by_topic[m.topic].publish(m.data)
            self.published += 1

    def _publish_latched_before(self, start_ns: int) -> None:
        """Starting late, first publish the last message before ``start_ns`` of every transient
        local (latched) topic, so that late-starting subscribers still get e.g. camera_info."""
        latched = [t for t, pub in self.publishers_by_topic.items()
                   if pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL]
        last = {}
        for m in self.reader.raw_messages(latched, end_ns=start_ns - 1):
            last[m.topic] = m
        for m in sorted(last.values(), key=lambda m: m.log_time_ns):
            self.publishers_by_topic[m.topic].publish(m.data)
            self.published += 1

    def destroy_node(self):
        self._stop.set()
        if self._worker.is_alive():
            self._worker.join(timeout=WORKER_JOIN_TIMEOUT_S)
        return super().destroy_node()


def run(args=None, parameters: dict | None = None) -> int:
    """Run the node in this process (``parameters`` override the declared defaults)."""
    return run_node(functools.partial(PlayerNode, parameters), args, name="player",
                    parameters=(PlayerParams,), description=__doc__.split("\n\n")[0])


def main(args=None):
    sys.exit(run(args))


if __name__ == "__main__":
    main()
