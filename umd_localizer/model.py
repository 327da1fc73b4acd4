"""Measurement model shared by the estimators: the torque the motor feels for a roller at p.

Pure numpy, broadcasting over leading dimensions. Angles in rad, positions (..., 3) in m.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from umd_physics import dipole
from umd_physics.dipole import MU0_4PI

__all__ = ['field_yz', 'field_rate', 'roller_angle', 'load_torque']

Array = NDArray[np.float64]


def field_yz(theta: ArrayLike, p: ArrayLike, rpm_moment: float
             ) -> tuple[Array, Array, Array, Array]:
    """Field of the magnet at the roller, and its derivative with respect to theta.

    Returns (B_y, B_z, dB_y/dtheta, dB_z/dtheta), each broadcast to the common shape, T.
    """
    th = np.asarray(theta, dtype=float)
    p = np.asarray(p, dtype=float)
    ry, rz = p[..., 1], p[..., 2]
    r2 = np.sum(p * p, axis=-1)
    inv3 = 1.0 / (r2 * np.sqrt(r2))
    inv5 = inv3 / r2
    c, s = np.cos(th), np.sin(th)
    k = MU0_4PI * rpm_moment
    by, bz = dipole.field_yz(c, s, ry, rz, inv3, inv5)
    dby, dbz = dipole.field_yz(-s, c, ry, rz, inv3, inv5)   # d/dtheta: the moment turned 90 deg
    return k * by, k * bz, k * dby, k * dbz


def field_rate(by: ArrayLike, bz: ArrayLike, dby: ArrayLike, dbz: ArrayLike) -> Array:
    """d(beta)/d(theta) of the field angle beta = atan2(B_z, B_y)."""
    by, bz = np.asarray(by), np.asarray(bz)
    return (by * np.asarray(dbz) - bz * np.asarray(dby)) / (by * by + bz * bz)


def roller_angle(theta: ArrayLike, omega: ArrayLike, p: ArrayLike, *, rpm_moment: float,
                 umd_moment: float, drag: float, lag: str = 'quasistatic') -> Array:
    """Quasi-static roller angle psi: the field angle minus the viscous lag.

    ``lag='quasistatic'``: sin(phi) = c_r dbeta/dt / (m |B|), with the field's true, non-uniform
    angular rate dbeta/dt = dbeta/dtheta * Omega (``docs/physics.md`` §3).
    ``lag='thesis'``: eq. 4, sin(phi) = c_r |Omega| / (m |B|) (uniform rotation assumed).
    ``lag='none'``: psi = beta.
    """
    by, bz, dby, dbz = field_yz(theta, p, rpm_moment)
    beta = np.arctan2(bz, by)
    if lag == 'none':
        return beta
    bmag = np.sqrt(by * by + bz * bz)
    w = np.asarray(omega, dtype=float)
    if lag == 'thesis':
        rate = np.abs(w) * np.sign(field_rate(by, bz, dby, dbz) * w)
    else:
        rate = field_rate(by, bz, dby, dbz) * w
    x = np.clip(drag * rate / (umd_moment * bmag), -1.0, 1.0)
    return beta - np.arcsin(x)


def load_torque(theta: ArrayLike, p: ArrayLike, psi: ArrayLike, *, rpm_moment: float,
                umd_moment: float) -> Array:
    """Load torque on the motor shaft from the roller, T_dis = -(M x B_m(-p))_x, N*m."""
    th = np.asarray(theta, dtype=float)
    p = np.asarray(p, dtype=float)
    ps = np.asarray(psi, dtype=float)
    ry, rz = p[..., 1], p[..., 2]
    r2 = np.sum(p * p, axis=-1)
    inv3 = 1.0 / (r2 * np.sqrt(r2))
    inv5 = inv3 / r2
    uy, uz = umd_moment * np.cos(ps), umd_moment * np.sin(ps)
    my_, mz_ = rpm_moment * np.cos(th), rpm_moment * np.sin(th)
    cy, cz = dipole.field_yz(uy, uz, ry, rz, inv3, inv5)      # the roller's field at the magnet
    cy, cz = MU0_4PI * cy, MU0_4PI * cz
    return -(my_ * cz - mz_ * cy)
