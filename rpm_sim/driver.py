"""The simulated driver's rules (pure, clock passed in): the simulator paced against the wall
clock, the held velocity command, the magnet's carrier (:mod:`rpm_sim.stage`, when one is
configured) and the samples a real driver would publish.

:class:`SimDriver` is what the ``rpm_sim`` node wires to ROS; it never sees a message.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


from msg_defs.command import CommandTimeout, CommandTimeoutConfig
from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_sim.model import Sample, SimOptions, Simulator
from rpm_sim.pacing import Pacer
from rpm_sim.stage import ExternalMagnet, Stage, StageDriver, StageOptions

__all__ = ['DriverSample', 'SimDriver']


@dataclass(frozen=True)
class DriverSample:
    """One sample to publish (SI), with the truth and the coupling transition."""

    stamp_ns: int
    theta: float              #: measured angle, rad
    omega: float              #: measured velocity, rad/s
    effort: float             #: K_t * measured current, N*m
    p: list[float]            #: true roller position in rpm_base, m
    psi: float                #: true rolling angle, rad
    finite: bool              #: every number is finite (else nothing is published)
    coupled_changed: bool     #: the roller stepped out or re-coupled at this sample
    magnet: list[float] | None = None   #: the magnet centre in world (with a stage), m
    pose_due: bool = False    #: publish rpm/pose with this sample (stage_pose_rate)


class SimDriver:
    """One simulated cell, paced in real time.

    Parameters
    ----------
    params, options : PhysicalParams, SimOptions
        The truth.
    t0_ns : int
        Stamp offset (the node clock at start, or 0 in sim-time mode).
    drop_backlog : bool
        Drop a large backlog and let the stamps jump (False in sim-time mode).
    now : float, s
        The wall clock (monotonic).
    stage : StageOptions, optional
        The magnet's carrier; ``stage='none'`` (the default) keeps the magnet at the origin.
        With a stage the tube is at least as long as its travel.
    """

    def __init__(self, params: PhysicalParams, options: SimOptions, *, t0_ns: int,
                 drop_backlog: bool, now: float,
                 timeout: CommandTimeoutConfig | None = None,
                 stage: StageOptions | None = None) -> None:
        self.stage_options = stage or StageOptions()
        kind = self.stage_options.stage
        self.stage_driver = StageDriver(self.stage_options) if kind in ('y', 'yz') else None
        self.external = ExternalMagnet() if kind == 'external' else None
        travel = self.stage_options.stage_travel
        if kind != 'none' and options.tube_half_length < travel:
            options = dataclasses.replace(options, tube_half_length=travel)
        self.params, self.options = params, options
        path = (self.stage_driver.stage.path if self.stage_driver is not None
                else self.external.path if self.external is not None else None)
        self.sim = Simulator(params, options, n=1, magnet_path=path)
        self._pose_every = max(1, round(params.sample_rate / self.stage_options.stage_pose_rate))
        self.pacer = Pacer(self.sim.h, now=now, drop_backlog=drop_backlog)
        self.t0_ns = t0_ns
        self.omega_des = 0.0
        self.commands = 0
        self.coupled: bool | None = None
        self.last: Sample | None = None
        self.rule = CommandTimeout(timeout)
        self.timed_out = False
        self.timeouts = 0

    def command(self, omega_des: float, now: float) -> None:
        """A new velocity set point (rad/s) at ``now`` (s), held until the next one or until
        the command timeout (:mod:`msg_defs.command`) ramps it to zero."""
        self.rule.feed(omega_des, now)
        self.omega_des = omega_des
        self.commands += 1

    def apply_timeout(self, now: float) -> tuple[bool, bool]:
        """The command to apply now: the last one, or the timeout's stop ramp.

        Returns (the timeout has just started, the state changed or the ramp just reached 0):
        when to log and to report. Only a non-zero command that went silent is overridden.
        """
        timed_out = self.rule.timed_out(now) and self.rule.command != 0.0
        before = self.omega_des
        self.omega_des = self.rule.value(now)
        started = timed_out and not self.timed_out
        self.timeouts += started
        report = timed_out != self.timed_out or (timed_out and before != 0.0
                                                 and self.omega_des == 0.0)
        self.timed_out = timed_out
        return started, report

    @property
    def stage(self) -> Stage | None:
        """The simulated stage inside this driver (None: none, or an external one)."""
        return self.stage_driver.stage if self.stage_driver is not None else None

    @property
    def stage_timed_out(self) -> bool:
        return self.stage_driver is not None and self.stage_driver.timed_out

    @property
    def stage_timeouts(self) -> int:
        return self.stage_driver.timeouts if self.stage_driver is not None else 0

    def stage_command(self, velocity: Any, now: float) -> None:
        """A new carrier velocity set point (3,) in world (m/s) at ``now``; needs a stage."""
        if self.stage_driver is None:
            msg = "rpm/stage_command needs a stage (parameter stage = 'y' or 'yz')"
            raise ParameterError(msg)
        self.stage_driver.command(velocity, now)

    def apply_stage_timeout(self, now: float) -> bool:
        """Stop the stage when its commands went silent; returns True when that just began."""
        return self.stage_driver is not None and self.stage_driver.apply_timeout(now)

    def reconfigure(self, params: PhysicalParams, options: SimOptions) -> bool:
        """New truth or options; the run continues. Returns whether anything changed."""
        travel = self.stage_options.stage_travel
        if self.stage_options.stage != 'none' and options.tube_half_length < travel:
            options = dataclasses.replace(options, tube_half_length=travel)
        if params == self.params and options == self.options:
            return False
        self.sim = self.sim.reconfigured(params, options)
        self.params, self.options = params, options
        return True

    def due(self, now: float) -> tuple[int, int]:
        """(samples to step now, samples dropped as a backlog)."""
        steps, dropped = self.pacer.due(now)
        if dropped:
            self.sim.reset_count()       # the velocity difference restarts after the jump
        return steps, dropped

    def step(self) -> DriverSample:
        """Advance one sample with the held command (the stage first: the simulator's
        sub-steps see the magnet move linearly over the sample)."""
        magnet = None
        if self.stage is not None:
            magnet = self.stage.step(self.sim.h)[0].tolist()
        elif self.external is not None:
            self.external.anchor(self.pacer.peek_stamp_ns(self.t0_ns),
                                 self.sim.state.t + self.sim.h)
        s = self.last = self.sim.step(self.omega_des)
        stamp = self.pacer.next_stamp_ns(self.t0_ns)
        th, w, eff = float(s.theta[0]), float(s.omega[0]), float(s.effort[0])
        p = s.p[0].tolist()
        coupled, was = bool(s.coupled[0]), self.coupled
        self.coupled = coupled
        return DriverSample(stamp_ns=stamp, theta=th, omega=w, effort=eff, p=p,
                            psi=float(s.psi[0]),
                            finite=all(math.isfinite(x) for x in (th, w, eff, *p)),
                            coupled_changed=was is not None and coupled != was,
                            magnet=magnet,
                            pose_due=magnet is not None   # the first sample carries one
                            and (self.pacer.k - 1) % self._pose_every == 0)

    def start_when(self, matched: int, wanted: int, now: float,
                   stamp_origin_ns: int | None = None) -> bool:
        """Before the first sample: hold (the clock restarts) until ``matched`` >= ``wanted``
        subscribers; returns whether to step now.

        ``stamp_origin_ns`` (the node clock now; None in sim-time mode) restarts the stamps with
        the pacing clock: otherwise every stamp would lag the wall clock by the whole wait for
        the subscribers, for the rest of the run (seen as 0.94 s in a two-host test)."""
        if self.pacer.k or matched >= wanted:
            return True
        self.pacer.restart(now)
        if stamp_origin_ns is not None:
            self.t0_ns = int(stamp_origin_ns)
        return False

    def status(self, rate_hz: float, now: float) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for ``/diagnostics``."""
        pc = self.pacer
        coupled = True if self.coupled is None else self.coupled
        msg = ('coupled' if coupled else 'stepped out') + (
            f', fell behind real time {pc.backlog_resets} time(s)' if pc.backlog_resets else '')
        if self.timed_out:
            msg += ', command timed out: stopping' if self.omega_des else ', command timed out'
        stage_warn = self.stage_driver is not None and self.stage_driver.warning is not None
        if stage_warn:
            msg += ', ' + str(self.stage_driver.warning)
        return 0 if coupled and not pc.backlog_resets and not stage_warn else 1, msg, {
            'rate_hz': f'{rate_hz:.1f}', 'sample_rate_hz': self.params.sample_rate,
            'samples': pc.k, 'skipped_samples': pc.skipped,
            'sim_time_s': f'{self.sim.state.t:.3f}', 'coupled': coupled,
            'slips': int(self.last.slips[0]) if self.last is not None else 0,
            'omega_des': f'{self.omega_des:.4f}', 'commands': self.commands,
            'command_timed_out': self.timed_out, 'command_timeouts': self.timeouts,
            'command_age_s': f'{min(self.rule.age(now), 1e9):.3f}', **self.stage_status()}

    def stage_status(self) -> dict[str, Any]:
        """The carrier's key/values for ``/diagnostics`` (empty without a stage)."""
        if self.external is not None:
            return {'stage': 'external', 'magnet_poses': self.external.poses,
                    'magnet_m': ' '.join(f'{v:.5f}' for v in self.external.pos[0])}
        return self.stage_driver.status() if self.stage_driver is not None else {}
