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

The speed residual (shared parameter ``speed_residual_table``, measured by ``umd_calibrate
--residual-speeds``): what the compensated observer still outputs at 2 theta without the roller,
at a constant speed W and direction. One cogging map fitted over all speeds leaves a part that
depends on the speed and its sign (the identified map's own error, and the encoder's
quantisation, which at a whole number of counts per sample is a fixed pattern against the
angle); at 2 theta it falls on the roller's carrier. While the observer's speed, smoothed with
:data:`RESIDUAL_SMOOTHING`, is within :data:`RESIDUAL_TOLERANCE` of a table speed, the
observer subtracts that entry's a cos 2 theta + b sin 2 theta from its output; elsewhere
nothing (the residual is only known where it was measured).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import ARRAY_SPECS, PHYSICAL_SPECS
from umd_physics.friction import friction_torque, ripple_factor
from umd_physics.qfilter import q_coefficient, q_filter

__all__ = ['DobConfig', 'DisturbanceObserver', 'CellObservers', 'q_recursion', 'observer_input',
           'speed_residual', 'smoothed_speed', 'RESIDUAL_SMOOTHING', 'RESIDUAL_TOLERANCE']

_SPECS = {s.name: s for s in (*PHYSICAL_SPECS, *ARRAY_SPECS)}

Array = NDArray[np.float64]

#: s, the time constant of the smoothed |speed| that selects a speed-residual entry
RESIDUAL_SMOOTHING = 0.1
#: an entry applies while the smoothed speed is within this fraction of its speed
RESIDUAL_TOLERANCE = 0.05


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
    speed_residual_table: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        # the ranges are the shared parameters' own (declared once, in msg_defs.params)
        for f in fields(self):
            object.__setattr__(self, f.name, _SPECS[f.name].check(getattr(self, f.name)))
        tab = self.speed_residual_table
        w, ab = self.residual_speeds, np.asarray(tab[1::3] + tab[2::3])
        if np.any(w == 0.0) or len(set(w.tolist())) != w.size or np.any(np.abs(ab) > 1.0):
            msg = (f'parameter speed_residual_table = {list(self.speed_residual_table)} needs '
                   'distinct non-zero speeds W_i (rad/s) and |a_i|, |b_i| <= 1 N*m')
            raise ParameterError(msg)
        tol = RESIDUAL_TOLERANCE
        for i, wi in enumerate(w):
            for wj in w[i + 1:]:
                if abs(wi - wj) <= tol * (abs(wi) + abs(wj)):
                    msg = (f'parameter speed_residual_table: speeds {wi:g} and {wj:g} rad/s '
                           f'overlap (each entry applies within {tol:.0%} of its speed)')
                    raise ParameterError(msg)
        if abs(self.coulomb_friction_asymmetry) > self.coulomb_friction:
            msg = (f'parameter coulomb_friction_asymmetry = {self.coulomb_friction_asymmetry} '
                   f'must not exceed coulomb_friction = {self.coulomb_friction} in magnitude')
            raise ParameterError(msg)

    @property
    def residual_speeds(self) -> Array:
        """The speed-residual table's speeds W_i, rad/s (signed)."""
        return np.asarray(self.speed_residual_table[0::3], dtype=float)

    @property
    def subtracts_friction(self) -> bool:
        """True when the observer subtracts any friction or cogging."""
        return bool(self.coulomb_friction or self.coulomb_friction_asymmetry
                    or self.cogging_harmonics)

    @property
    def compensates(self) -> bool:
        """True when the observer corrects the drive at all: friction, cogging, ripple or the
        speed residual."""
        return (self.subtracts_friction or bool(self.torque_ripple_harmonics)
                or bool(self.speed_residual_table))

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
                   torque_ripple_harmonics=tuple(getattr(prm, 'torque_ripple_harmonics', ())),
                   speed_residual_table=tuple(getattr(prm, 'speed_residual_table', ())))


def observer_input(cfg: DobConfig, effort: ArrayLike, omega: Array, theta: ArrayLike | None,
                   jg: float | Array, b: float | Array) -> Array:
    """The Q-filter's input K_t I (1 + r) - B Omega - T_f(Omega, theta) + J g Omega, N*m (the
    one definition, for the recursive, the offline and the stream's vectorised observer)."""
    u = cfg.shaft_torque(effort, theta) - b * omega + jg * omega
    if cfg.subtracts_friction:
        u = u - cfg.friction(omega, theta)
    return u


def smoothed_speed(omega: ArrayLike, h: float) -> Array:
    """The speed that selects a speed-residual entry (rad/s, shape (..., k)): |``omega``|
    through the first-order low-pass of time constant :data:`RESIDUAL_SMOOTHING`, started at
    its first sample (:func:`q_recursion` per sequence), at the sample period ``h`` s, with
    the sign of ``omega`` itself. Smoothing the magnitude, not the velocity, lets it return
    within the tolerance soon after a reversal, and the long time constant keeps the
    quantised velocity's pattern (which is fixed against the angle) out of the selection."""
    w = np.asarray(omega, dtype=float)
    a = float(np.exp(-h / RESIDUAL_SMOOTHING))
    mag = np.abs(w)
    if w.ndim == 1:
        m = q_recursion(mag, a)
    else:
        m = np.stack([q_recursion(row, a) for row in mag.reshape(-1, w.shape[-1])]
                     ).reshape(w.shape)
    return np.copysign(m, w)


def speed_residual(cfg: DobConfig, wbar: ArrayLike, theta: ArrayLike | None) -> Array:
    """a_i cos 2 theta + b_i sin 2 theta of the entry whose speed W_i is within
    :data:`RESIDUAL_TOLERANCE` of the smoothed speed ``wbar`` (rad/s), else 0; N*m, the shape of
    ``wbar`` (the one definition, for the recursive, offline and stream observers)."""
    wb = np.asarray(wbar, dtype=float)
    if not cfg.speed_residual_table:
        return np.zeros(wb.shape)
    if theta is None:
        msg = ('the observer subtracts a speed residual (speed_residual_table) but got no '
               'angle theta')
        raise ParameterError(msg)
    tab = np.asarray(cfg.speed_residual_table, dtype=float).reshape(-1, 3)
    i = np.argmin(np.abs(wb[..., None] - tab[:, 0]), axis=-1)
    w_i = tab[i, 0]
    th2 = 2.0 * np.asarray(theta, dtype=float)
    r = tab[i, 1] * np.cos(th2) + tab[i, 2] * np.sin(th2)
    return np.where(np.abs(wb - w_i) <= RESIDUAL_TOLERANCE * np.abs(w_i), r, 0.0)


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
        self._wbar = np.zeros(self.n)
        self._init = False

    def update(self, effort: ArrayLike, omega: ArrayLike, h: float | None = None,
               theta: ArrayLike | None = None) -> Array:
        c = self.cfg
        w = np.asarray(omega, dtype=float)
        jg = self._jg
        u = observer_input(c, effort, w, theta, jg, self._b)
        hh = h if h is not None else 1.0 / c.sample_rate
        if not self._init:
            self._y = np.broadcast_to(u, (self.n,)).astype(float)
            self._wbar = np.abs(np.broadcast_to(w, (self.n,))).astype(float)
            self._init = True
        else:
            a = q_coefficient(c.observer_cutoff, hh)
            self._y = a * self._y + (1.0 - a) * u
            if c.speed_residual_table:
                s = float(np.exp(-hh / RESIDUAL_SMOOTHING))
                self._wbar = s * self._wbar + (1.0 - s) * np.abs(w)
        if c.speed_residual_table:
            return self._y - jg * w - speed_residual(c, np.copysign(self._wbar, w), theta)
        return self._y - jg * w

    def run(self, effort: ArrayLike, omega: ArrayLike, theta: ArrayLike | None = None) -> Array:
        """Offline: T_est for whole sequences, shape (..., k), at the nominal sample period."""
        c = self.cfg
        w = np.asarray(omega, dtype=float)
        jg, b = self._jg, self._b
        if isinstance(jg, np.ndarray):                 # per cell: (n, k) sequences
            jg, b = jg[:, None], np.asarray(b)[:, None]
        u = observer_input(c, effort, w, theta, jg, b)
        out = q_filter(u, g=c.observer_cutoff, h=1.0 / c.sample_rate) - jg * w
        if c.speed_residual_table:
            wb = smoothed_speed(np.broadcast_to(w, out.shape), 1.0 / c.sample_rate)
            th = None if theta is None else np.broadcast_to(np.asarray(theta), out.shape)
            out = out - speed_residual(c, wb, th)
        return out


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
