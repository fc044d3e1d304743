"""LatestWorker: the newest item is processed, what it replaced is dropped and counted."""
import threading

from facecap_common.worker import LatestWorker


def test_newest_item_wins_and_replaced_items_are_counted():
    gate, seen = threading.Event(), []
    first_taken = threading.Event()

    def process(item):
        seen.append(item)
        first_taken.set()
        gate.wait(10)

    w = LatestWorker(process, name="test")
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
    gate, seen = threading.Event(), []
    first_taken = threading.Event()

    def process(item):
        seen.append(item)
        first_taken.set()
        gate.wait(10)

    w = LatestWorker(process, name="test", depth=3)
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
