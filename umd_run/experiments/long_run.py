"""long-run: ten minutes of operation from an unknown start, with two forced step-outs.

The roller starts ``--start`` (default -60 mm) from the prior's centre. The magnet runs the
search motion for the first ``--search`` seconds, then travels back and forth over +-80 mm about
the start's prior centre (open loop at ``--hz``: each leg lasts 160 mm / (a Omega)), and at
``--stepouts`` seconds it is spun for 1.5 s far above the step-out frequency, so the roller
slips. The truth is the acquisition experiment's (real drive, varying slip, tilted tube); the
belief is one draw of its belief errors. The estimator and dead reckoning from the same prior
run on the same data; the figure shows both errors against time.

Rows: one per estimator: max |error| after the first lock outside the step-out windows (from a
step-out until 5 s after the roller is coupled again), the re-acquisition time after each
step-out (from the truth's re-coupling to the estimator's next ``acquired`` after it dropped
it), the mean error, and dead reckoning's drift.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import Any

import numpy as np

from umd_run.experiments import common
from umd_run.experiments.acquisition import LOCK, TRUTH_EFFECTS, draw_run, lock_time
from umd_run.experiments.common import Context

NAME = 'long-run'
HELP = 'ten minutes from an unknown start, back and forth, two forced step-outs (issue 14)'
DEFAULT_ESTIMATOR = 'acquire+deadreckoning:sigma_p0=0.046'
COLUMNS = [('estimator', 'estimator', 1), ('first_lock_s', 'first lock s', 1),
           ('max_after_lock', 'max |err| mm', 1e3), ('mae_after_lock', 'MAE mm', 1e3),
           ('reacquire_s', 're-acquired after s', 1), ('final_error', 'final err mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--duration', type=float, default=600.0, help='seconds')
    p.add_argument('--gap', type=float, default=0.12, help='m')
    p.add_argument('--hz', type=float, default=2.0, help='travel speed, Hz of the magnet')
    p.add_argument('--start', type=float, default=-0.06, help='true start p_y, m')
    p.add_argument('--search', type=float, default=10.0, help='search motion first, s')
    p.add_argument('--stepouts', default='200,400', help='forced step-out times, s')
    p.add_argument('--search-calibration', action='store_true',
                   help="the drive's calibration also measures the observer's speed residual at "
                        'the search speeds, as acquisition --search-calibration')


def schedule(t: float, *, w: float, leg: float, search: float, stepouts: list[float],
             burst: float) -> float:
    """Omega_des at t: search, then back-and-forth legs, with step-out bursts."""
    from umd_controller.search import search_command
    for ts in stepouts:
        if ts <= t < ts + 1.5:
            return burst
    if t < search:
        return float(search_command(t, w, 2.0))
    u = (t - search) / leg
    k = math.floor(u + 0.5)          # first leg half: start at the centre, swing both ways
    return w if k % 2 == 0 else -w


def run(ctx: Context) -> dict[str, Any]:
    ex = ctx.extra
    dur = float(ex.get('duration') or 600.0)
    if ctx.quick:
        dur = min(dur, 60.0)
    gap = float(ex.get('gap') or 0.12)
    w = 2.0 * math.pi * float(ex.get('hz') or 2.0)
    stepouts = [float(v) for v in str(ex.get('stepouts') or '200,400').split(',') if v]
    if ctx.quick:
        stepouts = [30.0]
    cell = draw_run(ctx.params, gap, 0, ctx.seed, prior_half=0.08, gap_error=0.002,
                    belief_sigma=0.05,
                    residual_speeds=(common.SEARCH_RESIDUAL_SPEEDS_HZ
                                     if ex.get('search_calibration') else ()))
    cell = replace(cell, truth=cell.truth.replace(umd_initial_position=float(
        ex.get('start') if ex.get('start') is not None else -0.06)))
    a = cell.belief.slip_factor
    leg = 0.16 / (a * w)
    from umd_physics.stepout import StepoutModel
    burst = 3.0 * float(StepoutModel.from_params(cell.truth).omega_c(gap))
    search = float(ex.get('search') or 10.0)
    opts = replace(common.mismatch_drive(ctx.sim_options), **TRUTH_EFFECTS)
    cmd = lambda t: np.array([schedule(t, w=w, leg=leg, search=search,  # noqa: E731
                                       stepouts=stepouts, burst=burst)])
    bar = common.Progress(NAME, enabled=ctx.progress)
    run_ = common.run_cells([cell], duration=dur, command=cmd, estimators=ctx.estimators,
                            sim_options=opts, seed=ctx.seed, progress=bar.update,
                            record_every=5)
    bar.close()
    t = run_.t
    truth = run_.p_true[0, :, 1]
    coupled = run_.coupled_true[0]
    # step-out windows: from the burst to 5 s after the truth is coupled again
    excl = np.zeros(t.size, bool)
    recouple = []
    for ts in stepouts:
        after = np.nonzero((t >= ts) & coupled)[0]
        after = after[t[after] >= ts + 1.5] if after.size else after
        tc = float(t[after[0]]) if after.size else math.nan
        recouple.append(tc)
        excl |= (t >= ts) & (t < (tc + 5.0 if math.isfinite(tc) else np.inf))
    rows = []
    for spec in ctx.estimators:
        lab = spec.label
        err = run_.p_est[lab][0, :, 1] - truth
        lk = lock_time(t[~excl], err[~excl], LOCK)
        first = lock_time(t[t < (stepouts[0] if stepouts else dur)],
                          err[t < (stepouts[0] if stepouts else dur)], LOCK)
        ok = ~excl & (t >= first) if math.isfinite(first) else np.zeros(t.size, bool)
        acq = run_.acquired.get(lab)
        re = []
        for ts, tc in zip(stepouts, recouple):
            # the bank drops 'acquired' when it sees the step-out end (re-coupling); the time
            # from the truth's re-coupling to its next 'acquired' (negative: it re-acquired
            # before the simulator's own 1 s no-slip window declared the roller coupled)
            if acq is None or not math.isfinite(tc):
                re.append(None)
                continue
            off = np.nonzero((t >= ts) & ~acq[0])[0]
            on = np.nonzero((t >= (t[off[0]] if off.size else np.inf)) & acq[0])[0]
            re.append(float(t[on[0]] - tc) if on.size else None)
        rows.append({'estimator': lab, 'first_lock_s': first, 'lock_outside_stepouts_s': lk,
                     'max_after_lock': float(np.abs(err[ok]).max()) if ok.any() else None,
                     'mae_after_lock': float(np.abs(err[ok]).mean()) if ok.any() else None,
                     'reacquire_s': re, 'final_error': float(err[-1]),
                     'error_trace_mm': (err[::20] * 1e3).tolist()})
    return {'rows': rows, 'duration': dur, 'stepouts': stepouts, 'recoupled_at': recouple,
            'slips': int(run_.slips[0]), 'leg_s': leg, 'burst_rad_s': burst,
            'start': cell.truth.umd_initial_position, 'gap': gap,
            '_t': t, '_err': {s.label: run_.p_est[s.label][0, :, 1] - truth
                              for s in ctx.estimators}, '_truth': truth,
            'cpu_s': run_.cpu_s, 'sim_seconds': dur}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7.0, 4.6), dpi=90, sharex=True)
    t = res['_t']
    ax0.plot(t, res['_truth'] * 1e3, 'k', lw=0.8)
    ax0.set_ylabel('true p_y (mm)')
    for lab, e in res['_err'].items():
        ax1.semilogy(t, np.maximum(np.abs(e) * 1e3, 1e-3), lw=0.7, label=lab)
    for ts in res['stepouts']:
        for ax in (ax0, ax1):
            ax.axvline(ts, color='r', lw=0.6, ls='--')
    ax1.axhline(2.0, color='0.5', lw=0.6)
    ax1.set_ylabel('|error| (mm)')
    ax1.set_xlabel('t (s)')
    ax1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ctx.out / 'long_run.png')
    plt.close(fig)
    return ['long_run.png']


def summary_text(payload: dict[str, Any]) -> str:
    lines = [f"{payload['duration']:.0f} s, step-outs forced at {payload['stepouts']} s "
             f"(truth coupled again at {payload['recoupled_at']}), {payload['slips']} slips"]
    for r in payload['rows']:
        f = lambda v: '-' if v is None else f'{v * 1e3:.2f}'  # noqa: E731
        lines.append(f"{r['estimator']}: first lock {r['first_lock_s']:.2f} s, max |error| after "
                     f"it outside the step-out windows {f(r['max_after_lock'])} mm, MAE "
                     f"{f(r['mae_after_lock'])} mm, re-acquired {r['reacquire_s']} s after "
                     f"re-coupling, final error {f(r['final_error'])} mm")
    return '\n'.join(lines)
