"""The localizer's configuration, declared once for the node and for re-estimation (pure).

:data:`LOCALIZER_SPECS` is every parameter the ``umd_localizer`` node declares: the shared
physical parameters, ``estimator``, ``mode``, ``joint_name``, ``stall_timeout`` and each
estimator's options namespaced by its name (``ekf.block``, ``ekf.current_noise``,
``thesis.span``, ...). :class:`LocalizerSettings` holds validated values and builds the
estimator; ``umd_reestimate`` reads a parameter file into the same class.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, PhysicalParams, specs_of
from msg_defs.topics import JOINT_NAME
from umd_localizer.base import Localizer
from umd_physics.magnet_track import POSE_TIMEOUT
from umd_localizer.registry import BASES, ESTIMATORS, OPTIONS, default_estimator, make_estimator

__all__ = ['LOCALIZER_SPECS', 'LocalizerSettings', 'localizer_specs', 'flatten']

MODES = ('1d', '2d')
_PHYS = tuple(s.name for s in PHYSICAL_SPECS)


def localizer_specs() -> tuple[ParamSpec, ...]:
    """Every parameter of the localizer (estimators registered so far included)."""
    return (
        *PHYSICAL_SPECS,
        ParamSpec('estimator', default_estimator(), '', f'estimator: {" | ".join(ESTIMATORS)}'),
        ParamSpec('mode', '1d', '', "estimated coordinates: '1d' (p_y) or '2d' (p_y, p_z)",
                  choices=MODES),
        ParamSpec('joint_name', JOINT_NAME, '', 'joint name expected in rpm/joint_states'),
        ParamSpec('stall_timeout', 0.15, 's', 'no valid input for this long is a stall', 0.0,
                  60.0, True),
        ParamSpec('pose_timeout', POSE_TIMEOUT, 's', 'a carried magnet: rpm/pose older than this '
                  'at a sample is stale (estimate_state STALLED)', 0.0, 60.0, True),
        *(s for name, cls in OPTIONS.items() for s in specs_of(cls, name + '.')),
    )


LOCALIZER_SPECS: tuple[ParamSpec, ...] = localizer_specs()


def flatten(values: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested parameter mappings (``ekf: {block: 5}`` in YAML) as flat names (``ekf.block``)."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f'{prefix}{k}.'))
        else:
            out[prefix + str(k)] = v
    return out


@dataclass(frozen=True)
class LocalizerSettings:
    """Validated localizer parameters. Build with :meth:`from_values`."""

    params: PhysicalParams = field(default_factory=PhysicalParams)
    estimator: str = field(default_factory=default_estimator)
    mode: str = '1d'
    joint_name: str = JOINT_NAME
    stall_timeout: float = 0.15
    pose_timeout: float = POSE_TIMEOUT
    #: every validated value by parameter name, the estimators' options included
    values: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> LocalizerSettings:
        """From parameter values by name (nested or flat); missing ones take their defaults,
        unknown ones are ignored. Raises :class:`ParameterError` naming a bad one."""
        flat = flatten(values)
        vals = {s.name: s.check(flat[s.name]) if s.name in flat else s.default
                for s in localizer_specs()}
        jn = vals['joint_name']
        if not isinstance(jn, str) or not jn:
            msg = f'parameter joint_name must be a non-empty string, got {jn!r}'
            raise ParameterError(msg)
        if vals['estimator'] not in ESTIMATORS:
            msg = f'parameter estimator = {vals["estimator"]!r} is not one of {sorted(ESTIMATORS)}'
            raise ParameterError(msg)
        return cls(params=PhysicalParams(**{k: vals[k] for k in _PHYS}),
                   estimator=vals['estimator'], mode=vals['mode'], joint_name=jn,
                   stall_timeout=vals['stall_timeout'], pose_timeout=vals['pose_timeout'],
                   values=vals)

    @property
    def p0(self) -> NDArray[np.float64]:
        """The prior's centre (0, umd_initial_position, -gap), m: the position reported
        before the first estimate."""
        return np.array([0.0, self.params.umd_initial_position, -self.params.gap])

    def changed(self, changes: Mapping[str, Any]) -> LocalizerSettings:
        """These settings with ``changes`` applied (validated)."""
        return self.from_values({**self.values, **changes})

    def estimator_options(self) -> dict[str, Any]:
        """The keyword options for :func:`make_estimator`: the mode and this estimator's
        namespaced options."""
        out: dict[str, Any] = {'mode': self.mode}
        for name in (BASES.get(self.estimator), self.estimator):
            if name is None:
                continue
            pre = name + '.'
            out.update({k[len(pre):]: v for k, v in self.values.items() if k.startswith(pre)})
        return out

    def rebuilds(self, old: LocalizerSettings) -> bool:
        """Whether going from ``old`` to these settings needs a new estimator."""
        return (self.params != old.params or self.estimator != old.estimator
                or self.estimator_options() != old.estimator_options())

    def build(self, n: int = 1, **physical: Any) -> Localizer:
        """The estimator for ``n`` cells; ``physical`` overrides parameters (e.g. the start)."""
        params = dataclasses.replace(self.params, **physical) if physical else self.params
        try:
            return make_estimator(self.estimator, params, n, **self.estimator_options())
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ParameterError):
                raise
            msg = f'parameter estimator = {self.estimator!r} cannot be built: {exc}'
            raise ParameterError(msg) from exc
