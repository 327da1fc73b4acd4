"""tuning (thesis Fig. 4): localization error over the observer cutoff g and the span n.

The 32 s triangle at 100 mm / 2 Hz is simulated once (the observer is passive, so every (g, n)
sees the same measurements). The recorded samples are then passed through the DOB at each g
(offline ``run``, identical to the recursive update) and into one batched estimator per span n,
whose cells are the g values. The error is the MAE of |p_y - p_y_hat| over the run; the best
(g, n) goes into the JSON. The estimator is not given the true start: its prior centre is
``--prior-offset`` (default 5 mm) off it, and its gap ``--gap-error`` (default 1 mm) off the
true gap; dead reckoning from the same prior on the same data (``deadreckoning``) stands beside
it. ``--prior-offset 0 --gap-error 0`` is the thesis's known start, and the results say so
(``start``).
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from rpm_observer.dob import DisturbanceObserver, DobConfig
from umd_run.experiments import common
from umd_run.experiments.common import Context, EstimatorSpec
from umd_localizer.registry import make_estimator

NAME = 'tuning'
HELP = 'thesis Fig. 4: MAE over DOB cutoff g and moving-average span n at 100 mm / 2 Hz'

GAP, OMEGA_HZ = 0.10, 2.0
DURATION, FLIPS = 32.0, (8.0, 24.0)
CUTOFFS = (5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
SPANS = (10, 30, 100, 300, 1000, 3000)
QUICK_CUTOFFS, QUICK_SPANS, QUICK_DURATION, QUICK_FLIPS = (20.0, 50.0), (50, 500), 8.0, (2.0,
                                                                                         6.0)

PRIOR_OFFSET = 0.005   #: m, default believed start minus true start
GAP_ERROR = 0.001      #: m, default believed gap minus true gap

COLUMNS = [('observer_cutoff', 'g rad/s', 1), ('span', 'span n', 1), ('mae', 'MAE mm', 1e3),
           ('std', 'std mm', 1e3), ('max', 'max mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--mismatch', action='store_true', help='the mismatch scenario')
    p.add_argument('--prior-offset', type=float, default=PRIOR_OFFSET,
                   help="the estimator's prior start minus the true start, m (default "
                        "%(default)s; 0 with --gap-error 0: the known start)")
    p.add_argument('--gap-error', type=float, default=GAP_ERROR,
                   help="the estimator's believed gap minus the true gap, m (default "
                        "%(default)s)")
    p.add_argument('--cutoffs', type=lambda s: [float(v) for v in s.split(',')], default=None,
                   help='comma-separated g values, rad/s')
    p.add_argument('--spans', type=lambda s: [int(v) for v in s.split(',')], default=None,
                   help='comma-separated spans n, samples')


@dataclass(frozen=True)
class _Task:
    span: int
    cutoffs: list[float]
    spec: EstimatorSpec
    belief: Any
    theta: np.ndarray
    omega: np.ndarray
    torque: np.ndarray       # (len(cutoffs), k)
    p_true: np.ndarray       # (k,)


def _work(task: _Task, report: Callable[[float], None]) -> list[dict[str, Any]]:
    n = len(task.cutoffs)
    opts = {**task.spec.options, 'span': task.span}
    est = make_estimator(task.spec.name, [task.belief] * n, n, **opts)
    k = task.theta.size
    py = np.zeros((n, k))
    tick = max(1, k // 50)
    for j in range(k):
        out = est.update(task.theta[j], task.omega[j], task.torque[:, j])
        py[:, j] = out.p[:, 1]
        if j % tick == 0:
            report(j / k)
    report(1.0)
    err = np.abs(py - task.p_true[None, :])
    return [{'observer_cutoff': g, 'span': task.span, 'mae': float(err[i].mean()),
             'std': float(err[i].std()), 'max': float(err[i].max())}
            for i, g in enumerate(task.cutoffs)]


def run(ctx: Context) -> dict[str, Any]:
    cut = ctx.extra.get('cutoffs') or (QUICK_CUTOFFS if ctx.quick else CUTOFFS)
    spans = ctx.extra.get('spans') or (QUICK_SPANS if ctx.quick else SPANS)
    dur, flips = (QUICK_DURATION, QUICK_FLIPS) if ctx.quick else (DURATION, FLIPS)
    cell = common.make_cell(ctx.params.replace(gap=GAP), 0, mismatch=ctx.mismatch)
    off = ctx.extra.get('prior_offset')
    off = PRIOR_OFFSET if off is None else float(off)
    gerr = ctx.extra.get('gap_error')
    gerr = GAP_ERROR if gerr is None else float(gerr)
    cell = replace(cell, belief=cell.belief.replace(
        umd_initial_position=cell.truth.umd_initial_position + off,
        gap=cell.truth.gap + gerr))
    w = 2.0 * math.pi * OMEGA_HZ
    bar = common.Progress(NAME, enabled=ctx.progress)
    run_ = common.run_cells([cell], duration=dur, sim_options=ctx.sim_options, seed=ctx.seed,
                            command=lambda t: -w if flips[0] <= t < flips[1] else w,
                            record_raw=True, progress=lambda f: bar.update(0.2 * f))
    raw = run_.raw
    torque = np.stack([DisturbanceObserver(DobConfig.from_params(
        cell.belief.replace(observer_cutoff=g)), 1).run(raw['effort'], raw['omega'],
                                                        raw['theta'])[0]
        for g in cut])
    spec = ctx.estimators[0]
    tasks = [_Task(int(s), list(cut), spec, cell.belief, raw['theta'][0], raw['omega'][0],
                   torque, run_.p_true[0, :, 1]) for s in spans]

    class _Sub:
        def update(self, f: float) -> None:
            bar.update(0.2 + 0.8 * f)
    parts = common.run_chunks(_work, tasks, jobs=ctx.jobs, progress=_Sub())  # type: ignore
    bar.close()
    rows = [r for p in parts for r in p]
    best = min(rows, key=lambda r: r['mae'])
    # the baseline: dead reckoning from the same prior on the same samples
    dr = make_estimator('deadreckoning', [cell.belief], 1)
    p_dr = np.array([dr.update(th, om, np.zeros(1)).p[0, 1]
                     for th, om in zip(raw['theta'][0], raw['omega'][0])])
    e_dr = np.abs(p_dr - run_.p_true[0, :, 1])
    return {'rows': rows, 'best': {'observer_cutoff': best['observer_cutoff'],
                                   'span': best['span'], 'mae': best['mae']},
            'gap': GAP, 'omega_hz': OMEGA_HZ, 'duration': dur, 'estimator': spec.label,
            'cutoffs': list(cut), 'spans': list(spans), 'cpu_s': run_.cpu_s,
            'start': ('known' if off == 0.0 and gerr == 0.0 else
                      {'prior_offset': off, 'gap_error': gerr}),
            'deadreckoning': {'mae': float(e_dr.mean()), 'std': float(e_dr.std()),
                              'max': float(e_dr.max())},
            'sim_seconds': dur}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    cut, spans = res['cutoffs'], res['spans']
    z = np.full((len(spans), len(cut)), np.nan)
    for r in res['rows']:
        z[spans.index(r['span']), cut.index(r['observer_cutoff'])] = r['mae'] * 1e3
    fig, ax = plt.subplots(figsize=(4.8, 3.6), dpi=90)
    im = ax.imshow(z, origin='lower', cmap='viridis_r', aspect='auto')
    ax.set_xticks(range(len(cut)))
    ax.set_xticklabels([f'{g:g}' for g in cut], fontsize=7)
    ax.set_yticks(range(len(spans)))
    ax.set_yticklabels([str(s) for s in spans], fontsize=7)
    for i in range(len(spans)):
        for j in range(len(cut)):
            ax.text(j, i, f'{z[i, j]:.2g}', ha='center', va='center', fontsize=6, color='w')
    b = res['best']
    ax.plot(cut.index(b['observer_cutoff']), spans.index(b['span']), 'r*', ms=10)
    ax.set_xlabel('observer cutoff g (rad/s)')
    ax.set_ylabel('span n (samples)')
    fig.colorbar(im, ax=ax, label='MAE (mm)')
    ax.set_title(f"{res['estimator']} at 100 mm / 2 Hz (Fig. 4); best g={b['observer_cutoff']:g},"
                 f" n={b['span']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / 'fig4_tuning.png')
    plt.close(fig)
    return ['fig4_tuning.png']


def summary_text(payload: dict[str, Any]) -> str:
    b = payload['best']
    st = payload.get('start')
    start = ('known start' if st in ('known', None) else
             f"prior start {st['prior_offset'] * 1e3:+g} mm off the truth, gap "
             f"{st.get('gap_error', 0.0) * 1e3:+g} mm")
    dr = payload.get('deadreckoning')
    base = (f"; dead reckoning from the same prior: MAE {dr['mae'] * 1e3:.2f} mm"
            if dr else '')
    return (f"{start}; best: g = {b['observer_cutoff']:g} rad/s, n = {b['span']}, "
            f"MAE {b['mae'] * 1e3:.2f} mm{base}")
