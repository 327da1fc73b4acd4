"""Step-out frequency of a roller below a rotating dipole (pure numpy).

The roller turns about x, overdamped (``docs/physics.md`` §3, §5):

    c_r dpsi/dt = m |B(theta)| sin(beta(theta) - psi),

where beta and |B| are the angle and magnitude of the magnet's field at the roller. The field of
a rotating dipole turns NON-uniformly: with phi the angle between M and the direction p_hat of
the roller (in the magnet's rotation plane),

    |B| = B0 g(phi),  g = sqrt(1 + 3 cos^2 phi),  B0 = mu0/(4 pi) |M| / |p|^3,
    dbeta/dphi = -2 / g^2,

so the field is weakest (B0) exactly where it turns fastest (2 Omega), and strongest (2 B0)
where it turns slowest (Omega/2). Eq. 4's Omega_c = m B / (kappa eta V) assumes a uniform
rotation and does not apply.

Non-dimensionalising time by the magnet angle, the lag chi = beta - psi obeys

    dchi/dphi = -2/g^2 - (g / eps) sin(chi),   eps = c_r Omega / (m B0),

one equation with the single parameter eps. A phase-locked (periodic) solution exists for
eps <= EPS_C, a universal constant found here by bisection on a Poincare map (1.4462; the
quasi-static bound, lag <= 90 deg at every instant, would give only 0.5: the roller falls
behind where the field is weak and fast and catches up where it is strong and slow). Hence,
exactly within the overdamped point-dipole model with p in the magnet's rotation plane (p_x = 0),

    Omega_c(p) = EPS_C m mu0/(4 pi) |M| / (c_r |p|^3),

which is the cheap run-time formula (:class:`StepoutModel`). :func:`stepout_frequency_numeric`
integrates the full geometry directly (bisection on Omega) and is used to validate the scaling;
``test/test_controller.py`` checks both against the batched simulator's pole slips.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from umd_physics.dipole import MU0_4PI, field_yz
from umd_physics.drag import rotational_drag

__all__ = ['EPS_C', 'critical_ratio', 'phase_locked', 'StepoutModel',
           'stepout_frequency_numeric', 'eq4_stepout_frequency']

Array = NDArray[np.float64]


def _lag_map(eps: float, chi0: Array, *, steps: int) -> Array:
    """Lag after one field half-period (phi: 0 -> pi) from chi0 (lifted, not wrapped), RK4."""
    h = math.pi / steps
    inv = 1.0 / eps

    def f(phi: float, chi: Array) -> Array:
        c2 = math.cos(phi) ** 2
        g2 = 1.0 + 3.0 * c2
        return -2.0 / g2 - math.sqrt(g2) * inv * np.sin(chi)

    chi = chi0.copy()
    phi = 0.0
    for _ in range(steps):
        k1 = f(phi, chi)
        k2 = f(phi + 0.5 * h, chi + 0.5 * h * k1)
        k3 = f(phi + 0.5 * h, chi + 0.5 * h * k2)
        k4 = f(phi + h, chi + h * k3)
        chi = chi + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        phi += h
    return chi


def phase_locked(eps: float, *, grid: int = 96, steps: int = 800) -> bool:
    """True if the lag equation with parameter ``eps`` has a periodic (phase-locked) solution.

    The displacement D(chi0) = P(chi0) - chi0 of the half-period Poincare map P is 2 pi
    periodic in chi0; a fixed point (a locked orbit) exists iff D changes sign (or touches 0).
    """
    if eps <= 0.0:
        return True
    chi0 = np.linspace(-math.pi, math.pi, grid, endpoint=False)
    d = _lag_map(eps, chi0, steps=steps) - chi0
    return bool(d.max() >= 0.0 >= d.min())


@functools.lru_cache(maxsize=8)
def critical_ratio(*, tol: float = 1e-5, grid: int = 96, steps: int = 800) -> float:
    """EPS_C: the largest eps = c_r Omega / (m B0) with a phase-locked solution (bisection)."""
    lo, hi = 0.5, 2.0          # 0.5 is the quasi-static bound, always locked
    if not phase_locked(lo, grid=grid, steps=steps) or phase_locked(hi, grid=grid, steps=steps):
        msg = 'step-out bisection bracket [0.5, 2] is not valid'
        raise ParameterError(msg)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if phase_locked(mid, grid=grid, steps=steps):
            lo = mid
        else:
            hi = mid
    return lo


#: c_r Omega_c / (m B0), computed once by :func:`critical_ratio` (1.44622 to 1e-5)
EPS_C = 1.44622


def _drag(prm: PhysicalParams) -> float:
    return rotational_drag(viscosity=prm.fluid_viscosity, radius=prm.umd_radius,
                           film_thickness=prm.film_thickness, slip_factor=prm.slip_factor)


@dataclass(frozen=True)
class StepoutModel:
    """Omega_c(p) = coefficient / |p|^3 for one set of physical parameters.

    Parameters
    ----------
    rpm_moment, umd_moment : float, A*m^2
    drag : float, N*m*s/rad
        Rotational drag c_r of the roller (``umd_physics.drag.rotational_drag``).
    eps_c : float
        Critical ratio (default :data:`EPS_C`).
    """

    rpm_moment: float
    umd_moment: float
    drag: float
    eps_c: float = EPS_C

    @classmethod
    def from_params(cls, prm: PhysicalParams, *, eps_c: float | None = None) -> StepoutModel:
        return cls(rpm_moment=prm.rpm_moment, umd_moment=prm.umd_moment, drag=_drag(prm),
                   eps_c=EPS_C if eps_c is None else eps_c)

    @property
    def coefficient(self) -> float:
        """Omega_c |p|^3 in rad/s * m^3."""
        return self.eps_c * self.umd_moment * MU0_4PI * self.rpm_moment / self.drag

    def omega_c(self, distance: ArrayLike) -> Array:
        """Step-out frequency (rad/s) of the magnet at the roller distance |p| (m), any shape."""
        d = np.asarray(distance, dtype=float)
        return self.coefficient / d**3

    def omega_c_at(self, p: ArrayLike) -> Array:
        """Step-out frequency (rad/s) for roller positions p, shape (..., 3) -> (...)."""
        p = np.asarray(p, dtype=float)
        return self.omega_c(np.linalg.norm(p, axis=-1))

    def distance_for(self, omega: ArrayLike) -> Array:
        """The distance (m) at which Omega_c equals ``omega`` (rad/s)."""
        return (self.coefficient / np.asarray(omega, dtype=float)) ** (1.0 / 3.0)


def eq4_stepout_frequency(prm: PhysicalParams, distance: ArrayLike, *,
                          field: str = 'mean') -> Array:
    """The thesis's eq. 4, Omega_c = m B / (kappa eta V) with kappa = 6 (bulk drag), for reference.

    ``field``: 'min' (B0), 'max' (2 B0) or 'mean' (the turn-average of |B|, about 1.54 B0).
    """
    d = np.asarray(distance, dtype=float)
    b0 = MU0_4PI * prm.rpm_moment / d**3
    fac = {'min': 1.0, 'max': 2.0, 'mean': 1.5425}[field]
    kev = 6.0 * prm.fluid_viscosity * 4.0 / 3.0 * math.pi * prm.umd_radius**3
    return prm.umd_moment * fac * b0 / kev


def _locked_at(omega: float, p: Array, prm: PhysicalParams, c_r: float, *, turns: int,
               steps_per_turn: int) -> bool:
    """Direct integration of c_r dpsi/dt = (m x B_M(p))_x over ``turns`` magnet turns at Omega.

    Locked if, over the last turn, the roller's net rotation is one full turn (no pole slip).
    """
    h = 2.0 * math.pi / omega / steps_per_turn
    k = MU0_4PI * prm.rpm_moment
    ry, rz = float(p[1]), float(p[2])
    r2 = ry * ry + rz * rz
    inv3 = 1.0 / (r2 * math.sqrt(r2))
    inv5 = inv3 / r2
    m = prm.umd_moment

    def rate(theta: float, psi: float) -> float:
        by, bz = field_yz(math.cos(theta), math.sin(theta), ry, rz, inv3, inv5)
        by, bz = k * by, k * bz
        return m * (math.cos(psi) * bz - math.sin(psi) * by) / c_r

    theta = 0.0
    by0, bz0 = field_yz(1.0, 0.0, ry, rz, inv3, inv5)
    psi = math.atan2(k * bz0, k * by0)
    psi_start_last = psi
    for turn in range(turns):
        if turn == turns - 1:
            psi_start_last = psi
        for _ in range(steps_per_turn):
            k1 = rate(theta, psi)
            k2 = rate(theta + 0.5 * h * omega, psi + 0.5 * h * k1)
            k3 = rate(theta + 0.5 * h * omega, psi + 0.5 * h * k2)
            k4 = rate(theta + h * omega, psi + h * k3)
            psi += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            theta += h * omega
    # the field turns by -2 pi per magnet turn; locked means the roller did too
    return abs((psi - psi_start_last) + 2.0 * math.pi) < 0.5 * math.pi


def stepout_frequency_numeric(p: ArrayLike, prm: PhysicalParams, *, rel_tol: float = 1e-3,
                              turns: int = 12, steps_per_turn: int = 800) -> float:
    """Step-out frequency (rad/s) by direct integration at the true geometry, bisection on Omega.

    Slow (pure Python); for validation of :class:`StepoutModel`, not for run time.
    """
    p = np.asarray(p, dtype=float)
    c_r = _drag(prm)
    est = StepoutModel.from_params(prm).omega_c_at(p)
    lo, hi = 0.3 * float(est), 3.0 * float(est)
    while hi - lo > rel_tol * lo:
        mid = 0.5 * (lo + hi)
        if _locked_at(mid, p, prm, c_r, turns=turns, steps_per_turn=steps_per_turn):
            lo = mid
        else:
            hi = mid
    return lo
