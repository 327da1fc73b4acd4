"""Point-dipole magnetics (thesis eqs. 1-4) and near-wall drag (eqs. 12-16), vectorised.

All functions broadcast over leading dimensions: vectors have shape ``(..., 3)`` in the
``rpm_base`` frame, SI units throughout (m, A*m^2, T, N, N*m).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    'MU0_4PI', 'dipole_field', 'dipole_force', 'torque_on_dipole', 'coupling',
    'rpm_dipole', 'umd_dipole', 'rotational_drag', 'wall_factors', 'field_angle',
]

MU0_4PI = 1e-7  #: mu_0 / (4 pi) in T*m/A

Array = NDArray[np.float64]


def dipole_field(r: ArrayLike, moment: ArrayLike) -> Array:
    """Field of a point dipole (eq. 1).

    Parameters
    ----------
    r : array_like, shape (..., 3), m
        Observation point relative to the dipole.
    moment : array_like, shape (..., 3), A*m^2
        Dipole moment.

    Returns
    -------
    B : ndarray, shape (..., 3), T
    """
    r = np.asarray(r, dtype=float)
    mo = np.asarray(moment, dtype=float)
    r2 = np.sum(r * r, axis=-1, keepdims=True)
    rn = np.sqrt(r2)
    rdm = np.sum(r * mo, axis=-1, keepdims=True)
    return MU0_4PI * (3.0 * r * rdm / (r2 * r2 * rn) - mo / (r2 * rn))


def dipole_force(r: ArrayLike, source: ArrayLike, moment: ArrayLike) -> Array:
    """Force on dipole ``moment`` at ``r`` in the field of dipole ``source`` at the origin (eq. 2).

    F = 3 mu0 / (4 pi |r|^4) (M m^T + m M^T + (m^T Z M) I) r_hat, with Z = I - 5 r_hat r_hat^T.

    Returns
    -------
    F : ndarray, shape (..., 3), N
    """
    r = np.asarray(r, dtype=float)
    big = np.asarray(source, dtype=float)
    m = np.asarray(moment, dtype=float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    u = r / rn
    mu = np.sum(m * u, axis=-1, keepdims=True)
    bu = np.sum(big * u, axis=-1, keepdims=True)
    mb = np.sum(m * big, axis=-1, keepdims=True)
    return 3.0 * MU0_4PI / rn**4 * (big * mu + m * bu + (mb - 5.0 * mu * bu) * u)


def torque_on_dipole(moment: ArrayLike, field: ArrayLike) -> Array:
    """Torque m x B on a dipole in a field (eq. 3), shape (..., 3), N*m."""
    return np.cross(np.asarray(moment, dtype=float), np.asarray(field, dtype=float))


def coupling(p: ArrayLike, big: ArrayLike, m: ArrayLike) -> tuple[Array, Array, Array]:
    """Full dipole-dipole coupling between the magnet ``big`` at the origin and roller ``m`` at p.

    Returns
    -------
    T_umd : ndarray, shape (..., 3), N*m
        Torque on the roller, m x B_M(p).
    T_rpm : ndarray, shape (..., 3), N*m
        Torque on the magnet, M x B_m(-p) (``shared/PHYSICS.md`` §1; not -T_umd).
    F_umd : ndarray, shape (..., 3), N
        Force on the roller. T_rpm + T_umd + p x F_umd = 0.
    """
    p = np.asarray(p, dtype=float)
    t_umd = torque_on_dipole(m, dipole_field(p, big))
    t_rpm = torque_on_dipole(big, dipole_field(-p, m))
    f_umd = dipole_force(p, big, m)
    return t_umd, t_rpm, f_umd


def rpm_dipole(theta: ArrayLike, moment: float) -> Array:
    """Magnet dipole M = |M| (0, cos theta, sin theta), shape (..., 3)."""
    th = np.asarray(theta, dtype=float)
    return moment * np.stack([np.zeros_like(th), np.cos(th), np.sin(th)], axis=-1)


umd_dipole = rpm_dipole  #: the roller's moment uses the same convention with its angle psi


def field_angle(b: ArrayLike) -> Array:
    """Angle of a field's projection on the y-z plane, atan2(B_z, B_y), rad."""
    b = np.asarray(b, dtype=float)
    return np.arctan2(b[..., 2], b[..., 1])


def wall_factors(film_thickness: float, radius: float) -> tuple[float, float, float, float]:
    """Near-wall factors (f_t, f_r, T_t, T_r) of eqs. 13 and 16 for a gap delta/R.

    These are the Goldman-Cox-Brenner lubrication asymptotics as printed in the thesis; their
    sign convention makes the translational and rotational self-terms negative (resistive).
    """
    ln = math.log(film_thickness / radius)
    f_t = 8.0 / 15.0 * ln - 0.959
    f_r = -2.0 / 15.0 * ln - 0.253
    t_t = -1.0 / 10.0 * ln - 0.189
    t_r = 2.0 / 5.0 * ln - 0.3817
    return f_t, f_r, t_t, t_r


def rotational_drag(*, viscosity: float, radius: float, film_thickness: float,
                    slip_factor: float) -> float:
    """Rotational drag coefficient c_r (N*m*s/rad) of a rolling sphere near a wall.

    From eq. 15, T_d = 8 pi eta R^2 (T_t v + T_r R omega), with the rolling kinematics
    v = -a omega (``INTERFACE.md``): c_r = 8 pi eta R^3 |T_r - T_t a / R|. The translational
    coupling term is small (a = 0.03 R for the thesis roller) but kept.
    """
    _, _, t_t, t_r = wall_factors(film_thickness, radius)
    c = 8.0 * math.pi * viscosity * radius**3 * abs(t_r - t_t * slip_factor / radius)
    return c
