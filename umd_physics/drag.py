"""Near-wall drag of a sphere rolling in a viscous fluid (thesis eqs. 12-16)."""
from __future__ import annotations

import math

__all__ = ['wall_factors', 'rotational_drag']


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
