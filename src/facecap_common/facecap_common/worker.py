"""A worker thread with a bounded queue: what it cannot get to is dropped, oldest first.

A stage node's subscription callback must never block the executor nor queue frames without
bound (image_pipeline's rule: callbacks enqueue, a worker does the heavy work). The callback
calls :meth:`LatestWorker.submit`; the worker thread takes the items in order, at most ``depth``
wait, and when a new one arrives at a full queue the oldest waiting item is *dropped* and
counted. ``depth=1`` (the default) is "always the newest": a live tracker never works on a
stale frame; a deeper queue absorbs bursts (the reconstructor hands over the frames it kept for
the plane estimate at once) or, as deep as a recording, drops nothing. No ROS here: the node owns
the thread's lifetime (``stop()`` in ``destroy_node``).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Any, Callable

# How long stop() waits for the item in progress to finish.
JOIN_TIMEOUT_S = 2.0


class LatestWorker:
    """Runs ``process(item)`` on a thread for the submitted items, at most ``depth`` waiting
    (1: only the newest).

    ``on_error(exc)`` is called (on the worker thread) when ``process`` raises; the worker goes
    on with the next item. Counters: :attr:`submitted`, :attr:`processed`, :attr:`dropped`.
    """

    def __init__(self, process: Callable[[Any], None], *, name: str,
                 on_error: Callable[[BaseException], None] | None = None, depth: int = 1):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._process = process
        self._on_error = on_error
        self._cond = threading.Condition()
        self._queue: deque = deque()
        self.depth = int(depth)
        self._stopped = False
        self.submitted = 0
        self.processed = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: Any) -> bool:
        """Hand ``item`` to the worker; returns True when the queue was full and its oldest
        waiting item was dropped to make room."""
        with self._cond:
            full = len(self._queue) >= self.depth
            if full:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self.submitted += 1
            self._cond.notify()
        return full

    @property
    def pending(self) -> int:
        """Items waiting (not counting the one in progress)."""
        with self._cond:
            return len(self._queue)

    def set_depth(self, depth: int) -> None:
        """Change how many items may wait; the waiting ones stay (a smaller depth applies
        from the next :meth:`submit`)."""
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        with self._cond:
            self.depth = int(depth)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Until every submitted item was processed or dropped (tests, end of a run)."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._stopped or self.processed + self.dropped >= self.submitted,
                timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._stopped)
                if self._stopped:
                    return
                item = self._queue.popleft()
            try:
                self._process(item)
            except BaseException as e:  # noqa: BLE001 - reported, the worker goes on
                if self._on_error is None:
                    raise
                self._on_error(e)
            with self._cond:
                self.processed += 1
                self._cond.notify_all()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=JOIN_TIMEOUT_S)
