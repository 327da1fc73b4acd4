"""A simulated carrier for the magnet: a linear stage along y, optionally also in z (pure numpy).

The thesis carries its magnet on a serial manipulator; a lab more often puts it on a linear
stage. Either way the graph sees the same two topics (``docs/contract.md``): the carrier
publishes the magnet centre's pose in ``world`` on ``rpm/pose`` and obeys a velocity set point
on ``rpm/stage_command``. This module is the carrier's physics, as a stage controller
implements it:

* a velocity loop of time constant ``stage_tau`` toward the commanded velocity, whose
  acceleration is capped at ``stage_max_accel`` and whose speed is capped at
  ``stage_max_speed`` per axis;
* travel limits (``stage_travel`` along y, +-; ``stage_travel_z`` in z, +-, about the home
  position): the set point is reduced so that the stage can always stop at a limit (a soft
  limit, as stage controllers do), and the position is clamped there; a command that pushes
  against a limit is reported (:attr:`Stage.at_limit`);
* axes that are not enabled (``stage``: 'none', 'y' or 'yz') do not move.

:meth:`Stage.path` gives the magnet's position at any time within the last step (linear
between the step's ends), which is the :data:`rpm_sim.model.MagnetPath` the simulator's
sub-steps evaluate. Batched over n cells, like the simulator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import ParamSpec, check_fields, known_fields, param, specs_of
from umd_physics.magnet_track import MagnetTrack

__all__ = ['StageOptions', 'Stage', 'StageDriver', 'ExternalMagnet', 'STAGE_SPECS', 'AXES']

Array = NDArray[np.float64]

#: which world axes each ``stage`` setting moves (x is never moved: it is the rotation axis);
#: 'external': the simulator's magnet follows ``rpm/pose`` from a stage in another process
AXES = {'none': (False, False, False), 'y': (False, True, False), 'yz': (False, True, True),
        'external': (False, False, False)}


@dataclass(frozen=True)
class StageOptions:
    """The simulated carrier's settings, each declared once (``stage_*`` on ``rpm_sim``)."""

    stage: str = param('none', '', "the magnet's carrier: 'none' (fixed at the origin, no "
                       "rpm/pose), 'y' (a linear stage along the tube), 'yz' (also the gap), or "
                       "'external' (rpm_sim: the magnet follows rpm/pose of another process, e.g. "
                       'rpm_stage)', choices=tuple(AXES))
    stage_max_speed: float = param(0.05, 'm/s', 'speed limit per axis', 0.0, 10.0,
                                   lo_open=True)
    stage_max_accel: float = param(0.5, 'm/s^2', 'acceleration limit per axis', 0.0, 1e3,
                                   lo_open=True)
    stage_tau: float = param(0.02, 's', 'time constant of the velocity loop', 0.0, 10.0,
                             lo_open=True)
    stage_travel: float = param(0.5, 'm', 'travel along y: +- this about home', 0.0, 100.0)
    stage_travel_z: float = param(0.03, 'm', 'travel in z: +- this about home', 0.0, 10.0)
    stage_start: float = param(0.0, 'm', 'where the stage is along y at start (home: 0)', -100.0,
                               100.0)
    stage_pose_rate: float = param(100.0, 'Hz', 'rate of rpm/pose (a divisor of sample_rate '
                                   'is exact)', 1.0, 1e5)
    stage_command_timeout: float = param(0.5, 's', 'no rpm/stage_command for this long stops '
                                         'the stage (0: hold the last command)', 0.0, 60.0)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> StageOptions:
        return cls(**known_fields(cls, values))

    @property
    def axes(self) -> NDArray[np.bool_]:
        return np.array(AXES[self.stage])

    @property
    def travel(self) -> Array:
        """Half travel per axis (m)."""
        return np.array([0.0, self.stage_travel, self.stage_travel_z])


#: the parameter declarations of the stage (``rpm_sim`` declares them)
STAGE_SPECS: tuple[ParamSpec, ...] = specs_of(StageOptions)


class Stage:
    """n carriers (one per cell) with travel about ``home`` (n, 3) or (3,) in ``world``, at
    rest at ``start`` (default: ``stage_start`` along y from home; clipped to the travel)."""

    def __init__(self, options: StageOptions, n: int = 1, home: ArrayLike = (0.0, 0.0, 0.0),
                 start: ArrayLike | None = None) -> None:
        self.options = options
        self.n = n
        self.home = np.broadcast_to(np.asarray(home, dtype=float), (n, 3)).copy()
        self.pos = self.home.copy()
        if start is None and options.stage_start != 0.0:
            start = self.home + np.array([0.0, options.stage_start, 0.0])
        if start is not None:
            st = np.broadcast_to(np.asarray(start, dtype=float), (n, 3))
            self.pos = np.clip(np.where(options.axes, st, self.home),
                               self.home - options.travel, self.home + options.travel)
        self.vel = np.zeros((n, 3))
        self.cmd = np.zeros((n, 3))
        self.t = 0.0
        self._t0, self._p0 = 0.0, self.pos.copy()
        self.at_limit = np.zeros((n, 3), dtype=bool)   #: a command pushes against a limit
        self.limit_hits = 0                             #: times an axis began pushing a limit

    def command(self, velocity: ArrayLike) -> None:
        """A new velocity set point (m/s), (n, 3) or (3,); non-finite values are refused."""
        v = np.broadcast_to(np.asarray(velocity, dtype=float), (self.n, 3))
        if not np.isfinite(v).all():
            msg = f'stage command {v.tolist()} is not finite'
            raise ParameterError(msg)
        self.cmd = np.where(self.options.axes, v, 0.0)

    def step(self, dt: float) -> Array:
        """Advance by ``dt`` s; returns the new position (n, 3)."""
        o = self.options
        acc, vmax = o.stage_max_accel, o.stage_max_speed
        lo, hi = self.home - o.travel, self.home + o.travel
        target = np.clip(self.cmd, -vmax, vmax)
        # soft limits: never faster than what can still stop at the limit ahead
        room_hi = np.maximum(hi - self.pos, 0.0)
        room_lo = np.maximum(self.pos - lo, 0.0)
        target = np.clip(target, -np.sqrt(2.0 * acc * room_lo), np.sqrt(2.0 * acc * room_hi))
        dv = np.clip((target - self.vel) * min(1.0, dt / o.stage_tau), -acc * dt, acc * dt)
        v_new = self.vel + dv
        self._t0, self._p0 = self.t, self.pos.copy()
        pos = np.clip(self.pos + 0.5 * (self.vel + v_new) * dt, lo, hi)
        pinned = (pos <= lo) | (pos >= hi)
        v_new = np.where(pinned & (np.sign(v_new) == np.sign(np.where(pos >= hi, 1.0, -1.0))),
                         0.0, v_new)
        pushing = o.axes & (((pos >= hi - 1e-9) & (self.cmd > 0.0))
                            | ((pos <= lo + 1e-9) & (self.cmd < 0.0)))
        self.limit_hits += int((pushing & ~self.at_limit).sum())
        self.at_limit = pushing
        self.pos, self.vel = pos, v_new
        self.t += dt
        return pos

    def path(self, t: float) -> Array:
        """The magnet's position (n, 3) at time t within the last step (linear; clamped)."""
        span = self.t - self._t0
        if span <= 0.0:
            return self.pos
        f = min(max((t - self._t0) / span, 0.0), 1.0)
        return self._p0 + f * (self.pos - self._p0)


class StageDriver:
    """One stage with its command rule (pure, clock passed in): velocity set points, the
    command timeout (``stage_command_timeout``: a moving stage whose commands went silent is
    stopped), and its ``/diagnostics`` values. ``rpm_sim`` (a stage inside the simulator) and
    ``rpm_stage`` (a stage in its own process) both run it."""

    def __init__(self, options: StageOptions) -> None:
        if options.stage not in ('y', 'yz'):
            msg = f"a stage needs stage = 'y' or 'yz' (got {options.stage!r})"
            raise ParameterError(msg)
        self.options = options
        self.stage = Stage(options)
        self.commands = 0
        self.timeouts = 0
        self.timed_out = False
        self._t_cmd = -math.inf
        self._moving = False           #: the last command was not zero

    def command(self, velocity: ArrayLike, now: float) -> None:
        """A velocity set point (3,) in world (m/s) at ``now`` (s)."""
        self.stage.command(velocity)
        self._t_cmd = now
        self._moving = bool(np.any(self.stage.cmd != 0.0))
        self.commands += 1

    def apply_timeout(self, now: float) -> bool:
        """Stop the stage when its commands went silent; True when that just began."""
        to = self.options.stage_command_timeout
        if to <= 0.0:
            return False
        silent = self._moving and now - self._t_cmd > to
        if silent and bool(np.any(self.stage.cmd != 0.0)):
            self.stage.command(np.zeros(3))
        began = silent and not self.timed_out
        self.timeouts += began
        self.timed_out = silent
        return began

    @property
    def warning(self) -> str | None:
        """What is wrong now, for a status message (None: nothing)."""
        if bool(self.stage.at_limit.any()):
            return 'stage at its travel limit'
        if self.timed_out:
            return 'stage command timed out: stopping'
        return None

    def status(self) -> dict[str, Any]:
        """The stage's key/values for ``/diagnostics``."""
        st = self.stage
        return {'stage': self.options.stage,
                'stage_position_m': ' '.join(f'{v:.5f}' for v in st.pos[0]),
                'stage_velocity_m_s': ' '.join(f'{v:.5f}' for v in st.vel[0]),
                'stage_at_limit': bool(st.at_limit.any()), 'stage_limit_hits': st.limit_hits,
                'stage_commands': self.commands, 'stage_command_timed_out': self.timed_out,
                'stage_command_timeouts': self.timeouts}


class ExternalMagnet:
    """The simulator's magnet placed by ``rpm/pose`` from a stage in another process (a
    :data:`rpm_sim.model.MagnetPath`).

    The magnet is where the stage said it was at each sample's stamp: the poses are
    interpolated to it by their own stamps (and extrapolated a little past the newest, as the
    localizer does: :class:`umd_physics.magnet_track.MagnetTrack`). Holding the newest pose
    received instead would put the simulated magnet where the stage was one DDS delivery, or a
    loaded simulator's backlog, ago: a lag the real magnet, fixed to its stage, does not have,
    and which the localizer (pairing by stamp) would rightly not model.
    """

    def __init__(self) -> None:
        self.track = MagnetTrack()
        self.poses = 0
        self._stamp_ns = 0
        self._t_end = 0.0

    @property
    def pos(self) -> Array:
        """(1, 3): the newest pose received (the origin before the first)."""
        return self.track.newest().reshape(1, 3)

    def pose(self, stamp_ns: int, position: ArrayLike) -> str | None:
        """One pose; a reason when it is refused (not finite, or not newer than the last)."""
        reason = self.track.push(stamp_ns, np.asarray(position, dtype=float))
        self.poses += reason is None
        return reason

    def anchor(self, stamp_ns: int, t_end: float) -> None:
        """The sample about to be stepped ends at model time ``t_end`` and is stamped
        ``stamp_ns``: the model times of its sub-steps map onto the poses' clock by it."""
        self._stamp_ns, self._t_end = stamp_ns, t_end

    def path(self, t: float) -> Array:
        if not self.track.active:
            return np.zeros((1, 3))
        return self.track.at(self._stamp_ns + round((t - self._t_end) * 1e9)).reshape(1, 3)
