"""thesis-grid (thesis Fig. 7/8/11): the 32 s triangle over gaps x frequencies, localized.

The magnet spins at +Omega, flips to -Omega at 8 s and back at 24 s, so the roller traces one
triangle and returns. Every cell runs open loop; the errors are |p_y - p_y_hat| over the whole
run. Nobody knows the start: each cell's believed start (the prior's centre) is off the true
start by an offset drawn uniform within +-``--prior-half`` (default 20 mm) and the believed gap
by one within +-``--gap-error`` (2 mm); tell the estimator its prior (e.g.
``acquire:initial_position_sigma=0.02``). ``--known-start`` gives the estimator the true start
and gap instead, as the thesis did; its results say so (``start``). All cells run in one batched
Simulator per ``--jobs`` chunk; all estimators given with ``--estimator a+b`` see the same
simulation.
"""
from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from umd_run.experiments import common
from msg_defs.errors import ParameterError
from umd_run.experiments.common import CellSpec, Context, EstimatorSpec
from rpm_sim.model import SimOptions

NAME = 'thesis-grid'
HELP = 'thesis Fig. 7/8/11: 32 s triangle at gaps 100:20:200 mm x 0.5/1/2/4 Hz'

GAPS = (0.10, 0.12, 0.14, 0.16, 0.18, 0.20)
OMEGAS_HZ = (0.5, 1.0, 2.0, 4.0)
DURATION, FLIPS = 32.0, (8.0, 24.0)
QUICK_CELLS = ((0.10, 2.0), (0.20, 2.0), (0.20, 4.0))
QUICK_DURATION, QUICK_FLIPS = 8.0, (2.0, 6.0)
THESIS = {'sim_mae_mm': 3.4, 'sim_std_mm': 3.3, 'exp_mae_mm': 6.6, 'exp_std_mm': 4.5}
KEEP = 800  #: trajectory points kept per cell for the figures
PRIOR_HALF = 0.02   #: m, default half-width of the uniform prior on the start
GAP_ERROR = 0.002   #: m, default half-width of the believed gap's error

COLUMNS = [('estimator', 'estimator', 1), ('gap', 'gap mm', 1e3), ('omega_hz', 'Hz', 1),
           ('coupled', 'coupled', 1), ('v_over_omega', 'v/Omega 1e-4 m', 1e4),
           ('mae', 'MAE mm', 1e3), ('std', 'std mm', 1e3), ('max', 'max mm', 1e3),
           ('mae_z', 'gap MAE mm', 1e3), ('coverage_2sigma', 'in 2sigma', 1),
           ('crlb', 'CRLB mm', 1e3), ('mae_over_crlb', 'MAE/CRLB', 1),
           ('start_error', 'start off mm', 1e3), ('handover_s', 'acquired s', 1),
           ('mae_after_handover', 'MAE after mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--mismatch', action='store_true',
                   help='issue 4 mismatch scenario: rpm_moment, umd_moment, fluid_viscosity, '
                        'slip_factor off by 5 %% in the belief, cogging 2 %% of the coupling')
    p.add_argument('--duration', type=float, default=None, help='override the run length, s')
    p.add_argument('--prior-half', type=float, default=None,
                   help="the true start is within +-this of the estimator's prior centre, m "
                        f'(default {PRIOR_HALF})')
    p.add_argument('--gap-error', type=float, default=None,
                   help='the believed gap is within +-this of the true gap, m (default '
                        f'{GAP_ERROR})')
    p.add_argument('--known-start', action='store_true',
                   help='give the estimator the true start and gap (the thesis\'s set-up; '
                        'the results are labelled start: known)')
    p.add_argument('--no-crlb', action='store_true',
                   help="skip the Cramer-Rao bounds (estimators whose module has crlb())")


@dataclass(frozen=True)
class _Task:
    cells: list[CellSpec]
    omegas: list[float]        # rad/s
    duration: float
    flips: tuple[float, float]
    estimators: list[EstimatorSpec]
    sim_options: SimOptions
    seed: int
    crlb: bool = True


def _metrics(gap: float, t_err: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    e = t_err[valid]
    if e.size == 0:
        return math.nan, math.nan, math.nan
    return float(e.mean()), float(e.std()), float(e.max())


def _work(task: _Task, report: Callable[[float], None]) -> dict[str, Any]:
    w = np.array(task.omegas)
    flips = task.flips
    cmd = lambda t: np.where((flips[0] <= t) & (t < flips[1]), -w, w)  # noqa: E731
    run = common.run_cells(task.cells, duration=task.duration, command=cmd,
                           estimators=task.estimators, sim_options=task.sim_options,
                           seed=task.seed, progress=report)
    rows = []
    every = max(1, run.t.size // KEEP)
    traces: dict[str, Any] = {'t': run.t[::every], 'p_true': run.p_true[:, ::every, 1],
                              'p_est': {}}
    for i, c in enumerate(task.cells):
        py = run.p_true[i, :, 1]
        path = float(np.abs(np.diff(py)).sum())
        turn = float(np.abs(np.diff(run.theta[i])).sum())
        for spec in task.estimators:
            lab = spec.label
            pe = run.p_est[lab][i]
            valid = run.valid[lab][i]
            err = np.abs(py - pe[:, 1])
            mae, std, mx = _metrics(c.truth.gap, err, valid)
            z_est = pe[valid, 2]
            # the gap is estimated (2-D mode, or an estimator whose gap moves); a 1-D bank's
            # mixture of equal gaps is not
            two_d = z_est.size > 0 and (spec.options.get('mode') == '2d' or (
                spec.name != 'acquire' and float(np.ptp(z_est)) > 0.0))
            mae_z = float(np.abs(run.p_true[i, valid, 2] - z_est).mean()) if two_d else None
            sig = np.sqrt(np.maximum(run.var[lab][i, valid, 1], 0.0))
            cover = float(np.mean(err[valid] <= 2.0 * sig)) if sig.size else None
            # an estimator that acquires: when it first says so, and its error from then on
            first = common.first_acquired(run, lab, i)
            handover = None if first is None else float(run.t[first])
            after = None if first is None else valid & (np.arange(err.size) >= first)
            mae_acq = (float(err[after].mean()) if after is not None and after.any()
                       else None)
            rows.append({
                'gap': c.truth.gap, 'omega_hz': task.omegas[i] / (2.0 * math.pi),
                'coupled': bool(run.slips[i] == 0), 'v_over_omega': path / turn if turn else None,
                'mae': mae, 'std': std, 'max': mx, 'estimator': lab, 'mae_z': mae_z,
                'coverage_2sigma': cover, 'slips': int(run.slips[i]),
                'start_error': c.belief.umd_initial_position - c.truth.umd_initial_position,
                'gap_error': c.belief.gap - c.truth.gap,
                'handover_s': handover, 'mae_after_handover': mae_acq,
                'coupled_est_fraction': float(np.mean(run.coupled_est[lab][i])),
                'cell': c.index})
    for spec in task.estimators:
        traces['p_est'][spec.label] = run.p_est[spec.label][:, ::every, 1]
    for r in rows:
        # the bound is computed with the TRUE parameters: the physical limit of the cell
        spec = next(s for s in task.estimators if s.label == r['estimator'])
        bound, bound_z = ((None, None) if not task.crlb else common.crlb_hook(
            spec, task.cells[[c.index for c in task.cells].index(r['cell'])].truth,
            omega=2.0 * math.pi * r['omega_hz'], duration=task.duration,
            sim_options=task.sim_options, flips=task.flips))
        r['crlb'] = bound
        r['mae_over_crlb'] = (r['mae'] / bound) if bound else None
        r['crlb_z'] = bound_z
    return {'rows': rows, 'traces': traces, 'cpu_s': run.cpu_s,
            'sim_seconds': task.duration * len(task.cells)}


def cells_for(ctx: Context) -> tuple[list[CellSpec], list[float], float, tuple[float, float]]:
    base = ctx.params
    if ctx.quick:
        pairs = list(QUICK_CELLS)
        dur, flips = QUICK_DURATION, QUICK_FLIPS
    else:
        pairs = [(g, f) for g in GAPS for f in OMEGAS_HZ]
        dur, flips = DURATION, FLIPS
    dur = float(ctx.extra.get('duration') or dur)
    cells = [common.make_cell(base.replace(gap=g), i, mismatch=ctx.mismatch)
             for i, (g, _) in enumerate(pairs)]
    start = _start_of(ctx)
    if start != 'known':
        cells = [common.unknown_start(c, ctx.seed, prior_half=start['prior_half'],
                                      gap_error=start['gap_error']) for c in cells]
    return cells, [2.0 * math.pi * f for _, f in pairs], dur, flips


def run(ctx: Context) -> dict[str, Any]:
    cells, omegas, dur, flips = cells_for(ctx)
    chunks = common.split(list(range(len(cells))), ctx.jobs)
    tasks = [_Task([cells[i] for i in ch], [omegas[i] for i in ch], dur, flips, ctx.estimators,
                   ctx.sim_options, ctx.seed, not ctx.extra.get('no_crlb')) for ch in chunks]
    bar = common.Progress(NAME, enabled=ctx.progress)
    parts = common.run_chunks(_work, tasks, jobs=ctx.jobs, progress=bar)
    bar.close()
    rows = [r for part in parts for r in part['rows']]
    rows.sort(key=lambda r: ([s.label for s in ctx.estimators].index(r['estimator']), r['cell']))
    summary = {}
    for spec in ctx.estimators:
        sel = [r for r in rows if r['estimator'] == spec.label and r['coupled']]
        maes = np.array([r['mae'] for r in sel])
        stds = np.array([r['std'] for r in sel])
        zs = [r['mae_z'] for r in sel if r['mae_z'] is not None]
        cov = [r['coverage_2sigma'] for r in sel if r['coverage_2sigma'] is not None]
        acq = [r['mae_after_handover'] for r in sel if r['mae_after_handover'] is not None]
        hand = [r['handover_s'] for r in sel if r['handover_s'] is not None]
        summary[spec.label] = {
            'coupled_cells': len(sel), 'mean_mae': float(maes.mean()) if sel else None,
            'std_of_mae': float(maes.std()) if sel else None,
            'mean_std': float(stds.mean()) if sel else None,
            'max_cell_mae': float(maes.max()) if sel else None,
            'mean_mae_z': float(np.mean(zs)) if zs else None,
            'mean_coverage_2sigma': float(np.mean(cov)) if cov else None,
            'mean_mae_after_handover': float(np.mean(acq)) if acq else None,
            'handover_s_median': float(np.median(hand)) if hand else None,
            'handover_s_max': float(np.max(hand)) if hand else None,
            'never_handed_over': (sum(r['handover_s'] is None for r in sel)
                                  if any(r['handover_s'] is not None for r in sel) else None),
            'stepped_out_cells': [(r['gap'], r['omega_hz']) for r in rows
                                  if r['estimator'] == spec.label and not r['coupled']]}
    traces = {'t': parts[0]['traces']['t'],
              'p_true': np.concatenate([p['traces']['p_true'] for p in parts]),
              'p_est': {s.label: np.concatenate([p['traces']['p_est'][s.label] for p in parts])
                        for s in ctx.estimators}}
    return {'rows': rows, 'summary': summary, 'thesis': THESIS, '_traces': traces,
            '_cells': [(c.truth.gap, w / (2 * math.pi)) for c, w in zip(cells, omegas)],
            'duration': dur, 'flips': flips, 'mismatch': ctx.mismatch,
            'start': _start_of(ctx),
            'mismatch_definition': ({'belief_relative_error': common.MISMATCH,
                                     'cogging_fraction': common.MISMATCH_COGGING}
                                    if ctx.mismatch else None),
            'cpu_s': sum(p['cpu_s'] for p in parts),
            'sim_seconds': sum(p['sim_seconds'] for p in parts)}


def _start_of(ctx: Context) -> Any:
    """'known', or the prior the cells were drawn from (see :func:`cells_for`)."""
    half, gerr = ctx.extra.get('prior_half'), ctx.extra.get('gap_error')
    if ctx.extra.get('known_start'):
        if half is not None or gerr is not None:
            msg = 'parameter --known-start excludes --prior-half and --gap-error'
            raise ParameterError(msg)
        return 'known'
    half = PRIOR_HALF if half is None else float(half)
    gerr = GAP_ERROR if gerr is None else float(gerr)
    if not (half >= 0.0 and gerr >= 0.0):
        msg = f'parameters --prior-half and --gap-error must be >= 0, got {half}, {gerr}'
        raise ParameterError(msg)
    if half == 0.0 and gerr == 0.0:
        return 'known'
    return {'prior_half': half, 'gap_error': gerr}


def _slug(label: str) -> str:
    return re.sub(r'[^A-Za-z0-9]+', '_', label).strip('_')


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    files = []
    rows = res['rows']
    for spec in ctx.estimators:
        sel = [r for r in rows if r['estimator'] == spec.label]
        fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=90)
        x = [r['omega_hz'] for r in sel]
        y = [r['gap'] * 1e3 for r in sel]
        mae = np.array([r['mae'] for r in sel]) * 1e3
        std = np.array([r['std'] for r in sel]) * 1e3
        ok = np.array([r['coupled'] for r in sel])
        size = 30.0 + 400.0 * mae / max(float(np.nanmax(mae[ok])) if ok.any() else 1.0, 1e-9)
        sc = ax.scatter(np.array(x)[ok], np.array(y)[ok], s=size[ok], c=std[ok], cmap='viridis',
                        edgecolors='k', linewidths=0.5)
        for xi, yi, mi, oi in zip(x, y, mae, ok):
            ax.annotate(f'{mi:.2g}' if oi else 'step-out', (xi, yi), xytext=(0, 9),
                        textcoords='offset points', fontsize=6, ha='center', va='bottom',
                        color='k' if oi else 'r')
        fig.colorbar(sc, ax=ax, label='std of |error| (mm)')
        ax.set_xscale('log', base=2)
        ax.set_xticks(sorted(set(x)))
        ax.set_xticklabels([f'{v:g}' for v in sorted(set(x))])
        ax.set_xlabel('|Omega| (Hz)')
        ax.set_ylabel('gap p_z (mm)')
        m = res['summary'][spec.label]['mean_mae']
        ttl = f'{spec.label}: MAE (mm), mean {m * 1e3:.2f} mm' if m is not None else spec.label
        ax.set_title(ttl + (' [mismatch]' if res['mismatch'] else ''), fontsize=9)
        ax.margins(0.15)
        fig.tight_layout()
        name = f'fig11_bubbles_{_slug(spec.label)}.png'
        fig.savefig(ctx.out / name)
        plt.close(fig)
        files.append(name)
    # trajectories, Fig. 8/10
    tr = res['_traces']
    cells = res['_cells']
    gaps = sorted({g for g, _ in cells})
    oms = sorted({f for _, f in cells})
    fig, axes = plt.subplots(len(gaps), len(oms), figsize=(2.2 * len(oms) + 1, 1.5 * len(gaps)
                                                            + 0.8), dpi=65, sharex=True,
                             squeeze=False)
    for i, (g, f) in enumerate(cells):
        ax = axes[gaps.index(g)][oms.index(f)]
        ax.plot(tr['t'], tr['p_true'][i] * 1e3, 'k', lw=1.2, label='true')
        for lab, pe in tr['p_est'].items():
            ax.plot(tr['t'], pe[i] * 1e3, lw=0.8, label=lab)
        ax.set_title(f'{g * 1e3:.0f} mm, {f:g} Hz', fontsize=7)
        ax.tick_params(labelsize=6)
    for i, g in enumerate(gaps):
        for j, f in enumerate(oms):
            if (g, f) not in cells:
                axes[i][j].set_visible(False)
    axes[0][0].legend(fontsize=6, loc='upper left')
    fig.supxlabel('t (s)', fontsize=8)
    fig.supylabel('p_y (mm)', fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / 'fig8_trajectories.png')
    plt.close(fig)
    files.append('fig8_trajectories.png')
    return files


def summary_text(payload: dict[str, Any]) -> str:
    lines = [f"thesis (Fig. 11): sim MAE {THESIS['sim_mae_mm']} +- {THESIS['sim_std_mm']} mm, "
             f"experiment {THESIS['exp_mae_mm']} +- {THESIS['exp_std_mm']} mm"]
    st = payload.get('start')
    lines.append('start: known (the estimators were given the true start and gap)'
                 if st == 'known' or st is None else
                 f"start: unknown, true start within +-{st['prior_half'] * 1e3:g} mm of the "
                 f"prior's centre, believed gap within +-{st['gap_error'] * 1e3:g} mm")
    for lab, s in payload['summary'].items():
        if s['mean_mae'] is None:
            continue
        z = f", gap MAE {s['mean_mae_z'] * 1e3:.2f} mm" if s['mean_mae_z'] is not None else ''
        lines.append(f"{lab}: MAE {s['mean_mae'] * 1e3:.2f} +- {s['mean_std'] * 1e3:.2f} mm "
                     f"(mean over {s['coupled_cells']} coupled cells of per-cell MAE +- std; "
                     f"worst cell {s['max_cell_mae'] * 1e3:.2f} mm){z}")
        if s.get('mean_mae_after_handover') is not None:
            lines.append(f"  {lab}: acquired after {s['handover_s_median']:.1f} s median "
                         f"(max {s['handover_s_max']:.1f} s, never in {s['never_handed_over']} "
                         f"cells); MAE after it {s['mean_mae_after_handover'] * 1e3:.2f} mm")
    return '\n'.join(lines)
