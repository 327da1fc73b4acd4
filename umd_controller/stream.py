"""The controller node's rules, once (pure, clock passed in): goals, estimates, the
localizer's state, staleness and the safety stop around one :class:`PositionController`.

* A goal outside the workspace (|p_y| > ``workspace_half_length``) or not finite is refused.
* An estimate must be finite and newer than the last one; each one gives one command, unless
  there is no goal or the localizer's state (``umd/estimate_state``) is not ``COUPLED``.
* While the localizer is ``ACQUIRING`` or ``LOST`` and a goal is set, each estimate gives one
  command of the search motion (:mod:`umd_controller.search`) instead; once it is ``COUPLED``
  again the controller starts afresh toward the goal.
* The watchdog (:meth:`ControlStream.tick`) ramps the command to zero at ``max_accel`` when the
  newest estimate is older than ``stale_timeout``, or the localizer reports a step-out or a
  stall, and holds it there until a fresh estimate of a coupled roller arrives.
* A controller that carries the magnet (``needs_magnet``, e.g. ``follow``) gets the magnet's
  position from ``rpm/pose`` (the origin before the first pose) and leaves a stage command
  (:attr:`ControlStream.stage`) per estimate; goals are checked against its own workspace; a
  pose older than ``pose_timeout`` stops the stage and ramps the spin to zero, like a stale
  estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from msg_defs.params import PhysicalParams, check_fields, param
from msg_defs.topics import EstimateState
from umd_physics.magnet_track import MagnetTrack
from umd_controller.pid import PositionController
from umd_controller.search import SearchMotion, node_search_speed

__all__ = ['StreamConfig', 'ControlStream', 'stream_parts']

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StreamConfig:
    """The node-level safety settings of the controller."""

    stale_timeout: float = param(0.2, 's', 'estimate older than this: ramp the command to zero',
                                 0.0, 60.0, lo_open=True)
    workspace_half_length: float = param(0.15, 'm', 'goals with |p_y| above this are refused',
                                         0.0, 10.0, lo_open=True)
    max_accel: float = param(50.0, 'rad/s^2', 'ramp rate of the safety stop (stale estimate or '
                             'step-out)', 0.0, 1e6, lo_open=True)
    search: bool = param(True, '', 'while the localizer is ACQUIRING or LOST and a goal is set, '
                         'run the search motion instead of holding')
    search_period: float = param(2.0, 's', 'the search motion reverses every this', 0.0, 600.0,
                                 lo_open=True)
    search_speed: float = param(0.0, 'rad/s', 'search speed; 0: search_margin times the step-out '
                                'frequency at the far edge of the prior', 0.0, 1e4)
    search_margin: float = param(0.3, '-', 'automatic search speed, fraction of that step-out '
                                 'frequency', 0.0, 1.0, lo_open=True)
    search_range: float = param(0.08, 'm', "the prior's half-width about umd_initial_position, "
                                'for the automatic search speed', 0.0, 10.0)
    search_speed_max: float = param(4.0 * math.pi, 'rad/s', 'the automatic search speed is at '
                                    "most this (2 Hz), and any search at most the controller's "
                                    'omega_max', 0.0, 1e4, lo_open=True)
    search_encoder_counts: int = param(2000, 'counts/rev', 'round the automatic search speed down '
                                       'to a whole number of counts per sample of this encoder '
                                       "(the drive's; 0: off)", 0, 10**9)
    pose_timeout: float = param(0.25, 's', 'a carried magnet: rpm/pose older than this stops the '
                                'stage and ramps the spin to zero', 0.0, 60.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


class ControlStream:
    """One controller cell driven by messages; every method returns what to publish or log.

    Parameters
    ----------
    controller : PositionController
        Built for one cell.
    cfg : StreamConfig
    sample_rate : float, Hz
        The nominal estimate rate (the first estimate's time step).
    now : float, s
        The caller's clock (monotonic, for a node).
    belief : PhysicalParams, optional
        The believed physics, for the automatic search speed.
    """

    def __init__(self, controller: PositionController, cfg: StreamConfig, *,
                 sample_rate: float, now: float, belief: PhysicalParams | None = None) -> None:
        self.ctl = controller
        self.cfg = cfg
        self.searching = False
        self.configure_search(belief)
        self.sample_rate = sample_rate
        self.goal: Array | None = None
        self.command = 0.0
        self.commands = 0
        self.goals = 0
        self.refused_goals = 0
        self.state: EstimateState | None = None     #: the localizer's last reported state
        self.stale = False
        self.stepped_out = False
        self.last_stamp: int | None = None
        self._last_rx = now
        self._last_tick = now
        self._stall_pending = False
        self.magnet = np.zeros(3)             #: the magnet's last position in world (rpm/pose)
        #: the recent poses: an estimate is placed in world with the magnet where it was at the
        #: estimate's stamp, which on a loaded graph is hundreds of ms before the newest pose
        self.magnet_track = MagnetTrack()
        self._pose_rx: float | None = None
        self.pose_stale = False
        #: the stage command (3,) m/s to publish after this estimate or tick, or None
        self.stage: Array | None = None

    @property
    def carries(self) -> bool:
        """The controller drives a carrier (it needs the magnet's position)."""
        return bool(getattr(self.ctl, 'needs_magnet', False))

    def on_pose(self, pose: tuple[int, Array] | str, now: float) -> str | None:
        """One ``rpm/pose`` as (stamp_ns, position (3,) in world), or the converter's refusal
        reason; returns a refusal reason or None."""
        if isinstance(pose, str):
            return pose
        p = np.asarray(pose[1], dtype=float).reshape(3)
        if not np.isfinite(p).all():
            return f'magnet pose {p.tolist()} is not finite'
        if reason := self.magnet_track.push(pose[0], p):
            return reason
        self.magnet, self._pose_rx = p.copy(), now
        return None

    def configure_search(self, belief: PhysicalParams | None) -> None:
        """The search motion from ``cfg`` and the believed physics (for the automatic speed:
        ``search_margin`` times the step-out frequency at the prior's far edge; without a
        belief and ``search_speed`` = 0 there is no search)."""
        c = self.cfg
        # the search commands the spin too: never faster than the controller's own clamp
        limit = float(getattr(getattr(self.ctl, 'cfg', None), 'omega_max', math.inf))
        speed = node_search_speed(belief, speed=c.search_speed, search_range=c.search_range,
                                  margin=c.search_margin, speed_max=c.search_speed_max,
                                  omega_max=limit, encoder_counts=c.search_encoder_counts)
        self.search = SearchMotion(1, speed=speed, period=c.search_period)

    @property
    def usable(self) -> bool:
        """The localizer's state allows driving (no state received counts as usable)."""
        return self.state in (None, EstimateState.COUPLED)

    @property
    def wants_search(self) -> bool:
        """The localizer looks for the roller (ACQUIRING or LOST) and a goal waits."""
        return (self.cfg.search and self.goal is not None
                and self.state in (EstimateState.ACQUIRING, EstimateState.LOST)
                and self.search.speed[0] > 0.0)

    def refuse(self, reason: str) -> str:
        """Count a refused goal; returns ``reason``."""
        self.refused_goals += 1
        return reason

    def set_goal(self, goal: Array) -> tuple[bool, str | None]:
        """A new goal (m, rpm_base): (changed, refusal reason or None)."""
        ws = getattr(self.ctl, 'workspace', None)
        half = ws() if callable(ws) else self.cfg.workspace_half_length
        if not np.isfinite(goal).all():
            return False, self.refuse(f'goal {goal.tolist()} is not finite')
        if abs(goal[1]) > half:
            return False, self.refuse(f'goal p_y = {goal[1]:.4f} m is outside the workspace '
                                      f'|p_y| <= {half:g} m')
        if self.goal is not None and np.array_equal(goal, self.goal):
            return False, None
        self.goal = np.asarray(goal, dtype=float).copy()
        self.goals += 1
        return True, None

    def state_line(self) -> str:
        """The log line of the localizer's state and what the controller does about it."""
        name = self.state.name if self.state is not None else '?'
        if self.usable:
            return f'localizer state: {name}'
        return f'localizer state: {name}: ' + (
            'searching' if self.wants_search else 'holding (no goal)' if self.goal is None
            else 'ramping the command to zero')

    def set_state(self, code: int, now: float) -> bool:
        """The localizer's :class:`EstimateState` code; returns True when it changed."""
        try:
            state = EstimateState(code)
        except ValueError:
            state = EstimateState.NO_ESTIMATE
        if state == self.state:
            return False
        if state == EstimateState.STALLED:
            # no fresh estimate will come: stop now rather than after stale_timeout
            self._last_rx = min(self._last_rx, now - self.cfg.stale_timeout - 1e-3)
            self._stall_pending = True
        self.state = state
        return True

    def on_estimate(self, stamp_ns: int, p: Array, cov: Array, now: float
                    ) -> tuple[float | None, str | None, bool]:
        """One estimate: (command to publish or None, refusal reason or None, resumed)."""
        if not (np.isfinite(p).all() and np.isfinite(cov).all()):
            return None, 'estimate is not finite', False
        if self.last_stamp is not None and stamp_ns <= self.last_stamp:
            return None, f'estimate stamp {stamp_ns} ns is not newer than {self.last_stamp}', False
        h = 1.0 / self.sample_rate
        self.stage = None
        dt = h if self.last_stamp is None else (stamp_ns - self.last_stamp) * 1e-9
        self.last_stamp = stamp_ns
        self._last_rx = now
        # still stopped for a stale pose or a stalled localizer: no "resumed", no new warning
        # from the watchdog, no driving (not even the search: the carrier is not known)
        held = self.pose_stale or self.state == EstimateState.STALLED
        resumed = self.stale and not held
        if resumed:
            self.stale = False
            self.ctl.reset()           # no derivative kick or stale integral after the pause
        if held:
            return None, None, False
        if self.wants_search:
            u = float(self.search.update([True], min(max(dt, 0.1 * h), 0.1))[0])
            self.searching = True
            if self.carries:
                self.stage = np.zeros(3)      # the carrier holds while the spin searches
            self._set(u)
            return u, None, resumed
        if self.searching:              # acquired: from the search to the goal
            self.searching = False
            self.search.update([False], 0.0)
            self.ctl.reset()
        if self.goal is None or not self.usable:
            return None, None, resumed  # stepped out: the watchdog ramps to zero and holds
        if self.stepped_out:
            self.stepped_out = False
            self.ctl.reset()
        extra: dict[str, Any] = {}
        if self.carries:
            # the magnet at the estimate's stamp, and now: the newest pose, unless the
            # estimate is newer than it (poses late), when the stamp's position is the newest
            # known (the newest pose would be older than the estimate, and the stage's pull
            # toward the roller would then feed back its own speed)
            then = self.magnet_track.at(stamp_ns)
            now_ = self.magnet if self.magnet_track.age(stamp_ns) < 0.0 else then
            extra = {'magnet': then[None, :], 'magnet_now': now_[None, :]}
        try:
            u = float(self.ctl.update(dt=min(max(dt, 0.1 * h), 0.1), p_est=p[None, :],
                                      cov=cov[None, :, :], coupled=np.array([self.usable]),
                                      goal=self.goal[None, :], **extra)[0])
        except (ValueError, ArithmeticError) as exc:
            return None, f'controller failed: {exc}', resumed
        if self.carries:
            v = np.asarray(self.ctl.last_stage, dtype=float)[0]   # type: ignore[attr-defined]
            self.stage = v.copy() if np.isfinite(v).all() else np.zeros(3)
        if not math.isfinite(u):
            self.ctl.reset()
            return None, 'non-finite command (not published)', resumed
        self._set(u)
        return u, None, resumed

    def tick(self, now: float) -> tuple[float | None, str | None]:
        """The watchdog: (command to publish or None, a warning when it starts stopping)."""
        dt, self._last_tick = now - self._last_tick, now
        self.stage = None
        if self.goal is None:
            return None, None
        why = None
        was_pose_stale = self.pose_stale
        self.pose_stale = (self.carries and self._pose_rx is not None
                           and now - self._pose_rx > self.cfg.pose_timeout)
        if self.pose_stale and not was_pose_stale:
            self.stale = False                # report it, even while already stopping
        stalled = (self.state == EstimateState.STALLED or self.pose_stale)
        fresh = now - self._last_rx <= self.cfg.stale_timeout
        if self.wants_search and fresh:
            return None, None              # the search motion is commanded per estimate
        if not self.usable and not stalled:
            self.stepped_out = True
        elif not stalled and fresh:
            return None, None
        elif not self.stale:
            self.stale = True
            why = (f'stale rpm/pose (> {self.cfg.pose_timeout:g} s)' if self.pose_stale else
                   'localizer reports a stall' if stalled or self._stall_pending else
                   f'stale estimate (> {self.cfg.stale_timeout:g} s)')
            self._stall_pending = False
        step = self.cfg.max_accel * dt
        u = math.copysign(max(abs(self.command) - step, 0.0), self.command)
        self._set(u)
        if self.carries:
            self.stage = np.zeros(3)          # stopping: the carrier stops at once
        return u, why

    def status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for ``/diagnostics``."""
        name = self.state.name if self.state is not None else ''
        level, msg = ((0, 'idle: no goal') if self.goal is None else
                      (1, 'stale rpm/pose: stage stopped, spin ramping to zero')
                      if self.pose_stale else
                      (1, 'stale estimate: stopping (upstream stall)')
                      if self.state == EstimateState.STALLED else
                      (1, 'stale estimate: stopping') if self.stale else
                      (1, f'localizer state {name}: searching') if self.wants_search else
                      (1, f'localizer state {name}: stopping') if not self.usable else
                      (0, 'tracking'))
        diag = getattr(self.ctl, 'diagnostics', None)
        return level, msg, {
            **(dict(diag(0)) if callable(diag) else {}),
            'stale': self.stale, 'localizer_state': name or 'none', 'searching': self.searching,
            'localizer_coupled': self.usable,
            'goal_y': 'none' if self.goal is None else f'{self.goal[1]:.5f}',
            'command': f'{self.command:.4f}', 'commands': self.commands, 'goals': self.goals,
            'refused_goals': self.refused_goals,
            **({'magnet_y': f'{self.magnet[1]:.5f}', 'pose_stale': self.pose_stale}
               if self.carries else {})}

    def _set(self, u: float) -> None:
        self.command = u
        self.commands += 1


def stream_parts(vals: dict[str, Any]) -> tuple[PositionController, StreamConfig, PhysicalParams]:
    """From the controller node's validated parameter values: the controller named by
    ``controller``, the stream's settings and the believed physics."""
    from umd_controller.follow import FOLLOW_SPECS
    from umd_controller.registry import make_controller
    from umd_controller.safe import SAFE_PHYSICAL, SAFE_SPECS
    belief = PhysicalParams.from_mapping({k: vals[k] for k in ('sample_rate', *SAFE_PHYSICAL)})
    ctl = make_controller(vals['controller'], 1, params=belief, slip_factor=belief.slip_factor,
                          **{s.name: vals[s.name] for s in (*SAFE_SPECS, *FOLLOW_SPECS)})
    cfg = StreamConfig(**{f: vals[f] for f in StreamConfig.__dataclass_fields__})
    return ctl, cfg, belief
