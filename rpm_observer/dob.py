"""Disturbance observer (thesis eq. 8), discretised exactly, batched over cells.

Continuous form, with the nominal plant J s + B (the viscous friction is part of the model, so
T_est estimates the load torque alone, ``docs/physics.md`` §4):

    T_est = g/(s+g) (K_t I - B Omega + J g Omega) - J g Omega

With an exact plant, T_est = Q(s) T_dis where Q(s) = g/(s+g). The Q-filter is discretised
exactly for an input held at its newest value over each sample interval,

    y_k = a y_{k-1} + (1 - a) u_k,   a = exp(-g h),

which is also the response a localizer must apply to its model torque to compare like with like
(:func:`q_filter`). The first sample initialises the filter at steady state (no start transient).

Friction and cogging compensation: with the identified Coulomb friction and cogging map
(:mod:`umd_physics.friction`, shared parameters ``coulomb_friction``,
``coulomb_friction_asymmetry``, ``cogging_harmonics``) the observer input becomes
K_t I - B Omega - T_f(Omega, theta) + J g Omega, so T_est estimates Q(s) of the load torque
alone, the roller's coupling. A motor whose torque constant ripples with the angle delivers
K_t I (1 + r(theta)) (shared parameter ``torque_ripple_harmonics``, relative); the observer
then takes that as the shaft torque. With those parameters at zero / empty nothing is
subtracted or corrected and the output is bit for bit what it was without them.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import ARRAY_SPECS, PHYSICAL_SPECS
from umd_physics.friction import friction_torque, ripple_factor
from umd_physics.qfilter import q_coefficient, q_filter

__all__ = ['DobConfig', 'DisturbanceObserver', 'CellObservers', 'q_recursion', 'observer_input']

_SPECS = {s.name: s for s in (*PHYSICAL_SPECS, *ARRAY_SPECS)}

Array = NDArray[np.float64]


def q_recursion(u: ArrayLike, a: float) -> Array:
    """The recursion of :meth:`DisturbanceObserver.update` over one sequence, bit for bit:
    y_0 = u_0 (the start at steady state), y_k = a y_{k-1} + (1 - a) u_k.

    A plain loop over Python floats: the same IEEE double operations as ``update``, ~0.17 us
    per sample, and nothing to import or compile (scipy.signal's ``lfilter`` takes ~0.7 s to
    import, a numba kernel ~0.5 s to load).
    """
    x = np.ascontiguousarray(u, dtype=float).tolist()
    if not x:
        return np.zeros(0)
    b = 1.0 - a
    y = x[0]
    out = [y] * len(x)
    for k in range(1, len(x)):
        y = a * y + b * x[k]
        out[k] = y
    return np.array(out)


@dataclass(frozen=True)
class DobConfig:
    """Observer parameters (shared names, SI).

    ``coulomb_friction`` (N*m), ``coulomb_friction_asymmetry`` (N*m) and ``cogging_harmonics``
    (flat ``[a1, b1, ...]``, N*m) are the identified friction the observer subtracts, and
    ``torque_ripple_harmonics`` (flat ``[c1, d1, ...]``, relative) the identified ripple of the
    torque constant it corrects the effort by; defaults: none.
    """

    torque_constant: float
    rotor_inertia: float
    viscous_friction: float
    observer_cutoff: float
    sample_rate: float
    coulomb_friction: float = 0.0
    coulomb_friction_asymmetry: float = 0.0
    cogging_harmonics: tuple[float, ...] = ()
    torque_ripple_harmonics: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        # the ranges are the shared parameters' own (declared once, in msg_defs.params)
        for f in fields(self):
            object.__setattr__(self, f.name, _SPECS[f.name].check(getattr(self, f.name)))
        if abs(self.coulomb_friction_asymmetry) > self.coulomb_friction:
            msg = (f'parameter coulomb_friction_asymmetry = {self.coulomb_friction_asymmetry} '
                   f'must not exceed coulomb_friction = {self.coulomb_friction} in magnitude')
            raise ParameterError(msg)

    @property
    def subtracts_friction(self) -> bool:
        """True when the observer subtracts any friction or cogging."""
        return bool(self.coulomb_friction or self.coulomb_friction_asymmetry
                    or self.cogging_harmonics)

    @property
    def compensates(self) -> bool:
        """True when the observer corrects the drive at all: friction, cogging or ripple."""
        return self.subtracts_friction or bool(self.torque_ripple_harmonics)

    def friction(self, omega: ArrayLike, theta: ArrayLike | None) -> Array:
        """T_f(Omega, theta), N*m, the identified friction and cogging the observer subtracts.

        ``theta`` (rad, the encoder angle) is needed when ``cogging_harmonics`` is set.
        """
        if self.cogging_harmonics and theta is None:
            msg = 'the observer compensates cogging (cogging_harmonics) but got no angle theta'
            raise ParameterError(msg)
        return friction_torque(omega, 0.0 if theta is None else theta,
                               coulomb=self.coulomb_friction,
                               asymmetry=self.coulomb_friction_asymmetry,
                               harmonics=self.cogging_harmonics)

    def shaft_torque(self, effort: ArrayLike, theta: ArrayLike | None) -> Array:
        """K_t I (1 + r(theta)), N*m: the effort corrected by the identified ripple (the
        effort itself, the same array, without one)."""
        tau = np.asarray(effort, dtype=float)
        if not self.torque_ripple_harmonics:
            return tau
        if theta is None:
            msg = ('the observer corrects torque ripple (torque_ripple_harmonics) but got no '
                   'angle theta')
            raise ParameterError(msg)
        return tau * ripple_factor(theta, self.torque_ripple_harmonics)

    @classmethod
    def from_params(cls, prm: object) -> DobConfig:
        """Take the shared fields from any object that has them (e.g. PhysicalParams); the
        friction fields default to none when ``prm`` does not have them."""
        kw = {k: float(getattr(prm, k)) for k in (
            'torque_constant', 'rotor_inertia', 'viscous_friction', 'observer_cutoff',
            'sample_rate')}
        return cls(**kw, coulomb_friction=float(getattr(prm, 'coulomb_friction', 0.0)),
                   coulomb_friction_asymmetry=float(getattr(prm, 'coulomb_friction_asymmetry',
                                                            0.0)),
                   cogging_harmonics=tuple(getattr(prm, 'cogging_harmonics', ())),
                   torque_ripple_harmonics=tuple(getattr(prm, 'torque_ripple_harmonics', ())))


def observer_input(cfg: DobConfig, effort: ArrayLike, omega: Array, theta: ArrayLike | None,
                   jg: float | Array, b: float | Array) -> Array:
    """The Q-filter's input K_t I (1 + r) - B Omega - T_f(Omega, theta) + J g Omega, N*m (the
    one definition, for the recursive, the offline and the stream's vectorised observer)."""
    u = cfg.shaft_torque(effort, theta) - b * omega + jg * omega
    if cfg.subtracts_friction:
        u = u - cfg.friction(omega, theta)
    return u


class DisturbanceObserver:
    """Recursive DOB over ``n`` cells.

    ``update(effort, omega)`` takes the shaft torque K_t I (N*m, the JointState effort) and the
    velocity (rad/s), shapes (n,), and returns T_est (N*m), shape (n,). The sample period is
    fixed at 1/sample_rate; pass ``h`` to :meth:`update` to use a measured period instead.
    ``theta`` (rad, shape (n,), the JointState position) is needed when the configuration
    compensates cogging or ripple.
    """

    def __init__(self, cfg: DobConfig, n: int = 1) -> None:
        self.cfg = cfg
        self.n = n
        # J g and B: the config's scalars, or per-cell arrays (:meth:`per_cell`)
        self._jg: float | Array = cfg.rotor_inertia * cfg.observer_cutoff
        self._b: float | Array = cfg.viscous_friction
        self.reset()

    @classmethod
    def per_cell(cls, cfgs: list[DobConfig]) -> DisturbanceObserver | None:
        """One observer for cells whose configurations differ at most in J and B (a batch of
        runs on one drive, a belief drawn per run), with J and B per cell; each cell's output
        is, bit for bit, that of its own observer. None when they differ in anything else."""
        if len({replace(c, rotor_inertia=1.0, viscous_friction=0.0) for c in cfgs}) != 1:
            return None
        dob = cls(cfgs[0], len(cfgs))
        if len(set(cfgs)) > 1:
            dob._jg = np.array([c.rotor_inertia * c.observer_cutoff for c in cfgs])
            dob._b = np.array([c.viscous_friction for c in cfgs])
        return dob

    def reset(self) -> None:
        """Forget the filter state; the next sample re-initialises it."""
        self._y = np.zeros(self.n)
        self._init = False

    def update(self, effort: ArrayLike, omega: ArrayLike, h: float | None = None,
               theta: ArrayLike | None = None) -> Array:
        c = self.cfg
        w = np.asarray(omega, dtype=float)
        jg = self._jg
        u = observer_input(c, effort, w, theta, jg, self._b)
        if not self._init:
            self._y = np.broadcast_to(u, (self.n,)).astype(float)
            self._init = True
        else:
            a = q_coefficient(c.observer_cutoff, h if h is not None else 1.0 / c.sample_rate)
            self._y = a * self._y + (1.0 - a) * u
        return self._y - jg * w

    def run(self, effort: ArrayLike, omega: ArrayLike, theta: ArrayLike | None = None) -> Array:
        """Offline: T_est for whole sequences, shape (..., k), at the nominal sample period."""
        c = self.cfg
        w = np.asarray(omega, dtype=float)
        jg, b = self._jg, self._b
        if isinstance(jg, np.ndarray):                 # per cell: (n, k) sequences
            jg, b = jg[:, None], np.asarray(b)[:, None]
        u = observer_input(c, effort, w, theta, jg, b)
        return q_filter(u, g=c.observer_cutoff, h=1.0 / c.sample_rate) - jg * w


class CellObservers:
    """One observer per cell, each with its own configuration (a batch of runs whose beliefs
    differ). Configurations that differ at most in J and B run as one vectorised observer
    (:meth:`DisturbanceObserver.per_cell`); otherwise cells with equal configurations share one
    batched :class:`DisturbanceObserver`. Each cell's output is its own observer's, bit for
    bit."""

    def __init__(self, cfgs: list[DobConfig]) -> None:
        self.n = len(cfgs)
        one = DisturbanceObserver.per_cell(cfgs)
        if one is not None:
            self._groups = [(np.arange(self.n), one)]
            return
        groups: dict[DobConfig, list[int]] = {}
        for i, c in enumerate(cfgs):
            groups.setdefault(c, []).append(i)
        self._groups = [(np.array(idx), DisturbanceObserver(c, len(idx)))
                        for c, idx in groups.items()]

    def update(self, effort: ArrayLike, omega: ArrayLike, h: float | None = None,
               theta: ArrayLike | None = None) -> Array:
        if len(self._groups) == 1:
            return self._groups[0][1].update(effort, omega, h=h, theta=theta)
        tau = np.broadcast_to(np.asarray(effort, dtype=float), (self.n,))
        w = np.broadcast_to(np.asarray(omega, dtype=float), (self.n,))
        th = (None if theta is None
              else np.broadcast_to(np.asarray(theta, dtype=float), (self.n,)))
        out = np.empty(self.n)
        for idx, dob in self._groups:
            out[idx] = dob.update(tau[idx], w[idx], h=h, theta=None if th is None else th[idx])
        return out
