"""The finite magnet in the truth (``magnet_shape: cylinder``): the stored field table against
magpylib's exact field, and the simulator's couplings against torques computed directly from
magpylib's field (an independent computation: the field of the rotated magnet at the roller,
m x B for the roller and -dU/dtheta for the magnet)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator
from umd_physics.dipole import MU0_4PI, coupling_x
from umd_physics.finite_magnet import DEFAULT_CYLINDER, cylinder_table

magpy = pytest.importorskip('magpylib')   # required in CI: requirements-dev.txt

pytestmark = pytest.mark.physics


def _field(theta: float, y: float, z: float, moment: float) -> np.ndarray:
    """B (T) of the cylinder at (0, y, z) with its moment at angle theta in the y-z plane, from
    magpylib (its z is our rotation axis x)."""
    d, length = DEFAULT_CYLINDER
    vol = math.pi * (d / 2) ** 2 * length
    j = 4e-7 * math.pi * moment / vol
    mag = magpy.magnet.Cylinder(polarization=(j * math.cos(theta), j * math.sin(theta), 0.0),
                                dimension=(d, length))
    b = np.asarray(mag.getB((y, z, 0.0)))
    return np.array([b[0], b[1]])


def test_table_matches_magpylib_and_the_deviation_falls_as_rho_squared() -> None:
    tab = cylinder_table()
    rng = np.random.default_rng(4)
    for _ in range(20):
        rho = float(rng.uniform(0.08, 0.3))
        alpha, theta = rng.uniform(0, 2 * math.pi, 2)
        y, z = rho * math.cos(alpha), rho * math.sin(alpha)
        b = _field(theta, y, z, 1.0)
        a = theta - alpha
        c, s = tab.coefficients(rho)
        gr = 2 * math.cos(a) + float((c[:, 0] if c.ndim > 1 else c) @ np.cos(tab.k * a))
        gt = -math.sin(a) + float((s[:, 0] if s.ndim > 1 else s) @ np.sin(tab.k * a))
        k = MU0_4PI / rho ** 3
        er = np.array([math.cos(alpha), math.sin(alpha)])
        et = np.array([-math.sin(alpha), math.cos(alpha)])
        b_tab = k * (gr * er + gt * et)
        assert np.linalg.norm(b_tab - b) < 2e-3 * np.linalg.norm(b), (rho, alpha, theta)
    d100, d200 = tab.deviation(0.1), tab.deviation(0.2)
    assert 0.02 < d100 < 0.06 and d100 / d200 == pytest.approx(4.0, rel=0.15)


@pytest.mark.parametrize('p_y', [0.0, 0.04, -0.07])
def test_couplings_equal_torques_from_magpylib(p_y: float) -> None:
    tab = cylinder_table()
    M, m, gap = 22.0, 0.9, 0.11
    y, z = p_y, -gap
    rho = math.hypot(y, z)
    kk = MU0_4PI * M * m / rho ** 3
    dipole_err = []
    for theta, psi in ((0.3, 1.1), (2.0, -0.4), (4.1, 3.9), (5.5, 5.0)):
        t_umd, t_rpm, mdotb, ab, _ = coupling_x(np.array(y), np.array(z), 0.0, theta, psi,
                                                MU0_4PI * M * m, np.cos, np.sin, np.arctan2,
                                                np.sqrt)
        du, dr, dm = tab.correction(rho, ab[0], ab[1])
        mv = m * np.array([math.cos(psi), math.sin(psi)])
        b = _field(theta, y, z, M)
        want_umd = mv[0] * b[1] - mv[1] * b[0]                   # (m x B)_x
        eps = 1e-5
        u = lambda th: -mv @ _field(th, y, z, M)                 # noqa: E731
        want_rpm = -(u(theta + eps) - u(theta - eps)) / (2 * eps)  # -dU/dtheta
        scale = abs(kk)
        assert float(t_umd + kk * du) == pytest.approx(want_umd, abs=2e-3 * scale)
        assert float(t_rpm + kk * dr) == pytest.approx(want_rpm, abs=2e-3 * scale)
        assert float(mdotb + kk * dm) == pytest.approx(mv @ b, abs=2e-3 * scale)
        dipole_err.append(abs(float(t_rpm) - want_rpm) / scale)
    assert max(dipole_err) > 3e-3          # the dipole alone is off: the table matters


def test_simulator_with_the_cylinder_differs_from_the_dipole_by_a_few_percent() -> None:
    prm = PhysicalParams(gap=0.10)
    out = {}
    for shape in ('dipole', 'cylinder'):
        sim = Simulator(prm, SimOptions(magnet_shape=shape, current_noise=0.0))
        t = []
        for _ in range(1000):
            s = sim.step(4 * np.pi)
            t.append(float(s.t_dis[0]))
        out[shape] = np.array(t[500:])
    amp = np.ptp(out['dipole'])
    diff = np.abs(out['cylinder'] - out['dipole']).max()
    assert 0.005 * amp < diff < 0.1 * amp
