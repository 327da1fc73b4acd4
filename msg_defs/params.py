"""The shared physical parameters of the contract, as one frozen dataclass.

Field names are exactly the shared parameter names of ``docs/contract.md`` (plus the
documented extension ``film_thickness``), all in SI units. One YAML file
with a ``/**: ros__parameters:`` block configures every node, and the offline tools read the same
file with :func:`load_params_file`.

The defaults are plausible hardware for the thesis's set-up (``docs/physics.md`` §7): a maxon
RE40-class motor, a Ø30 mm NdFeB magnet, a 12 mm NdFeB sphere in 1000 cSt silicone oil.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from msg_defs.errors import ParameterError

__all__ = ['ParamSpec', 'ArraySpec', 'PhysicalParams', 'PHYSICAL_SPECS', 'ARRAY_SPECS',
           'load_params_file', 'check_range', 'param', 'specs_of', 'arrays_of', 'check_fields',
           'known_fields']


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter: default, unit, description, and what values are valid.

    The kind follows the default's type: float (a closed range, ``lo_open`` opens its low end),
    int (integral, in range), bool, str (one of ``choices`` when given) or a tuple of floats (a
    ROS double array, every element finite).
    """

    name: str
    default: Any
    unit: str
    description: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    choices: tuple[str, ...] = ()

    @property
    def kind(self) -> type:
        """bool, int, float, str or tuple."""
        return type(self.default) if not isinstance(self.default, list) else tuple

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to the kind, or raise :class:`ParameterError` naming it."""
        kind = self.kind
        if kind is float:
            return check_range(self.name, value, self.lo, self.hi, lo_open=self.lo_open)
        if kind is bool:
            if not isinstance(value, bool):
                msg = f'parameter {self.name!r} must be true or false, got {value!r}'
                raise ParameterError(msg)
            return value
        if kind is int:
            v = check_range(self.name, value, self.lo, self.hi, lo_open=self.lo_open)
            if v != int(v):
                msg = f'parameter {self.name!r} = {value!r} must be an integer'
                raise ParameterError(msg)
            return int(v)
        if kind is str:
            if isinstance(value, bool) and self.choices:
                # YAML 1.1, which ROS parses parameters with, reads an unquoted y/yes/on (or
                # n/no/off) as a boolean: ``-p stage:=y`` arrives as true
                hit = [c for c in self.choices if c.lower() in _YAML_BOOL[value]]
                if len(hit) == 1:
                    return hit[0]
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                allowed = f' one of {list(self.choices)}' if self.choices else ' a string'
                msg = f'parameter {self.name!r} = {value!r} must be{allowed}'
                if isinstance(value, bool):
                    msg += ' (YAML reads an unquoted y, n, yes, no, on or off as a boolean)'
                raise ParameterError(msg)
            return value
        try:
            vals = tuple(check_range(self.name, v, self.lo, self.hi) for v in value)
        except TypeError as exc:
            msg = f'parameter {self.name!r} must be a list of numbers, got {value!r}'
            raise ParameterError(msg) from exc
        return vals

    def describe(self) -> str:
        """The description with the unit, as a ROS parameter descriptor shows it."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description


#: the words YAML 1.1 reads as true and as false
_YAML_BOOL = {True: ('y', 'yes', 'on', 'true'), False: ('n', 'no', 'off', 'false')}


def param(default: Any, unit: str, description: str, lo: float = -math.inf,
          hi: float = math.inf, *, lo_open: bool = False, choices: tuple[str, ...] = ()) -> Any:
    """A dataclass field carrying its parameter declaration (the field's name is its name)."""
    spec = ParamSpec('', default, unit, description, lo, hi, lo_open, choices)
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata={'spec': spec})
    return field(default=default, metadata={'spec': spec})


def specs_of(cls: Any, prefix: str = '') -> tuple[ParamSpec, ...]:
    """The :class:`ParamSpec` of every field of ``cls`` declared with :func:`param`, named
    ``prefix + field name`` (e.g. ``'ekf.'`` for an estimator's options)."""
    return tuple(dataclasses.replace(f.metadata['spec'], name=prefix + f.name)
                 for f in dataclasses.fields(cls) if 'spec' in f.metadata)


def arrays_of(cls: Any) -> tuple[ArraySpec, ...]:
    """The :class:`ArraySpec` of every array field of ``cls`` (``metadata={'array': ...}``)."""
    return tuple(f.metadata['array'] for f in dataclasses.fields(cls) if 'array' in f.metadata)


def known_fields(cls: Any, values: Mapping[str, Any]) -> dict[str, Any]:
    """The items of ``values`` that are fields of the dataclass ``cls`` (others are ignored)."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in names}


def check_fields(obj: Any) -> None:
    """Validate (and convert) every :func:`param` and array field of a frozen dataclass, in
    place. Call it from ``__post_init__``; raises :class:`ParameterError` naming the parameter.
    """
    for spec in (*specs_of(type(obj)), *arrays_of(type(obj))):
        object.__setattr__(obj, spec.name, spec.check(getattr(obj, spec.name)))


def check_range(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
    """Validate one scalar: finite, numeric and within ``[lo, hi]`` (or ``(lo, hi]``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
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
    default: tuple[float, ...] = ()
    kind = tuple
    choices: tuple[str, ...] = ()
    lo_open = False

    @property
    def lo(self) -> float:
        return -self.bound

    @property
    def hi(self) -> float:
        return self.bound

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

    def describe(self) -> str:
        return f'{self.description} [{self.unit}]' if self.unit else self.description


@dataclass(frozen=True)
class PhysicalParams:
    """All shared physical quantities (SI). Construct with keywords; values are validated.

    Each field is declared once, with its unit, description and range (:func:`param`); the
    nodes declare their ROS parameters from these (:data:`PHYSICAL_SPECS`).
    """

    sample_rate: float = param(500.0, 'Hz', 'driver sample rate', 1.0, 20000.0)
    torque_constant: float = param(30.2e-3, 'N*m/A', 'motor torque constant K_t', 0.0, 10.0,
                                   lo_open=True)
    rotor_inertia: float = param(3.35e-5, 'kg*m^2', 'J = J_1 + J_2, rotor plus magnet', 0.0,
                                 1.0, lo_open=True)
    viscous_friction: float = param(2.0e-6, 'N*m*s', 'motor viscous friction B', 0.0, 1.0)
    winding_resistance: float = param(0.3, 'ohm', 'winding resistance R', 0.0, 1e3,
                                      lo_open=True)
    winding_inductance: float = param(0.08e-3, 'H', 'winding inductance L', 0.0, 1.0,
                                      lo_open=True)
    rpm_moment: float = param(22.0, 'A*m^2', 'dipole moment |M| of the rotating magnet', 0.0,
                              1e4, lo_open=True)
    umd_moment: float = param(0.9, 'A*m^2', 'dipole moment |m| of the roller', 0.0, 1e3,
                              lo_open=True)
    umd_radius: float = param(6.0e-3, 'm', 'roller radius', 0.0, 0.1, lo_open=True)
    fluid_viscosity: float = param(0.97, 'Pa*s', 'dynamic viscosity eta of the fluid', 0.0,
                                   1e3, lo_open=True)
    slip_factor: float = param(1.76e-4, 'm/rad', 'a in v = a*omega_roller', 0.0, 0.1,
                               lo_open=True)
    film_thickness: float = param(10e-6, 'm', 'fluid film between roller and wall, delta of '
                                  'eqs. 13/16 (extension)', 0.0, 0.1, lo_open=True)
    gap: float = param(0.12, 'm', 'known gap p_z between magnet centre and line of travel',
                       0.0, 1.0, lo_open=True)
    umd_initial_position: float = param(0.0, 'm', 'p_y at start, where it is known', -1.0,
                                        1.0)
    observer_cutoff: float = param(50.0, 'rad/s', 'DOB cut-off frequency g', 0.0, 1e5,
                                   lo_open=True)
    coulomb_friction: float = param(0.0, 'N*m', 'Coulomb friction T_c, the mean of both '
                                    'directions (extension)', 0.0, 1.0)
    coulomb_friction_asymmetry: float = param(0.0, 'N*m', 'half the difference T_c+ - T_c- of '
                                              'the two directions (extension)', -1.0, 1.0)
    cogging_harmonics: tuple[float, ...] = field(default=(), metadata={'array': ArraySpec(
        'cogging_harmonics', 'N*m', 'cogging and ripple torque against the encoder angle, '
        '[a1, b1, a2, b2, ...] of sum a_k cos(k theta) + b_k sin(k theta) (extension)', 1.0,
        2 * 64, 2)})
    torque_ripple_harmonics: tuple[float, ...] = field(default=(), metadata={'array': ArraySpec(
        'torque_ripple_harmonics', '-', 'relative torque ripple against the encoder angle: the '
        'shaft torque is K_t I (1 + r(theta)), [c1, d1, c2, d2, ...] of r = sum c_k cos(k '
        'theta) + d_k sin(k theta) (extension)', 0.5, 2 * 64, 2)})
    speed_residual_table: tuple[float, ...] = field(default=(), metadata={'array': ArraySpec(
        'speed_residual_table', 'rad/s, N*m', "the observer's 2 theta residual at constant "
        'speeds, measured without the roller: [W1, a1, b1, W2, a2, b2, ...]; while the '
        "observer's smoothed speed is within 5 % of W_i it subtracts a_i cos(2 theta) + b_i "
        'sin(2 theta) from its output (extension; umd_calibrate --residual-speeds)', 1e3,
        3 * 64, 3)})
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        check_fields(self)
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


#: The shared physical parameters, as every node declares them.
PHYSICAL_SPECS: tuple[ParamSpec, ...] = specs_of(PhysicalParams)
#: Array-valued shared parameters (declared with :func:`msg_defs.ros_io.declare_array_specs`).
ARRAY_SPECS: tuple[ArraySpec, ...] = arrays_of(PhysicalParams)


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
