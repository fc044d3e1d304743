"""A process's output lines read on a thread, waited on by pattern (the launcher and viewer
tests synchronise on what the processes print, never on sleeps)."""
from __future__ import annotations

import re
import threading
import time

import pytest


class OutputLines:
    """The lines of ``stream`` (a process's text stdout), read on a thread; ``None`` is appended
    at the end of the output."""

    def __init__(self, stream):
        self.lines: list[str | None] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.lines.append(None)    # end of output
            self._cond.notify_all()

    def wait_for(self, pattern: str, timeout: float, start: int = 0) -> re.Match:
        """The first match of ``pattern`` in a line from index ``start`` on; fails the test when
        the output ends or ``timeout`` seconds pass without one."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            i = start
            while True:
                while i < len(self.lines):
                    line = self.lines[i]
                    if line is None:
                        pytest.fail(f"output ended without {pattern!r}:\n" + self.text())
                    m = rx.search(line)
                    if m:
                        return m
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or not self._cond.wait(left):
                    if i >= len(self.lines):
                        pytest.fail(f"no {pattern!r} within {timeout} s:\n" + self.text())

    def join(self, timeout: float = 10.0) -> None:
        """Until the whole output was read (the process ended)."""
        self._thread.join(timeout)

    def text(self, last: int = 60) -> str:
        return "\n".join(line for line in self.lines[-last:] if line is not None)
