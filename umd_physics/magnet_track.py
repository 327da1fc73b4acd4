"""Where the magnet is at a sample's stamp, from ``rpm/pose`` (pure).

A carrier (a stage, an arm) publishes the magnet centre's position in ``world`` at its own
rate (>= 50 Hz) and stamps; joint states come at ``sample_rate``. :class:`MagnetTrack` keeps
the recent poses and gives the position at any sample stamp: linear between the poses around
it, extrapolated along the last two for at most ``timeout`` past the newest (a pose arrives
after the sample it belongs to), and flagged stale beyond that (the carrier went silent: the
position is held, and whoever drives must stop). Before the first pose the magnet is fixed at
the origin of ``world``, exactly the fixed-magnet graph.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

__all__ = ['MagnetTrack', 'POSE_TIMEOUT']

Array = NDArray[np.float64]

#: default: a pose older than this (s) at a sample's stamp is stale (12 periods at 50 Hz)
POSE_TIMEOUT = 0.25


class MagnetTrack:
    """The magnet's recent poses; :meth:`at` interpolates them to a stamp."""

    def __init__(self, timeout: float = POSE_TIMEOUT, keep: int = 256) -> None:
        self.timeout = timeout
        self._poses: deque[tuple[int, Array]] = deque(maxlen=keep)
        self.received = 0
        self.rejected = 0
        self.stale = False          #: the last :meth:`at` was beyond the timeout

    @property
    def active(self) -> bool:
        """A pose has arrived: the magnet is carried (before that it sits at the origin)."""
        return bool(self._poses)

    def push(self, stamp_ns: int, position: Array) -> str | None:
        """One pose; a reason when it is refused (not finite, or not newer than the last)."""
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.isfinite(p).all():
            self.rejected += 1
            return f'magnet pose {p.tolist()} is not finite'
        if self._poses and stamp_ns <= self._poses[-1][0]:
            self.rejected += 1
            return (f'magnet pose stamp {stamp_ns} ns is not newer than the previous '
                    f'{self._poses[-1][0]} ns')
        self._poses.append((int(stamp_ns), p.copy()))
        self.received += 1
        return None

    def at(self, stamp_ns: int) -> Array:
        """The position (3,) at ``stamp_ns``; sets :attr:`stale`."""
        ps = self._poses
        if not ps:
            self.stale = False
            return np.zeros(3)
        t_new, p_new = ps[-1]
        if stamp_ns >= t_new:
            age = (stamp_ns - t_new) * 1e-9
            self.stale = age > self.timeout
            if len(ps) < 2 or self.stale:
                return p_new.copy()
            t_old, p_old = ps[-2]
            return p_new + (p_new - p_old) * ((stamp_ns - t_new) / (t_new - t_old))
        self.stale = False
        if stamp_ns <= ps[0][0]:
            return ps[0][1].copy()
        t1, p1 = t_new, p_new
        for i in range(len(ps) - 2, -1, -1):      # from the newest: stamps are usually recent
            t0, p0 = ps[i]
            if t0 <= stamp_ns:
                return p0 + (p1 - p0) * ((stamp_ns - t0) / (t1 - t0))
            t1, p1 = t0, p0
        return ps[0][1].copy()                    # pragma: no cover - the loop always finds it

    def newest(self) -> Array:
        """The newest position (3,) (the origin before the first pose)."""
        return self._poses[-1][1].copy() if self._poses else np.zeros(3)

    def age(self, stamp_ns: int) -> float:
        """Seconds from the newest pose to ``stamp_ns`` (inf before the first)."""
        return (stamp_ns - self._poses[-1][0]) * 1e-9 if self._poses else math.inf
