"""Liveness of a stream of samples: stall detection and input rate (pure, clock passed in)."""
from __future__ import annotations

import math

__all__ = ['Liveness']


class Liveness:
    """Tracks when the last valid input came, whether the stream is stalled, and its rate.

    Parameters
    ----------
    stall_timeout : float, s
        No valid input for longer than this is a stall.
    now : float, s
        The current time of the clock the caller uses (monotonic, for a node).
    """

    #: The rate is re-estimated over windows of at least this long, s.
    RATE_WINDOW = 0.5

    def __init__(self, stall_timeout: float, now: float) -> None:
        self.stall_timeout = stall_timeout
        self.stalled = False
        self.count = 0
        self.rate = 0.0
        self._last = now
        self._rate_n, self._rate_t = 0, now

    def mark(self, now: float) -> bool:
        """One valid input at ``now``; returns True when it ends a stall."""
        self._last = now
        self.count += 1
        resumed, self.stalled = self.stalled, False
        return resumed

    def age(self, now: float) -> float:
        """s since the last valid input (or since the start)."""
        return now - self._last

    def check(self, now: float) -> bool:
        """Returns True when the stream has just become stalled."""
        if not self.stalled and now - self._last > self.stall_timeout:
            self.stalled = True
            return True
        return False

    def update_rate(self, now: float, count: int | None = None) -> float:
        """Inputs per second since the last update at least :data:`RATE_WINDOW` ago.

        ``count`` is the running total to rate (default: the inputs :meth:`mark` counted).
        """
        n = self.count if count is None else count
        if now - self._rate_t > self.RATE_WINDOW:
            self.rate = (n - self._rate_n) / (now - self._rate_t)
            self._rate_n, self._rate_t = n, now
        return self.rate if math.isfinite(self.rate) else 0.0
