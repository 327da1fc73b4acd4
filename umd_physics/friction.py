"""Motor friction and angle-dependent torque: Coulomb (per direction), Stribeck, cogging.

The torque the motor must supply beyond J dOmega/dt + B Omega and the load is

    T_f(Omega, theta) = T_c sign(Omega) + dT |sign(Omega)| + C(theta),
    C(theta) = sum_k a_k cos(k theta) + b_k sin(k theta),

with T_c the mean Coulomb friction of both directions and dT half their difference (so the
friction is T_c + dT turning forward and -(T_c - dT) turning backward), and C the cogging and
ripple map against the encoder angle, stored flat as ``[a1, b1, a2, b2, ...]`` (N*m). These are
the shared parameters ``coulomb_friction``, ``coulomb_friction_asymmetry`` and
``cogging_harmonics``; the observer subtracts T_f, the calibration identifies it, the simulator
has its own truth (which may add a Stribeck rise that neither of the others models).

A torque constant that ripples with the angle is not a load but a gain: the shaft torque is
K_t I (1 + r(theta)), r(theta) = sum_k c_k cos(k theta) + d_k sin(k theta), stored flat as
``[c1, d1, c2, d2, ...]`` (relative, shared parameter ``torque_ripple_harmonics``). Its error
torque, K_t I r(theta), scales with the current: it flips with the friction's sign when the
motor reverses, so cogging (which does not) and ripple are told apart by turning both ways.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['coulomb_torque', 'cogging_torque', 'harmonic_basis', 'friction_torque',
           'ripple_factor']

Array = NDArray[np.float64]


def coulomb_torque(omega: ArrayLike, coulomb: float, asymmetry: float = 0.0) -> Array:
    """T_c sign(Omega) + dT |sign(Omega)|, N*m, same shape as ``omega`` (rad/s); 0 at rest."""
    sg = np.sign(np.asarray(omega, dtype=float))
    return coulomb * sg + asymmetry * np.abs(sg)


def harmonic_basis(theta: ArrayLike, order: int) -> Array:
    """cos(k theta), sin(k theta) for k = 1..order, shape (..., 2 order), interleaved as the
    coefficients ``[a1, b1, a2, b2, ...]`` are (theta in rad)."""
    th = np.asarray(theta, dtype=float)[..., None]
    k = np.arange(1, order + 1, dtype=float)
    out = np.empty(th.shape[:-1] + (2 * order,))
    out[..., 0::2] = np.cos(k * th)
    out[..., 1::2] = np.sin(k * th)
    return out


def cogging_torque(theta: ArrayLike, harmonics: Sequence[float]) -> Array:
    """C(theta) = sum_k a_k cos(k theta) + b_k sin(k theta), N*m, shape of ``theta``.

    ``harmonics`` is flat ``[a1, b1, a2, b2, ...]`` in N*m (an even number of values).
    """
    th = np.asarray(theta, dtype=float)
    c = np.asarray(harmonics, dtype=float)
    if c.size == 0:
        return np.zeros_like(th)
    return harmonic_basis(th, c.size // 2) @ c


def friction_torque(omega: ArrayLike, theta: ArrayLike, *, coulomb: float,
                    asymmetry: float = 0.0, harmonics: Sequence[float] = ()) -> Array:
    """T_f(Omega, theta) of the module docstring, N*m, broadcast shape of omega and theta."""
    return coulomb_torque(omega, coulomb, asymmetry) + cogging_torque(theta, harmonics)


def ripple_factor(theta: ArrayLike, harmonics: Sequence[float]) -> Array:
    """1 + r(theta), the factor on K_t I of the module docstring, shape of ``theta``.

    ``harmonics`` is flat ``[c1, d1, c2, d2, ...]``, relative (an even number of values).
    """
    return 1.0 + cogging_torque(theta, harmonics)
