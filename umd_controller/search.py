"""The search motion: what the magnet does while the localizer has not acquired the roller.

A slow spin at |Omega| = ``speed``, reversing every ``period`` seconds; the first leg is half a
period, so the roller (which rolls once per magnet turn) swings about its unknown start instead
of walking away from it: it stays within +- a * speed * period / 2 of where it was. The
reversals are what separates the roller's lag from its bearing (the lag flips with the sign of
Omega, the bearing does not). The speed is kept below the step-out limit over the whole prior
by :func:`search_speed`.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.params import PhysicalParams
from umd_physics.stepout import StepoutModel

__all__ = ['SearchMotion', 'search_command', 'search_speed']


def _leg_sign(t: ArrayLike, period: float) -> NDArray[np.float64]:
    """+1 on the first half period and every other period after it, -1 between (the rule)."""
    leg = np.floor(np.asarray(t, dtype=float) / period + 0.5)    # 0, then 1, 2, ...
    return np.where(leg % 2 == 0, 1.0, -1.0)


def search_command(t: float, speed: ArrayLike, period: float) -> NDArray[np.float64]:
    """Omega_des (rad/s) of the search motion at time ``t`` s since the search began."""
    return _leg_sign(t, period) * np.asarray(speed, dtype=float)


def search_speed(prm: PhysicalParams, *, search_range: float, margin: float, cap: float
                 ) -> float:
    """The search speed (rad/s): ``margin`` times the step-out frequency at the far edge of the
    prior, |p_y| = |umd_initial_position| + ``search_range`` at the believed gap (the lowest
    step-out frequency over the prior), at most ``cap``."""
    far = math.hypot(prm.gap, abs(prm.umd_initial_position) + search_range)
    omega_c = float(StepoutModel.from_params(prm).omega_c(far))
    return float(min(margin * omega_c, cap))


def whole_counts(omega: float, *, counts: int, sample_rate: float) -> float:
    """``omega`` (rad/s) rounded down to a whole number of encoder counts per sample, the
    speeds where the encoder's count differences are constant and the drive's quantisation
    is a fixed pattern (``docs/acquisition.md``); ``omega`` itself if no whole count lies below
    it, or with ``counts`` = 0."""
    if counts <= 0 or not omega > 0.0:
        return float(omega)
    step = 2.0 * math.pi * sample_rate / counts      # one count per sample, rad/s
    k = math.floor(omega / step * (1.0 + 1e-12))
    return float(k * step) if k >= 1 else float(omega)


def node_search_speed(belief: PhysicalParams | None, *, speed: float, search_range: float,
                      margin: float, speed_max: float, omega_max: float,
                      encoder_counts: int = 0) -> float:
    """The controller node's search speed (rad/s): ``speed`` when it is set, otherwise the
    automatic :func:`search_speed` capped at ``speed_max``, rounded down to a whole number of
    counts per sample when ``encoder_counts`` > 0 (:func:`whole_counts`, at the belief's
    sample rate); never above the controller's own clamp ``omega_max`` (the search commands the
    spin too). 0 (no search) without a belief and without ``speed``."""
    fixed = min(speed, omega_max)
    if fixed == 0.0 and belief is not None:
        w = search_speed(belief, search_range=search_range, margin=margin,
                         cap=min(speed_max, omega_max))
        return whole_counts(w, counts=encoder_counts, sample_rate=belief.sample_rate)
    return float(fixed)


class SearchMotion:
    """The search motion for ``n`` cells, each with its own clock that starts when its search
    begins (a cell that stops searching and starts again begins a new first half-leg)."""

    def __init__(self, n: int, *, speed: ArrayLike, period: float) -> None:
        if not period > 0.0:
            msg = f'parameter search_period = {period} must be > 0'
            raise ValueError(msg)
        self.n = n
        self.speed = np.broadcast_to(np.asarray(speed, dtype=float), (n,)).copy()
        self.period = float(period)
        self.elapsed = np.zeros(n)
        self.active = np.zeros(n, dtype=bool)

    def update(self, searching: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Omega_des (rad/s) of the searching cells after ``dt`` s; NaN for the others."""
        m = np.broadcast_to(np.asarray(searching, dtype=bool), (self.n,))
        self.elapsed = np.where(m & self.active, self.elapsed + dt, 0.0)
        self.active = m.copy()
        return np.where(m, _leg_sign(self.elapsed, self.period) * self.speed, np.nan)
