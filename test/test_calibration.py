"""The drive calibration (issue 16): identification against the simulator's known truth, the
observer's compensation against its noise floor, refusals with reasons, the parameter file.

The truth is not the model: the simulated drive has a Stribeck rise near rest that the
calibration does not identify and the observer does not compensate, and its cogging is a
function of the true angle while the calibration only sees the quantised encoder.
"""
from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from msg_defs.errors import CalibrationRefused, ParameterError
from msg_defs.params import PhysicalParams, load_params_file
from rpm_calib.core import (CalibConfig, MotionConfig, calibration_motion, identify,
                            summary_lines)
from rpm_calib.report import params_yaml
from rpm_observer.dob import DisturbanceObserver, DobConfig
from rpm_sim.model import SimOptions
from umd_physics.friction import ripple_factor

from bags.calibrate import Run, calibrate, read_run, simulate_run, write_run

BIN = Path(sys.executable).parent
BASE = PhysicalParams()
#: cogging truth, N*m: 1x and 2x from magnet and holder, 6x from the motor's poles
COGGING = tuple(1e-3 * v for v in (0.1, -0.05, 0.3, 0.8, 0, 0, 0, 0, 0, 0, 0.6, -0.2))
TC, DTC = 2e-3, 2e-4
REAL = SimOptions(sim_coulomb_friction=TC, sim_coulomb_asymmetry=DTC, stribeck_torque=5e-4,
                  stribeck_velocity=0.5, sim_cogging_harmonics=COGGING, seed=11)
#: a shorter motion than the tool's default, to keep the tests quick
MOTION = MotionConfig(hold=1.0, slow_turns=1.5)
W_MAX = 2.0 * math.pi * max(MOTION.speeds_hz)


def _within(got: float, want: float, rel: float, abs_tol: float) -> bool:
    return abs(got - want) <= max(rel * abs(want), abs_tol)


@pytest.fixture(scope='module')
def mean_current_run() -> Run:
    """A drive that reports its current averaged over the sample period."""
    return simulate_run(BASE, replace(REAL, current_sampling='mean'), motion=MOTION)


@pytest.fixture(scope='module')
def point_run() -> Run:
    """The default sensors: the current sampled at the sample instant."""
    return simulate_run(BASE, REAL, motion=MOTION)


@pytest.mark.physics
def test_identifies_the_simulated_drive(mean_current_run: Run) -> None:
    """J within 3 %; B, T_c+-, and the cogging harmonics 1..6 within 5 % or 0.05 mN*m (for B:
    |dB| * the top speed)."""
    cal = calibrate(mean_current_run, CalibConfig(harmonics=12))
    truth = {'rotor_inertia': BASE.rotor_inertia, 'viscous_friction': BASE.viscous_friction,
             'coulomb_friction': TC, 'coulomb_friction_asymmetry': DTC}
    print('\n'.join(summary_lines(cal, truth)))
    assert abs(cal.rotor_inertia / BASE.rotor_inertia - 1.0) < 0.03, cal.rotor_inertia
    assert _within(cal.viscous_friction * W_MAX, BASE.viscous_friction * W_MAX, 0.05, 5e-5)
    assert _within(cal.coulomb_positive, TC + DTC, 0.05, 5e-5)
    assert _within(cal.coulomb_negative, TC - DTC, 0.05, 5e-5)
    assert _within(cal.coulomb_friction_asymmetry, DTC, 0.05, 5e-5)
    for i in range(12):            # a1, b1 ... a6, b6
        assert _within(cal.cogging_harmonics[i], COGGING[i], 0.05, 5e-5), (i, cal)
    # the orders the truth does not have stay near 0
    assert max(abs(v) for v in cal.cogging_harmonics[12:]) < 5e-5
    assert 'K_t is not identifiable' in cal.notes[0]


@pytest.mark.physics
def test_point_sampled_current_hides_part_of_the_inertia(point_run: Run) -> None:
    """With the current sampled at instants, each set-point step's current transient (a few
    ms) falls partly between samples: J comes out low, and that low J is the one the observer
    needs with those sensors (its torque during reversals is closer to 0)."""
    cal = calibrate(point_run)
    ratio = cal.rotor_inertia / BASE.rotor_inertia
    assert 0.6 < ratio < 0.9, ratio
    w = 2.0 * math.pi

    def cmd(t: float) -> float:
        return w if (t % 4.0) < 2.0 else -w

    r = simulate_run(BASE, replace(REAL, seed=4), command=cmd, duration=8.0)
    belief = cal.apply(BASE)
    rms = []
    for prm in (belief, belief.replace(rotor_inertia=BASE.rotor_inertia)):
        tq = DisturbanceObserver(DobConfig.from_params(prm)).run(r.effort, r.omega, r.theta)
        rms.append(float(np.sqrt(np.mean(tq[250:] ** 2))))
    print(f'point-sampled current: J identified / true {ratio:.3f}; observer rms with it '
          f'{rms[0] * 1e3:.4f} mN*m, with the true J {rms[1] * 1e3:.4f} mN*m')
    assert rms[0] < rms[1], rms


def _observer_rms(opts: SimOptions, prm: PhysicalParams, cmd: object, seconds: float) -> float:
    r = simulate_run(BASE, opts, command=cmd, duration=seconds)
    tq = DisturbanceObserver(DobConfig.from_params(prm)).run(r.effort, r.omega, r.theta)
    return float(np.sqrt(np.mean(tq[250:] ** 2)))       # after the first 0.5 s


@pytest.mark.physics
@pytest.mark.parametrize('omega', [2.0 * math.pi, 7.0])
def test_compensated_observer_within_twice_its_noise_floor(point_run: Run, omega: float) -> None:
    """No roller, the thesis's reversing drive (flips at 4 s and 12 s), default sensors.

    Noise floor: the same observer on a friction-free, cogging-free motor with the same
    sensors and motion. 1 Hz is 4 encoder counts per sample, the quietest velocity, where the
    floor is lowest and the check is strict (uncompensated, it fails). 7 rad/s is not a whole
    number of counts: the coarse velocity's quantisation, through the observer's J g Omega
    term, then raises the floor to ~1.2 mN*m, and the check is weak there.
    """
    cal = calibrate(point_run)

    def cmd(t: float) -> float:
        return -omega if 4.0 <= t < 12.0 else omega

    floor = _observer_rms(SimOptions(seed=5), BASE, cmd, 16.0)
    comp = _observer_rms(replace(REAL, seed=5), cal.apply(BASE), cmd, 16.0)
    raw = _observer_rms(replace(REAL, seed=5), BASE, cmd, 16.0)
    print(f'omega {omega:.3f} rad/s: rms floor {floor * 1e3:.4f}, compensated '
          f'{comp * 1e3:.4f}, uncompensated {raw * 1e3:.4f} mN*m')
    assert comp < 2.0 * floor, (comp, floor)
    assert comp < 0.7 * raw, (comp, raw)
    if omega == 2.0 * math.pi:
        assert raw > 2.0 * floor, (raw, floor)       # the test can fail: without it, it does


#: a torque constant that ripples at 2 theta by 0.5 %: its error torque K_t I r falls on the
#: roller's 2 Omega carrier and flips with the friction when the motor reverses
RIPPLE = (0.0, 0.0, 0.005, 0.0)


@pytest.fixture(scope='module')
def ripple_run() -> Run:
    return simulate_run(BASE, replace(REAL, ripple_harmonics=RIPPLE, seed=12), motion=MOTION)


def _two_theta(tq: np.ndarray, theta: np.ndarray) -> float:
    """Amplitude (N*m) of the 2 theta component of ``tq`` by least squares."""
    a = np.column_stack((np.ones_like(theta), np.cos(2 * theta), np.sin(2 * theta)))
    x, *_ = np.linalg.lstsq(a, tq, rcond=None)
    return float(np.hypot(x[1], x[2]))


@pytest.mark.physics
def test_identifies_the_torque_ripple_and_the_observer_removes_it(
        ripple_run: Run, point_run: Run) -> None:
    """The ripple is identified within 3 sigma (sigma under 0.25 % of K_t I), and none is
    found on the drive without it. At a steady 1 Hz the uncompensated observer shows the
    ripple's error torque, of its closed-form size K_t I r = r (T_c + dT + B Omega) turning
    forward (within 30 %); with the identified ripple its 2 theta part is smaller, and within
    what the identification's sigma leaves (3 sigma of K_t I r, plus twice the same 2 theta
    part on the drive without ripple)."""
    cal = calibrate(ripple_run)
    rip, sd = cal.torque_ripple_harmonics, cal.sigma['torque_ripple_harmonics']
    assert isinstance(sd, tuple)
    print('\n'.join(summary_lines(cal)))
    for i, want in enumerate(RIPPLE):
        assert sd[i] < 2.5e-3, sd
        assert abs(rip[i] - want) <= 3.0 * sd[i], (i, rip[i], sd[i])
    clean = calibrate(point_run)
    amp = np.hypot(clean.torque_ripple_harmonics[2], clean.torque_ripple_harmonics[3])
    csd = clean.sigma['torque_ripple_harmonics']
    assert isinstance(csd, tuple) and amp <= 3.0 * max(csd[2], csd[3]), amp
    w = 2.0 * math.pi
    r = simulate_run(BASE, replace(REAL, ripple_harmonics=RIPPLE, seed=13),
                     command=lambda t: w, duration=6.0)
    keep = slice(1000, None)                                    # after 2 s
    r0 = simulate_run(BASE, replace(REAL, seed=13), command=lambda t: w, duration=6.0)
    raw_cal = cal.apply(BASE).replace(torque_ripple_harmonics=())
    out = {}
    for name, prm, run in (('raw', raw_cal, r), ('comp', cal.apply(BASE), r),
                           ('floor', clean.apply(BASE), r0)):
        tq = DisturbanceObserver(DobConfig.from_params(prm)).run(run.effort, run.omega,
                                                                 run.theta)
        out[name] = _two_theta(tq[keep], run.theta[keep])
    kti = TC + DTC + BASE.viscous_friction * w
    closed = RIPPLE[2] * kti
    left = 3.0 * math.hypot(sd[2], sd[3]) * kti + 2.0 * out['floor']
    print(f'2 theta at 1 Hz: uncompensated {out["raw"] * 1e3:.4f} mN*m (closed form '
          f'{closed * 1e3:.4f}), compensated {out["comp"] * 1e3:.4f} mN*m (bound '
          f'{left * 1e3:.4f}; no ripple {out["floor"] * 1e3:.4f})')
    assert abs(out['raw'] / closed - 1.0) < 0.3, out
    assert out['comp'] < out['raw'] and out['comp'] <= left, out


@pytest.mark.physics
def test_a_drive_without_friction_leaves_the_ripple_out() -> None:
    """With no friction the current is too small to show a ripple: it is left out with a
    note, not refused (a 5.5 % 'ripple' at order 4 was refused before)."""
    cal = calibrate(simulate_run(BASE, SimOptions(seed=101)))
    assert cal.torque_ripple_harmonics == ()
    assert any('torque ripple not identified' in n for n in cal.notes), cal.notes
    assert cal.sigma['torque_ripple_harmonics'] == ()
    assert abs(cal.coulomb_friction) < 2e-5


@pytest.mark.unit
def test_a_ripple_larger_than_a_motors_is_refused(ripple_run: Run) -> None:
    with pytest.raises(CalibrationRefused, match='torque ripple at order 2'):
        calibrate(ripple_run, CalibConfig(max_ripple=0.002))
    with pytest.raises(ParameterError, match='ripple_harmonics'):
        CalibConfig(ripple_harmonics=-1)


# ------------------------------------------------------------------------------- refusals
@pytest.mark.physics
def test_refuses_a_bag_with_one_direction_only(tmp_path: Path) -> None:
    run = simulate_run(BASE, REAL, motion=replace(MOTION, directions=(1,)))
    bag = tmp_path / 'one_way'
    write_run(bag, run)
    out = tmp_path / 'rig.yaml'
    p = subprocess.run([str(BIN / 'umd_calibrate'), str(bag), '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert 'one direction only' in p.stderr and 'forward' in p.stderr
    assert not out.exists()


@pytest.mark.physics
def test_refuses_a_bag_with_the_roller_coupled(tmp_path: Path) -> None:
    """The roller 0.12 m below the magnet follows it at the low speeds (and steps out at the
    high ones): its 2-theta torque changes with speed and direction."""
    run = simulate_run(BASE.replace(gap=0.12), SimOptions(tube_half_length=0.3, seed=2),
                       motion=MOTION, roller=True)
    bag = tmp_path / 'roller'
    write_run(bag, run)
    back, rejected = read_run(bag)
    assert rejected == 0 and back.stamps.size == run.stamps.size
    with pytest.raises(CalibrationRefused, match='roller is evidently coupled'):
        calibrate(back)


@pytest.mark.physics
def test_a_far_roller_is_accepted(point_run: Run) -> None:
    """The same check passes a roller-free run (the 2-theta cogging is the same everywhere)."""
    cal = calibrate(point_run)
    assert cal.roller_deviation_sigma < CalibConfig().roller_sigma


@pytest.mark.physics
def test_the_default_motion_is_far_from_a_roller_refusal() -> None:
    """The tool's own motion (8 slow turns) on the mismatch drive, ripple included: the speed
    the motion only passes through between the slow turn's ramp and its plateau (0.5 s at
    3.3 rad/s) once fitted a 117 mN*m 2 theta 'deviation' at 5.8 sigma, a hair from refusal."""
    run = simulate_run(BASE, replace(REAL, ripple_harmonics=RIPPLE, seed=101))
    cal = calibrate(run)
    assert cal.roller_deviation < 5e-5 and cal.roller_deviation_sigma < 4.0, cal.roller_deviation


@pytest.mark.physics
def test_refuses_too_few_speeds_and_no_slow_turn() -> None:
    run = simulate_run(BASE, REAL, motion=MotionConfig(speeds_hz=(4.0, 8.0), hold=1.0,
                                                       slow_turns=0.0))
    with pytest.raises(CalibrationRefused) as exc:
        calibrate(run)
    text = str(exc.value)
    assert 'too few speeds forward' in text and 'too few speeds backward' in text
    assert 'no slow turn' in text
    # the ripple needs the slow turn as much as the cogging does
    with pytest.raises(CalibrationRefused, match='no slow turn'):
        calibrate(run, CalibConfig(harmonics=0, min_speeds=2))
    # with fewer demands (2 speeds, no cogging, no ripple) the same data identify the friction
    cal = calibrate(run, CalibConfig(harmonics=0, ripple_harmonics=0, min_speeds=2))
    assert _within(cal.coulomb_friction, TC, 0.05, 5e-5)


@pytest.mark.unit
def test_refuses_without_velocity_steps() -> None:
    """Synthetic constant speeds with no ramp between them: J is refused."""
    h = 0.002
    t = np.arange(0, 6.0, h)
    w = np.where(t < 3.0, 3.0, -3.0)
    theta = np.cumsum(w) * h
    keep = np.abs(t - 3.0) > 0.3                  # the reversal is not in the data
    effort = 2e-3 * np.sign(w) + 1e-5 * np.random.default_rng(0).standard_normal(t.size)
    with pytest.raises(CalibrationRefused, match='no velocity steps'):
        identify(t[keep], theta[keep], effort[keep], CalibConfig(harmonics=0, min_speeds=1))


@pytest.mark.unit
def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(ParameterError, match='NaN'):
        identify([0.0, 1.0], [0.0, math.nan], [0.0, 0.0])
    with pytest.raises(ParameterError, match='equal 1-D'):
        identify([0.0, 1.0], [0.0], [0.0, 0.0])
    with pytest.raises(CalibrationRefused, match='usable windows'):
        identify(np.arange(100) * 0.002, np.zeros(100), np.zeros(100))


# -------------------------------------------------------------------------- parameter file
@pytest.mark.physics
def test_tool_writes_the_file_every_node_reads(point_run: Run, tmp_path: Path) -> None:
    """Bag -> umd_calibrate -> YAML: the same values as the in-memory calibration, readable by
    load_params_file + PhysicalParams (what every node and offline tool does)."""
    bag = tmp_path / 'cal'
    write_run(bag, point_run)
    out, fig = tmp_path / 'rig.yaml', tmp_path / 'fig.png'
    p = subprocess.run([str(BIN / 'umd_calibrate'), str(bag), '--out', str(out), '--figure',
                        str(fig)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert 'rotor_inertia' in p.stdout and 'K_t is not identifiable' in p.stdout
    prm = PhysicalParams.from_mapping(load_params_file(out))
    want = calibrate(point_run).apply(BASE)
    for name in ('rotor_inertia', 'viscous_friction', 'coulomb_friction',
                 'coulomb_friction_asymmetry'):
        assert getattr(prm, name) == pytest.approx(getattr(want, name), rel=1e-12)
    assert np.allclose(prm.cogging_harmonics, want.cogging_harmonics, rtol=1e-12, atol=0)
    assert prm.torque_constant == BASE.torque_constant          # not identified: kept
    assert fig.stat().st_size > 10_000


@pytest.mark.unit
def test_params_yaml_round_trip_and_empty_cogging(tmp_path: Path, point_run: Run) -> None:
    cal = calibrate(point_run, CalibConfig(harmonics=0, ripple_harmonics=0))
    text = params_yaml(cal, BASE)
    assert 'cogging_harmonics:' not in text           # a ROS parameter file cannot hold []
    assert 'torque_ripple_harmonics:' not in text
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    prm = PhysicalParams.from_mapping(load_params_file(path))
    assert prm.cogging_harmonics == () and prm.coulomb_friction > 0.0


# ---------------------------------------------------------------- shared parameters, DOB
@pytest.mark.unit
def test_array_parameter_is_validated() -> None:
    assert PhysicalParams(cogging_harmonics=[1e-4, 2e-4]).cogging_harmonics == (1e-4, 2e-4)
    with pytest.raises(ParameterError, match='multiple of 2'):
        PhysicalParams(cogging_harmonics=[1e-4])
    with pytest.raises(ParameterError, match='must be a number'):
        PhysicalParams(cogging_harmonics=['a', 'b'])
    with pytest.raises(ParameterError, match='must be finite'):
        PhysicalParams(cogging_harmonics=[math.inf, 0.0])
    with pytest.raises(ParameterError, match='coulomb_friction_asymmetry'):
        PhysicalParams(coulomb_friction=1e-3, coulomb_friction_asymmetry=2e-3)


@pytest.mark.unit
def test_observer_defaults_are_bit_identical_and_compensation_subtracts() -> None:
    rng = np.random.default_rng(1)
    k = 400
    theta = np.cumsum(rng.uniform(0.0, 0.02, k))
    omega = rng.uniform(-10.0, 10.0, k)
    effort = rng.normal(0.0, 1e-3, k)
    old = DobConfig(torque_constant=0.03, rotor_inertia=3e-5, viscous_friction=2e-6,
                    observer_cutoff=50.0, sample_rate=500.0)
    zero = replace(old, coulomb_friction=0.0, coulomb_friction_asymmetry=0.0,
                   cogging_harmonics=())
    a, b = DisturbanceObserver(old), DisturbanceObserver(zero)
    ya = np.array([a.update([effort[i]], [omega[i]])[0] for i in range(k)])
    yb = np.array([b.update([effort[i]], [omega[i]], theta=[theta[i]])[0] for i in range(k)])
    assert np.array_equal(ya, yb)
    # an effort that is exactly friction + cogging gives the same torque as no effort at all
    comp = replace(old, coulomb_friction=2e-3, coulomb_friction_asymmetry=1e-4,
                   cogging_harmonics=(3e-4, -1e-4, 0.0, 5e-4))
    fr = comp.friction(omega, theta)
    c = DisturbanceObserver(comp).run(effort + fr, omega, theta)
    ref = DisturbanceObserver(old).run(effort, omega)
    assert np.allclose(c, ref, rtol=0, atol=1e-15)
    with pytest.raises(ParameterError, match='no angle'):
        DisturbanceObserver(comp).update([0.0], [1.0])
    # a rippling torque constant: the same as the plain observer fed K_t I (1 + r), bit for bit
    rip = replace(comp, torque_ripple_harmonics=(0.0, 0.0, 0.01, -0.002))
    shaft = effort * ripple_factor(theta, rip.torque_ripple_harmonics)
    assert np.allclose(shaft, effort * (1.0 + 0.01 * np.cos(2 * theta)
                                        - 0.002 * np.sin(2 * theta)), rtol=1e-15, atol=0.0)
    assert np.array_equal(DisturbanceObserver(rip).run(effort, omega, theta),
                          DisturbanceObserver(comp).run(shaft, omega, theta))
    one = DisturbanceObserver(rip)
    yr = np.array([one.update([effort[i]], [omega[i]], theta=[theta[i]])[0] for i in range(k)])
    assert np.array_equal(yr, DisturbanceObserver(comp).run(shaft, omega, theta))
    with pytest.raises(ParameterError, match='ripple'):
        no_angle = DisturbanceObserver(replace(old, torque_ripple_harmonics=(0.0, 0.01)))
        no_angle.update([0.0], [1.0])
    # the ripple alone: the observer corrects the drive but subtracts no friction term
    only = replace(old, torque_ripple_harmonics=(0.0, 0.0, 0.01, 0.0))
    assert only.compensates and not only.subtracts_friction and comp.subtracts_friction
    assert np.array_equal(DisturbanceObserver(only).run(effort, omega, theta),
                          DisturbanceObserver(old).run(
                              effort * ripple_factor(theta, only.torque_ripple_harmonics), omega))


@pytest.mark.unit
def test_motion_turns_both_ways_and_ends_at_rest() -> None:
    t, w = calibration_motion(MOTION)
    assert w[0] == 0.0 and w[-1] == 0.0 and np.all(np.diff(t) > 0)
    assert w.max() == pytest.approx(W_MAX) and w.min() == pytest.approx(-W_MAX)


# ------------------------------------------------------------------------ the speed residual
def _q_response(prm: PhysicalParams, nu: float) -> complex:
    """The discrete Q-filter's response at the angular frequency ``nu`` (rad/s, signed)."""
    a = math.exp(-prm.observer_cutoff / prm.sample_rate)
    return (1.0 - a) / (1.0 - a * complex(math.cos(nu / prm.sample_rate),
                                          -math.sin(nu / prm.sample_rate)))


@pytest.mark.physics
def test_speed_residual_is_the_q_filtered_unmodelled_2theta_torque() -> None:
    """An unmodelled 2θ cogging C = a cos 2θ + b sin 2θ reaches the observer's output as
    Q(j 2W) C at a constant speed W (the closed form of the discrete Q-filter, each direction):
    :func:`speed_residuals` measures that within 5 % of its amplitude (measured: 0.9-1.1 % at
    1 Hz, 3.2-3.4 % at 2 Hz; the closed form leaves out the count-difference velocity's
    half-sample delay, W h = 2.5 % at 2 Hz, and the encoder's quantisation)."""
    from bags.calibrate import speed_residuals
    a2, b2 = 3e-4, -2e-4
    opts = SimOptions(sim_cogging_harmonics=(0.0, 0.0, a2, b2), seed=5)
    motion = MotionConfig(speeds_hz=(1.0,), hold=1.0, slow_turns=0.0,
                          residual_speeds_hz=(1.0, 2.0), residual_hold=6.0)
    run = simulate_run(BASE, opts, motion=motion)
    speeds = [d * 2 * math.pi * f for d in (1, -1) for f in (1.0, 2.0)]
    table, sig = speed_residuals(run, BASE, speeds)
    for i, w in enumerate(speeds):
        got = complex(table[3 * i + 1], -table[3 * i + 2])
        want = _q_response(BASE, 2 * w) * complex(a2, -b2)
        assert table[3 * i] == w
        assert abs(got - want) <= 0.05 * abs(want), (w, got, want)
        assert 0 < sig[i] < 0.04 * abs(want)
    with pytest.raises(CalibrationRefused, match='holds'):
        speed_residuals(run, BASE, [2 * math.pi * 3.0])       # a speed the run never held


@pytest.mark.physics
def test_speed_residual_calibration_lowers_the_observers_2theta_on_a_new_run() -> None:
    """The real drive (Coulomb, Stribeck, cogging, ripple): the table measured on one run takes
    most of the observer's 2θ output at the search speed out of another run's (its own noise
    seed), each way (measured: 9.3 -> 1.2 uN*m at +1.25 Hz, 5.7 -> 1.8 at -1.25 Hz); the
    identification before the residual part is the plain calibration's."""
    real = replace(REAL, ripple_harmonics=(0.0, 0.0, 0.005, 0.0))
    motion = replace(MOTION, residual_speeds_hz=(1.25,), residual_hold=16.0)
    cal = calibrate(simulate_run(BASE, real, motion=motion), motion=motion, base=BASE)
    plain = calibrate(simulate_run(BASE, real, motion=MOTION))
    assert cal.rotor_inertia == plain.rotor_inertia
    assert cal.cogging_harmonics == plain.cogging_harmonics
    assert len(cal.speed_residual_table) == 6
    with_table = cal.apply(BASE)
    without = with_table.replace(speed_residual_table=())
    for d in (1, -1):
        w = d * 2 * math.pi * 1.25
        new = simulate_run(BASE, replace(real, seed=77), command=lambda t: w, duration=18.0)
        k = 2 * int(BASE.sample_rate)
        comp = []
        for prm in (without, with_table):
            tq = DisturbanceObserver(DobConfig.from_params(prm)).run(new.effort, new.omega,
                                                                     new.theta)[k:]
            th = new.theta[k:]
            comp.append(abs(2 * np.mean((tq - tq.mean()) * np.exp(-2j * th))))
        assert comp[1] < 0.5 * comp[0], (d, comp)


@pytest.mark.physics
def test_tool_writes_the_speed_residual_table(point_run: Run, tmp_path: Path) -> None:
    """``umd_calibrate --residual-speeds``: the table (each speed both ways) in the file every
    node reads; a bag of the plain motion has no such plateaus and is refused with the reason
    (exit 3), before anything is written."""
    out = tmp_path / 'rig.yaml'
    args = ['--simulate', '--hold', '1', '--slow-turns', '1.5', '--residual-speeds', '1,2',
            '--residual-hold', '4', '--seed', '3']
    p = subprocess.run([str(BIN / 'umd_calibrate'), *args, '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.count('speed residual at') == 4
    prm = PhysicalParams.from_mapping(load_params_file(out))
    tab = np.asarray(prm.speed_residual_table).reshape(-1, 3)
    assert tab[:, 0].tolist() == pytest.approx([2 * math.pi, 4 * math.pi, -2 * math.pi,
                                                -4 * math.pi])
    assert np.all(np.abs(tab[:, 1:]) < 1e-4) and np.any(tab[:, 1:] != 0.0)
    assert DobConfig.from_params(prm).speed_residual_table == prm.speed_residual_table
    bag, out2 = tmp_path / 'cal', tmp_path / 'rig2.yaml'
    write_run(bag, point_run)
    p = subprocess.run([str(BIN / 'umd_calibrate'), str(bag), '--hold', '1', '--slow-turns',
                        '1.5', '--residual-speeds', '1.25', '--out', str(out2)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3 and 'speed residual needs' in p.stderr, p.stderr
    assert not out2.exists()
