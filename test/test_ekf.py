"""The EKF: convergence from a start it is not given, calibrated error bars, step-out, the CRLB.

Scored on a simulator with effects the estimator does not model (the estimator's rpm_moment,
umd_moment, fluid_viscosity and slip_factor 5 % below the truth, plus an unmodelled cogging
torque), at the default sensing (3 mA, 2000 counts/rev, 500 Hz). The EKF starts 3-4 mm off the
true start and its gap 2-3 mm off the true gap (a local prior; finding the roller from a wide
one is the acquire bank's, ``test_acquire.py``). Tests that give it the true start say so in
their names.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_observer.dob import DisturbanceObserver, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_run.pipeline import Trace, run_pipeline
from umd_run.scenarios import triangle_command
from umd_localizer.ekf import EkfOptions
from umd_localizer.registry import make_estimator
from umd_run.crlb import ekf_crlb as crlb

pytestmark = pytest.mark.unit

CELLS = [(0.10, 1.0), (0.16, 2.0), (0.20, 0.5), (0.12, 4.0), (0.20, 4.0)]   # last: steps out
STEPOUT = len(CELLS) - 1
#: the EKF does not start at the truth: its start is off by these (m), its gap (2-D) by GAP_OFF,
#: and it is told so (sigma_p0, sigma_gap0); a local prior: a wider one is the acquire bank's job
START_OFF = (4e-3, -4e-3, 3e-3, -3e-3, 4e-3)
GAP_OFF = (3e-3, -3e-3, 2e-3, -2e-3, 3e-3)
PRIOR = {'sigma_p0': 4e-3, 'sigma_gap0': 4e-3}


def _run(mode: str) -> Trace:
    nominal = [PhysicalParams(gap=g) for g, _ in CELLS]
    truth = [p.replace(rpm_moment=p.rpm_moment * 1.05, umd_moment=p.umd_moment * 1.05,
                       fluid_viscosity=p.fluid_viscosity * 1.05,
                       slip_factor=p.slip_factor * 1.05) for p in nominal]
    belief = [p.replace(umd_initial_position=dy, gap=p.gap + dz)
              for p, dy, dz in zip(nominal, START_OFF, GAP_OFF)]
    w = np.array([2.0 * math.pi * f for _, f in CELLS])

    def schedule(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([triangle_command(t, x) for x in w]), np.full(len(w), np.nan)

    return run_pipeline(truth=truth, belief=belief, schedule=schedule, duration=32.0,
                        sim_options=SimOptions(cogging_torque=2e-5, seed=7), estimator='ekf',
                        estimator_options={'mode': mode, **PRIOR}, record_every=5)


@pytest.fixture(scope='module', params=['1d', '2d'])
def trace(request: pytest.FixtureRequest) -> tuple[str, Trace]:
    return request.param, _run(request.param)


def test_converges_on_every_coupled_cell(trace: tuple[str, Trace]) -> None:
    mode, tr = trace
    for i, (gap, f) in enumerate(CELLS):
        if i == STEPOUT:
            continue
        assert tr.slips[i] == 0, f'cell {gap} m / {f} Hz should stay coupled'
        err = np.abs(tr.p_est[i, :, 1] - tr.p_true[i, :, 1])
        last = err[-err.size // 4:]          # the last 8 s
        assert err.mean() < 2e-3, f'{mode} {gap}/{f}: MAE {err.mean() * 1e3:.2f} mm'
        assert last.max() < 4e-3, f'{mode} {gap}/{f}: late error {last.max() * 1e3:.2f} mm'
        if mode == '2d':
            gerr = np.abs(tr.p_est[i, :, 2] - tr.p_true[i, :, 2])
            assert gerr[-gerr.size // 4:].mean() < 5e-3, f'gap error {gerr.mean() * 1e3:.1f} mm'


def test_error_bars_are_calibrated(trace: tuple[str, Trace]) -> None:
    """|error| <= 2 sigma at least 90 % of the time, pooled over the coupled cells."""
    mode, tr = trace
    inside = []
    for i in range(len(CELLS)):
        if i == STEPOUT:
            continue
        e = np.abs(tr.p_est[i, :, 1] - tr.p_true[i, :, 1])
        s = np.sqrt(tr.cov[i, :, 1, 1])
        assert np.all(np.isfinite(s)) and np.all(s > 0)
        inside.append(e <= 2.0 * s)
    frac = float(np.mean(np.concatenate(inside)))
    assert frac >= 0.90, f'{mode}: only {frac:.1%} within 2 sigma'


def test_stepout_flagged_and_estimate_stays_sane(trace: tuple[str, Trace]) -> None:
    mode, tr = trace
    i = STEPOUT
    assert tr.slips[i] > 0                         # the truth: it really stepped out
    flagged = ~tr.coupled_est[i]
    assert flagged[tr.t > 5.0].mean() > 0.7, 'step-out not reported'
    assert not (~tr.coupled_est[:STEPOUT, tr.t > 3.0]).any(), 'false step-out on coupled cells'
    assert np.all(np.abs(tr.p_est[i, :, 1]) <= 0.25 + 1e-9)      # within the tube
    sd = np.sqrt(tr.cov[i, :, 1, 1])
    assert sd[-1] > 3.0 * sd[tr.t > 3.0][0], 'covariance did not grow while stepped out'
    assert np.all(np.isfinite(tr.p_est[i]))


def _burst_run(**options: object) -> tuple[Trace, float]:
    """2 Hz, then 1.5 s at three times the true step-out frequency (4-5.5 s), then 2 Hz: the
    over-speed a controller's mistake or a bad set point makes. The EKF starts 3 mm off."""
    from umd_physics.stepout import StepoutModel
    truth = PhysicalParams(gap=0.12)
    belief = truth.replace(rpm_moment=truth.rpm_moment * 0.95, umd_initial_position=3e-3)
    burst = 3.0 * float(StepoutModel.from_params(truth).omega_c(truth.gap))
    w = 2.0 * math.pi * 2.0

    def schedule(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([burst if 4.0 <= t < 5.5 else w]), np.array([np.nan])
    tr = run_pipeline(truth=[truth], belief=[belief], schedule=schedule, duration=9.0,
                      sim_options=SimOptions(seed=5), estimator='ekf',
                      estimator_options={'sigma_p0': 4e-3, **options}, record_every=5)
    return tr, burst


def test_an_overspeed_burst_is_flagged_within_it_and_not_dead_reckoned_at_the_magnets_rate(
        ) -> None:
    """The coupling monitor needs 1.8 s of statistics after a speed jump, longer than the
    burst; the over-speed rule (faster than 1.3 x the belief's step-out frequency) flags it at
    once. Meanwhile the estimate moves at most at the slip rate (Adler's), not at half the
    magnet's as before: the truth barely moves. After the burst the roller is coupled again."""
    tr, _ = _burst_run()
    t, out = tr.t, ~tr.coupled_est[0]
    assert tr.slips[0] > 0                                 # the truth really stepped out
    inside = (t >= 4.3) & (t < 5.5)
    assert out[inside].mean() > 0.9, f'flagged in {out[inside].mean():.0%} of the burst'
    assert not out[(t > 1.0) & (t < 4.0)].any(), 'false step-out before the burst'
    assert not out[t > 6.5].any(), 'not coupled again after the burst'
    i0, i1 = np.searchsorted(t, 4.0), np.searchsorted(t, 5.5)
    moved_est = abs(tr.p_est[0, i1, 1] - tr.p_est[0, i0, 1])
    moved_true = abs(tr.p_true[0, i1, 1] - tr.p_true[0, i0, 1])
    assert moved_true < 5e-3 and moved_est < 10e-3, (moved_true, moved_est)
    err = abs(tr.p_est[0, i1, 1] - tr.p_true[0, i1, 1])
    assert err <= 3.0 * math.sqrt(tr.cov[0, i1, 1, 1]), 'sigma does not cover the burst'
    # without the rule the monitor alone does not see the burst at all (what the rule fixes)
    blind, _ = _burst_run(overspeed_factor=0.0)
    assert not (~blind.coupled_est[0][inside]).any()


def test_known_start_ekf_beats_thesis_baseline_by_far() -> None:
    """Same input, same cell, both given the true start: the EKF's error is a fraction of the
    thesis estimator's."""
    prm = PhysicalParams(gap=0.12)
    w = 2.0 * math.pi * 2.0

    def schedule(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([triangle_command(t, w, (4.0, 12.0))]), np.array([np.nan])

    out = {}
    for name in ('ekf', 'thesis'):
        tr = run_pipeline(truth=[prm], schedule=schedule, duration=16.0, estimator=name,
                          record_every=5)
        out[name] = float(np.mean(np.abs(tr.p_est[0, :, 1] - tr.p_true[0, :, 1])))
    assert out['ekf'] < out['thesis'] / 3.0, out


def test_crlb_is_positive_and_below_the_error() -> None:
    prm = PhysicalParams(gap=0.14)
    b1 = crlb(prm, omega=2.0 * math.pi * 2.0, duration=8.0, flips=(2.0, 6.0))
    b2 = crlb(prm, omega=2.0 * math.pi * 2.0, duration=8.0, flips=(2.0, 6.0), mode='2d')
    assert 0.0 < b1[0] < 2e-3 and b1[1] == 0.0
    assert b2[0] >= b1[0] * 0.99          # estimating the gap too cannot make p_y easier
    assert b2[1] > 0.0


def test_invalid_options_are_refused() -> None:
    with pytest.raises(ParameterError, match='mode'):
        make_estimator('ekf', PhysicalParams(), 1, mode='3d')
    with pytest.raises(ParameterError, match='block'):
        make_estimator('ekf', PhysicalParams(), 1, block=0)


def test_nan_torque_is_a_prediction_only_step() -> None:
    est = make_estimator('ekf', PhysicalParams(), 1)
    th = 0.0
    for _ in range(40):
        th += 0.05
        out = est.update(th, 25.0, np.nan)
    assert np.all(np.isfinite(out.p)) and np.all(np.isfinite(out.cov))


def test_known_start_dob_acceleration_residual_is_learned_not_position() -> None:
    """A +-90 deg, 4 s magnet dither off the axis (gap 100 mm, p_y = 100 mm), ideal sensors:
    the DOB's output then carries a term proportional to the shaft acceleration (-0.17 J with
    the simulator's 5 kHz velocity loop). The EKF's j state learns it and the estimate stays on
    the truth; the same filter with j pinned at 0 (sigma_j0 = 0, the earlier model) drifts by
    more than a millimetre, so this test can tell them apart. The dither peaks at 2.5 rad/s, so
    both take position updates at every speed here (omega_min = 0)."""
    from umd_run.experiments import common

    prm = PhysicalParams(gap=0.10, umd_initial_position=0.10)
    cell = common.CellSpec(prm, prm, 0.0, 0)
    amp, wd = 0.5 * math.pi, 2.0 * math.pi / 4.0
    run = common.run_cells(
        [cell], duration=40.0, command=lambda t: np.full(1, amp * wd * math.cos(wd * t)),
        estimators=[common.EstimatorSpec('ekf', {'omega_min': 0.0}),
                    common.EstimatorSpec('ekf', {'omega_min': 0.0, 'sigma_j0': 0.0})],
        sim_options=SimOptions(current_noise=0.0, encoder_counts=2**20))
    late = run.t > 20.0
    err = {lab: np.abs(run.p_est[lab][0, late, 1] - run.p_true[0, late, 1]).max()
           for lab in run.p_est}
    with_j, without_j = err['ekf:omega_min=0.0'], err['ekf:omega_min=0.0,sigma_j0=0.0']
    assert with_j < 0.3e-3, err
    assert without_j > 1.0e-3, err


@pytest.mark.parametrize('compiled', [False, True])
def test_the_pattern_lock_is_found_from_the_speed(compiled: bool) -> None:
    # with pattern_lock the pattern weighs fully only where a sample is a whole number of
    # encoder counts (4.00 Hz: 16), and at pattern_unlocked of its size elsewhere (4.05 Hz:
    # 16.2 counts); the detector reads the measured speed, so the drive's ripple is in it
    prm = PhysicalParams(gap=0.16)
    u = EkfOptions().pattern_unlocked
    for hz, want in ((4.0, 1.0), (4.05, u)):
        sim = Simulator(prm, SimOptions(cogging_torque=2e-4, seed=1))
        dob = DisturbanceObserver(DobConfig.from_params(prm))
        e = make_estimator('ekf', prm, 1, pattern_lock=0.02, compiled=compiled)
        for k in range(1500):
            s = sim.step(2 * math.pi * hz)
            e.update(s.theta[0], s.omega[0], dob.update(s.effort, s.omega)[0])
        f = e._lock_factor()
        assert f is not None and f[0] == pytest.approx(want, abs=0.05), (hz, f)
    # and R takes it: the pattern's share scales with the factor squared
    w = np.array([2 * math.pi * 4.05])
    bare = make_estimator('ekf', prm, 1, pattern_error=0.0).carrier_r(w)[0][0]
    full = e.carrier_r(w)[0][0] - bare
    assert e.carrier_r(w, lock=np.array([u]))[0][0] - bare == pytest.approx(u * u * full)
    # without the option there is no factor, and the pattern weighs alike at every speed
    assert make_estimator('ekf', prm, 1)._lock_factor() is None


def test_the_pattern_weighs_in_r_but_not_in_the_nis() -> None:
    # R's pattern term is a weight against a persistent error, not noise: it must not dull the
    # NIS that declares 'lost' (with it there, a long run's step-out went unnoticed)
    prm = PhysicalParams()
    w = np.array([2 * math.pi * 2.0])
    plain = make_estimator('ekf', prm, 1, quantisation_r='carrier', pattern_error=0.0)
    weighed = make_estimator('ekf', prm, 1, quantisation_r='carrier', pattern_error=6.0)
    (rc0, rb0), (rc6, rb6) = plain.carrier_r(w), weighed.carrier_r(w)
    amp = 6.0 * prm.rotor_inertia * (2 * math.pi / 2000 / math.sqrt(12)) * (2 * w[0]) ** 2 \
        * prm.observer_cutoff / math.hypot(prm.observer_cutoff, 2 * w[0])
    assert rc6[0] - rc0[0] == pytest.approx(amp ** 2 / 2, rel=1e-9)   # a sinusoid's variance
    assert rb6[0] == rb0[0] == pytest.approx(plain._r_noise)
    # the default R is the per-block variance plus the pattern at six times its size; without
    # the pattern, nothing is added
    default = make_estimator('ekf', prm, 1)
    assert default.carrier_r(w)[0][0] == pytest.approx(plain._r_noise + amp ** 2 / 2, rel=1e-9)
    assert default.carrier_r(w)[1][0] == default._r_noise
    bare = make_estimator('ekf', prm, 1, pattern_error=0.0)
    assert bare.carrier_r(w)[0][0] == bare.carrier_r(w)[1][0] == bare._r_noise
