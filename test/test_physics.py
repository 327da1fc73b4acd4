"""Physics cross-checks: umd_physics.dipole against magpylib and closed forms.

Independent references:

* magpylib 6's ``Dipole`` field (``getB``) and its force/torque (``getFT``, finite differences);
* a complex-step gradient of the interaction energy U = -m.B_M(p), written out here from scratch,
  which is exact to rounding (no truncation error), so eq. 2 is checked to 1e-9 relative;
* angular-momentum conservation T_rpm + T_umd + p x F_umd = 0;
* umd_localizer.model (the estimators' measurement model) against physics.coupling.

magpylib uses the measured mu_0 (CODATA 2018) instead of 4 pi 1e-7; its fields are rescaled by
the ratio before comparing.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from umd_physics import dipole as physics
from umd_physics import drag
from umd_localizer import model as umodel

pytestmark = pytest.mark.physics

RTOL = 1e-9

import magpylib as magpy  # noqa: E402  (requirements-dev.txt)
MU0_RATIO = 4e-7 * math.pi / magpy.mu_0


def _cases(k: int = 12, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random positions (|p| 30-250 mm) and moments in general 3-D directions."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((k, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.03, 0.25, (k, 1))
    big = rng.standard_normal((k, 3)) * 20.0
    m = rng.standard_normal((k, 3)) * 0.9
    return p, big, m


def _field_cs(r: np.ndarray, mo: np.ndarray) -> np.ndarray:
    """Dipole field written independently (works on complex r for complex-step derivatives)."""
    rn2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    rn = np.sqrt(rn2)
    rdm = r[0] * mo[0] + r[1] * mo[1] + r[2] * mo[2]
    return 1e-7 * (3.0 * r * rdm / rn**5 - mo / rn**3)


def _energy_gradient(p: np.ndarray, big: np.ndarray, m: np.ndarray) -> np.ndarray:
    """grad_p (m . B_M(p)) by complex step, h = 1e-30 m: exact to rounding."""
    h = 1e-30
    out = np.zeros(3)
    for i in range(3):
        pc = p.astype(complex)
        pc[i] += 1j * h
        out[i] = np.imag(np.dot(m, _field_cs(pc, big))) / h
    return out


def _closed_form_field(p: np.ndarray, big: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(p)
    u = p / r
    return 1e-7 / r**3 * (3.0 * u * np.dot(u, big) - big)


class TestField:
    def test_against_magpylib(self) -> None:
        p, big, _ = _cases()
        for pi, bi in zip(p, big):
            src = magpy.misc.Dipole(moment=bi)
            ref = src.getB(pi) * MU0_RATIO
            assert_allclose(physics.dipole_field(pi, bi), ref, rtol=RTOL,
                            atol=RTOL * np.linalg.norm(ref))

    def test_batched_matches_closed_form(self) -> None:
        p, big, _ = _cases()
        got = physics.dipole_field(p, big)
        ref = np.array([_closed_form_field(pi, bi) for pi, bi in zip(p, big)])
        assert_allclose(got, ref, rtol=RTOL, atol=RTOL * np.abs(ref).max())

    def test_on_axis_and_equator(self) -> None:
        # B on the axis = 2 k M / r^3, on the equator = -k M / r^3
        big = np.array([0.0, 22.0, 0.0])
        r = 0.1
        assert_allclose(physics.dipole_field([0.0, r, 0.0], big), [0, 2e-7 * 22 / r**3, 0],
                        rtol=RTOL)
        assert_allclose(physics.dipole_field([0.0, 0.0, -r], big), [0, -1e-7 * 22 / r**3, 0],
                        rtol=RTOL, atol=1e-20)

    def test_field_angle_convention(self) -> None:
        assert physics.field_angle(np.array([0.0, 1.0, 1.0])) == pytest.approx(math.pi / 4)
        assert_allclose(physics.rpm_dipole(math.pi / 2, 2.0), [0.0, 0.0, 2.0], atol=1e-15)


class TestForce:
    def test_eq2_is_gradient_of_energy(self) -> None:
        p, big, m = _cases()
        for pi, bi, mi in zip(p, big, m):
            f = physics.dipole_force(pi, bi, mi)
            ref = _energy_gradient(pi, bi, mi)
            assert_allclose(f, ref, rtol=RTOL, atol=RTOL * np.linalg.norm(ref))

    def test_against_magpylib_finite_differences(self) -> None:
        # getFT differentiates numerically (central differences, step eps); with eps = 1e-6 m
        # at |p| >= 30 mm its truncation error is ~(eps/|p|)^2 < 1e-8, hence the tolerance.
        p, big, m = _cases(6)
        for pi, bi, mi in zip(p, big, m):
            src = magpy.misc.Dipole(moment=bi)
            tgt = magpy.misc.Dipole(moment=mi, position=pi)
            f_ref, t_ref = magpy.getFT(src, tgt, eps=1e-6, pivot=None)
            f = physics.dipole_force(pi, bi, mi)
            assert_allclose(f, f_ref * MU0_RATIO, rtol=1e-7,
                            atol=1e-7 * np.linalg.norm(f_ref))
            t = physics.torque_on_dipole(mi, physics.dipole_field(pi, bi))
            assert_allclose(t, t_ref * MU0_RATIO, rtol=RTOL,
                            atol=RTOL * np.linalg.norm(t_ref))

    def test_newton_third_law(self) -> None:
        p, big, m = _cases()
        assert_allclose(physics.dipole_force(p, big, m), -physics.dipole_force(-p, m, big),
                        rtol=RTOL, atol=1e-30)

    def test_inverse_fourth_power(self) -> None:
        p, big, m = _cases(4)
        assert_allclose(physics.dipole_force(2.0 * p, big, m),
                        physics.dipole_force(p, big, m) / 16.0, rtol=RTOL)


class TestTorque:
    def test_cross_product(self) -> None:
        _, big, m = _cases()
        b = big * 1e-4
        ref = np.array([np.cross(mi, bi) for mi, bi in zip(m, b)])
        assert_allclose(physics.torque_on_dipole(m, b), ref, rtol=RTOL, atol=1e-30)

    def test_angular_momentum_conservation(self) -> None:
        p, big, m = _cases(50)
        t_umd, t_rpm, f = physics.coupling(p, big, m)
        total = t_rpm + t_umd + np.cross(p, f)
        scale = np.maximum(np.linalg.norm(t_rpm, axis=1), np.linalg.norm(t_umd, axis=1))
        assert np.all(np.linalg.norm(total, axis=1) <= RTOL * scale)

    def test_load_is_not_minus_roller_torque(self) -> None:
        # docs/physics.md §1: off axis, T_rpm != -T_umd by exactly the moment of the force.
        p = np.array([0.0, 0.05, -0.1])
        big = physics.rpm_dipole(0.3, 22.0)
        m = physics.umd_dipole(0.1, 0.9)
        t_umd, t_rpm, f = physics.coupling(p, big, m)
        assert np.linalg.norm(t_rpm + t_umd) > 1e-3 * np.linalg.norm(t_rpm)
        assert_allclose(t_rpm + t_umd, -np.cross(p, f), rtol=RTOL)

    def test_in_plane_torques_are_about_x(self) -> None:
        # both moments in the y-z plane and p in it -> torques along x only
        p = np.array([0.0, 0.03, -0.12])
        t_umd, t_rpm, f = physics.coupling(p, physics.rpm_dipole(1.0, 22.0),
                                           physics.umd_dipole(2.0, 0.9))
        assert_allclose(t_umd[1:], 0.0, atol=1e-18)
        assert_allclose(t_rpm[1:], 0.0, atol=1e-18)
        assert f[0] == pytest.approx(0.0, abs=1e-18)


class TestEstimatorModel:
    """umd_localizer.model must be the same physics the simulator uses."""

    def _grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(3)
        k = 40
        th = rng.uniform(-10, 10, k)
        psi = rng.uniform(-10, 10, k)
        p = np.zeros((k, 3))
        p[:, 1] = rng.uniform(-0.1, 0.1, k)
        p[:, 2] = -rng.uniform(0.04, 0.2, k)
        return th, psi, p

    def test_load_torque_matches_coupling(self) -> None:
        th, psi, p = self._grid()
        _, t_rpm, _ = physics.coupling(p, physics.rpm_dipole(th, 22.0),
                                       physics.umd_dipole(psi, 0.9))
        got = umodel.load_torque(th, p, psi, rpm_moment=22.0, umd_moment=0.9)
        assert_allclose(got, -t_rpm[:, 0], rtol=RTOL, atol=RTOL * np.abs(t_rpm).max())

    def test_field_yz_matches_dipole_field(self) -> None:
        th, _, p = self._grid()
        by, bz, dby, dbz = umodel.field_yz(th, p, 22.0)
        ref = physics.dipole_field(p, physics.rpm_dipole(th, 22.0))
        assert_allclose(np.stack([by, bz], axis=1), ref[:, 1:], rtol=RTOL,
                        atol=RTOL * np.abs(ref).max())
        # derivative with respect to theta, by complex step on the independent field
        h = 1e-30
        d_ref = np.array([np.imag(_field_cs(pi.astype(complex), 22.0 * np.array(
            [0.0, np.cos(t + 1j * h), np.sin(t + 1j * h)])))[1:] / h for t, pi in zip(th, p)])
        assert_allclose(np.stack([dby, dbz], axis=1), d_ref, rtol=RTOL,
                        atol=RTOL * np.abs(d_ref).max())

    def test_static_roller_aligns_with_field(self) -> None:
        # psi = beta (no lag) -> no torque on the roller about x
        th, _, p = self._grid()
        psi = umodel.roller_angle(th, 0.0, p, rpm_moment=22.0, umd_moment=0.9, drag=1e-5,
                                  lag='quasistatic')
        t_umd, _, _ = physics.coupling(p, physics.rpm_dipole(th, 22.0),
                                       physics.umd_dipole(psi, 0.9))
        assert_allclose(t_umd[:, 0], 0.0, atol=1e-15)


class TestDrag:
    def test_rotational_drag_closed_form(self) -> None:
        eta, rad, delta, a = 0.97, 6e-3, 10e-6, 1.76e-4
        ln = math.log(delta / rad)
        t_t = -ln / 10.0 - 0.189
        t_r = 0.4 * ln - 0.3817
        ref = 8.0 * math.pi * eta * rad**3 * abs(t_r - t_t * a / rad)
        got = drag.rotational_drag(viscosity=eta, radius=rad, film_thickness=delta,
                                   slip_factor=a)
        assert got == pytest.approx(ref, rel=RTOL)

    def test_wall_increases_drag_over_bulk(self) -> None:
        # near a wall the rotational drag exceeds the bulk value 8 pi eta R^3
        c = drag.rotational_drag(viscosity=1.0, radius=6e-3, film_thickness=10e-6,
                                 slip_factor=1.76e-4)
        assert c > 8.0 * math.pi * 6e-3**3


@pytest.mark.parametrize('hz', [1.07, 2.13])
def test_quantisation_noise_is_a_moving_average_of_the_boundaries(hz: float) -> None:
    """R's quantisation part, measured on the observer's output without a roller.

    At a speed where a block is not a whole number of counts, the block mean of the DOB torque
    has about the per-block variance R assumes (current noise plus the two boundaries'
    quantisation, ``r_noise``), but what carries the position is its power at the 2 Omega
    carrier, and there the moving average q_k - q_(k-1) has far less: the white model
    overstates it about ten times; ``carrier_r`` stays above it (conservative) and within a
    factor of four."""
    from bags.calibrate import simulate_run
    from msg_defs.params import PhysicalParams
    from rpm_observer.dob import DisturbanceObserver, DobConfig
    from rpm_sim.model import SimOptions
    from umd_localizer.registry import make_estimator
    prm = PhysicalParams()
    w = 2 * math.pi * hz
    run = simulate_run(prm, SimOptions(seed=5), command=lambda t: w, duration=40.0)
    tq = DisturbanceObserver(DobConfig.from_params(prm)).run(run.effort, run.omega, run.theta)
    est = make_estimator('ekf', prm, 1, quantisation_r='carrier', model_error_floor=0.0,
                         pattern_error=0.0)       # the noise alone
    nb, k0 = est.block, 1000
    m = (tq.size - k0) // nb
    z = tq[k0:k0 + m * nb].reshape(m, nb).mean(1)
    th = run.theta[k0:k0 + m * nb].reshape(m, nb).mean(1)
    z = z - z.mean()
    win = int(round(2.0 * prm.sample_rate / nb))            # 2 s lock-in windows
    zc = np.array([2 * np.mean(z[i:i + win] * np.exp(-2j * th[i:i + win]))
                   for i in range(0, m - win + 1, win)])
    power = np.mean(np.abs(zc - zc.mean()) ** 2) * win / 4   # white-equivalent variance
    r_c, r_block = (float(v[0]) for v in est.carrier_r(np.array([w])))
    assert 0.6 < z.var() / r_block < 1.2
    assert power < r_block / 5                  # the white model overstates the carrier's noise
    assert 0.25 < power / r_c < 1.1


@pytest.mark.parametrize('hz', [2.0, 4.0])
def test_the_drives_quantisation_pattern_has_the_closed_forms_size(hz: float) -> None:
    """What R's ``pattern_error`` weighs: without a roller, on the experiments' real drive (its
    cogging calibrated out of the observer) and the 2000-count encoder, the observer's output
    keeps a 2 theta component against the encoder angle. Its size, in each direction, is that
    of J (2 Omega)^2 sigma_q |Q(2 Omega)| within a factor of two at 4 Hz (0.031-0.073 mN*m
    against 0.054), where without the drive it is a third or less (0.003-0.005 mN*m). At 2 Hz
    it is about half the closed form (0.0086 mN*m against 0.017), twice the drive-free 0.0044:
    it read 0.015-0.016 until the calibration identified the drive's torque ripple, whose
    0.011 mN*m at 2 theta was in it."""
    from dataclasses import replace

    from bags.calibrate import simulate_run
    from msg_defs.params import PhysicalParams
    from rpm_observer.dob import DisturbanceObserver, DobConfig
    from rpm_sim.model import SimOptions
    from umd_run.experiments import acquisition as acq
    from umd_run.experiments import common
    base = PhysicalParams()
    sig_q = 2 * math.pi / 2000 / math.sqrt(12)
    w2 = 2 * 2 * math.pi * hz
    g = base.observer_cutoff
    closed = base.rotor_inertia * w2 ** 2 * sig_q * g / math.hypot(g, w2)

    def residual(drive: dict, direction: int) -> float:
        cal = common.drive_calibration(base, drive)
        belief = base.replace(**{k: v for k, v in cal.items() if k not in acq.BELIEF_FIELDS})
        w = direction * 2 * math.pi * hz
        run = simulate_run(base, replace(SimOptions(seed=3), **drive), command=lambda t: w,
                           duration=6.0)
        tq = DisturbanceObserver(DobConfig.from_params(belief)).run(run.effort, run.omega,
                                                                    run.theta)
        k = int(2 * base.sample_rate)
        t, th = tq[k:] - tq[k:].mean(), run.theta[k:]
        return abs(2 * np.mean(t * np.exp(-2j * th)))

    low, clean = (2.5, 1.5) if hz == 2.0 else (2.0, 3.0)
    for direction in (1, -1):
        real = residual(common.MISMATCH_DRIVE, direction)
        assert closed / low < real < 2 * closed, (direction, real, closed)
        assert residual({}, direction) < real / clean
