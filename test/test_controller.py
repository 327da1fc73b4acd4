"""Position controllers: the step-out model, the safe controller's logic, and a closed loop.

Three kinds: pure unit tests of :class:`SafeController`; the step-out model against a direct
integration and against the batched simulator's pole slips; a reduced pid-steps closed loop
(mismatched truth, cogging, default noise) in which the command is checked against the step-out
frequency of the *true* physics at the *true* position, and the simulator's coupling state.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator
from umd_controller.pid import PidController
from umd_controller.registry import CONTROLLERS, make_controller
from umd_controller.safe import STATES, SafeConfig, SafeController
from umd_physics.stepout import (EPS_C, StepoutModel, critical_ratio, eq4_stepout_frequency,
                                    phase_locked, stepout_frequency_numeric)

pytestmark = pytest.mark.unit

H = 1.0 / 500.0
PRM = PhysicalParams()


def _p(py: float, gap: float = 0.12, n: int = 1) -> np.ndarray:
    p = np.zeros((n, 3))
    p[:, 1] = py
    p[:, 2] = -gap
    return p


def _cov(sy: float, sz: float = 0.0, n: int = 1) -> np.ndarray:
    c = np.zeros((n, 3, 3))
    c[:, 1, 1] = sy * sy
    c[:, 2, 2] = sz * sz
    return c


def _goal(gy: float, n: int = 1) -> np.ndarray:
    g = np.zeros((n, 3))
    g[:, 1] = gy
    return g


def _safe(n: int = 1, **kw: float) -> SafeController:
    return SafeController(SafeConfig(**kw), PRM, n)


# ---------------------------------------------------------------------------- step-out model
def test_critical_ratio_matches_constant() -> None:
    assert critical_ratio() == pytest.approx(EPS_C, abs=2e-4)
    assert phase_locked(0.5)                  # quasi-static bound: always locked
    assert phase_locked(EPS_C - 0.01)
    assert not phase_locked(EPS_C + 0.01)


def test_model_scaling_against_direct_integration() -> None:
    """The similarity law Omega_c = EPS_C m B0 / c_r against the full geometry, other params.

    The direct integration over a finite number of turns misses the slow slips just above
    the critical value, so it reads a few per cent high; never low.
    """
    other = PRM.replace(rpm_moment=30.0, fluid_viscosity=0.5, umd_radius=4e-3)
    for prm, p in ((PRM, (0.0, 0.0, -0.12)), (PRM, (0.0, 0.08, -0.10)),
                   (other, (0.0, -0.05, -0.16))):
        model = float(StepoutModel.from_params(prm).omega_c_at(np.array(p)))
        direct = stepout_frequency_numeric(p, prm, turns=12, steps_per_turn=300, rel_tol=3e-3)
        assert 0.99 * model <= direct <= 1.08 * model


def test_eq4_is_not_the_stepout_frequency() -> None:
    """Eq. 4 with bulk drag and the mean field overestimates Omega_c several times."""
    model = float(StepoutModel.from_params(PRM).omega_c(0.12))
    assert eq4_stepout_frequency(PRM, 0.12) > 2.0 * model


def test_model_against_simulator_pole_slips() -> None:
    """Held roller, constant speed: no slip at 0.95 Omega_c, slips at 1.05 Omega_c."""
    other = PRM.replace(rpm_moment=30.0, umd_moment=0.7, fluid_viscosity=1.5)
    cases = [(PRM.replace(gap=0.10), 0.0), (PRM.replace(gap=0.14), 0.06),
             (PRM.replace(gap=0.20), 0.0), (other.replace(gap=0.13), -0.04)]
    prms, omegas = [], []
    for prm, py in cases:
        prm = prm.replace(umd_initial_position=py)
        oc = float(StepoutModel.from_params(prm).omega_c_at(np.array([0.0, py, -prm.gap])))
        for f in (0.95, 1.05):
            prms.append(prm)
            omegas.append(f * oc)
    om = np.array(omegas)
    sim = Simulator(prms, SimOptions(umd_held=True))
    for k in range(int(4.0 / H)):
        s = sim.step(om * min(1.0, k * H / 1.0))
    slips = s.slips.reshape(-1, 2)
    assert (slips[:, 0] == 0).all(), slips
    assert (slips[:, 1] > 0).all(), slips


def test_model_monotonic_and_inverse() -> None:
    m = StepoutModel.from_params(PRM)
    d = np.linspace(0.05, 0.4, 50)
    oc = m.omega_c(d)
    assert (np.diff(oc) < 0).all()
    assert np.allclose(m.distance_for(oc), d)
    # the thesis's finding at the default hardware: 200 mm / 4 Hz steps out, 2 Hz does not
    assert 2.0 * 2 * math.pi < m.omega_c(0.2) < 4.0 * 2 * math.pi


# ---------------------------------------------------------------------------- unit tests
def test_registry_keeps_pid_and_thesis() -> None:
    assert set(CONTROLLERS) >= {'safe', 'pid', 'thesis'}
    assert isinstance(make_controller('pid'), PidController)
    assert make_controller('thesis').name == 'thesis'
    ctl = make_controller('safe', 2, params=PRM, margin=0.5)
    assert isinstance(ctl, SafeController) and ctl.cfg.margin == 0.5 and ctl.n == 2
    # flat shared names instead of params=
    flat = make_controller('safe', 1, rpm_moment=11.0, kp=0.3)
    assert flat.params[0].rpm_moment == 11.0 and flat.cfg.kp == 0.3
    with pytest.raises(ParameterError):
        make_controller('nope')


def test_thesis_controller_is_unlimited() -> None:
    ctl = make_controller('thesis')
    u = ctl.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=np.ones(1, bool),
                   goal=_goal(0.10))
    oc = StepoutModel.from_params(PRM).omega_c(0.12)
    assert abs(float(u[0])) > 2.0 * oc


@pytest.mark.parametrize('kw', [dict(margin=0.0), dict(margin=1.2), dict(k_sigma=-1.0),
                                dict(accel_limit=0.0), dict(kp=-1.0), dict(omega_max=0.0),
                                dict(stop_decel=-5.0), dict(ki=math.nan)])
def test_invalid_config_is_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ParameterError):
        SafeConfig(**kw)


def test_params_length_and_dt_checked() -> None:
    with pytest.raises(ParameterError):
        SafeController(SafeConfig(), [PRM, PRM], 3)
    ctl = _safe()
    with pytest.raises(ParameterError):
        ctl.update(dt=0.0, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.01))


def test_limit_monotonic_in_distance_and_pessimistic_in_sigma() -> None:
    n = 40
    ctl = _safe(n)
    p = _p(0.0, n=n)
    p[:, 1] = np.linspace(-0.2, 0.0, n)          # |p| decreasing along the cells
    lim, oc, d, _ = ctl.limit_for(p, _cov(1e-3, n=n))
    assert (np.diff(d) < 0).all() and (np.diff(lim) > 0).all()
    assert np.allclose(lim, 0.6 * oc)
    sig = np.linspace(0.0, 0.05, n)
    cov = np.zeros((n, 3, 3))
    cov[:, 1, 1] = sig**2
    lim2, _, d2, s2 = ctl.limit_for(_p(0.1, n=n), cov)
    assert (np.diff(lim2) < 0).all() and (np.diff(d2) > 0).all()
    # the line-of-sight sigma is the p_y sigma projected on p_hat
    assert np.allclose(s2, sig * 0.1 / math.hypot(0.1, 0.12))
    # 2-D: the estimated gap and its uncertainty enter the limit
    one = _safe()
    lim_a, *_ = one.limit_for(_p(0.0, 0.12), _cov(1e-3, 0.0))
    lim_b, *_ = one.limit_for(_p(0.0, 0.12), _cov(1e-3, 0.01))
    lim_c, *_ = one.limit_for(_p(0.0, 0.15), _cov(1e-3, 0.0))
    assert lim_b[0] < lim_a[0] and lim_c[0] < lim_a[0]
    assert lim_b[0] == pytest.approx(0.6 * StepoutModel.from_params(PRM).omega_c(0.15))


def test_limit_never_exceeded_random_inputs() -> None:
    rng = np.random.default_rng(3)
    n = 16
    ctl = _safe(n, kp=5.0, ki=1.0, kd=0.5, accel_limit=500.0)
    for _ in range(600):
        p = np.zeros((n, 3))
        p[:, 1] = rng.uniform(-0.25, 0.25, n)
        p[:, 2] = -rng.uniform(0.08, 0.25, n)
        cov = _cov(1e-3, n=n) * rng.uniform(0.0, 100.0, n)[:, None, None]
        goal = _goal(0.0, n=n)
        goal[:, 1] = rng.uniform(-0.25, 0.25, n)
        cpl = rng.uniform(size=n) > 0.1
        u = ctl.update(dt=H, p_est=p, cov=cov, coupled=cpl, goal=goal)
        assert (np.abs(u) <= ctl.last_limit + 1e-9).all()
        assert np.array_equal(u, ctl.last_command)


def test_slew_limit() -> None:
    ctl = _safe(accel_limit=100.0)
    prev = 0.0
    us = []
    for _ in range(400):
        u = float(ctl.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True],
                             goal=_goal(0.10))[0])
        assert abs(u - prev) <= 100.0 * H + 1e-12
        us.append(u)
        prev = u
    assert us[-1] == pytest.approx(float(ctl.last_limit[0]))      # ramped up to the limit
    assert STATES[int(ctl.last_state[0])] == 'limited'


def test_limit_drop_overrides_slew() -> None:
    """When the limit drops faster than the slew rate (sigma jumps), the limit wins."""
    ctl = _safe(accel_limit=1000.0)
    for _ in range(200):
        ctl.update(dt=H, p_est=_p(0.05), cov=_cov(1e-4), coupled=[True], goal=_goal(0.15))
    high = float(ctl.last_command[0])
    u = float(ctl.update(dt=H, p_est=_p(0.05), cov=_cov(0.03), coupled=[True],
                         goal=_goal(0.15))[0])
    assert u == pytest.approx(float(ctl.last_limit[0])) and u < high - 1000.0 * H


def test_anti_windup() -> None:
    # saturated (a tiny hardware clamp) within the integral zone: the integrator must not grow
    sat = _safe(omega_max=0.01, ki=1.0, integral_zone=0.01)
    free = _safe(ki=1.0, integral_zone=0.01, kp=0.0, accel_limit=1e5)
    for _ in range(100):
        sat.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.005))
        free.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.005))
    assert sat._i[0] == 0.0
    assert free._i[0] == pytest.approx(0.005 * 100 * H)
    # far from the goal (outside the zone) nothing is integrated either
    far = _safe(ki=1.0, integral_zone=0.01)
    for _ in range(100):
        far.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.05))
    assert far._i[0] == 0.0
    # and the clamp holds
    clamp = _safe(ki=1.0, integral_zone=1.0, integral_limit=1e-4, kp=0.0, accel_limit=1e5)
    for _ in range(1000):
        clamp.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.005))
    assert clamp._i[0] == pytest.approx(1e-4)


def test_approach_law_is_continuous_linear_at_the_goal_and_braking_far() -> None:
    ctl = _safe(kp=5.0, ki=0.0, accel_limit=5.0, margin=1.0, omega_max=1e4)
    raws = []
    for gy in (1e-8, 1e-3, 0.03):
        ctl.reset()
        ctl.update(dt=H, p_est=_p(0.0), cov=_cov(1e-5), coupled=[True], goal=_goal(gy))
        raws.append(float(ctl.last_raw[0]) * PRM.slip_factor)
    dec = 0.8 * 5.0 * PRM.slip_factor
    assert raws[0] == pytest.approx(5.0 * 1e-8, rel=1e-3)           # slope kp at the goal
    c = dec / 5.0
    assert raws[1] == pytest.approx(math.sqrt(2 * dec * 1e-3 + c * c) - c)
    assert raws[2] / math.sqrt(2 * dec * 0.03) > 0.9                  # the braking curve


def test_derivative_on_measurement_not_on_goal() -> None:
    a = _safe(kp=0.0, kd=1.0, ki=0.0, accel_limit=1e6)
    a.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.0))
    a.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.05))
    assert a.last_raw[0] == 0.0                 # a goal step gives no derivative kick
    a.update(dt=H, p_est=_p(1e-4), cov=_cov(1e-4), coupled=[True], goal=_goal(0.05))
    assert a.last_raw[0] < 0.0                  # moving towards +y is damped


def test_stepout_and_invalid_estimate_ramp_to_zero() -> None:
    ctl = _safe(accel_limit=1000.0, stop_decel=100.0)
    for _ in range(300):
        ctl.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[True], goal=_goal(0.10))
    u0 = float(ctl.last_command[0])
    assert u0 > 10.0
    us = [float(ctl.update(dt=H, p_est=_p(0.0), cov=_cov(1e-4), coupled=[False],
                           goal=_goal(0.10))[0]) for _ in range(int(u0 / (100.0 * H)) + 2)]
    assert all(b <= a for a, b in zip(us, us[1:]))
    assert us[-1] == 0.0 and STATES[int(ctl.last_state[0])] == 'stepped_out'
    assert us[0] == pytest.approx(u0 - 100.0 * H)
    bad = _p(0.0)
    bad[0, 1] = math.nan
    ctl.update(dt=H, p_est=bad, cov=_cov(1e-4), coupled=[True], goal=_goal(0.10))
    assert STATES[int(ctl.last_state[0])] == 'invalid' and ctl.last_command[0] == 0.0
    d = ctl.diagnostics()
    assert d['state'] == 'invalid' and float(d['stepout_limit_rad_s']) > 0.0


def test_braking_curve_stops_without_overshoot_on_an_integrator() -> None:
    """Ideal integrator plant, slew-limited: the braking curve lands on the goal."""
    ctl = _safe(kp=5.0, ki=0.0, accel_limit=10.0, margin=1.0)
    y = 0.0
    peak = 0.0
    for _ in range(int(30.0 / H)):
        u = float(ctl.update(dt=H, p_est=_p(y), cov=_cov(1e-5), coupled=[True],
                             goal=_goal(0.05))[0])
        y += PRM.slip_factor * u * H
        peak = max(peak, y)
    assert abs(y - 0.05) < 1e-4 and peak - 0.05 < 5e-4


@pytest.mark.parametrize('gap,step', [(0.12, 0.01), (0.12, 0.15), (0.18, 0.10),
                                      (0.10, -0.15)])
def test_moves_in_near_minimum_time_and_never_needs_the_limit_to_override_the_slew(
        gap: float, step: float) -> None:
    """Ideal integrator plant, the estimate exact: the closed loop is within 1.25 t_min.

    t_min (umd_controller.profile) is the two-pass minimum under the same step-out limit along
    the path and acceleration limit; the controller plans its braking at brake_fraction 0.8
    (time factor <= 1/sqrt(0.8)) and adds the linear tail at the goal. The look-ahead makes
    it slow down before the step-out limit drops, so the command never jumps by more than the
    slew limit, and it never exceeds margin Omega_c at the true position.
    """
    from umd_controller.profile import time_optimal
    prm = PRM.replace(gap=gap)
    ctl = SafeController(SafeConfig(), prm, 1)
    c = ctl.cfg
    model = StepoutModel.from_params(prm)
    y, u_prev, t, settle = 0.0, 0.0, 0.0, None
    for _ in range(int(120.0 / H)):
        u = float(ctl.update(dt=H, p_est=_p(y, gap), cov=_cov(1e-12), coupled=[True],
                             goal=_goal(step))[0])
        assert abs(u - u_prev) <= c.accel_limit * H + 1e-9
        assert abs(u) <= c.margin * float(model.omega_c(math.hypot(y, gap))) + 1e-9
        u_prev = u
        y += prm.slip_factor * u * H
        t += H
        if abs(y - step) > 1e-3:
            settle = None
        elif settle is None:
            settle = t
    t_min = time_optimal(0.0, step, gap=gap, coefficient=model.coefficient, margin=c.margin,
                         omega_max=c.omega_max, slip_factor=prm.slip_factor,
                         accel_limit=c.accel_limit).t_min
    assert settle is not None and abs(y - step) < 2e-4
    assert settle <= 1.25 * t_min


# ---------------------------------------------------------------------------- closed loop
class _Truth:
    """Estimator stand-in that reports the simulator's true position (controller-only check)."""

    name = 'truth'

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.n = sim.n

    def notify_gap(self, mask: object, seconds: float) -> None:
        """Nothing to do."""

    def update(self, theta: object, omega: object, torque: object) -> object:
        from umd_localizer.base import LocalizerOutput
        s = self.sim.state
        cov = np.zeros((self.n, 3, 3))
        cov[:, 1, 1] = 1e-8
        return LocalizerOutput(p=s.p_rob.copy(), cov=cov, coupled=np.ones(self.n, bool),
                               valid=np.ones(self.n, bool))


class _PerCell:
    """Cell 0 driven by ``a``, cell 1 by ``b`` (both built for n = 1)."""

    name = 'per-cell'
    n = 2

    def __init__(self, a: object, b: object) -> None:
        self.a, self.b = a, b

    def update(self, **kw: np.ndarray) -> np.ndarray:
        one = [{k: (v if k == 'dt' else np.asarray(v)[i:i + 1]) for k, v in kw.items()}
               for i in range(2)]
        return np.concatenate([self.a.update(**one[0]), self.b.update(**one[1])])


def _mismatched(belief: PhysicalParams) -> PhysicalParams:
    """Truth 5 % off the belief, in the direction that lowers the true step-out frequency."""
    return belief.replace(rpm_moment=belief.rpm_moment * 0.95,
                          umd_moment=belief.umd_moment * 0.95,
                          fluid_viscosity=belief.fluid_viscosity * 1.05,
                          slip_factor=belief.slip_factor * 1.05)


def _closed_loop(*, estimator: str, steps: tuple[float, float], gap: float, duration: float,
                 second: str = 'safe') -> dict[str, np.ndarray]:
    """Cell 0: safe controller, cell 1: ``second``; mismatch and 2 % cogging on."""
    from rpm_observer.dob import DisturbanceObserver, DobConfig
    from umd_localizer.registry import make_estimator
    belief = PRM.replace(gap=gap)
    truth = _mismatched(belief)
    amp = 1e-7 * truth.rpm_moment * truth.umd_moment / gap**3
    sim = Simulator([truth, truth], SimOptions(cogging_torque=0.02 * amp, seed=1))
    dob = DisturbanceObserver(DobConfig.from_params(belief), 2)
    est = _Truth(sim) if estimator == 'truth' else make_estimator(estimator, [belief] * 2, 2)
    safe = make_controller('safe', 1, params=belief)
    ctl = _PerCell(safe, make_controller(second, 1, params=belief))
    true_model = StepoutModel.from_params(truth)
    goal = np.zeros((2, 3))
    goal[:, 1] = steps
    cmd = np.zeros(2)
    k = int(duration / H)
    rec = {key: np.zeros((k, 2)) for key in ('py', 'omega', 'oc_true', 'cmd', 'coupled')}
    rec['limit'] = np.zeros(k)
    for j in range(k):
        s = sim.step(cmd)
        out = est.update(s.theta, s.omega, dob.update(s.effort, s.omega))
        cmd = ctl.update(dt=H, p_est=out.p, cov=out.cov, coupled=out.coupled, goal=goal)
        rec['py'][j], rec['omega'][j], rec['cmd'][j] = s.p[:, 1], s.omega_true, cmd
        rec['oc_true'][j] = true_model.omega_c_at(s.p)
        rec['coupled'][j] = s.coupled
        rec['limit'][j] = safe.last_limit[0]
    rec['slips'] = s.slips.copy()
    return rec


def test_closed_loop_reaches_goal_without_stepout_truth_fed() -> None:
    """Controller logic alone: 5 cm reaches +-1 mm with <= 10 % overshoot; 'thesis' on 10 cm
    steps out. The safe cell never exceeds its own limit nor the TRUE step-out frequency."""
    r = _closed_loop(estimator='truth', steps=(0.05, 0.10), gap=0.12, duration=25.0,
                     second='thesis')
    py = r['py'][:, 0]
    assert abs(py[-1] - 0.05) < 1e-3
    assert py.max() - 0.05 <= 0.1 * 0.05
    assert np.abs(r['cmd'][:, 0]).max() <= r['limit'].max()
    assert (np.abs(r['cmd'][:, 0]) <= r['limit'] + 1e-9).all()
    assert (np.abs(r['omega'][:, 0]) < r['oc_true'][:, 0]).all()
    assert r['slips'][0] == 0 and r['coupled'][:, 0].all()
    # the thesis's unlimited PID on 10 cm: above step-out, pole slips
    assert np.abs(r['omega'][:, 1]).max() > r['oc_true'][:, 1].min()
    assert r['slips'][1] > 0


def test_closed_loop_with_ekf_known_start_never_exceeds_true_stepout() -> None:
    """With the EKF in the loop (mismatch, cogging, default noise): never steps out, moves to
    the goal. The step-out limit is checked against the truth at the true position."""
    r = _closed_loop(estimator='ekf', steps=(0.05, 0.01), gap=0.12, duration=25.0)
    for i in range(2):
        assert r['slips'][i] == 0 and r['coupled'][:, i].all()
        assert (np.abs(r['omega'][:, i]) < r['oc_true'][:, i]).all()
    assert (np.abs(r['cmd'][:, 0]) <= r['limit'] + 1e-9).all()
    assert abs(r['py'][-1, 0] - 0.05) < 5e-3 and abs(r['py'][-1, 1] - 0.01) < 3e-3
