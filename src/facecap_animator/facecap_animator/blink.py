"""Eyelid blinks as a random process (paper section 5.2: "the blink of eyelid is approximately
once per 2.5 seconds as a random process").

Blink onsets form a renewal process: the intervals between onsets are gamma distributed with mean
``AnimationConfig.blink_period_s`` and shape :data:`INTERVAL_SHAPE` (a coefficient of variation of
0.5: blinks are irregular but never in bursts), seeded. A blink closes the lids in the first
:data:`CLOSING_FRACTION` of ``blink_duration_s`` and opens them in the rest. Both eyes blink
together. Time is the message stamp, so a replay gives the same blinks.
"""
from __future__ import annotations

import numpy as np

__all__ = ["BlinkProcess", "INTERVAL_SHAPE", "CLOSING_FRACTION"]

INTERVAL_SHAPE = 4.0            # gamma shape of the intervals: CV = 1 / sqrt(4) = 0.5
CLOSING_FRACTION = 0.35         # lids close fast, open slower (share of the blink duration)
MIN_INTERVAL_FRACTION = 1.2     # an interval is at least 1.2 blink durations (no overlap)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class BlinkProcess:
    """Eyelid closure in [0, 1] over time: ``closure(t_s)`` for non-decreasing times.

    period_s the mean interval between blink onsets; duration_s of one blink; seed of the random
    stream; with period_s == 0 the eyes never blink.
    """

    def __init__(self, period_s: float, duration_s: float, seed: int = 0):
        if period_s < 0 or duration_s <= 0:
            raise ValueError(f"blink period must be >= 0 and duration > 0 s, got {period_s}, "
                             f"{duration_s}")
        self.period_s = float(period_s)
        self.duration_s = float(duration_s)
        self.rng = np.random.default_rng([int(seed), 0x626c6b])   # blink stream ("blk")
        self.t0: float | None = None
        self.onsets: list[float] = []         # every onset drawn so far (s, from the first time)
        self._next = np.inf

    def _interval(self) -> float:
        gap = self.rng.gamma(INTERVAL_SHAPE, self.period_s / INTERVAL_SHAPE)
        return max(gap, MIN_INTERVAL_FRACTION * self.duration_s)

    def closure(self, t_s: float) -> float:
        """Lid closure (0 open, 1 closed) at time t_s (s; any origin, non-decreasing)."""
        if self.period_s == 0:
            return 0.0
        if self.t0 is None:
            self.t0 = t_s
            self._next = self._interval()
        t = t_s - self.t0
        while self._next <= t:
            self.onsets.append(self._next)
            self._next += self._interval()
        if not self.onsets:
            return 0.0
        phase = (t - self.onsets[-1]) / self.duration_s
        if phase >= 1.0:
            return 0.0
        if phase < CLOSING_FRACTION:
            return float(_smoothstep(phase / CLOSING_FRACTION))
        return float(1.0 - _smoothstep((phase - CLOSING_FRACTION) / (1 - CLOSING_FRACTION)))
