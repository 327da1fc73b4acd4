"""umd_experiment: every experiment on its reduced grid, the JSON fields, the figures, and the
batched runner's equivalence with umd_run.pipeline.run_pipeline."""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from msg_defs.params import PhysicalParams
from umd_run import experiments
from umd_run.experiments import common
from umd_run.experiments.common import CellSpec, Context, EstimatorSpec
from umd_run.experiments.pid_steps import step_metrics
from rpm_sim.model import SimOptions
from umd_run.pipeline import run_pipeline

pytestmark = pytest.mark.unit

GRID_FIELDS = {'gap', 'omega_hz', 'coupled', 'v_over_omega', 'mae', 'std', 'max', 'estimator',
               'crlb', 'mae_over_crlb'}
PID_FIELDS = {'step', 'reached', 'rise_time', 'overshoot', 'settling_time', 'final_error',
              'max_command', 'stepout_limit', 't_min', 'settle_over_t_min', 'handover',
              'distance', 'start_error', 'final_estimate_error', 'deadreckoning_error'}


def _run(name: str, out: Path, *extra: str) -> dict:
    rc = experiments.main([name, '--out', str(out), '--quick', '--no-progress', *extra])
    assert rc == 0
    data = json.loads((out / 'results.json').read_text())
    assert data['experiment'] == name
    assert data['figures'], 'no figures'
    for f in data['figures']:
        path = out / f
        assert path.is_file() and path.stat().st_size > 1000, f
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    return data


def test_thesis_grid_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _run('thesis-grid', tmp_path)
    rows = data['rows']
    assert len(rows) == 3
    for r in rows:
        assert GRID_FIELDS <= set(r), set(r) ^ GRID_FIELDS
        assert r['estimator'] == 'thesis'
        assert isinstance(r['coupled'], bool)
        for k in ('mae', 'std', 'max'):
            assert r[k] is not None and r[k] >= 0.0
    coupled = {(r['gap'], r['omega_hz']): r['coupled'] for r in rows}
    assert coupled == {(0.1, 2.0): True, (0.2, 2.0): True, (0.2, 4.0): False}
    for r in rows:
        if r['coupled']:
            assert 1.66e-4 <= r['v_over_omega'] <= 1.86e-4
    assert data['summary']['thesis']['coupled_cells'] == 2
    assert {'fig11_bubbles_thesis.png', 'fig8_trajectories.png'} <= set(data['figures'])
    out = capsys.readouterr().out
    assert 'MAE mm' in out and 'thesis (Fig. 11)' in out
    # nobody told the estimator the start or the gap: each cell's prior is drawn off the truth
    assert data['start'] == {'prior_half': 0.02, 'gap_error': 0.002}
    assert 'start: unknown' in out
    for r in rows:
        assert 0.0 < abs(r['start_error']) <= 0.02 and 0.0 < abs(r['gap_error']) <= 0.002
    assert len({r['start_error'] for r in rows}) == 3


def test_thesis_grid_known_start_is_labelled(tmp_path: Path) -> None:
    data = _run('thesis-grid', tmp_path, '--known-start', '--no-crlb', '--duration', '1.0')
    assert data['start'] == 'known'
    assert all(r['start_error'] == 0.0 and r['gap_error'] == 0.0 for r in data['rows'])
    # a zero prior is the known start too, and says so
    data = _run('thesis-grid', tmp_path / 'zero', '--prior-half', '0', '--gap-error', '0',
                '--no-crlb', '--duration', '1.0')
    assert data['start'] == 'known'
    # contradictory or negative priors are refused, with the parameters named
    for bad in (['--known-start', '--prior-half', '0.01'], ['--prior-half', '-0.01']):
        rc = experiments.main(['thesis-grid', '--out', str(tmp_path / 'bad'), '--quick',
                               '--no-progress', '--no-figures', *bad])
        assert rc == 2, bad


def test_thesis_grid_acquire_finds_the_roller_and_beats_dead_reckoning(tmp_path: Path) -> None:
    """The bank, told only its prior (+-20 mm), finds the roller at 100 mm / 2 Hz under the
    mismatch; dead reckoning from the same prior carries the start error all along."""
    data = _run('thesis-grid', tmp_path, '--mismatch', '--no-crlb', '--estimator',
                'acquire:initial_position_sigma=0.02+deadreckoning:sigma_p0=0.012')
    acq, dr = ({(r['gap'], r['omega_hz']): r for r in data['rows'] if r['estimator'] == lab}
               for lab in ('acquire:initial_position_sigma=0.02',
                           'deadreckoning:sigma_p0=0.012'))
    cell = (0.1, 2.0)
    assert abs(acq[cell]['start_error']) > 5e-3       # the seed's draw: a real offset
    assert acq[cell]['handover_s'] is not None and acq[cell]['handover_s'] < 5.0
    assert acq[cell]['mae_after_handover'] < 1e-3
    assert acq[cell]['mae'] < dr[cell]['mae'] / 3.0


def test_torque_estimation_quick(tmp_path: Path) -> None:
    data = _run('torque-estimation', tmp_path)
    rows = data['rows']
    assert len(rows) == 4
    for r in rows:
        assert {'v_z', 'omega_hz', 'rms_error', 'rms_error_q', 'rms_true'} <= set(r)
        assert 0.0 < r['rms_error'] < r['rms_true']
        assert r['coupled']
        # the DOB reproduces the cubic rise (Fig. 6)
        assert -3.3 < r['slope_est'] < -2.7
    assert {'fig5_torque_grid.png', 'fig6_torque_vs_gap.png'} <= set(data['figures'])


def test_tuning_quick(tmp_path: Path) -> None:
    data = _run('tuning', tmp_path)
    assert len(data['rows']) == 4
    best = data['best']
    assert {'observer_cutoff', 'span', 'mae'} <= set(best)
    assert best['mae'] == min(r['mae'] for r in data['rows'])
    assert data['figures'] == ['fig4_tuning.png']
    # the prior is 5 mm off the truth, and dead reckoning from it (ideal belief otherwise)
    # carries exactly that offset
    assert data['start'] == {'prior_offset': 0.005, 'gap_error': 0.001}
    assert data['deadreckoning']['mae'] == pytest.approx(0.005, abs=2e-4)


def test_pid_steps_quick(tmp_path: Path) -> None:
    """From an unknown start: the cells search until the localizer is acquired, then step;
    timings count from that hand-over, and dead reckoning's error stands beside."""
    data = _run('pid-steps', tmp_path, '--controller', 'safe+pid', '--gap', '0.12')
    assert [r['step'] for r in data['rows']] == [0.01, 0.05] * 2
    for r in data['rows']:
        assert PID_FIELDS <= set(r)
        assert isinstance(r['reached'], bool)
        assert r['controller'] in ('safe', 'pid') and r['gap'] == 0.12
        assert r['stepout_limit'] is not None and r['stepout_limit'] > 0.0
        # nobody told the localizer the start, and it took a search to find it
        assert r['start_error'] != 0.0 and 0.0 < r['handover'] < 5.0
    # 1 cm at 120 mm is acceleration-limited: t_min is the triangle 2 sqrt(D / (a A)) over
    # the distance left at the hand-over
    safe = next(r for r in data['rows'] if r['controller'] == 'safe' and r['step'] == 0.01)
    prm = PhysicalParams()
    assert safe['t_min'] == pytest.approx(
        2 * math.sqrt(abs(safe['distance']) / (prm.slip_factor * 5.0)), rel=1e-6)
    # the time-optimal safe controller settles within 1.3 t_min, without overshoot > 5 %
    assert safe['reached'] and safe['settle_over_t_min'] <= 1.3
    assert safe['overshoot_fraction'] <= 0.05 and safe['stepout_ratio_max'] < 1.0
    assert data['figures'] == ['fig13_pid_steps.png']


def test_long_move_quick_follow_with_the_stage(tmp_path: Path) -> None:
    """The magnet rides the stage; ideal truth, so that the controller's timing is what is
    checked: never above the true step-out frequency, no slip, the stage never at its limits,
    the roller within 2 mm of the goal, and, where it settles within +-1 mm, in at most 1.3
    t_min; dead reckoning's error stands beside. The +-1 mm arrival is not asserted: over seeds
    0-4 it held in 2 of 5 runs on the compiled estimator path and 4 of 5 on the numpy path,
    with the same mean |final error| (0.84 and 0.82 mm, at most 1.36 mm): the final error is
    the estimate's own, of the order of 1 mm, and a 1e-11 m difference between the two paths
    moves it by up to +-0.8 mm through the closed loop (docs/limitations.md)."""
    data = _run('long-move', tmp_path, '--ideal')
    (r,) = data['rows']
    assert r['distance'] == 0.05 and r['goal'] == pytest.approx(-0.40)
    assert abs(r['final_error']) <= 2e-3
    assert r['t_min'] == max(r['t_min_stepout'], r['t_min_stage'])
    assert not r['reached'] or r['settle_over_t_min'] <= 1.3
    assert r['stepout_ratio_max'] < 1.0 and r['slips'] == 0 and r['stage_limit_hits'] == 0
    assert 'deadreckoning_error' in r and r['start_error'] != 0.0
    assert data['figures'] == ['long_move.png']


def test_jobs_do_not_change_results(tmp_path: Path) -> None:
    rows = []
    for jobs in (1, 2):
        ctx = Context(out=tmp_path / str(jobs), jobs=jobs, seed=3, quick=True, progress=False,
                      extra={'duration': 1.5, 'no_figures': True})
        rows.append(experiments.run_experiment('thesis-grid', ctx)['rows'])
    assert rows[0] == rows[1]


def test_each_run_observes_with_its_own_belief() -> None:
    """A batch of runs whose beliefs differ (acquisition draws J, B, K_t ... per run): each
    run's observer takes its own, so a run's observed torque does not depend on the runs it
    is batched with (it took the first run's once)."""
    from umd_run.experiments.acquisition import draw_run
    cells = [draw_run(PhysicalParams(), 0.12, i, 3, prior_half=0.08, gap_error=0.002,
                      belief_sigma=0.05) for i in range(2)]
    assert cells[0].belief.rotor_inertia != cells[1].belief.rotor_inertia
    opts = common.mismatch_drive(SimOptions())

    def observed(batch: list[CellSpec]) -> np.ndarray:
        run = common.run_cells(batch, duration=0.5, command=lambda t: np.full(len(batch), 12.0),
                               sim_options=opts, seed=3)
        return run.torque_est                       # (cells, samples)

    np.testing.assert_array_equal(observed(cells)[1], observed(cells[1:])[0])


def test_seed_changes_noise(tmp_path: Path) -> None:
    maes = []
    for seed in (0, 1):
        ctx = Context(out=tmp_path / str(seed), seed=seed, quick=True, progress=False,
                      extra={'duration': 1.0, 'no_figures': True})
        maes.append([r['mae'] for r in experiments.run_experiment('thesis-grid', ctx)['rows']])
    assert maes[0] != maes[1]


def test_no_two_random_streams_of_an_experiment_are_the_same() -> None:
    """Every cell's noise and every per-run draw (truth and belief, start, slip field) is its
    own stream. The seed lists these replaced collided: [seed, 14, 0] is cell 14's noise."""
    seed = 3
    firsts: dict[tuple[int, int | None], tuple[float, ...]] = {}
    for index in range(40):
        for purpose in (None, common.STREAM_SLIP, common.STREAM_DRAW, common.STREAM_START):
            firsts[(index, purpose)] = tuple(
                common.cell_rng(seed, index, purpose).standard_normal(3).tolist())
    seen: dict[tuple[float, ...], tuple[int, int | None]] = {}
    for key, draw in firsts.items():
        assert draw not in seen, f'stream {key} equals stream {seen[draw]}'
        seen[draw] = key
    # the old collision, spelled out: a seed list padded with a zero is the same stream
    assert (np.random.default_rng([seed, 14, 0]).standard_normal(3).tolist()
            == common.cell_rng(seed, 14).standard_normal(3).tolist())
    # and the draws are still a function of (seed, index) only
    from umd_run.experiments.acquisition import draw_run
    base = PhysicalParams()
    a = draw_run(base, 0.12, 5, seed, prior_half=0.08, gap_error=0.002, belief_sigma=0.05)
    b = draw_run(base, 0.12, 5, seed, prior_half=0.08, gap_error=0.002, belief_sigma=0.05)
    c = draw_run(base, 0.12, 6, seed, prior_half=0.08, gap_error=0.002, belief_sigma=0.05)
    assert a == b and a.truth.umd_initial_position != c.truth.umd_initial_position
    run0 = draw_run(base, 0.12, 0, seed, prior_half=0.08, gap_error=0.002, belief_sigma=0.05)
    noise14 = common.cell_rng(seed, 14).uniform(-0.08, 0.08)
    assert run0.truth.umd_initial_position != noise14   # it was equal with [seed, 14, 0]


def test_the_belief_calibrates_the_drive_it_is_given() -> None:
    """draw_run's belief knows the drive as a calibration of *that* drive tells it: the
    experiment's real drive by default, another one (a diagnosis taking parts away) when given,
    each cached apart."""
    from umd_run.experiments.acquisition import draw_run
    base = PhysicalParams()
    kw = {'prior_half': 0.08, 'gap_error': 0.002, 'belief_sigma': 0.05}
    real = draw_run(base, 0.16, 3, 0, **kw)
    clean = draw_run(base, 0.16, 3, 0, **kw, drive={})
    no_cogging = {k: v for k, v in common.MISMATCH_DRIVE.items()
                  if k != 'sim_cogging_harmonics'}
    smooth = draw_run(base, 0.16, 3, 0, **kw, drive=no_cogging)
    assert real.belief.coulomb_friction == pytest.approx(2e-3, rel=0.02)
    assert clean.belief.coulomb_friction == pytest.approx(0.0, abs=2e-5)
    assert smooth.belief.coulomb_friction == pytest.approx(2e-3, rel=0.02)
    # the 2x cogging of the real drive is (0.3, 0.8) mN*m; without it the map is flat
    assert math.hypot(*real.belief.cogging_harmonics[2:4]) == pytest.approx(0.854e-3, rel=0.02)
    assert math.hypot(*smooth.belief.cogging_harmonics[2:4]) < 2e-5
    # the truth and the other draws do not depend on the drive
    assert real.truth == clean.truth == smooth.truth
    assert real.belief.rotor_inertia == clean.belief.rotor_inertia


@pytest.mark.parametrize('closed_loop', [False, True])
def test_run_cells_equals_run_pipeline(closed_loop: bool) -> None:
    # with the simulator's own noise off, the cell runner is run_pipeline's loop exactly
    opts = SimOptions(current_noise=0.0)
    truth = [PhysicalParams(gap=0.1), PhysicalParams(gap=0.16)]
    w = 2.0 * math.pi * 2.0
    duration = 1.0
    if closed_loop:
        from umd_controller.registry import make_controller
        schedule = lambda t: (np.full(2, np.nan), np.full(2, 0.005))  # noqa: E731
        ctl = make_controller('pid', 2, slip_factor=truth[0].slip_factor)
        kw = {'command': lambda t: np.full(2, np.nan), 'goal': lambda t: np.full(2, 0.005),
              'controller': 'pid'}
    else:
        schedule = lambda t: (np.full(2, -w if t >= 0.5 else w), np.full(2, np.nan))  # noqa
        ctl = None
        kw = {'command': lambda t: np.full(2, -w if t >= 0.5 else w)}
    ref = run_pipeline(truth=truth, sim_options=opts, estimator='thesis', controller=ctl,
                       schedule=schedule, duration=duration)
    cells = [CellSpec(p, p, 0.0, i) for i, p in enumerate(truth)]
    got = common.run_cells(cells, duration=duration, estimators=[EstimatorSpec('thesis')],
                           sim_options=opts, **kw)
    assert_array_equal(got.t, ref.t)
    assert_array_equal(got.p_true, ref.p_true)
    assert_array_equal(got.torque_est, ref.torque_est)
    assert_array_equal(got.p_est['thesis'], ref.p_est)
    assert_array_equal(got.command, ref.command)


def test_mismatch_cell() -> None:
    truth = PhysicalParams(gap=0.14)
    cell = common.make_cell(truth, 0, mismatch=True)
    for k, d in common.MISMATCH.items():
        assert getattr(cell.belief, k) == pytest.approx(getattr(truth, k) * (1 + d), rel=1e-12)
        assert abs(d) == pytest.approx(0.05)
    amp = common.coupling_amplitude(truth)
    assert cell.cogging == pytest.approx(0.02 * amp)
    # coupling amplitude ~ 1/r^3, order mN*m at 100-200 mm (docs/physics.md §2)
    assert common.coupling_amplitude(truth.replace(gap=0.1)) == pytest.approx(
        amp * 1.4**3, rel=1e-9)
    assert 1e-4 < amp < 1e-2


def test_per_cell_cogging_reaches_the_shaft() -> None:
    # far away (1 m) the coupling is negligible: the load difference is the cogging alone
    far = [CellSpec(PhysicalParams(gap=1.0), PhysicalParams(gap=1.0), c, i)
           for i, c in enumerate((0.0, 1e-4))]
    run = common.run_cells(far, duration=0.2, command=lambda t: np.full(2, 10.0),
                           sim_options=SimOptions(current_noise=0.0))
    resid = run.torque_true[1] - run.torque_true[0]
    assert 0.9e-4 < np.abs(resid).max() <= 1.0001e-4


def test_crlb_hook_uses_the_estimator_module() -> None:
    from umd_localizer.registry import ESTIMATORS
    ESTIMATORS['_fake_crlb'] = _FakeEstimator
    try:
        val = common.crlb_hook(EstimatorSpec('_fake_crlb', {'k': 2}), PhysicalParams(gap=0.1),
                               omega=3.0, duration=4.0, sim_options=SimOptions())
        assert val == (pytest.approx(0.1 * 3.0 * 4.0 * 2), None)
    finally:
        del ESTIMATORS['_fake_crlb']


class _FakeEstimator:
    name = '_fake_crlb'


def crlb(prm: PhysicalParams, *, omega: float, duration: float, sim_options: SimOptions,
         k: int = 1) -> float:
    return prm.gap * omega * duration * k


def test_step_metrics() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    p = 0.02 * (1.0 - np.exp(-t))             # first order, tau = 1 s
    m = step_metrics(t, p, 0.0, 0.02)
    assert m['rise_time'] == pytest.approx(math.log(9.0), abs=0.02)
    assert m['overshoot'] == 0.0
    assert m['settling_time'] == pytest.approx(-math.log(0.05), abs=0.02)
    assert m['final_error'] == pytest.approx(-0.02 * math.exp(-10.0), abs=1e-9)
    m = step_metrics(t, -p * 1.2, 0.0, -0.02)  # negative step, overshoots by 20 %
    assert m['overshoot'] == pytest.approx(0.004, rel=1e-3)
    assert m['settling_time'] is None


def test_cli_help_and_errors(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, '-m', 'umd_run.experiments', '--help'],
                         capture_output=True, text=True)
    assert out.returncode == 0
    for name in experiments.EXPERIMENTS:
        assert name in out.stdout
    rc = experiments.main(['thesis-grid', '--out', str(tmp_path), '--quick', '--no-progress',
                           '--estimator', 'nonexistent'])
    assert rc == 2


def test_acquisition_speeds(tmp_path: Path) -> None:
    """``--speeds``: the thesis grid by default, a list of speeds at every gap, or the controller
    node's own search speed at each gap; anything else is refused with the option's name."""
    from msg_defs.errors import ParameterError
    from umd_controller.search import node_search_speed
    from umd_controller.stream import StreamConfig
    from umd_run.experiments.acquisition import GAPS, OMEGAS_HZ, grid
    ctx = Context(tmp_path)
    assert grid(ctx) == [(g, f) for g in GAPS for f in OMEGAS_HZ]
    assert grid(Context(tmp_path, extra={'speeds': '0.7,1.9'})) == [
        (g, f) for g in GAPS for f in (0.7, 1.9)]
    cells = grid(Context(tmp_path, extra={'speeds': 'search', 'prior_half': 0.08,
                                          'search_encoder_counts': 0}))
    live = StreamConfig()
    assert [g for g, _ in cells] == list(GAPS)
    for g, f in cells:
        w = node_search_speed(PhysicalParams(gap=g), speed=0.0, search_range=0.08,
                              margin=live.search_margin, speed_max=live.search_speed_max,
                              omega_max=1e9)
        assert 0.0 < f <= w / (2 * math.pi) + 1e-12
    # the search slows where the step-out frequency at the prior's far edge falls
    speeds = [f for _, f in cells]
    assert speeds == sorted(speeds, reverse=True) and speeds[-1] < speeds[0]
    # rounded down to whole counts per sample of a 2000-count encoder at 500 Hz (0.25 Hz apart)
    whole = grid(Context(tmp_path, extra={'speeds': 'search', 'prior_half': 0.08,
                                          'search_encoder_counts': 2000}))
    for (g, f), (_, f0) in zip(whole, cells):
        assert f0 - 0.25 < f <= f0 and (4 * f) == pytest.approx(round(4 * f), abs=1e-9), (g, f)
    assert any(f < f0 for (_, f), (_, f0) in zip(whole, cells))
    # the node's default rounds so
    assert grid(Context(tmp_path, extra={'speeds': 'search', 'prior_half': 0.08})) == whole
    # --search-margin: a lower margin never searches faster, and slows the far gaps
    slow = grid(Context(tmp_path, extra={'speeds': 'search', 'prior_half': 0.08,
                                         'search_margin': live.search_margin / 2}))
    assert all(f <= f0 for (_, f), (_, f0) in zip(slow, whole))
    assert slow[-1][1] < whole[-1][1]
    for bad in ('fast', '1,-2', 'nan', ''):
        with pytest.raises(ParameterError, match='--speeds'):
            grid(Context(tmp_path, extra={'speeds': bad}))
    # one speed per gap, in the grid's gap order whatever the order given
    assert grid(Context(tmp_path, extra={'speeds': '0.16:1,0.1:2'})) == [(0.1, 2.0), (0.16, 1.0)]
    for bad in ('0.11:2', '0.1:0', '0.1:2,0.1:1', '0.1:x', '0.1:2:3'):
        with pytest.raises(ParameterError, match='GAP:HZ'):
            grid(Context(tmp_path, extra={'speeds': bad}))
    for bad_margin in (0.0, -0.1, 1.5):
        with pytest.raises(ParameterError, match='--search-margin'):
            grid(Context(tmp_path, extra={'speeds': 'search', 'search_margin': bad_margin}))


def test_acquisition_search_calibration(tmp_path: Path) -> None:
    """``--search-calibration``: every run's belief carries the speed-residual table measured
    at the node's search speeds, each way, with the observer the beliefs run (the datasheet J
    and B); everything else in the belief is the plain draw's."""
    from umd_run.experiments import common
    from umd_run.experiments.acquisition import cells_for
    extra = {'speeds': 'search', 'runs': 6}
    plain, w0 = cells_for(Context(tmp_path, extra=extra))
    cal, w1 = cells_for(Context(tmp_path, extra=extra | {'search_calibration': True}))
    assert w0 == w1
    n = len(common.SEARCH_RESIDUAL_SPEEDS_HZ)
    for p, c in zip(plain, cal):
        assert p.truth == c.truth and p.belief.speed_residual_table == ()
        tab = np.asarray(c.belief.speed_residual_table).reshape(-1, 3)
        assert tab.shape == (2 * n, 3)
        assert sorted(tab[:, 0] / (2 * math.pi)) == pytest.approx(
            sorted([d * f for d in (1, -1) for f in common.SEARCH_RESIDUAL_SPEEDS_HZ]))
        # the rest of the belief is the plain draw's; the drive's calibration is cached per
        # motor, and the removed roller's 1e-9 A*m^2 leaves ~2e-12 (N*m, or relative for the
        # ripple) of the first run's gap in it, against coefficients of up to 8e-4
        for f in dataclasses.fields(PhysicalParams):
            if f.name not in ('speed_residual_table', 'extra'):
                assert np.allclose(getattr(p.belief, f.name), getattr(c.belief, f.name),
                                   rtol=1e-9, atol=1e-10), f.name
    # the search speeds are in the table: the observer subtracts at each run's speed
    assert {round(w / (2 * math.pi), 6) for w in w1} <= set(common.SEARCH_RESIDUAL_SPEEDS_HZ)


def test_acquisition_quick(tmp_path: Path) -> None:
    """The Monte-Carlo from an unknown start: one row per run and estimator with the lock
    figures, the CRLB beside, dead reckoning from the same prior on the same data."""
    data = _run('acquisition', tmp_path)
    rows = data['rows']
    labels = data['estimators']
    assert len(labels) == 3 and labels[-1].startswith('deadreckoning')
    runs = {r['run'] for r in rows}
    assert len(rows) == 3 * len(runs) >= 6
    for r in rows:
        assert {'lock_time', 'false_lock', 'settled_mae', 'mae', 'coverage_2sigma',
                'start_error', 'crlb_10s', 'crlb_gap_10s'} <= set(r)
        assert r['crlb_10s'] > 0
        # the gap's bound: the data add little to its +-2 mm prior (sigma 2 mm / sqrt 3), as
        # gap, p_y and the slip factor scale together (test_crlb.py)
        assert 0.0 < r['crlb_gap_end'] <= r['crlb_gap_10s'] * 1.001 < 0.002 / math.sqrt(3.0)
    bank = [r for r in rows if r['estimator'] == labels[0]]
    dr = [r for r in rows if r['estimator'] == labels[-1]]
    # starts drawn over +-80 mm: the bank finds them, dead reckoning keeps the start error
    assert max(abs(r['start_error']) for r in bank) > 0.01
    assert np.mean([r['mae'] for r in bank]) < np.mean([r['mae'] for r in dr]) / 3
    # the gap is known to +-2 mm and estimated (2-D): its error stays of that order
    assert all(r['gap_mae'] < 0.01 for r in bank), [r['gap_mae'] for r in bank]
    # the settled gap error is over the settled p_y's samples; the late ones over every run's
    # last seconds, locked or not
    assert all((r['settled_gap_mae'] is None) == (r['settled_mae'] is None) for r in rows)
    assert all(r['late_mae'] is not None and r['late_gap_mae'] is not None for r in rows)
    assert np.mean([r['late_mae'] for r in bank]) < np.mean([r['late_mae'] for r in dr]) / 3
    # while acquired: the filter's own sigma and coverage (dead reckoning is never acquired)
    got = [r for r in bank if r['coverage_acquired'] is not None]
    assert got and all(0.0 <= r['coverage_acquired'] <= 1.0 and r['sigma_acquired'] > 0
                       and r['abs_err_acquired'] >= 0 for r in got)
    assert all(r['coverage_acquired'] is None and r['sigma_acquired'] is None for r in dr)
    assert set(data['summary'][labels[0]]) >= {'all'}


def test_long_run_quick(tmp_path: Path) -> None:
    data = _run('long-run', tmp_path)
    (bank, dr) = data['rows']
    assert data['slips'] > 0                        # the forced step-out happened
    assert bank['first_lock_s'] < 5.0
    assert bank['max_after_lock'] is not None and bank['max_after_lock'] < 0.01
    assert abs(dr['final_error']) > abs(bank['final_error'])


def test_estimator_spec_takes_switches() -> None:
    from umd_run.experiments.common import parse_estimators

    (spec,) = parse_estimators('acquire:compiled=false,block=15,sigma_p0=0.01')
    assert spec.options == {'compiled': False, 'block': 15, 'sigma_p0': 0.01}
    assert parse_estimators('ekf:stepout_detect=True')[0].options == {'stepout_detect': True}
