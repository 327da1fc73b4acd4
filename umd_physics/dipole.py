"""Point-dipole magnetics (thesis eqs. 1-4), vectorised; the one place the dipole formulas live.

All functions broadcast over leading dimensions: vectors have shape ``(..., 3)`` in the
``rpm_base`` frame, SI units throughout (m, A*m^2, T, N, N*m).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    'MU0_4PI', 'dipole_field', 'dipole_force', 'torque_on_dipole', 'coupling',
    'rpm_dipole', 'umd_dipole', 'field_angle', 'coupling_x', 'field_lag', 'inverse_powers',
    'field_yz',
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
        Torque on the magnet, M x B_m(-p) (``docs/physics.md`` §1; not -T_umd).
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


def coupling_x(ry: Any, rz: Any, rx2: Any, theta: Any, psi: Any, kmm: Any,
               cos: Callable[[Any], Any], sin: Callable[[Any], Any],
               atan2: Callable[[Any, Any], Any], sqrt: Callable[[Any], Any]
               ) -> tuple[Any, Any, Any, Any, Any]:
    """Dipole-dipole coupling about x in angle form, for numpy arrays or plain floats.

    With both moments in the y-z plane (magnet at angle theta, roller at psi), r = p - p_act,
    rho^2 = r_y^2 + r_z^2, q = rho^2 / |r|^2 (1 on the y-z plane), alpha = atan2(r_z, r_y),
    a = theta - alpha, b = psi - alpha and K = mu0/4pi |M| |m| / |r|^3:

    * T_umd,x = (m x B_M(p))_x  = -K (3 q cos a sin b + sin(a - b))
    * T_rpm,x = (M x B_m(-p))_x =  K (sin(a - b) - 3 q cos b sin a)
    * m . B_M(p)                =  K (3 q cos a cos b - cos(a - b))

    the same quantities as :func:`coupling` (checked in test_model), in about a
    third of the numpy calls. The vector and the plain-float simulator paths both call this with
    their own ``cos``/``sin``/... so they run the same operations in the same order.

    Returns ``(T_umd, T_rpm, m.B, a, b, 3q)``; ``a``, ``b`` and ``3q`` feed :func:`field_lag`.
    """
    rho2 = ry * ry + rz * rz
    r2 = rho2 + rx2
    kk = kmm / (r2 * sqrt(r2))
    q3 = 3.0 * (rho2 / r2)
    alpha = atan2(rz, ry)
    a = theta - alpha
    b = psi - alpha
    ca, sa, cb, sb = cos(a), sin(a), cos(b), sin(b)
    s_ab = sa * cb - ca * sb
    qca = q3 * ca
    t_umd = -kk * (qca * sb + s_ab)
    t_rpm = kk * (s_ab - q3 * cb * sa)
    mdotb = kk * (qca * cb - (ca * cb + sa * sb))
    return t_umd, t_rpm, mdotb, (a, b), q3


def field_lag(ab: tuple[Any, Any], q3: Any, cos: Callable[[Any], Any],
              sin: Callable[[Any], Any], atan2: Callable[[Any, Any], Any]) -> Any:
    """Angle of B_M at the roller (projected on y-z) minus the roller's angle psi, unwrapped.

    The in-plane field is |M| ((3q - 1) cos a, -sin a) in the frame of r's direction alpha, so
    its angle is alpha + atan2(-sin a, (3q - 1) cos a), and alpha - psi = -b.
    """
    a, b = ab
    return atan2(-sin(a), (q3 - 1.0) * cos(a)) - b


def inverse_powers(ry: Any, rz: Any, sqrt: Callable[[Any], Any]) -> tuple[Any, Any]:
    """(|r|^-3, |r|^-5) of r = (0, ry, rz), with the caller's ``sqrt`` (numpy or math)."""
    r2 = ry * ry + rz * rz
    inv3 = 1.0 / (r2 * sqrt(r2))
    return inv3, inv3 / r2


def field_yz(my: Any, mz: Any, ry: Any, rz: Any, inv3: Any, inv5: Any) -> tuple[Any, Any]:
    """In-plane field (B_y, B_z) / (mu0/4pi) of a dipole (0, m_y, m_z) at (0, ry, rz) from it.

    Eq. 1 in the y-z plane, given ``inv3, inv5 = inverse_powers(ry, rz, sqrt)``. Arithmetic
    only, so the same function serves numpy arrays, plain floats and the numba kernels (which
    compile it); multiply by mu0/4pi for tesla. The field is even in r, so the roller's field
    at the magnet is the same call with the roller's moment.
    """
    rm = ry * my + rz * mz
    return 3.0 * ry * rm * inv5 - my * inv3, 3.0 * rz * rm * inv5 - mz * inv3
