"""The simulated driver's rules (pure, clock passed in): the simulator paced against the wall
clock, the held velocity command, and the samples a real driver would publish.

:class:`SimDriver` is what the ``rpm_sim`` node wires to ROS; it never sees a message.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from msg_defs.command import CommandTimeout, CommandTimeoutConfig
from msg_defs.params import PhysicalParams
from rpm_sim.model import Sample, SimOptions, Simulator
from rpm_sim.pacing import Pacer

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
    """

    def __init__(self, params: PhysicalParams, options: SimOptions, *, t0_ns: int,
                 drop_backlog: bool, now: float,
                 timeout: CommandTimeoutConfig | None = None) -> None:
        self.params, self.options = params, options
        self.sim = Simulator(params, options, n=1)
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

    def reconfigure(self, params: PhysicalParams, options: SimOptions) -> bool:
        """New truth or options; the run continues. Returns whether anything changed."""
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
        """Advance one sample with the held command."""
        s = self.last = self.sim.step(self.omega_des)
        stamp = self.pacer.next_stamp_ns(self.t0_ns)
        th, w, eff = float(s.theta[0]), float(s.omega[0]), float(s.effort[0])
        p = s.p[0].tolist()
        coupled, was = bool(s.coupled[0]), self.coupled
        self.coupled = coupled
        return DriverSample(stamp_ns=stamp, theta=th, omega=w, effort=eff, p=p,
                            psi=float(s.psi[0]),
                            finite=all(math.isfinite(x) for x in (th, w, eff, *p)),
                            coupled_changed=was is not None and coupled != was)

    def start_when(self, matched: int, wanted: int, now: float) -> bool:
        """Before the first sample: hold (the clock restarts) until ``matched`` >= ``wanted``
        subscribers; returns whether to step now."""
        if self.pacer.k or matched >= wanted:
            return True
        self.pacer.restart(now)
        return False

    def status(self, rate_hz: float, now: float) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for ``/diagnostics``."""
        pc = self.pacer
        coupled = True if self.coupled is None else self.coupled
        msg = ('coupled' if coupled else 'stepped out') + (
            f', fell behind real time {pc.backlog_resets} time(s)' if pc.backlog_resets else '')
        if self.timed_out:
            msg += ', command timed out: stopping' if self.omega_des else ', command timed out'
        return 0 if coupled and not pc.backlog_resets else 1, msg, {
            'rate_hz': f'{rate_hz:.1f}', 'sample_rate_hz': self.params.sample_rate,
            'samples': pc.k, 'skipped_samples': pc.skipped,
            'sim_time_s': f'{self.sim.state.t:.3f}', 'coupled': coupled,
            'slips': int(self.last.slips[0]) if self.last is not None else 0,
            'omega_des': f'{self.omega_des:.4f}', 'commands': self.commands,
            'command_timed_out': self.timed_out, 'command_timeouts': self.timeouts,
            'command_age_s': f'{min(self.rule.age(now), 1e9):.3f}'}
