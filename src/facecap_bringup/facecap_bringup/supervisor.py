"""What ``facecap launch`` does when a node exits: the restart policy, without processes or ROS.

A node that exits with code 0 on its own has finished (frame_source at the end of a file): it is
not restarted. A node that dies (non-zero code, or killed by a signal) is restarted after a
back-off that doubles from ``backoff_s`` up to ``backoff_cap_s`` on each death in a row; the
count (and the back-off) start again once the node has stayed up for ``stable_s``. After
``max_failures`` deaths in a row the node is given up. A node marked not restartable (the
recorder: a new one would replace the bag) is given up at its first death.
"""
from __future__ import annotations

import signal
from dataclasses import dataclass, field
from enum import Enum

#: Back-off of the first restart, doubled per death in a row up to the cap (s).
DEFAULT_BACKOFF_S = 1.0
DEFAULT_BACKOFF_CAP_S = 30.0
#: A node up this long has recovered: its next death counts as the first again (s).
DEFAULT_STABLE_S = 10.0
#: Deaths in a row after which a node is given up.
DEFAULT_MAX_FAILURES = 5


class Action(Enum):
    DONE = "done"            #: exited 0 by itself: finished, leave it
    RESTART = "restart"      #: restart after ``delay_s``
    GIVE_UP = "give_up"      #: keeps dying (or may not be restarted): leave it, say so once


@dataclass(frozen=True)
class Decision:
    action: Action
    delay_s: float = 0.0
    failures: int = 0        #: deaths in a row, this one included

    def describe(self, name: str, returncode: int) -> str:
        """The one line the launcher prints about it."""
        how = exit_description(returncode)
        if self.action is Action.DONE:
            return f"{name} finished ({how})"
        if self.action is Action.RESTART:
            return f"{name} {how}; restarting in {self.delay_s:g} s " \
                   f"(death {self.failures} in a row)"
        return f"{name} {how}; giving up on it after {self.failures} death(s) in a row"


def exit_description(returncode: int) -> str:
    if returncode == 0:
        return "exit code 0"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited with code {returncode}"


@dataclass
class RestartPolicy:
    restart: bool = True
    backoff_s: float = DEFAULT_BACKOFF_S
    backoff_cap_s: float = DEFAULT_BACKOFF_CAP_S
    stable_s: float = DEFAULT_STABLE_S
    max_failures: int = DEFAULT_MAX_FAILURES
    _failures: dict[str, int] = field(default_factory=dict)

    def on_exit(self, name: str, returncode: int, uptime_s: float,
                restartable: bool = True) -> Decision:
        """The decision for node ``name`` that exited with ``returncode`` after ``uptime_s``."""
        if returncode == 0:
            self._failures.pop(name, None)
            return Decision(Action.DONE)
        failures = 1 if uptime_s >= self.stable_s else self._failures.get(name, 0) + 1
        self._failures[name] = failures
        if not (self.restart and restartable) or failures > self.max_failures:
            return Decision(Action.GIVE_UP, failures=failures)
        delay = min(self.backoff_cap_s, self.backoff_s * 2.0 ** (failures - 1))
        return Decision(Action.RESTART, delay, failures)
