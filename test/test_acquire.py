"""Global acquisition (the ``acquire`` bank of EKFs): it finds the roller from an unknown start on
a truth that is not the model (real drive, varying slip, tilted tube, a belief drawn per run),
says when it has, and says when it is lost; with a point prior it is the single EKF."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from msg_defs.topics import EstimateState
from rpm_sim.model import SimOptions
from umd_controller.search import SearchMotion, search_command
from umd_localizer.acquire import AcquiringLocalizer, _grid
from umd_localizer.registry import ESTIMATORS, make_estimator
from umd_localizer.stream import LocalizerStream
from umd_run.experiments import common
from umd_run.experiments.acquisition import TRUTH_EFFECTS, draw_run, lock_time


@pytest.mark.unit
def test_hypotheses_cover_the_prior_inside_the_tube() -> None:
    g = _grid(0.0, 0.1, 0.08, 0.01, 0.25)
    assert g[0] == pytest.approx(-0.08) and g[-1] == pytest.approx(0.08) and g.size == 17
    g = _grid(0.2, 0.1, 0.08, 0.01, 0.25)          # clipped to the tube's end
    assert g.max() <= 0.25 and g.min() == pytest.approx(0.12)
    assert _grid(0.03, 0.004, 0.08, 0.01, 0.25).tolist() == [0.03]   # a point prior: one
    assert 'acquire' in ESTIMATORS


@pytest.mark.unit
@pytest.mark.parametrize('gap_sigma', [0.002, 0.008])
def test_one_gap_hypothesis_starts_at_the_priors_own_sigma(gap_sigma: float) -> None:
    # a gap known to +-2 mm is seeded with 2 mm, not the EKF's 5 mm default (which made the
    # published p_y sigma cover 99-100 % at <= 2 Hz: the gap's sigma projected onto p_y)
    from umd_localizer.ekf import IDX
    bank = AcquiringLocalizer([PhysicalParams(gap=0.14)], mode='2d', gap_sigma=gap_sigma)
    assert bank.H == 17
    out = bank.update(np.zeros(1), np.zeros(1), np.zeros(1))   # the filter starts
    pz = IDX['pz']
    np.testing.assert_allclose(np.sqrt(bank.ekf.P[:, pz, pz]), gap_sigma, rtol=1e-6)
    assert math.sqrt(out.cov[0, 2, 2]) == pytest.approx(gap_sigma, rel=1e-6)


@pytest.mark.unit
def test_point_prior_is_the_single_ekf_known_start() -> None:
    """With initial_position_sigma below the spacing the bank is one EKF: same numbers."""
    prm = PhysicalParams(gap=0.12)
    rng = np.random.default_rng(3)
    bank = make_estimator('acquire', prm, 1, initial_position_sigma=1e-3)
    ekf = make_estimator('ekf', prm, 1)
    assert isinstance(bank, AcquiringLocalizer) and bank.H == 1
    th = np.cumsum(np.full(600, 4 * np.pi / 500))
    tq = 1e-3 * np.sin(2 * th) + 1e-5 * rng.standard_normal(th.size)
    for t, q in zip(th, tq):
        a = bank.update([t], [4 * np.pi], [q])
        b = ekf.update([t], [4 * np.pi], [q])
        np.testing.assert_array_equal(a.p, b.p)
        np.testing.assert_array_equal(a.cov, b.cov)


SPECS = {'acquire': common.EstimatorSpec('acquire', {'mode': '2d', 'gap_sigma': 0.002}),
         'deadreckoning': common.EstimatorSpec('deadreckoning', {'sigma_p0': 0.046})}
L = {k: v.label for k, v in SPECS.items()}


def _runs(starts: list[float], gap: float = 0.12, hz: float = 2.0, seed: int = 5,
          duration: float = 12.0) -> tuple[list[common.CellSpec], common.CellRun]:
    cells = [replace(draw_run(PhysicalParams(), gap, i, seed, prior_half=0.08, gap_error=0.002,
                              belief_sigma=0.05), truth=None) for i in range(len(starts))]
    cells = [replace(c, truth=PhysicalParams().replace(gap=gap, umd_initial_position=s))
             for c, s in zip(cells, starts)]
    opts = replace(common.mismatch_drive(SimOptions()), **TRUTH_EFFECTS)
    w = np.full(len(cells), 2 * np.pi * hz)
    run = common.run_cells(
        cells, duration=duration, command=lambda t: search_command(t, w, 2.0),
        estimators=list(SPECS.values()),
        sim_options=opts, seed=seed, record_raw=True)
    return cells, run


@pytest.mark.physics
def test_finds_the_roller_from_an_unknown_start_on_the_mismatch_truth() -> None:
    """Starts 60 mm either side of the prior's centre and one near it: locked (|error| <= 2 mm
    from then on) within 5 s, `acquired` set only after the error is small, and far better than
    dead reckoning from the same prior.

    The belief is drawn per run (σ = 5 % per parameter). Where the drawn M·m is more than 10 %
    off (1.4 σ of the product's 7 %), the amplitude's distance is off by a few per cent and the
    bank settles up to a few millimetres off within these 12 s: seed 5's first run, since the
    random-stream fix, draws M·m +15 % and settles 2.4 mm off. There only |error| <= 3 mm after
    5 s is asked; the rate over many draws is the acquisition experiment's (docs)."""
    starts = [-0.06, 0.006, 0.06]
    cells, run = _runs(starts)
    t = run.t
    for i in range(len(starts)):
        e = run.p_est[L['acquire']][i, :, 1] - run.p_true[i, :, 1]
        b, tr = cells[i].belief, cells[i].truth
        mm_error = b.rpm_moment * b.umd_moment / (tr.rpm_moment * tr.umd_moment) - 1.0
        if abs(mm_error) <= 0.10:
            assert lock_time(t, e) < 5.0, (starts[i], np.abs(e[t > 5]).max())
        else:
            assert np.abs(e[t > 5]).max() < 3e-3, (starts[i], mm_error, np.abs(e[t > 5]).max())
        acq = run.acquired[L['acquire']][i]
        assert acq.any() and not np.any(acq & (np.abs(e) > 5e-3))     # no false lock
        dr = run.p_est[L['deadreckoning']][i, :, 1] - run.p_true[i, :, 1]
        late = t > 6.0
        mae = np.abs(e[late]).mean()
        assert mae < np.abs(dr[late]).mean() / 3 or abs(starts[i]) < 0.01
        sd = np.sqrt(run.var[L['acquire']][i, :, 1])
        assert np.mean(np.abs(e) <= 2 * sd) > 0.85              # the mixture spans the truth


@pytest.mark.physics
def test_an_overspeed_burst_is_ridden_through_and_reacquired() -> None:
    """Acquired, then 1.5 s at three times the true step-out frequency (long-run's burst): the
    bank follows the stepped-out roller at the slip rate, re-seeds when the speed is back and
    acquires again, never far off. Before the over-speed rule it dead-reckoned 70 mm away at
    the magnet's rate and learnt of it only from its NIS after the roller had locked again."""
    from umd_physics.stepout import StepoutModel
    cell = replace(draw_run(PhysicalParams(), 0.12, 0, 5, prior_half=0.08, gap_error=0.002,
                            belief_sigma=0.05), truth=None)
    cell = replace(cell, truth=PhysicalParams().replace(gap=0.12, umd_initial_position=0.03))
    burst = 3.0 * float(StepoutModel.from_params(cell.truth).omega_c(0.12))
    w = np.array([2 * np.pi * 2.0])

    def cmd(t: float) -> np.ndarray:
        c = search_command(t, w, 2.0)
        return np.sign(c) * burst if 9.0 <= t < 10.5 else c
    opts = replace(common.mismatch_drive(SimOptions()), **TRUTH_EFFECTS)
    run = common.run_cells([cell], duration=18.0, command=cmd, estimators=[SPECS['acquire']],
                           sim_options=opts, seed=5)
    t, lab = run.t, L['acquire']
    assert run.slips[0] > 0                                   # the truth stepped out
    e = np.abs(run.p_est[lab][0, :, 1] - run.p_true[0, :, 1])
    acq = run.acquired[lab][0]
    assert acq[(t > 8.0) & (t < 9.0)].all(), 'not acquired before the burst'
    assert not acq[(t > 10.5) & (t < 11.0)].all(), 'the burst left the bank acquired'
    assert acq[t > 15.0].all(), 'not acquired again'
    sd = np.sqrt(run.var[lab][0, :, 1])
    during = (t >= 9.0) & (t < 10.5)
    assert e[during].max() < 5e-3, e[during].max()            # the roller barely moves
    after = t >= 9.0            # re-seeded, the mixture's sigma spans its hypotheses
    assert np.all(e[after] <= 3.0 * sd[after]), (e / sd)[after].max()
    assert e[t > 15.0].max() < 2e-3, e[t > 15.0].max()


@pytest.mark.physics
def test_an_unexplained_torque_is_lost_then_reacquired() -> None:
    """A step of Coulomb friction of 1 mN*m at 6 s, which the observer does not compensate (a
    torque the model cannot explain): the bank reports `lost` within 2 s, the stream's state says
    LOST (no controller drives on it), and it re-acquires, once: the widened direction-dependent
    bias then explains the new friction."""
    cells, run = _runs([0.03], duration=16.0)
    tq = run.torque_est[0].copy()
    late = run.t >= 6.0
    tq[late] += 1e-3 * np.sign(run.raw['omega'][0, late])     # Coulomb: it opposes the motion
    est = make_estimator('acquire', [cells[0].belief], 1, mode='2d', gap_sigma=0.002)
    stream = LocalizerStream(est, sample_rate=500.0)
    states, lost_t, back_t = [], None, None
    for j in range(run.t.size):
        stream.push_torque(j * 2_000_000 + 1, float(tq[j]))
        out = stream.push_joint(stamp_ns=j * 2_000_000 + 1, names=['rpm_joint'],
                                position=[run.raw['theta'][0, j]],
                                velocity=[run.raw['omega'][0, j]], effort=[0.0])
        assert not isinstance(out, str), out
        st = stream.state(stalled=False)
        states.append(st)
        if st == EstimateState.LOST and lost_t is None:
            lost_t = run.t[j]
        if lost_t is not None and back_t is None and st == EstimateState.COUPLED:
            back_t = run.t[j]
    assert EstimateState.ACQUIRING in states[:100]
    assert states[int(5.5 * 500)] == EstimateState.COUPLED
    assert lost_t is not None and 6.0 < lost_t < 8.0, lost_t
    assert back_t is not None, 'never re-acquired'
    assert stream.losses == 1 and stream.acquisitions >= 2


@pytest.mark.unit
def test_search_motion_swings_about_the_start() -> None:
    s = SearchMotion(2, speed=[3.0, 5.0], period=2.0)
    cmds = np.array([s.update([True, t < 1.5], 0.01) for t in np.arange(0.0, 6.0, 0.01)])
    u = cmds[:, 0]
    assert u[0] == 3.0 and u[150] == -3.0 and u[350] == 3.0
    # the first leg is half a period: the integral stays about zero
    assert abs(u[:400].sum() * 0.01) < 0.2
    assert np.isnan(cmds[200, 1])          # cell 1 stopped searching
    assert search_command(0.2, 2.0, 2.0) == 2.0 and search_command(1.2, 2.0, 2.0) == -2.0


@pytest.mark.unit
@pytest.mark.parametrize('controller', ['pid', 'safe'])
def test_the_search_is_never_faster_than_the_controllers_clamp(controller: str) -> None:
    """The search commands the spin as the controller does, so the controller's omega_max
    bounds it too: automatic (the step-out at 100 mm allows more than 2 Hz) or explicit."""
    from umd_controller.registry import make_controller
    from umd_controller.stream import ControlStream, StreamConfig
    prm = PhysicalParams(gap=0.10)
    ctl = make_controller(controller, 1, params=[prm], slip_factor=prm.slip_factor)
    limit = ctl.cfg.omega_max
    for cfg in (StreamConfig(), StreamConfig(search_speed=50.0),
                StreamConfig(search_speed_max=100.0)):
        cs = ControlStream(ctl, cfg, sample_rate=500.0, now=0.0, belief=prm)
        assert 0.0 < cs.search.speed[0] <= min(limit, max(cfg.search_speed,
                                                          cfg.search_speed_max))
    # the automatic speed is capped at 2 Hz, which is the PID's clamp
    cs = ControlStream(ctl, StreamConfig(), sample_rate=500.0, now=0.0, belief=prm)
    assert cs.search.speed[0] == pytest.approx(min(limit, 4.0 * np.pi))


@pytest.mark.unit
def test_search_speed_rounds_down_to_whole_encoder_counts_per_sample() -> None:
    """``search_encoder_counts``: the automatic search speed falls to the nearest whole number of
    counts per sample below it (2000 counts at 500 Hz: multiples of 0.25 Hz), never above the
    speed without it; an explicit ``search_speed`` is kept as given; 0 turns it off."""
    from umd_controller.registry import make_controller
    from umd_controller.search import whole_counts
    from umd_controller.stream import ControlStream, StreamConfig
    step = 2.0 * math.pi * 500.0 / 2000.0
    assert whole_counts(1.15 * 2 * math.pi, counts=2000, sample_rate=500.0) == pytest.approx(
        4 * step)
    assert whole_counts(8 * step, counts=2000, sample_rate=500.0) == pytest.approx(8 * step)
    assert whole_counts(0.5 * step, counts=2000, sample_rate=500.0) == 0.5 * step  # none below
    assert whole_counts(7.3, counts=0, sample_rate=500.0) == 7.3
    for gap in (0.16, 0.18, 0.20):
        prm = PhysicalParams(gap=gap)
        ctl = make_controller('safe', 1, params=[prm], slip_factor=prm.slip_factor)
        free = ControlStream(ctl, StreamConfig(search_encoder_counts=0), sample_rate=500.0,
                             now=0.0, belief=prm)
        whole = ControlStream(ctl, StreamConfig(search_encoder_counts=2000), sample_rate=500.0,
                              now=0.0, belief=prm)
        w, w0 = whole.search.speed[0], free.search.speed[0]
        assert w0 - step < w <= w0 and w / step == pytest.approx(round(w / step), abs=1e-9)
        fixed = ControlStream(ctl, StreamConfig(search_speed=7.3, search_encoder_counts=2000),
                              sample_rate=500.0, now=0.0, belief=prm)
        assert fixed.search.speed[0] == 7.3


@pytest.mark.unit
def test_controller_searches_until_acquired_then_drives() -> None:
    """ControlStream: ACQUIRING with a goal -> search commands (never toward the goal), and
    the watchdog does not stop them; COUPLED -> the controller; LOST -> searching again."""
    from umd_controller.registry import make_controller
    from umd_controller.stream import ControlStream, StreamConfig
    prm = PhysicalParams(gap=0.12)
    ctl = make_controller('safe', 1, params=[prm], slip_factor=prm.slip_factor)
    cs = ControlStream(ctl, StreamConfig(), sample_rate=500.0, now=0.0, belief=prm)
    speed = float(cs.search.speed[0])
    assert 0.0 < speed <= StreamConfig().search_speed_max
    cs.set_goal(np.array([0.0, 0.05, -0.12]))
    cs.set_state(int(EstimateState.ACQUIRING), 0.0)
    p, cov = np.array([0.0, 0.0, -0.12]), np.diag([1e-12, 1e-3, 1e-12])
    cmds = []
    for j in range(1, 1500):                 # 3 s of estimates
        now = j * 0.002
        u, why, _ = cs.on_estimate(j * 2_000_000, p, cov, now)
        assert why is None and u is not None
        cmds.append(u)
        assert cs.tick(now) == (None, None)
    cmds = np.array(cmds)
    assert set(np.round(np.abs(cmds), 9)) == {round(speed, 9)}
    assert (cmds > 0).any() and (cmds < 0).any()          # it reversed
    cs.set_state(int(EstimateState.COUPLED), 3.0)
    u, _, _ = cs.on_estimate(1500 * 2_000_000, p, np.diag([1e-12, 1e-8, 1e-12]), 3.0)
    assert u is not None and u > 0 and not cs.searching    # toward the goal at +50 mm
    cs.set_state(int(EstimateState.LOST), 3.1)
    u, _, _ = cs.on_estimate(1501 * 2_000_000, p, cov, 3.1)
    assert cs.searching and u == pytest.approx(speed)     # a new search, first leg forward
