"""The driver-side command timeout: one rule, used by the simulator and the driver adapter.

A motor driver that keeps spinning the magnet at the last commanded speed after its commander
went silent (a crashed workstation, a cut network link) is a hazard. ros2_control and most drive
firmwares therefore time commands out. :class:`CommandTimeout` is that rule, pure:

* :meth:`CommandTimeout.feed` a command with its arrival time;
* :meth:`CommandTimeout.value` at time ``t`` returns the last command while it is at most
  ``timeout`` old, then a linear ramp to zero at ``ramp_rate`` (rad/s^2), then zero, until the
  next command arrives (which is applied at once, as before).

``timeout = 0`` disables the rule: the last command is held forever (the simulator's old
behaviour). Before the first command the value is 0 (a driver starts at rest).

Pure Python; no rclpy. Times are in seconds on any monotonic clock the caller chooses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from typing import Mapping

from msg_defs.errors import ParameterError
from msg_defs.params import ParamSpec

__all__ = ['CommandTimeoutConfig', 'CommandTimeout', 'DEFAULT_COMMAND_TIMEOUT',
           'DEFAULT_RAMP_RATE', 'COMMAND_SPECS']

#: Default ``command_timeout`` of the simulator and the driver adapter, s.
DEFAULT_COMMAND_TIMEOUT = 0.5
#: Default deceleration of the stop ramp, rad/s^2: 4 Hz (25.1 rad/s) stops in 0.1 s.
DEFAULT_RAMP_RATE = 250.0

#: The two parameters of every node that drives the motor (simulator, driver adapter).
COMMAND_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('command_timeout', DEFAULT_COMMAND_TIMEOUT, 's',
              'no rpm/velocity_command for this long ramps the magnet to zero; 0 holds the '
              'last command forever', 0.0, 60.0),
    ParamSpec('command_ramp_rate', DEFAULT_RAMP_RATE, 'rad/s^2',
              'deceleration of the command-timeout stop ramp', 0.0, 1e6, True),
)


@dataclass(frozen=True)
class CommandTimeoutConfig:
    """Parameters of the rule.

    Attributes
    ----------
    timeout : float
        s without a command before the stop ramp starts; 0 disables the rule.
    ramp_rate : float
        rad/s^2, deceleration of the stop ramp (> 0).
    """

    timeout: float = DEFAULT_COMMAND_TIMEOUT
    ramp_rate: float = DEFAULT_RAMP_RATE

    def __post_init__(self) -> None:
        for spec, v in zip(COMMAND_SPECS, (self.timeout, self.ramp_rate)):
            spec.check(v)         # ParameterError naming the parameter

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> CommandTimeoutConfig:
        """From ``{'command_timeout': s, 'command_ramp_rate': rad/s^2}`` (either optional)."""
        return cls(timeout=float(values.get('command_timeout', DEFAULT_COMMAND_TIMEOUT)),
                   ramp_rate=float(values.get('command_ramp_rate', DEFAULT_RAMP_RATE)))

    @property
    def enabled(self) -> bool:
        return self.timeout > 0.0


class CommandTimeout:
    """Last command, or a ramp to zero once no command arrived for ``timeout`` s.

    Parameters
    ----------
    config : CommandTimeoutConfig
    """

    def __init__(self, config: CommandTimeoutConfig | None = None) -> None:
        self.config = config or CommandTimeoutConfig()
        self.command = 0.0              #: last command received, rad/s
        self.t_command: float | None = None   #: its arrival time, s

    def feed(self, command: float, t: float) -> None:
        """A command ``command`` (rad/s, finite) arrived at time ``t`` (s)."""
        if not math.isfinite(command):
            msg = f'command {command!r} is not finite'
            raise ParameterError(msg)
        self.command = float(command)
        self.t_command = float(t)

    def age(self, t: float) -> float:
        """s since the last command (inf before the first one)."""
        return math.inf if self.t_command is None else t - self.t_command

    def timed_out(self, t: float) -> bool:
        """True when the rule overrides the last command at time ``t``."""
        return (self.config.enabled and self.t_command is not None
                and self.age(t) > self.config.timeout)

    def value(self, t: float) -> float:
        """The command to apply at time ``t`` (rad/s)."""
        if not self.timed_out(t):
            return self.command
        assert self.t_command is not None
        late = t - self.t_command - self.config.timeout
        mag = max(abs(self.command) - self.config.ramp_rate * late, 0.0)
        return math.copysign(mag, self.command) if mag > 0.0 else 0.0

    def stop_time(self) -> float:
        """s after the last command at which :meth:`value` reaches zero (inf if disabled)."""
        if not self.config.enabled:
            return math.inf
        return self.config.timeout + abs(self.command) / self.config.ramp_rate

    def set_config(self, config: CommandTimeoutConfig) -> None:
        """New parameters; the last command and its time are kept."""
        self.config = config
