"""In-process delivery of the stage topics between nodes composed in one process.

ROS 2 runs nodes that must talk fast in one *component container* and hands messages from
publisher to subscription inside the process (rclcpp's intra-process communication). rclpy has
neither, so this module does the part facecap needs: the stage topics travel serialised (CDR
bytes, :mod:`facecap_common.wire`), and a subscription made with :func:`create_subscription`
for a topic that a node *of the same process* publishes with :func:`create_publisher` gets the
very bytes object that publisher sends, on the publisher's thread (the stage node's callback
only hands it to its worker: :class:`~facecap_common.worker.LatestWorker`), with no DDS hop,
no executor wake-up and no copy. The publisher still publishes on DDS for everyone else (the
recorder, the viewer, a bench or a test): what a subscriber outside the process sees does not
change.

In a process with one node nothing is local and both functions are rclpy's. The publisher of a
topic must be created before its local subscriptions (the container builds its nodes producer
first, :mod:`facecap_bringup.container`); a subscription to a topic nobody in the process
publishes is a DDS subscription. No ROS import here beyond what the node passes in.
"""
from __future__ import annotations

import threading
from collections import defaultdict
from typing import Any, Callable


class LocalTopics:
    """The process's table of local publishers and subscriptions, by fully qualified topic."""

    def __init__(self):
        self._lock = threading.Lock()
        self._published: set[str] = set()
        self._subscribers: dict[str, list[Callable[[bytes], Any]]] = defaultdict(list)

    def add_publisher(self, topic: str) -> None:
        with self._lock:
            self._published.add(topic)

    def is_published(self, topic: str) -> bool:
        with self._lock:
            return topic in self._published

    def subscribe(self, topic: str, callback: Callable[[bytes], Any]) -> None:
        with self._lock:
            self._subscribers[topic].append(callback)

    def unsubscribe(self, topic: str, callback) -> None:
        with self._lock:
            subs = self._subscribers.get(topic, [])
            if callback in subs:
                subs.remove(callback)

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self._subscribers.get(topic, ()))

    def deliver(self, topic: str, data: bytes) -> None:
        with self._lock:
            callbacks = list(self._subscribers.get(topic, ()))
        for callback in callbacks:
            callback(data)


#: The table of this process.
TOPICS = LocalTopics()


class StagePublisher:
    """An rclpy publisher of serialised messages that also delivers them to the process's local
    subscriptions of its topic. Everything else (``topic_name``, ``wait_for_all_acked``, ...) is
    the rclpy publisher's."""

    def __init__(self, publisher, table: LocalTopics):
        self._publisher = publisher
        self._table = table
        self.topic_name = publisher.topic_name
        table.add_publisher(self.topic_name)

    def publish(self, data: bytes) -> None:
        self._publisher.publish(data)
        self._table.deliver(self.topic_name, data)

    def get_subscription_count(self) -> int:
        """DDS subscriptions plus the local ones."""
        return self._publisher.get_subscription_count() + self._table.count(self.topic_name)

    def __getattr__(self, name):
        return getattr(self._publisher, name)


class LocalSubscription:
    """A subscription served by a publisher of the same process (what :func:`create_subscription`
    returns in place of an rclpy subscription)."""

    def __init__(self, topic_name: str, callback, table: LocalTopics):
        self.topic_name = topic_name
        self._callback = callback
        self._table = table
        table.subscribe(topic_name, callback)

    def destroy(self) -> None:
        self._table.unsubscribe(self.topic_name, self._callback)


def create_publisher(node, msg_type, topic: str, qos, table: LocalTopics = TOPICS
                     ) -> StagePublisher:
    """``node.create_publisher`` for a topic published serialised (bytes), also delivered to
    the local subscriptions of the topic."""
    return StagePublisher(node.create_publisher(msg_type, topic, qos), table)


def create_subscription(node, msg_type, topic: str, callback, qos, table: LocalTopics = TOPICS):
    """A raw subscription (the callback gets the serialised bytes): served locally when a node
    of this process publishes ``topic`` (:func:`create_publisher`), else by DDS. The node must
    destroy a local one itself (:func:`destroy_local`)."""
    name = node.resolve_topic_name(topic)
    if table.is_published(name):
        sub = LocalSubscription(name, callback, table)
        node.get_logger().info(f"{name}: in-process from this process's publisher (no DDS hop)")
        return sub
    return node.create_subscription(msg_type, topic, callback, qos, raw=True)


def destroy_local(*subscriptions) -> None:
    """Unregister the local subscriptions among ``subscriptions`` (rclpy ones are the node's)."""
    for sub in subscriptions:
        if isinstance(sub, LocalSubscription):
            sub.destroy()
