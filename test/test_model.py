"""Simulator fidelity: the thesis's findings measured from simulator output, not constants.

* v/Omega = (1.76 +- 0.1) 1e-4 m (Table I), from the roller's path over the magnet's rotation;
* coupled everywhere on a reduced grid except 200 mm / 4 Hz, which steps out (Fig. 11);
* the cubic rise of the load torque as the gap closes (Fig. 5/6), with the roller held and the
  magnet lowered along a path;
* a 1 mm roller at a 30 mm gap is stable at the default step (thesis §VI's failure);
* the simulator's angle-form coupling against the Cartesian dipole formulas of physics.py (which
  test_physics checks against magpylib), the exact motor discretisation against scipy's
  solve_ivp, the scalar fast path against the vectorised one, and input validation.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from umd_physics import dipole as physics
from rpm_sim.model import SimOptions, Simulator, motor_discretisation
from umd_physics.dipole import coupling_x, field_lag
from umd_run.scenarios import triangle_command

pytestmark = pytest.mark.physics

H = 1.0 / 500.0


def _run_cells(cells: list[tuple[float, float]], duration: float, flips: tuple[float, float],
               options: SimOptions | None = None) -> dict[str, np.ndarray]:
    """Open-loop triangle on ``cells`` = [(gap m, Omega Hz)], one batched Simulator."""
    plist = [PhysicalParams(gap=g) for g, _ in cells]
    w = np.array([2.0 * math.pi * f for _, f in cells])
    sim = Simulator(plist, options or SimOptions())
    k = int(round(duration / H))
    py = np.zeros((k, len(cells)))
    th = np.zeros((k, len(cells)))
    coupled = np.zeros((k, len(cells)), bool)
    for i in range(k):
        t = i * H
        s = sim.step(np.array([triangle_command(t, wi, flips) for wi in w]))
        py[i], th[i], coupled[i] = s.p[:, 1], s.theta_true, s.coupled
    return {'py': py, 'theta': th, 'coupled': coupled, 'slips': sim.state.slips.copy()}


@pytest.fixture(scope='module')
def grid_run() -> tuple[list[tuple[float, float]], dict[str, np.ndarray]]:
    # reduced grid: the extremes and the neighbours of the step-out cell
    cells = [(0.10, 0.5), (0.10, 4.0), (0.18, 4.0), (0.20, 0.5), (0.20, 2.0), (0.20, 4.0)]
    return cells, _run_cells(cells, 8.0, (2.0, 6.0))


def test_v_over_omega(grid_run) -> None:
    cells, run = grid_run
    for j, (gap, f) in enumerate(cells):
        if (gap, f) == (0.20, 4.0):
            continue
        path = np.abs(np.diff(run['py'][:, j])).sum()
        turn = np.abs(np.diff(run['theta'][:, j])).sum()
        ratio = path / turn
        assert 1.66e-4 <= ratio <= 1.86e-4, (gap, f, ratio)


def test_stepout_pattern(grid_run) -> None:
    cells, run = grid_run
    for j, cell in enumerate(cells):
        stepped = cell == (0.20, 4.0)
        # a pole slip is the physical sign of step-out; 'coupled' (Sample) must follow it
        assert (run['slips'][j] > 0) == stepped, (cell, run['slips'][j])
        assert bool(run['coupled'][-1, j]) == (not stepped), cell
    # above step-out the roller falls far behind the field: it covers much less ground
    j_out = cells.index((0.20, 4.0))
    j_in = cells.index((0.18, 4.0))
    assert np.abs(np.diff(run['py'][:, j_out])).sum() < 0.9 * np.abs(
        np.diff(run['py'][:, j_in])).sum()


def _amplitude_vs_gap(omega_hz: float, v_z: float, top: float = 0.125, bottom: float = 0.04
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Held roller, magnet lowered at v_z: per-revolution torque amplitude against the gap."""
    prm = PhysicalParams(gap=top)
    path = lambda t: np.array([[0.0, 0.0, -min(v_z * t, top - bottom)]])  # noqa: E731
    sim = Simulator(prm, SimOptions(umd_held=True), magnet_path=path)
    k = int(round((top - bottom) / v_z / H))
    tq = np.zeros(k)
    gap = np.zeros(k)
    w = 2.0 * math.pi * omega_hz
    for i in range(k):
        s = sim.step(w)
        tq[i] = s.t_mag[0]
        gap[i] = -s.p[0, 2]
    per = int(round(1.0 / omega_hz / H))      # one revolution: two periods of the 2 Omega term
    nwin = k // per
    amp = np.array([0.5 * np.ptp(tq[i * per:(i + 1) * per]) for i in range(1, nwin)])
    gmid = np.array([gap[i * per + per // 2] for i in range(1, nwin)])
    return gmid, amp


@pytest.mark.parametrize('omega_hz,v_z', [(2.0, 0.01), (4.0, 0.02)])
def test_cubic_torque_rise(omega_hz: float, v_z: float) -> None:
    gap, amp = _amplitude_vs_gap(omega_hz, v_z)
    assert gap.min() < 0.055 and gap.max() > 0.1
    slope, _ = np.polyfit(np.log(gap), np.log(amp), 1)
    assert -3.3 <= slope <= -2.7, slope
    # and it rises monotonically as the gap closes (coupled throughout)
    assert np.all(np.diff(amp) > 0)


def _small_roller() -> PhysicalParams:
    rad = 0.5e-3                                   # a 1 mm sphere
    scale = (rad / 6e-3) ** 3
    return PhysicalParams(umd_radius=rad, umd_moment=0.9 * scale, slip_factor=0.0294 * rad,
                          gap=0.03)


@pytest.mark.parametrize('model', ['overdamped', 'inertial'])
def test_small_roller_is_stable(model: str) -> None:
    prm = _small_roller()
    sim = Simulator(prm, SimOptions(roller_model=model))
    w = 2.0 * math.pi * 2.0
    k = 1000
    py = np.zeros(k)
    lag = np.zeros(k)
    for i in range(k):
        s = sim.step(w)
        py[i] = s.p[0, 1]
        lag[i] = sim.state.lag[0]
        assert np.all(np.isfinite(s.p)) and np.isfinite(s.psi[0]) and np.isfinite(s.t_umd[0])
    assert sim.state.slips[0] == 0 and bool(s.coupled[0])
    assert np.all(np.abs(lag[100:]) < 0.5 * math.pi)     # bounded lag, in step with the field
    # it rolls at the slip relation: a * (magnet's turn) within a few per cent
    assert py[-1] == pytest.approx(prm.slip_factor * s.theta_true[0], rel=0.05)


def test_coupling_x_matches_cartesian_dipoles() -> None:
    """coupling_x (the hot loop's form) = physics.coupling's x-torques and m.B, off the y-z
    plane too (a magnet path can move it in x); field_lag = field angle minus psi."""
    rng = np.random.default_rng(7)
    n = 200
    r = rng.uniform(-0.2, 0.2, (n, 3))
    r[:, 2] -= 0.1
    r[: n // 2, 0] = 0.0
    th, psi = rng.uniform(-20.0, 20.0, n), rng.uniform(-20.0, 20.0, n)
    big, small = 22.0, 0.9
    t_umd, t_rpm, mdotb, ab, q3 = coupling_x(r[:, 1], r[:, 2], r[:, 0] ** 2, th, psi,
                                             physics.MU0_4PI * big * small,
                                             np.cos, np.sin, np.arctan2, np.sqrt)
    mvec, uvec = physics.rpm_dipole(th, big), physics.umd_dipole(psi, small)
    ref_umd, ref_rpm, _ = physics.coupling(r, mvec, uvec)
    b_m = physics.dipole_field(r, mvec)
    scale = physics.MU0_4PI * big * small / np.linalg.norm(r, axis=1) ** 3
    assert_allclose(t_umd / scale, ref_umd[:, 0] / scale, atol=1e-12)
    assert_allclose(t_rpm / scale, ref_rpm[:, 0] / scale, atol=1e-12)
    assert_allclose(mdotb / scale, np.sum(uvec * b_m, axis=1) / scale, atol=1e-12)
    lag = field_lag(ab, q3, np.cos, np.sin, np.arctan2)
    d = lag - (physics.field_angle(b_m) - psi)
    assert_allclose(np.angle(np.exp(1j * d)), 0.0, atol=1e-9)
    # plain floats give the same numbers (the scalar simulator path)
    one = coupling_x(float(r[3, 1]), float(r[3, 2]), float(r[3, 0]) ** 2, float(th[3]),
                     float(psi[3]), physics.MU0_4PI * big * small,
                     math.cos, math.sin, math.atan2, math.sqrt)
    assert one[:3] == (t_umd[3], t_rpm[3], mdotb[3])


def test_scalar_path_matches_vector_path() -> None:
    prm = PhysicalParams(gap=0.14)
    opt = SimOptions(cogging_torque=1e-5)
    fast = Simulator(prm, opt)
    slow = Simulator(prm, opt)
    slow._scalar_ok = False
    for i in range(1500):
        cmd = triangle_command(i * H, 2.0 * math.pi * 2.0, (1.0, 2.0))
        a, b = fast.step(cmd), slow.step(cmd)
    for name in ('theta', 'omega', 'current', 'theta_true', 'psi', 't_dis', 'p'):
        assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-15)


def test_motor_discretisation_matches_solve_ivp() -> None:
    prm = PhysicalParams()
    dt = 2e-4
    phi, gam = motor_discretisation(prm, dt)
    r, ll, kt = prm.winding_resistance, prm.winding_inductance, prm.torque_constant
    j, b = prm.rotor_inertia, prm.viscous_friction
    x0 = np.array([0.3, 12.0, 1.0])
    v, tl = 2.5, 1.5e-3

    def f(_t: float, x: np.ndarray) -> list[float]:
        i, w, _ = x
        return [(v - r * i - kt * w) / ll, (kt * i - b * w - tl) / j, w]

    ref = solve_ivp(f, (0.0, dt), x0, method='Radau', rtol=1e-12, atol=1e-14).y[:, -1]
    got = phi @ x0 + gam @ np.array([v, tl])
    assert_allclose(got, ref, rtol=1e-8, atol=1e-12)


class TestValidation:
    @pytest.mark.parametrize('kw,name', [
        ({'substeps': 0}, 'substeps'), ({'encoder_counts': 2}, 'encoder_counts'),
        ({'current_noise': -1.0}, 'current_noise'), ({'supply_voltage': 0.0}, 'supply_voltage'),
        ({'roller_model': 'stiff'}, 'roller_model'), ({'cogging_torque': 5.0}, 'cogging_torque'),
        ({'velocity_kp': float('nan')}, 'velocity_kp'),
    ])
    def test_sim_options(self, kw: dict, name: str) -> None:
        with pytest.raises(ParameterError, match=name):
            SimOptions(**kw)

    @pytest.mark.parametrize('kw,name', [
        ({'gap': -0.1}, 'gap'), ({'rpm_moment': 0.0}, 'rpm_moment'),
        ({'sample_rate': 'fast'}, 'sample_rate'), ({'fluid_viscosity': math.inf},
                                                     'fluid_viscosity'),
        ({'film_thickness': 7e-3}, 'film_thickness'), ({'umd_moment': True}, 'umd_moment'),
    ])
    def test_physical_params(self, kw: dict, name: str) -> None:
        with pytest.raises(ParameterError, match=name):
            PhysicalParams(**kw)

    def test_cells_must_share_the_motor(self) -> None:
        with pytest.raises(ParameterError, match='rotor_inertia'):
            Simulator([PhysicalParams(), PhysicalParams(rotor_inertia=1e-4)], SimOptions())
