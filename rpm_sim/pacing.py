"""Real-time pacing of the simulated driver (pure, clock passed in).

A timer at ``sample_rate`` asks, in each callback, how many samples the wall clock says are due,
and steps that many (at most :data:`MAX_CATCH_UP`), so the average rate holds even when a
callback is late. If the driver falls more than :data:`MAX_BACKLOG_S` behind, the backlog is
dropped and the stamps jump: a data gap the consumers can see. Stamps are
``t0 + (k + skipped) / sample_rate``.
"""
from __future__ import annotations

from typing import Iterable

__all__ = ['MAX_CATCH_UP', 'MAX_BACKLOG_S', 'Delivery', 'Pacer']

#: Most samples stepped in one timer callback.
MAX_CATCH_UP = 50
#: Backlog (s) beyond which the driver gives up catching up and lets the stamps jump.
MAX_BACKLOG_S = 0.5


class Pacer:
    """Counts samples against the wall clock.

    Parameters
    ----------
    period : float, s
        The sample period.
    now : float, s
        The wall clock (monotonic) at the start.
    drop_backlog : bool
        Drop a backlog larger than :data:`MAX_BACKLOG_S` (False in sim-time mode, where the
        simulation may run behind the wall clock without a gap).
    """

    def __init__(self, period: float, *, now: float, drop_backlog: bool = True) -> None:
        self.period = period
        self.drop_backlog = drop_backlog
        self.k = 0                  #: samples stepped
        self.skipped = 0            #: samples dropped when too far behind
        self.backlog_resets = 0
        self._wall0 = now

    def restart(self, now: float) -> None:
        """Start the clock again (e.g. when the first subscriber arrived)."""
        self._wall0 = now

    def due(self, now: float) -> tuple[int, int]:
        """(samples to step now, samples dropped as a backlog in this call)."""
        h = self.period
        due = int((now - self._wall0) / h) - (self.k + self.skipped)
        dropped = 0
        if due * h > MAX_BACKLOG_S and self.drop_backlog:
            dropped = due - 1
            self.skipped += dropped
            self.backlog_resets += 1
            due = 1
        return min(max(due, 0), MAX_CATCH_UP), dropped

    def next_stamp_ns(self, t0_ns: int) -> int:
        """Count one stepped sample and return its stamp (ns)."""
        stamp = self.peek_stamp_ns(t0_ns)
        self.k += 1
        return stamp

    def peek_stamp_ns(self, t0_ns: int) -> int:
        """The stamp (ns) the next stepped sample will have."""
        return t0_ns + round((self.k + 1 + self.skipped) * 1e9 * self.period)


class Delivery:
    """What a reader of the paced stream received, told apart from what the driver dropped.

    The pacer drops a backlog only when it is more than :data:`MAX_BACKLOG_S` behind, so a stamp
    step longer than that is the driver's own backlog drop (its process was starved of CPU: a
    property of the machine's load). Any shorter gap is samples the driver published and the
    reader did not get: transport loss. ``delivered`` is the received fraction of what the
    driver published; ``rate`` (from the stamps) counts both.

    Feed it the stamps as a reader receives them (:meth:`add`), or all at once (:meth:`of`).
    """

    def __init__(self, period: float) -> None:
        self.period = period
        self.n = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.backlog_drops = 0      #: stamp steps longer than MAX_BACKLOG_S
        self.backlog_missing = 0    #: samples inside those steps

    def add(self, stamp_ns: int) -> None:
        if self.last_ns is not None and stamp_ns > self.last_ns:
            step = (stamp_ns - self.last_ns) * 1e-9
            if step > MAX_BACKLOG_S:
                self.backlog_drops += 1
                self.backlog_missing += round(step / self.period) - 1
        if self.first_ns is None:
            self.first_ns = stamp_ns
        if self.last_ns is None or stamp_ns > self.last_ns:
            self.last_ns = stamp_ns
        self.n += 1

    @classmethod
    def of(cls, stamps_ns: Iterable[int], period: float) -> 'Delivery':
        d = cls(period)
        for s in stamps_ns:
            d.add(int(s))
        return d

    @property
    def published(self) -> int:
        """Samples the driver published from the first stamp to the last."""
        if self.first_ns is None or self.last_ns is None:
            return 0
        return round((self.last_ns - self.first_ns) * 1e-9 / self.period) + 1 \
            - self.backlog_missing

    @property
    def delivered(self) -> float | None:
        """Received / published (None before two samples)."""
        return self.n / self.published if self.n > 1 and self.published > 0 else None
