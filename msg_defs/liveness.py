"""Liveness of a stream of samples: stall detection, input rate, and rate-limited reports of
repeated events (pure, clock passed in)."""
from __future__ import annotations

import math

__all__ = ['Liveness', 'Throttle']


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


class Throttle:
    """At most one report per ``period_s`` of a repeated event; the events in between are
    counted into the next report. A node that logged (and published diagnostics) at every data
    gap or rejection would spend its time there exactly when it is already behind: rclpy's
    logger inspects the caller's stack on every call.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._last = -math.inf
        self._since = 0

    def due(self, now_s: float) -> int | None:
        """Count one event; when a report is due, the events it covers (this one included)."""
        self._since += 1
        if now_s - self._last < self.period_s:
            return None
        n, self._since, self._last = self._since, 0, now_s
        return n
