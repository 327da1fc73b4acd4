"""The compiled one-cell EKF (umd_localizer.ekf_kernel) against the numpy class, sample by sample.

The kernel is a port; these tests are what keeps the two in step. The input exercises every
branch of the filter: start, coupled tracking, a reversal (gate, hold-off, realign), a step-out
and re-acquisition, NaN torques (DOB restart, Q-state resync), lost samples (notify_gap and the
angle-jump dead-reckoning).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_observer.dob import DisturbanceObserver, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_localizer import ekf_kernel
from umd_localizer.registry import make_estimator

pytestmark = pytest.mark.unit

GAP = 0.12


def _command(t: float) -> float:
    # slow, reversal, faster, far above the step-out frequency at this gap, slow again
    return 12.0 if t < 3 else (-40.0 if t < 6 else (150.0 if t < 9 else 5.0))


@pytest.fixture(scope='module')
def run() -> dict[str, np.ndarray]:
    prm = PhysicalParams(gap=GAP)
    sim = Simulator(prm, SimOptions(cogging_torque=2e-4, seed=3))
    dob = DisturbanceObserver(DobConfig.from_params(prm))
    k_total = 6000
    th, w, tq = np.zeros(k_total), np.zeros(k_total), np.zeros(k_total)
    for k in range(k_total):
        s = sim.step(_command(k / 500.0))
        th[k], w[k] = s.theta[0], s.omega[0]
        tq[k] = dob.update(s.effort, s.omega)[0]
    tq[1000:1010] = np.nan                     # observer restarted
    keep = np.ones(k_total, bool)
    keep[3500:3560] = False                    # 0.12 s of samples lost while spinning fast
    gaps = np.zeros(k_total)
    gaps[3560] = 60 / 500.0
    gaps[2000] = 0.01                          # a short stall (no angle jump)
    return {'th': th[keep], 'w': w[keep], 'tq': tq[keep], 'gaps': gaps[keep]}


def _numpy(mode: str = '1d', prm: PhysicalParams | None = None) -> Any:
    """The reference: the numpy filter (per-sample updates not through the kernel)."""
    return make_estimator('ekf', prm or PhysicalParams(gap=GAP), 1, mode=mode, compiled=False)


def test_kernel_is_compiled() -> None:
    # numba is a runtime dependency; without it run_sequence silently takes the slow loop
    assert ekf_kernel.AVAILABLE


@pytest.mark.parametrize('mode', ['1d', '2d'])
def test_kernel_matches_numpy_filter(run: dict[str, np.ndarray], mode: str) -> None:
    a = _numpy(mode)
    b = make_estimator('ekf', PhysicalParams(gap=GAP), 1, mode=mode)
    ref = a._run_loop(run['th'], run['w'], run['tq'], run['gaps'])
    got = b.run_sequence(run['th'], run['w'], run['tq'], run['gaps'])
    # the scenario must reach the branches it is meant to test
    assert (~ref.coupled).sum() > 200 and ref.coupled[-1]
    assert np.all(ref.valid)
    np.testing.assert_array_equal(got.coupled, ref.coupled)
    np.testing.assert_array_equal(got.valid, ref.valid)
    assert np.max(np.abs(got.p - ref.p)) < 1e-8            # m; measured ~1e-10
    assert np.max(np.abs(got.cov - ref.cov)) < 1e-6 * np.max(np.abs(ref.cov))
    # and the state left behind is the same
    assert np.max(np.abs(a.x - b.x)) < 1e-8
    assert np.max(np.abs(a.P - b.P)) < 1e-6 * np.max(np.abs(a.P))
    assert a._count == b._count and bool(a.coupled[0]) == bool(b.coupled[0])


@pytest.mark.parametrize('mode', ['1d', '2d'])
def test_kernel_matches_numpy_with_other_r_settings(run: dict[str, np.ndarray], mode: str) -> None:
    # R's quantisation part at the 2 Omega carrier, its pattern at speed and an absolute
    # floor set away from their defaults, in both ports; so are the nuisance states' priors
    opts = dict(mode=mode, quantisation_r='carrier', model_error_floor=2e-5, pattern_error=3.0,
                pattern_lock=0.02, pattern_unlocked=0.3, sigma_ls0=0.09, sigma_lc0=0.1,
                sigma_a0=0.05)
    a = make_estimator('ekf', PhysicalParams(gap=GAP), 1, compiled=False, **opts)
    b = make_estimator('ekf', PhysicalParams(gap=GAP), 1, **opts)
    ref = a._run_loop(run['th'], run['w'], run['tq'], run['gaps'])
    got = b.run_sequence(run['th'], run['w'], run['tq'], run['gaps'])
    np.testing.assert_array_equal(got.coupled, ref.coupled)
    assert np.max(np.abs(got.p - ref.p)) < 1e-8
    assert np.max(np.abs(got.cov - ref.cov)) < 1e-6 * np.max(np.abs(ref.cov))
    assert abs(float(a.nis[0]) - float(b.nis[0])) < 1e-6 * max(1.0, abs(float(a.nis[0])))
    # and it is a different filter from the default, white one (the options are not ignored)
    white = make_estimator('ekf', PhysicalParams(gap=GAP), 1, mode=mode, quantisation_r='white',
                           model_error_floor=0.0, pattern_error=0.0)
    other = white.run_sequence(run['th'], run['w'], run['tq'], run['gaps'])
    assert np.max(np.abs(other.cov - ref.cov)) > 1e-3 * np.max(np.abs(ref.cov))
    priors = {k: v for k, v in opts.items() if not k.startswith('sigma_')}
    wide = make_estimator('ekf', PhysicalParams(gap=GAP), 1, **priors)
    other = wide.run_sequence(run['th'], run['w'], run['tq'], run['gaps'])
    assert np.max(np.abs(other.cov - ref.cov)) > 1e-3 * np.max(np.abs(ref.cov))


def test_kernel_and_update_can_be_mixed(run: dict[str, np.ndarray]) -> None:
    """run_sequence leaves the numpy object in the state update() would have left it in."""
    a = _numpy()
    b = _numpy()
    half = 2503                                      # not a block boundary
    args = [run[k] for k in ('th', 'w', 'tq', 'gaps')]
    ref = a._run_loop(*args)
    b.run_sequence(*(v[:half] for v in args))
    tail = b._run_loop(*(v[half:] for v in args))
    assert np.max(np.abs(tail.p - ref.p[half:])) < 1e-8
    np.testing.assert_array_equal(tail.coupled, ref.coupled[half:])


def test_run_sequence_rejects_ragged_input() -> None:
    est = make_estimator('ekf', PhysicalParams(gap=GAP), 1)
    with pytest.raises(ValueError, match='same length'):
        est.run_sequence(np.zeros(3), np.zeros(3), np.zeros(2))


def test_thesis_kernel_matches_numpy_estimator(run: dict[str, np.ndarray]) -> None:
    from umd_localizer import thesis_kernel

    assert thesis_kernel.AVAILABLE
    k = 3000                     # the grid search costs ~150 us per numpy sample
    args = [run[key][:k] for key in ('th', 'w', 'tq')]
    a = make_estimator('thesis', PhysicalParams(gap=GAP), 1, span=200)
    b = make_estimator('thesis', PhysicalParams(gap=GAP), 1, span=200)
    ref = np.array([a.update(*(v[j] for v in args)).p[0] for j in range(k)])
    refvar = a.update(0.3, 10.0, 1e-3).cov[0, 1, 1]
    got = b.run_sequence(*args)
    # the estimate moves (the test compares something), NaN torques included
    assert np.ptp(ref[:, 1]) > 1e-3 and np.isnan(args[2]).any()
    assert np.max(np.abs(got.p - ref)) < 1e-9
    # the state left behind: the next numpy update agrees
    assert abs(b.update(0.3, 10.0, 1e-3).cov[0, 1, 1] - refvar) < 1e-9 * refvar
    assert abs(float(b._py[0]) - float(a._py[0])) < 1e-9 and b._i == a._i


def test_numpy_state_continues_in_the_kernel(run: dict[str, np.ndarray]) -> None:
    """The other direction: a filter run by update() is packed into the kernel mid-block."""
    a = _numpy('2d')
    b = _numpy('2d')
    half = 3211
    args = [run[k] for k in ('th', 'w', 'tq', 'gaps')]
    ref = a._run_loop(*args)
    b._run_loop(*(v[:half] for v in args))
    tail = b.run_sequence(*(v[half:] for v in args))
    assert np.max(np.abs(tail.p - ref.p[half:])) < 1e-8
    np.testing.assert_array_equal(tail.coupled, ref.coupled[half:])


def test_kernel_follows_numpy_through_degenerate_arithmetic() -> None:
    """A NaN angle and a roller at the magnet's centre (division by zero): the kernel gives
    what numpy gives (inf / NaN, flagged invalid), it does not raise."""
    for th_bad in (np.nan,):
        a = _numpy()
        b = make_estimator('ekf', PhysicalParams(gap=GAP), 1)
        th = np.linspace(0.0, 3.0, 60)
        th[30] = th_bad
        w, tq, gaps = np.full(60, 10.0), np.full(60, 1e-3), np.zeros(60)
        with np.errstate(all='ignore'):
            ref = a._run_loop(th, w, tq, gaps)
        got = b.run_sequence(th, w, tq, gaps)
        np.testing.assert_array_equal(got.valid, ref.valid)
        assert not ref.valid[-1]
    prm = PhysicalParams(gap=1e-300, umd_initial_position=0.0)
    c, d = make_estimator('ekf', prm, 1), _numpy(prm=prm)
    seq = (np.linspace(0.0, 1.0, 20), np.full(20, 5.0), np.full(20, 1e-3), np.zeros(20))
    with np.errstate(all='ignore'):
        ref = d._run_loop(*seq)
    out = c.run_sequence(*seq)
    np.testing.assert_array_equal(out.valid, ref.valid)
    assert not out.valid[1:].any()


@pytest.mark.parametrize('mode', ['1d', '2d'])
def test_compiled_update_matches_numpy_update(run: dict[str, np.ndarray], mode: str) -> None:
    """The live path: update() of a one-cell filter through the kernel, sample by sample,
    against the numpy update(): the output, the block flag and the last update's y, S and
    whether it was applied (what the acquisition bank reads at each block end)."""
    a = _numpy(mode)
    b = make_estimator('ekf', PhysicalParams(gap=GAP), 1, mode=mode)
    n_blocks = n_applied = 0
    for j in range(run['th'].size):
        if run['gaps'][j] > 0.0:
            a.notify_gap(np.ones(1, bool), float(run['gaps'][j]))
            b.notify_gap(np.ones(1, bool), float(run['gaps'][j]))
        ra = a.update(run['th'][j], run['w'][j], run['tq'][j])
        rb = b.update(run['th'][j], run['w'][j], run['tq'][j])
        assert abs(rb.p[0, 1] - ra.p[0, 1]) < 1e-8 and rb.coupled[0] == ra.coupled[0]
        assert rb.valid[0] == ra.valid[0] and b.block_done == a.block_done
        if a.block_done:
            n_blocks += 1
            n_applied += int(a.updated[0])
            assert b.updated[0] == a.updated[0]
            # against the innovation's own scale: near a zero crossing |y| is no scale
            assert abs(b.y[0] - a.y[0]) <= 1e-6 * math.sqrt(a.S[0])
            assert abs(b.S[0] - a.S[0]) <= 1e-6 * a.S[0]
            assert abs(b.nis[0] - a.nis[0]) <= 1e-6 * a.nis[0]
    # the comparison covers updates applied and withheld (gates, step-out)
    assert n_applied > 100 and n_blocks - n_applied > 20
    assert np.max(np.abs(a.P - b.P)) < 1e-6 * np.max(np.abs(a.P))


def test_compiled_update_with_a_moving_magnet(run: dict[str, np.ndarray]) -> None:
    """A carried magnet: shift_magnet between samples, and the tube's bounds move with it
    (a short tube, so that the roller's estimate meets its end)."""
    b = make_estimator('ekf', PhysicalParams(gap=GAP), 1, tube_half_length=0.006)
    a = make_estimator('ekf', PhysicalParams(gap=GAP), 1, tube_half_length=0.006,
                       compiled=False)
    k = 4000
    step = np.array([0.0, 0.06 / k, 0.0])        # 60 mm along y over the run
    pa, pb = np.zeros(k), np.zeros(k)
    for j in range(k):
        a.shift_magnet(step)
        b.shift_magnet(step)
        pa[j] = a.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]
        pb[j] = b.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]
    world = pa + step[1] * np.arange(1, k + 1)    # the tube's ends are fixed in world
    assert (np.abs(np.abs(world) - 0.006) < 1e-9).sum() > 10     # the moving bound acted
    assert np.max(np.abs(pa - pb)) < 1e-8


def test_acquisition_bank_compiled_matches_numpy(run: dict[str, np.ndarray]) -> None:
    """The bank becomes one EKF once acquired; from then on its per-sample path is the
    kernel's. Its outputs and decisions match the bank on the numpy path."""
    prm = PhysicalParams(gap=GAP, umd_initial_position=0.0)
    k = 5000
    outs = []
    for compiled in (False, True):
        bank = make_estimator('acquire', prm, 1, compiled=compiled)
        o = [bank.update(run['th'][j], run['w'][j], run['tq'][j]) for j in range(k)]
        outs.append((np.array([x.p[0, 1] for x in o]), np.array([x.acquired[0] for x in o]),
                     np.array([x.hypotheses[0] for x in o])))
    (pa, acq_a, hyp_a), (pb, acq_b, hyp_b) = outs
    assert acq_a.any() and (hyp_a == 1).sum() > 1000    # it compacted: the kernel ran
    np.testing.assert_array_equal(acq_b, acq_a)
    np.testing.assert_array_equal(hyp_b, hyp_a)
    assert np.max(np.abs(pb - pa)) < 1e-8


def test_numpy_path_while_the_kernel_loads_in_the_background(run: dict[str, np.ndarray]
                                                             ) -> None:
    """A node warms the kernel up in a thread; meanwhile update() takes the numpy path, then
    the kernel, and the estimate does not notice the switch."""
    from umd_localizer import ekf as ekf_mod

    ref = _numpy()
    est = make_estimator('ekf', PhysicalParams(gap=GAP), 1)
    ekf_mod._WARMING.set()           # as while the warm-up thread runs
    try:
        assert not ekf_mod._kernel_available()
        for j in range(600):
            assert abs(est.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]
                       - ref.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]) < 1e-8
    finally:
        ekf_mod._WARMING.clear()
    assert ekf_mod._kernel_available()
    for j in range(600, 3000):
        assert abs(est.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]
                   - ref.update(run['th'][j], run['w'][j], run['tq'][j]).p[0, 1]) < 1e-8


def test_background_warm_up_ends_and_clears_its_flag() -> None:
    from umd_localizer import ekf as ekf_mod

    assert ekf_mod.warm_up_kernel_in_background({'compiled': False}) is None
    t = ekf_mod.warm_up_kernel_in_background({'compiled': True})
    assert t is not None
    t.join(120.0)
    assert not t.is_alive() and not ekf_mod._WARMING.is_set() and ekf_mod._kernel_available()
