"""The driver adapter's rules (pure, clock passed in): pick the joint, convert the driver's units
to the contract and back, validate, time commands out, watch for a stall.

:class:`AdapterStream` is what the ``rpm_driver_adapter`` node wires to ROS.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

from msg_defs.command import CommandTimeout, CommandTimeoutConfig
from msg_defs.liveness import Liveness
from msg_defs.params import check_fields, param
from msg_defs.topics import JOINT_NAME
from msg_defs.validate import JointSample, check_joint_state
from rpm_driver.units import DriverUnits

__all__ = ['AdapterConfig', 'AdapterStream', 'READ_ONLY']

#: Parameters that fix the node's topics and QoS: they cannot change at run time.
READ_ONLY = ('input_topic', 'output_command_topic', 'input_qos')


@dataclass(frozen=True)
class AdapterConfig:
    """The adapter's own parameters (each declared once)."""

    input_topic: str = param('driver/joint_states', '', "the driver's sensor_msgs/JointState "
                             'topic (read-only)')
    output_command_topic: str = param('driver/velocity_command', '', "the driver's "
                                      'Float64MultiArray velocity-command topic (read-only)')
    input_joint_name: str = param('', '', "the driver's joint name ('' = the only joint)")
    angle_unit: str = param('rad', '', 'driver angle unit: rad|turns|deg')
    velocity_unit: str = param('rad/s', '', 'driver velocity unit: rad/s|turns/s|rpm|deg/s')
    effort_kind: str = param('torque', '', 'driver effort: torque (N*m) | current_A | '
                             'current_mA')
    input_qos: str = param('reliable', '', 'QoS of the input subscription (read-only)',
                           choices=('reliable', 'sensor_data'))
    stamp_source: str = param('header', '', 'header: keep the driver stamp; receipt: stamp on '
                              'arrival (drivers without stamps)', choices=('header', 'receipt'))
    stall_timeout: float = param(0.15, 's', 'no input for this long is reported as a stall',
                                 0.0, 60.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


class AdapterStream:
    """One driver, adapted to the contract.

    Parameters
    ----------
    cfg : AdapterConfig
    units : DriverUnits
    timeout : CommandTimeoutConfig
    now : float, s (monotonic)
    """

    def __init__(self, cfg: AdapterConfig, units: DriverUnits, timeout: CommandTimeoutConfig,
                 *, now: float) -> None:
        self.cfg, self.units = cfg, units
        self.rule = CommandTimeout(timeout)
        self.live = Liveness(cfg.stall_timeout, now)
        self.last_stamp: int | None = None
        self.sent: float | None = None          #: last command sent to the driver, rad/s
        self.forwarded = 0
        self.commands = 0
        self.timeouts = 0
        self._window = (0, now)

    def configure(self, cfg: AdapterConfig, units: DriverUnits,
                  timeout: CommandTimeoutConfig) -> None:
        self.cfg, self.units = cfg, units
        self.rule.set_config(timeout)
        self.live.stall_timeout = cfg.stall_timeout

    def sample(self, *, names: Sequence[str], position: Sequence[float],
               velocity: Sequence[float], effort: Sequence[float], stamp_ns: int,
               now: float) -> tuple[JointSample | str, bool]:
        """One driver JointState: (the contract sample or the refusal, the input resumed)."""
        joint = self.cfg.input_joint_name
        names = list(names)
        if joint:
            if joint not in names:
                return f'joint names {names!r} lack {joint!r}', False
            idx = names.index(joint)
        elif len(names) == 1:
            idx = 0
        else:
            return f'joint names {names!r}: set input_joint_name to pick one', False
        if not (len(position) > idx and len(velocity) > idx and len(effort) > idx):
            return (f'array lengths position={len(position)} velocity={len(velocity)} '
                    f'effort={len(effort)} for joint {idx}'), False
        th, w, tau = self.units.to_contract(position=float(position[idx]),
                                            velocity=float(velocity[idx]),
                                            effort=float(effort[idx]))
        res = check_joint_state(stamp_ns=stamp_ns, names=[JOINT_NAME], position=[th],
                                velocity=[w], effort=[tau], last_stamp_ns=self.last_stamp)
        if isinstance(res, str):
            return res, False
        self.last_stamp = res.stamp_ns
        self.forwarded += 1
        return res, self.live.mark(now)

    def command(self, omega_des: float, now: float) -> float:
        """A contract command (rad/s): the value to send the driver, in its unit."""
        self.commands += 1
        self.rule.feed(omega_des, now)
        return self._send(omega_des)

    def _send(self, omega: float) -> float:
        self.sent = omega
        return self.units.command_to_driver(omega)

    def tick(self, now: float) -> tuple[float | None, bool, bool]:
        """The watchdog: (a stop-ramp value to send the driver or None, the command timeout
        has just started, the input has just stalled)."""
        out, started = None, False
        if self.rule.timed_out(now) and self.sent not in (None, 0.0):
            started = self.sent == self.rule.command
            self.timeouts += started
            out = self._send(self.rule.value(now))
        stalled = bool(self.forwarded) and self.live.check(now)
        return out, started, stalled

    def status(self, now: float) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for ``/diagnostics``."""
        n, t0 = self._window
        rate = (self.forwarded - n) / max(now - t0, 1e-9)
        self._window = (self.forwarded, now)
        age = self.live.age(now)
        if self.live.stalled:
            level, text = 2, f'stall: no valid driver sample for {age:.3f} s'
        elif self.forwarded == 0:
            level, text = 1, 'waiting for the driver'
        else:
            level, text = 0, 'ok'
        u = self.units
        return level, text, {
            'input_rate_hz': f'{rate:.1f}', 'forwarded': self.forwarded,
            'commands_forwarded': self.commands,
            'last_sample_age_s': f'{age:.3f}',
            'command_timeouts': self.timeouts, 'command_timed_out': self.rule.timed_out(now),
            'angle_unit': u.angle_unit, 'velocity_unit': u.velocity_unit,
            'effort_kind': u.effort_kind, 'torque_constant': u.torque_constant}
