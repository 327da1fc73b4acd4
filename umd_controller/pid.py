"""Position controllers on the estimated p_y (pure numpy, batched over cells).

A controller turns the latest estimate into a motor velocity set point Omega_des (rad/s). The
plant is, to first order, an integrator: dp_y/dt = a Omega (a = slip_factor), so the PID gains
here are on velocity, in SI: kp in 1/s (m/s per m), ki in 1/s^2, kd dimensionless, and the
output is divided by a.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.params import check_fields, param

__all__ = ['PositionController', 'PidConfig', 'PidController']

Array = NDArray[np.float64]


class PositionController(Protocol):
    name: str
    n: int

    def update(self, *, dt: float, p_est: ArrayLike, cov: ArrayLike, coupled: ArrayLike,
               goal: ArrayLike) -> Array:
        """One control step: estimate p (n, 3), covariance (n, 3, 3), the localizer's coupling
        flag (n,), goal (n, 3) -> Omega_des (n,), rad/s."""
        ...

    def reset(self) -> None:
        ...


@dataclass(frozen=True)
class PidConfig:
    """Parameters of :class:`PidController` (SI units), each declared once."""

    kp: float = param(0.6, '1/s', 'proportional gain on p_y', 0.0, 1e3)
    ki: float = param(0.02, '1/s^2', 'integral gain', 0.0, 1e3)
    kd: float = param(0.0, '-', 'derivative gain, on the measurement', 0.0, 1e3)
    omega_max: float = param(4.0 * math.pi, 'rad/s', '|Omega_des| clamp', 0.0, 1e4,
                             lo_open=True)
    slip_factor: float = param(1.76e-4, 'm/rad', 'plant gain a', 0.0, 0.1, lo_open=True)
    integral_limit: float = param(0.01, 'm*s', '|integral of the error| clamp (anti-windup)',
                                  0.0, 10.0)

    def __post_init__(self) -> None:
        check_fields(self)


class PidController:
    """PID on p_y with a clamped output, conditional-integration anti-windup and the derivative
    on the measurement. ``unlimited=True`` is the thesis's controller (no clamp, no anti-windup).
    """

    name = 'pid'

    def __init__(self, cfg: PidConfig, n: int = 1, *, unlimited: bool = False) -> None:
        self.cfg = cfg
        self.n = n
        self.unlimited = unlimited
        self.reset()

    def reset(self) -> None:
        self._i = np.zeros(self.n)
        self._prev: Array | None = None

    def update(self, *, dt: float, p_est: ArrayLike, cov: ArrayLike, coupled: ArrayLike,
               goal: ArrayLike) -> Array:
        c = self.cfg
        y = np.asarray(p_est, dtype=float).reshape(self.n, 3)[:, 1]
        e = np.asarray(goal, dtype=float).reshape(self.n, 3)[:, 1] - y
        dy = np.zeros(self.n) if self._prev is None else (y - self._prev) / dt
        self._prev = y.copy()
        v = c.kp * e + c.ki * self._i - c.kd * dy
        u = v / c.slip_factor
        if self.unlimited:
            self._i = self._i + e * dt
            return u
        sat = np.abs(u) >= c.omega_max
        grow = np.sign(e) == np.sign(u)
        self._i = np.where(sat & grow, self._i, np.clip(self._i + e * dt, -c.integral_limit,
                                                        c.integral_limit))
        return np.clip(u, -c.omega_max, c.omega_max)
