"""LatestWorker: the newest item is processed, what it replaced is dropped and counted."""
import threading

from facecap_common.worker import LatestWorker


class Held:
    """A worker whose ``process`` records each item and then waits until ``gate`` is set, so a
    test can fill its queue while it holds the first item."""

    def __init__(self, depth: int = 1):
        self.gate, self.first_taken, self.seen = threading.Event(), threading.Event(), []
        self.worker = LatestWorker(self._process, name="test", depth=depth)

    def _process(self, item):
        self.seen.append(item)
        self.first_taken.set()
        self.gate.wait(10)


def test_newest_item_wins_and_replaced_items_are_counted():
    held = Held()
    w, gate, first_taken, seen = held.worker, held.gate, held.first_taken, held.seen
    try:
        w.submit(0)
        assert first_taken.wait(10)          # the worker holds item 0
        assert not w.submit(1)               # waits in the slot
        assert w.submit(2) and w.submit(3)   # 1 and 2 are replaced before the worker is free
        gate.set()
        assert w.wait_idle(10)
        assert seen == [0, 3]
        assert (w.submitted, w.processed, w.dropped) == (4, 2, 2)
    finally:
        gate.set()
        w.stop()


def test_errors_are_reported_and_the_worker_goes_on():
    errors, seen = [], []

    def process(item):
        if item == "bad":
            raise ValueError("bad item")
        seen.append(item)

    w = LatestWorker(process, name="test", on_error=errors.append)
    try:
        w.submit("bad")
        assert w.wait_idle(10)
        w.submit("good")
        assert w.wait_idle(10)
        assert seen == ["good"] and [str(e) for e in errors] == ["bad item"]
    finally:
        w.stop()


def test_a_deeper_queue_keeps_order_and_drops_the_oldest():
    held = Held(depth=3)
    w, gate, first_taken, seen = held.worker, held.gate, held.first_taken, held.seen
    try:
        w.submit(0)
        assert first_taken.wait(10)
        assert [w.submit(i) for i in (1, 2, 3, 4)] == [False, False, False, True]  # 1 dropped
        gate.set()
        assert w.wait_idle(10)
        assert seen == [0, 2, 3, 4] and w.dropped == 1
    finally:
        gate.set()
        w.stop()


def test_a_start_up_depth_keeps_every_item_until_it_is_lowered():
    """The tracker node's start: a deep queue while the first item takes long, then live."""
    held = Held(depth=10)
    w, gate, first_taken, seen = held.worker, held.gate, held.first_taken, held.seen
    try:
        w.submit(0)
        assert first_taken.wait(10)          # the slow first item
        assert not any(w.submit(i) for i in range(1, 8))     # all wait: nothing dropped
        assert w.pending == 7
        w.set_depth(1)                       # the ones waiting stay ...
        assert w.pending == 7
        assert w.submit(8)                   # ... and the next submit drops the oldest
        gate.set()
        assert w.wait_idle(10)
        assert seen == [0, 2, 3, 4, 5, 6, 7, 8] and w.dropped == 1
    finally:
        gate.set()
        w.stop()
