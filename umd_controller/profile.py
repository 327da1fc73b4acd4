"""The step-out-limited, time-optimal motion of the roller along the tube (pure numpy).

With a fixed magnet the plant is a velocity source, dp_y/dt = a Omega (``docs/physics.md``), and
the magnet's speed is bound by two limits:

* the step-out limit along the path, |Omega| <= min(omega_max, margin Omega_c(d(y))) with
  d(y) = sqrt(y^2 + gap^2) (plus the estimate's pessimistic k_sigma sigma in the controller),
  Omega_c = coefficient / d^3 (:class:`umd_physics.stepout.StepoutModel`);
* the acceleration limit |dOmega/dt| <= accel_limit.

In the roller's speed v = a |Omega| and the path coordinate s these are v <= v_lim(s) and
|d(v^2)/ds| <= 2 a accel_limit. The minimum-time motion from rest to rest is the classical
two-pass profile: a forward pass v_f(s) = min(v_lim(s), sqrt(v_f(s - ds)^2 + 2 A ds)) from the
start and a backward pass of the same form from the goal (Bobrow, Dubowsky and Gibson 1985, for
a path with a speed limit); its time is ``t_min``. :func:`time_optimal` computes it on a grid;
:func:`allowed_speed` is the backward pass evaluated on line by the ``safe`` controller: the
largest speed from which the roller can still slow to every limit ahead of it and stop at the
goal.

Both use :func:`speed_limit`, the one definition of the step-out speed limit along y.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError

__all__ = ['speed_limit', 'allowed_speed', 'approach_speed', 'Profile', 'time_optimal']

Array = NDArray[np.float64]


def speed_limit(y: ArrayLike, *, gap: ArrayLike, coefficient: ArrayLike, margin: float,
                omega_max: float, slip_factor: ArrayLike, extra_distance: ArrayLike = 0.0,
                min_distance: float = 0.01) -> Array:
    """Largest roller speed (m/s) at position y: a min(omega_max, margin Omega_c(d)).

    d = max(sqrt(y^2 + gap^2) + extra_distance, min_distance); every argument broadcasts.
    """
    y = np.asarray(y, dtype=float)
    d = np.maximum(np.sqrt(y * y + np.asarray(gap, dtype=float) ** 2)
                   + np.asarray(extra_distance, dtype=float), min_distance)
    omega = np.minimum(omega_max, margin * np.asarray(coefficient, dtype=float) / d**3)
    return np.asarray(slip_factor, dtype=float) * omega


def approach_speed(distance: ArrayLike, *, decel: ArrayLike, slope: ArrayLike) -> Array:
    """Speed (m/s) toward a goal ``distance`` away (m) that stops there at ``decel`` (m/s^2).

    v = sqrt(2 D |e| + (D/k)^2) - D/k with D = decel and k = slope: far from the goal it tends to
    the braking curve sqrt(2 D |e|) (time-optimal); at the goal it is linear, v = k |e|, so the
    feedback has a finite gain where the estimate is noisy; along it the deceleration
    v dv/de = D v / (v + D/k) never exceeds D. slope = 0 gives v = 0.
    """
    e = np.abs(np.asarray(distance, dtype=float))
    dec = np.asarray(decel, dtype=float)
    k = np.asarray(slope, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        c = np.where(k > 0.0, dec / np.where(k > 0.0, k, 1.0), np.inf)
        v = np.where(np.isfinite(c), np.sqrt(2.0 * dec * e + c * c) - c, 0.0)
    return np.maximum(v, 0.0)


#: look-ahead fractions of the remaining distance in :func:`allowed_speed`: dense near the
#: roller, where the reachable speed changes fastest
_LOOK = np.linspace(0.0, 1.0, 33)[1:] ** 2


def allowed_speed(y: ArrayLike, goal: ArrayLike, *, decel: ArrayLike,
                  limit_at: Callable[[Array], Array]) -> Array:
    """The backward pass on line: min over y' ahead (y -> goal) of sqrt(v_lim(y')^2 + 2 D |y'-y|).

    ``limit_at(y')`` gives v_lim for an array of shape (n, K) of positions ahead of each cell.
    Shapes: y, goal (n,) -> (n,) m/s. The goal itself (v = 0 there) is not included: use
    :func:`approach_speed` for it.
    """
    y = np.asarray(y, dtype=float)
    g = np.asarray(goal, dtype=float)
    ahead = y[:, None] + (g - y)[:, None] * _LOOK[None, :]
    dist = np.abs(ahead - y[:, None])
    vl = limit_at(ahead)
    dec = np.asarray(decel, dtype=float).reshape(-1, 1) if np.ndim(decel) else decel
    return np.sqrt(vl * vl + 2.0 * dec * dist).min(axis=1)


@dataclass(frozen=True)
class Profile:
    """A rest-to-rest time-optimal motion along y (from :func:`time_optimal`)."""

    y: Array           #: m, grid from start to goal
    v: Array           #: m/s, the profile's speed (>= 0) at each grid point
    t: Array           #: s, time of arrival at each grid point
    limit: Array       #: m/s, v_lim on the grid

    @property
    def t_min(self) -> float:
        """The minimum time (s) of the move."""
        return float(self.t[-1])

    @property
    def cruise_fraction(self) -> float:
        """Fraction of the path on the speed limit (the rest is accelerating or braking)."""
        return float(np.mean(self.v >= self.limit * (1.0 - 1e-9)))


def time_optimal(start: float, goal: float, *, gap: float, coefficient: float, margin: float,
                 omega_max: float, slip_factor: float, accel_limit: float,
                 min_distance: float = 0.01, points: int = 4001) -> Profile:
    """The minimum-time rest-to-rest move from ``start`` to ``goal`` (m) under both limits.

    ``accel_limit`` is the magnet's (rad/s^2); the roller's is slip_factor * accel_limit. The
    segment times use constant acceleration between grid points (exact for the accelerating
    and braking arcs and for a constant limit; converges as ``points`` grows elsewhere).
    """
    if not (accel_limit > 0.0 and slip_factor > 0.0 and margin > 0.0 and omega_max > 0.0
            and points >= 3):
        msg = (f'time_optimal needs accel_limit, slip_factor, margin, omega_max > 0 and '
               f'points >= 3 (got {accel_limit}, {slip_factor}, {margin}, {omega_max}, {points})')
        raise ParameterError(msg)
    y = np.linspace(start, goal, points)
    lim = speed_limit(y, gap=gap, coefficient=coefficient, margin=margin, omega_max=omega_max,
                      slip_factor=slip_factor, min_distance=min_distance)
    if start == goal:
        return Profile(y=y, v=np.zeros_like(y), t=np.zeros_like(y), limit=lim)
    acc = slip_factor * accel_limit
    ds = abs(goal - start) / (points - 1)
    v2 = lim ** 2
    v2[0] = 0.0
    for i in range(1, points):                       # forward: accelerate from rest
        v2[i] = min(v2[i], v2[i - 1] + 2.0 * acc * ds)
    v2[-1] = 0.0
    for i in range(points - 2, -1, -1):              # backward: brake to rest at the goal
        v2[i] = min(v2[i], v2[i + 1] + 2.0 * acc * ds)
    v = np.sqrt(v2)
    seg = 2.0 * ds / np.maximum(v[1:] + v[:-1], 1e-300)
    t = np.concatenate([[0.0], np.cumsum(seg)])
    return Profile(y=y, v=v, t=t, limit=lim)
