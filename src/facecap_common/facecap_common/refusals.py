"""Refused inputs of a node: counted, and logged once per cause (no rclpy here).

A node that refuses a malformed message must neither crash nor flood its log: the first
refusal of each cause is logged as one error line, every refusal is counted (for
/diagnostics). Thread-safe: a stage node refuses on its worker thread and reports the count on
the executor's.
"""
from __future__ import annotations

import threading
from typing import Callable

class Refusals:
    """``refuse(cause, line)``; :attr:`count` so far. ``log_error`` takes the one line (which
    should say that further refusals are counted, not logged)."""

    def __init__(self, log_error: Callable[[str], None]):
        self._log_error = log_error
        self._lock = threading.Lock()
        self._causes: set[str] = set()
        self._count = 0

    def refuse(self, cause: str, line: str) -> None:
        """Count a refused input; log ``line`` the first time of each ``cause``."""
        with self._lock:
            self._count += 1
            first = cause not in self._causes
            self._causes.add(cause)
        if first:
            self._log_error(line)

    @property
    def count(self) -> int:
        with self._lock:
            return self._count
