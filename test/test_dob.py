"""Disturbance observer: recursive == offline, and T_est = Q(s) T_dis on an ideal plant."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_observer.dob import DisturbanceObserver, DobConfig
from umd_physics.qfilter import q_coefficient, q_filter
from rpm_sim.model import motor_discretisation

pytestmark = pytest.mark.unit


def test_update_equals_run() -> None:
    cfg = DobConfig.from_params(PhysicalParams())
    rng = np.random.default_rng(0)
    n, k = 3, 700
    effort = 1e-3 * rng.standard_normal((n, k))
    omega = 12.0 + rng.standard_normal((n, k))
    dob = DisturbanceObserver(cfg, n)
    rec = np.stack([dob.update(effort[:, i], omega[:, i]) for i in range(k)], axis=1)
    off = DisturbanceObserver(cfg, n).run(effort, omega)
    assert_allclose(rec, off, rtol=1e-12, atol=1e-15)


def test_q_filter_is_first_order_lowpass() -> None:
    g, h = 50.0, 2e-3
    a = q_coefficient(g, h)
    y = q_filter(np.r_[0.0, np.ones(50)], g=g, h=h)
    # step response: 1 - a^k
    assert_allclose(y[1:], 1.0 - a ** np.arange(1, 51), rtol=1e-12)


def _ideal_plant(sample_rate: float, t_end: float, w_dis: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, PhysicalParams]:
    """Exact motor under a PI loop and a known sinusoidal load; true (noise-free) I and Omega."""
    prm = PhysicalParams(sample_rate=sample_rate)
    sub = 20
    dt = 1.0 / sample_rate / sub
    phi, gam = motor_discretisation(prm, dt)
    x = np.array([0.0, 4.0 * math.pi, 0.0])
    integ = 0.0
    k = int(round(t_end * sample_rate))
    eff, om, tdis = np.zeros(k), np.zeros(k), np.zeros(k)
    t = 0.0
    for i in range(k):
        for _ in range(sub):
            load = 2e-3 * math.sin(w_dis * t) + 5e-4
            err = 4.0 * math.pi - x[1]
            v = 0.1 * err + 6.0 * integ
            integ += err * dt
            x = phi @ x + gam @ np.array([v, load])
            t += dt
        eff[i] = prm.torque_constant * x[0]
        om[i] = x[1]
        tdis[i] = 2e-3 * math.sin(w_dis * t) + 5e-4
    return eff, om, tdis, prm


@pytest.mark.parametrize('sample_rate,tol', [(500.0, 0.03), (5000.0, 0.003)])
def test_ideal_plant_gives_q_filtered_disturbance(sample_rate: float, tol: float) -> None:
    # the 2 Omega component at 2 Hz: 25 rad/s, the localizers' signal
    eff, om, tdis, prm = _ideal_plant(sample_rate, 1.5, 8.0 * math.pi)
    dob = DisturbanceObserver(DobConfig.from_params(prm), 1)
    est = dob.run(eff[None, :], om[None, :])[0]
    ref = q_filter(tdis, g=prm.observer_cutoff, h=1.0 / sample_rate)
    skip = int(0.3 * sample_rate)                         # let the start transient decay
    err = np.abs(est[skip:] - ref[skip:]).max()
    assert err < tol * 2e-3, err
    # and the unfiltered disturbance is clearly worse: the Q-filter's lag is real
    assert np.abs(est[skip:] - tdis[skip:]).max() > 0.2 * 2e-3


def test_config_validation() -> None:
    with pytest.raises(ParameterError, match='observer_cutoff'):
        DobConfig(torque_constant=0.03, rotor_inertia=3e-5, viscous_friction=0.0,
                  observer_cutoff=0.0, sample_rate=500.0)
    with pytest.raises(ParameterError, match='rotor_inertia'):
        DobConfig(torque_constant=0.03, rotor_inertia=-1.0, viscous_friction=0.0,
                  observer_cutoff=50.0, sample_rate=500.0)


def test_cell_observers_are_each_cells_own_observer_bit_for_bit() -> None:
    """A batch whose configurations differ in J and B runs as one vectorised observer, one that
    differs in more (the friction) as groups; either way each cell's output, per sample and
    offline, is that of the cell's own observer."""
    from rpm_observer.dob import CellObservers
    base = DobConfig(torque_constant=0.0302, rotor_inertia=3.35e-5, viscous_friction=2e-6,
                     observer_cutoff=50.0, sample_rate=500.0, coulomb_friction=2e-3,
                     coulomb_friction_asymmetry=2e-4)
    rng = np.random.default_rng(0)
    jb = [(3.35e-5 * (1 + 0.05 * rng.standard_normal()), 2e-6 * (1 + 0.05 * rng.standard_normal()))
          for _ in range(5)]
    same_drive = [DobConfig(**{**base.__dict__, 'rotor_inertia': j, 'viscous_friction': b})
                  for j, b in jb]
    mixed = same_drive[:3] + [DobConfig(**{**base.__dict__, 'coulomb_friction': 1e-3})] * 2
    assert DisturbanceObserver.per_cell(same_drive) is not None
    assert DisturbanceObserver.per_cell(mixed) is None
    k = 300
    tau, w = rng.normal(0.0, 1e-3, (5, k)), 10.0 + rng.normal(0.0, 1.0, (5, k))
    for cfgs in (same_drive, mixed, [base] * 5):
        batch = CellObservers(cfgs)
        own = [DisturbanceObserver(c) for c in cfgs]
        for s in range(k):
            out = batch.update(tau[:, s], w[:, s])
            for i in range(5):
                assert out[i] == own[i].update(tau[i:i + 1, s], w[i:i + 1, s])[0]
    one = DisturbanceObserver.per_cell(same_drive)
    assert one is not None
    offline = one.run(tau, w)
    for i, c in enumerate(same_drive):
        np.testing.assert_array_equal(offline[i], DisturbanceObserver(c).run(tau[i], w[i]))


# ------------------------------------------------------------------------- the speed residual
def _table_cfg(table: tuple[float, ...]) -> DobConfig:
    return DobConfig(torque_constant=0.0302, rotor_inertia=3.35e-5, viscous_friction=2e-6,
                     observer_cutoff=50.0, sample_rate=500.0, speed_residual_table=table)


def test_speed_residual_table_validation() -> None:
    w = 2 * math.pi
    assert _table_cfg((w, 1e-5, -2e-5, -w, 0.0, 3e-6)).residual_speeds.tolist() == [w, -w]
    with pytest.raises(ParameterError, match='multiple of 3'):
        _table_cfg((w, 1e-5))
    with pytest.raises(ParameterError, match='distinct non-zero'):
        _table_cfg((0.0, 1e-5, 0.0))
    with pytest.raises(ParameterError, match='distinct non-zero'):
        _table_cfg((w, 1e-5, 0.0, w, 0.0, 0.0))
    with pytest.raises(ParameterError, match='distinct non-zero'):
        _table_cfg((w, 2.0, 0.0))                     # 2 N*m is no residual
    with pytest.raises(ParameterError, match='overlap'):
        _table_cfg((w, 1e-5, 0.0, 1.05 * w, 0.0, 0.0))
    with pytest.raises(ParameterError, match='must be finite'):
        _table_cfg((w, math.nan, 0.0))
    with pytest.raises(ParameterError, match='no angle'):
        DisturbanceObserver(_table_cfg((w, 1e-5, 0.0))).update([0.0], [w])
    # the other rules of the configuration still hold with a table
    with pytest.raises(ParameterError, match='coulomb_friction_asymmetry'):
        DobConfig(torque_constant=0.0302, rotor_inertia=3.35e-5, viscous_friction=2e-6,
                  observer_cutoff=50.0, sample_rate=500.0, coulomb_friction=1e-3,
                  coulomb_friction_asymmetry=2e-3, speed_residual_table=(w, 1e-5, 0.0))
    with pytest.raises(ParameterError, match='coulomb_friction_asymmetry'):
        DobConfig(torque_constant=0.0302, rotor_inertia=3.35e-5, viscous_friction=2e-6,
                  observer_cutoff=50.0, sample_rate=500.0, coulomb_friction=1e-3,
                  coulomb_friction_asymmetry=2e-3)


def test_speed_residual_is_subtracted_at_its_speed_and_direction_only() -> None:
    """At a constant speed the output drops by exactly the entry's a cos 2θ + b sin 2θ once the
    smoothed speed has settled, not at the other direction's speed nor between entries; the
    recursive, offline and stream observers agree; an empty table changes nothing."""
    from rpm_observer.dob import RESIDUAL_SMOOTHING, RESIDUAL_TOLERANCE
    from rpm_observer.stream import ObserverStream
    w0, a, b = 2 * math.pi * 1.25, 6e-6, -4e-6
    plain = _table_cfg(())
    cfg = _table_cfg((w0, a, b, -w0, -3e-6, 1e-6))
    rng = np.random.default_rng(3)
    k = 1000
    for speed, want in ((w0, (a, b)), (-w0, (-3e-6, 1e-6)), (1.2 * w0, None),
                        (-(1 - 2 * RESIDUAL_TOLERANCE) * w0, None), (w0 * 2.0, None)):
        omega = speed + 0.05 * rng.standard_normal(k)          # a noisy measured speed
        theta = np.cumsum(omega) / 500.0
        effort = 2e-3 * np.sign(speed) + 1e-4 * rng.standard_normal(k)
        ref = DisturbanceObserver(plain).run(effort, omega, theta)
        off = DisturbanceObserver(cfg).run(effort, omega, theta)
        settled = slice(int(10 * RESIDUAL_SMOOTHING * 500), None)
        if want is None:
            np.testing.assert_array_equal(off, ref)
        else:
            corr = want[0] * np.cos(2 * theta) + want[1] * np.sin(2 * theta)
            assert_allclose((ref - off)[settled], corr[settled], rtol=0, atol=1e-15)
        dob = DisturbanceObserver(cfg)
        rec = np.array([dob.update([effort[i]], [omega[i]], theta=[theta[i]])[0]
                        for i in range(k)])
        assert_allclose(rec, off, rtol=0, atol=1e-15)
        stream = ObserverStream(cfg)
        got = stream.run((np.arange(k) + 1) * 2_000_000, theta, omega, effort)
        assert_allclose(got.torque, off, rtol=0, atol=1e-15)
