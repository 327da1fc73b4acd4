"""Unit conventions of motor drivers and their conversion to the contract (pure, no ROS).

The contract (``docs/contract.md``) is SI: angle in rad, velocity in rad/s, effort as a torque
K_t*I in N*m. Drivers use other conventions: ODrive reports turns, turns/s and a current in A;
Dynamixel reports a current in mA; some drives report rpm. :class:`DriverUnits` holds one
driver's conventions and converts both ways: samples to the contract, and velocity commands
(rad/s) back to the driver's unit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from msg_defs.errors import ParameterError
from msg_defs.params import check_range

__all__ = ['ANGLE_UNITS', 'VELOCITY_UNITS', 'EFFORT_KINDS', 'angle_scale', 'velocity_scale',
           'effort_scale', 'parse_angle_unit', 'parse_velocity_unit', 'parse_effort_kind',
           'DriverUnits']

TWO_PI = 2.0 * math.pi

#: Angle unit -> rad per unit.
ANGLE_UNITS: dict[str, float] = {'rad': 1.0, 'turns': TWO_PI, 'deg': math.pi / 180.0}
#: Velocity unit -> (rad/s) per unit.
VELOCITY_UNITS: dict[str, float] = {'rad/s': 1.0, 'turns/s': TWO_PI, 'rpm': TWO_PI / 60.0,
                                    'deg/s': math.pi / 180.0}
#: Effort kind -> unit of the value (N*m for a torque; A or mA for a current).
EFFORT_KINDS: dict[str, str] = {'torque': 'N*m', 'current_A': 'A', 'current_mA': 'mA'}

_ANGLE_ALIASES = {'rad': 'rad', 'radian': 'rad', 'radians': 'rad', 'turn': 'turns',
                  'turns': 'turns', 'rev': 'turns', 'revolutions': 'turns', 'deg': 'deg',
                  'degrees': 'deg'}
_VELOCITY_ALIASES = {'rad/s': 'rad/s', 'rad_s': 'rad/s', 'rad_per_s': 'rad/s',
                     'turns/s': 'turns/s', 'turns_s': 'turns/s', 'turn/s': 'turns/s',
                     'rev/s': 'turns/s', 'rps': 'turns/s', 'hz': 'turns/s', 'rpm': 'rpm',
                     'rev/min': 'rpm', 'deg/s': 'deg/s'}
_EFFORT_ALIASES = {'torque': 'torque', 'n*m': 'torque', 'nm': 'torque', 'n.m': 'torque',
                   'current_a': 'current_A', 'a': 'current_A', 'amp': 'current_A',
                   'current_ma': 'current_mA', 'ma': 'current_mA', 'milliamp': 'current_mA'}


def _parse(name: str, value: object, aliases: dict[str, str], allowed: list[str]) -> str:
    if not isinstance(value, str) or value.strip().lower() not in aliases:
        msg = f'parameter {name!r} = {value!r} must be one of {"|".join(allowed)}'
        raise ParameterError(msg)
    return aliases[value.strip().lower()]


def parse_angle_unit(value: object, name: str = 'angle_unit') -> str:
    """Canonical angle unit ('rad', 'turns' or 'deg'); :class:`ParameterError` otherwise."""
    return _parse(name, value, _ANGLE_ALIASES, list(ANGLE_UNITS))


def parse_velocity_unit(value: object, name: str = 'velocity_unit') -> str:
    """Canonical velocity unit ('rad/s', 'turns/s', 'rpm' or 'deg/s')."""
    return _parse(name, value, _VELOCITY_ALIASES, list(VELOCITY_UNITS))


def parse_effort_kind(value: object, name: str = 'effort_kind') -> str:
    """Canonical effort kind ('torque', 'current_A' or 'current_mA')."""
    return _parse(name, value, _EFFORT_ALIASES, list(EFFORT_KINDS))


def angle_scale(unit: str) -> float:
    """rad per ``unit``."""
    return ANGLE_UNITS[parse_angle_unit(unit)]


def velocity_scale(unit: str) -> float:
    """(rad/s) per ``unit``."""
    return VELOCITY_UNITS[parse_velocity_unit(unit)]


def effort_scale(kind: str, *, torque_constant: float) -> float:
    """N*m per unit of the driver's effort value.

    Parameters
    ----------
    kind : {'torque', 'current_A', 'current_mA'}
    torque_constant : float, N*m/A
        K_t; used for the current kinds only, but always validated (> 0).
    """
    kt = check_range('torque_constant', torque_constant, 0.0, 10.0, lo_open=True)
    k = parse_effort_kind(kind)
    if k == 'torque':
        return 1.0
    if k == 'current_A':
        return kt
    return kt * 1e-3


@dataclass(frozen=True)
class DriverUnits:
    """One driver's unit conventions; validated on construction (names are parameter names).

    Attributes
    ----------
    angle_unit : str
        'rad' | 'turns' | 'deg' (aliases accepted and canonicalised).
    velocity_unit : str
        'rad/s' | 'turns/s' | 'rpm' | 'deg/s'.
    effort_kind : str
        'torque' (N*m) | 'current_A' | 'current_mA'.
    torque_constant : float, N*m/A
        K_t, used to turn a current into the contract's torque K_t*I.
    """

    angle_unit: str = 'rad'
    velocity_unit: str = 'rad/s'
    effort_kind: str = 'torque'
    torque_constant: float = 30.2e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, 'angle_unit', parse_angle_unit(self.angle_unit))
        object.__setattr__(self, 'velocity_unit', parse_velocity_unit(self.velocity_unit))
        object.__setattr__(self, 'effort_kind', parse_effort_kind(self.effort_kind))
        object.__setattr__(self, 'torque_constant', check_range(
            'torque_constant', self.torque_constant, 0.0, 10.0, lo_open=True))

    @property
    def angle_factor(self) -> float:
        """rad per driver angle unit."""
        return ANGLE_UNITS[self.angle_unit]

    @property
    def velocity_factor(self) -> float:
        """(rad/s) per driver velocity unit."""
        return VELOCITY_UNITS[self.velocity_unit]

    @property
    def effort_factor(self) -> float:
        """N*m per driver effort unit."""
        return effort_scale(self.effort_kind, torque_constant=self.torque_constant)

    def to_contract(self, *, position: float, velocity: float, effort: float
                    ) -> tuple[float, float, float]:
        """Driver values -> (theta rad, Omega rad/s, K_t*I N*m). Non-finite values pass
        through unchanged (as NaN/Inf) so that the validator rejects them with a reason."""
        return (position * self.angle_factor, velocity * self.velocity_factor,
                effort * self.effort_factor)

    def from_contract(self, *, theta: float, omega: float, effort: float
                      ) -> tuple[float, float, float]:
        """Contract values -> the driver's (angle, velocity, effort) units (for test drivers)."""
        return (theta / self.angle_factor, omega / self.velocity_factor,
                effort / self.effort_factor)

    def command_to_driver(self, omega: float) -> float:
        """A velocity command Omega_des in rad/s -> the driver's velocity unit."""
        return omega / self.velocity_factor

    def command_from_driver(self, value: float) -> float:
        """A velocity command in the driver's unit -> rad/s."""
        return value * self.velocity_factor
