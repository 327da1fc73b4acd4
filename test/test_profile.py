"""The time-optimal, step-out-limited profile (umd_controller.profile) against closed forms."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from umd_controller.profile import approach_speed, speed_limit, time_optimal
from umd_physics.stepout import StepoutModel

pytestmark = pytest.mark.physics

A_SLIP = 1.76e-4


@pytest.mark.parametrize('dist', [1e-3, 0.01, 0.05, 0.15, -0.08])
def test_constant_limit_gives_the_triangle_or_trapezoid(dist: float) -> None:
    """With omega_max binding everywhere: t = 2 sqrt(D/A), or D/v + v/A once v is reached."""
    om, acc = 40.0, 5.0
    prof = time_optimal(0.02, 0.02 + dist, gap=0.12, coefficient=1e9, margin=0.6,
                        omega_max=om, slip_factor=A_SLIP, accel_limit=acc)
    d, vm, ay = abs(dist), A_SLIP * om, A_SLIP * acc
    closed = 2.0 * math.sqrt(d / ay) if d < vm * vm / ay else d / vm + vm / ay
    assert prof.t_min == pytest.approx(closed, rel=1e-6)
    assert prof.v[0] == 0.0 and prof.v[-1] == 0.0 and (prof.v <= prof.limit + 1e-15).all()


def test_step_out_limit_alone_matches_the_quadrature_of_the_inverse_cube_law() -> None:
    """Acceleration unlimited: t = int ds / v_lim(s), v_lim = a m C / (s^2 + g^2)^(3/2).

    The antiderivative of (s^2 + g^2)^(3/2) is s (2 s^2 + 5 g^2) r / 8 + 3 g^4 / 8 asinh(s / g).
    """
    prm = PhysicalParams()
    coef = StepoutModel.from_params(prm).coefficient
    g, s1, m = 0.15, 0.12, 0.6

    def prim(s: float) -> float:
        r = math.hypot(s, g)
        return s * (2 * s * s + 5 * g * g) * r / 8 + 3 * g**4 / 8 * math.asinh(s / g)
    closed = (prim(s1) - prim(0.0)) / (A_SLIP * m * coef)
    prof = time_optimal(0.0, s1, gap=g, coefficient=coef, margin=m, omega_max=1e6,
                        slip_factor=A_SLIP, accel_limit=1e9, points=20001)
    assert prof.t_min == pytest.approx(closed, rel=1e-3)
    assert prof.cruise_fraction > 0.99


def test_grid_converges_and_the_profile_brakes_before_the_limit_drops() -> None:
    prm = PhysicalParams()
    coef = StepoutModel.from_params(prm).coefficient
    kw = dict(gap=0.12, coefficient=coef, margin=0.6, omega_max=40 * math.pi,
              slip_factor=A_SLIP, accel_limit=5.0)
    coarse = time_optimal(0.0, 0.15, points=801, **kw)
    fine = time_optimal(0.0, 0.15, points=16001, **kw)
    assert coarse.t_min == pytest.approx(fine.t_min, rel=2e-3)
    # |d(v^2)/ds| <= 2 A everywhere, and the speed is never above the limit
    dv2 = np.abs(np.diff(fine.v**2)) / np.diff(fine.y)
    assert dv2.max() <= 2 * A_SLIP * 5.0 * (1 + 1e-9)
    assert (fine.v <= fine.limit + 1e-15).all()
    # moving away from the magnet is slower than moving toward it by the same distance
    back = time_optimal(0.15, 0.0, **kw)
    assert back.t_min == pytest.approx(fine.t_min, rel=2e-3)    # symmetric path, same time
    further = time_optimal(0.05, 0.20, points=16001, **kw)
    assert further.t_min > fine.t_min


def test_speed_limit_and_approach_speed() -> None:
    v = speed_limit(np.array([0.0, 0.1]), gap=0.12, coefficient=1.0, margin=0.5,
                    omega_max=1e9, slip_factor=2.0)
    assert v == pytest.approx(2.0 * 0.5 / np.array([0.12, math.hypot(0.1, 0.12)]) ** 3)
    assert speed_limit(0.0, gap=0.12, coefficient=1.0, margin=0.5, omega_max=3.0,
                       slip_factor=2.0) == pytest.approx(6.0)
    e = np.linspace(0.0, 0.05, 2001)
    va = approach_speed(e, decel=1e-3, slope=2.0)
    # its deceleration v dv/de never exceeds the given one, and it tends to the braking curve
    dec = va[1:] * np.diff(va) / np.diff(e)
    assert dec.max() <= 1e-3 * (1 + 1e-6)
    assert va[-1] / math.sqrt(2e-3 * 0.05) > 0.9
    assert (approach_speed(e, decel=1e-3, slope=0.0) == 0.0).all()


def test_invalid_arguments_raise() -> None:
    with pytest.raises(ParameterError, match='accel_limit'):
        time_optimal(0.0, 0.1, gap=0.12, coefficient=1.0, margin=0.6, omega_max=1.0,
                     slip_factor=A_SLIP, accel_limit=0.0)
