"""The shared physical parameters of the contract, as one frozen dataclass.

Field names are exactly the shared parameter names of ``shared/INTERFACE.md`` (plus the
documented extensions ``film_thickness`` and ``umd_initial_gap``), all in SI units. One YAML file
with a ``/**: ros__parameters:`` block configures every node, and the offline tools read the same
file with :func:`load_params_file`.

The defaults are plausible hardware for the thesis's set-up (``shared/PHYSICS.md`` §7): a maxon
RE40-class motor, a Ø30 mm NdFeB magnet, a 12 mm NdFeB sphere in 1000 cSt silicone oil.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from msg_defs.errors import ParameterError

__all__ = ['ParamSpec', 'ArraySpec', 'PhysicalParams', 'PHYSICAL_SPECS', 'ARRAY_SPECS',
           'load_params_file', 'check_range']


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one numeric parameter: default, description, unit and closed range."""

    name: str
    default: float
    unit: str
    description: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False

    def check(self, value: float) -> float:
        """Return ``value`` as float, or raise :class:`ParameterError` naming the parameter."""
        return check_range(self.name, value, self.lo, self.hi, lo_open=self.lo_open)


def check_range(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
    """Validate one scalar: finite, numeric and within ``[lo, hi]`` (or ``(lo, hi]``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        msg = f'parameter {name!r} must be a number, got {value!r}'
        raise ParameterError(msg)
    v = float(value)
    if not math.isfinite(v):
        msg = f'parameter {name!r} must be finite, got {v}'
        raise ParameterError(msg)
    if v < lo or v > hi or (lo_open and v == lo):
        left = '(' if lo_open else '['
        msg = f'parameter {name!r} = {v} is outside {left}{lo}, {hi}]'
        raise ParameterError(msg)
    return v


@dataclass(frozen=True)
class ArraySpec:
    """Declaration of one flat double-array parameter: element unit, bound and length rule.

    The default is always the empty array (a ROS 2 parameter file cannot hold an empty list, so
    "absent" and "empty" mean the same). Elements are finite and within ``[-bound, bound]``;
    the length is at most ``max_len`` and a multiple of ``multiple_of``.
    """

    name: str
    unit: str
    description: str
    bound: float = math.inf
    max_len: int = 256
    multiple_of: int = 1

    def check(self, value: Any) -> tuple[float, ...]:
        """Return ``value`` as a tuple of floats, or raise :class:`ParameterError`."""
        if value is None:
            return ()
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            msg = f'parameter {self.name!r} must be an array of numbers, got {value!r}'
            raise ParameterError(msg)
        vals = tuple(check_range(self.name, v, -self.bound, self.bound) for v in value)
        if len(vals) > self.max_len or len(vals) % self.multiple_of:
            msg = (f'parameter {self.name!r} has {len(vals)} elements; it needs a multiple of '
                   f'{self.multiple_of}, at most {self.max_len}')
            raise ParameterError(msg)
        return vals


PHYSICAL_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('sample_rate', 500.0, 'Hz', 'driver sample rate', 1.0, 20000.0),
    ParamSpec('torque_constant', 30.2e-3, 'N*m/A', 'motor torque constant K_t', 0.0, 10.0, True),
    ParamSpec('rotor_inertia', 3.35e-5, 'kg*m^2', 'J = J_1 + J_2, rotor plus magnet', 0.0, 1.0,
              True),
    ParamSpec('viscous_friction', 2.0e-6, 'N*m*s', 'motor viscous friction B', 0.0, 1.0),
    ParamSpec('winding_resistance', 0.3, 'ohm', 'winding resistance R', 0.0, 1e3, True),
    ParamSpec('winding_inductance', 0.08e-3, 'H', 'winding inductance L', 0.0, 1.0, True),
    ParamSpec('rpm_moment', 22.0, 'A*m^2', 'dipole moment |M| of the rotating magnet', 0.0, 1e4,
              True),
    ParamSpec('umd_moment', 0.9, 'A*m^2', 'dipole moment |m| of the roller', 0.0, 1e3, True),
    ParamSpec('umd_radius', 6.0e-3, 'm', 'roller radius', 0.0, 0.1, True),
    ParamSpec('fluid_viscosity', 0.97, 'Pa*s', 'dynamic viscosity eta of the fluid', 0.0, 1e3,
              True),
    ParamSpec('slip_factor', 1.76e-4, 'm/rad', 'a in v = a*omega_roller', 0.0, 0.1, True),
    ParamSpec('film_thickness', 10e-6, 'm',
              'fluid film between roller and wall, delta of eqs. 13/16 (extension)', 0.0, 0.1,
              True),
    ParamSpec('gap', 0.12, 'm', 'known gap p_z between magnet centre and line of travel', 0.0,
              1.0, True),
    ParamSpec('umd_initial_position', 0.0, 'm', 'p_y at start, where it is known', -1.0, 1.0),
    ParamSpec('observer_cutoff', 50.0, 'rad/s', 'DOB cut-off frequency g', 0.0, 1e5, True),
    ParamSpec('coulomb_friction', 0.0, 'N*m',
              'Coulomb friction T_c, the mean of both directions (extension)', 0.0, 1.0),
    ParamSpec('coulomb_friction_asymmetry', 0.0, 'N*m',
              'half the difference T_c+ - T_c- of the two directions (extension)', -1.0, 1.0),
)
#: Array-valued shared parameters (declared with :func:`msg_defs.ros_io.declare_array_specs`).
ARRAY_SPECS: tuple[ArraySpec, ...] = (
    ArraySpec('cogging_harmonics', 'N*m',
              'cogging and ripple torque against the encoder angle, [a1, b1, a2, b2, ...] of '
              'sum a_k cos(k theta) + b_k sin(k theta) (extension)', 1.0, 2 * 64, 2),
)
_SPEC_BY_NAME = {s.name: s for s in PHYSICAL_SPECS}
_ARRAY_BY_NAME = {s.name: s for s in ARRAY_SPECS}


@dataclass(frozen=True)
class PhysicalParams:
    """All shared physical quantities (SI). Construct with keywords; values are validated."""

    sample_rate: float = 500.0
    torque_constant: float = 30.2e-3
    rotor_inertia: float = 3.35e-5
    viscous_friction: float = 2.0e-6
    winding_resistance: float = 0.3
    winding_inductance: float = 0.08e-3
    rpm_moment: float = 22.0
    umd_moment: float = 0.9
    umd_radius: float = 6.0e-3
    fluid_viscosity: float = 0.97
    slip_factor: float = 1.76e-4
    film_thickness: float = 10e-6
    gap: float = 0.12
    umd_initial_position: float = 0.0
    observer_cutoff: float = 50.0
    coulomb_friction: float = 0.0
    coulomb_friction_asymmetry: float = 0.0
    cogging_harmonics: tuple[float, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == 'extra':
                continue
            spec = _ARRAY_BY_NAME.get(f.name) or _SPEC_BY_NAME[f.name]
            object.__setattr__(self, f.name, spec.check(getattr(self, f.name)))
        if abs(self.coulomb_friction_asymmetry) > self.coulomb_friction:
            msg = (f'parameter coulomb_friction_asymmetry = {self.coulomb_friction_asymmetry} '
                   f'must not exceed coulomb_friction = {self.coulomb_friction} in magnitude '
                   '(both directions\' friction T_c +- asymmetry must be >= 0)')
            raise ParameterError(msg)
        if self.film_thickness >= self.umd_radius:
            msg = (f'parameter film_thickness = {self.film_thickness} must be smaller than '
                   f'umd_radius = {self.umd_radius}')
            raise ParameterError(msg)

    @property
    def dt(self) -> float:
        """Sample period 1/sample_rate in s."""
        return 1.0 / self.sample_rate

    def replace(self, **changes: Any) -> PhysicalParams:
        """Return a copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> PhysicalParams:
        """Build from a mapping; keys that are not physical parameters are ignored."""
        names = {f.name for f in dataclasses.fields(cls)} - {'extra'}
        return cls(**{k: v for k, v in values.items() if k in names})


def load_params_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter YAML file into a flat dict.

    The ``/**`` block applies to every node; a block named after ``node_name`` (with or without
    a leading slash) overrides it. Raises :class:`ParameterError` when the file is malformed.
    """
    import yaml  # PyYAML ships with the ROS wheels and with rosbags.

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        msg = f'cannot read parameter file {path}: {exc}'
        raise ParameterError(msg) from exc
    if not isinstance(doc, dict):
        msg = f'parameter file {path} is not a mapping of node names'
        raise ParameterError(msg)
    out: dict[str, Any] = {}
    keys = ['/**', '**']
    if node_name:
        keys += [node_name, '/' + node_name]
    for key in keys:
        block = doc.get(key)
        if block is None:
            continue
        params = block.get('ros__parameters') if isinstance(block, dict) else None
        if not isinstance(params, dict):
            msg = f'parameter file {path}: block {key!r} has no ros__parameters mapping'
            raise ParameterError(msg)
        out.update(params)
    return out
