"""torque-estimation (thesis Fig. 5/6): the DOB's torque while the magnet is lowered.

The roller is held (translation constrained, it still turns with the field). The magnet spins at
Omega from t = 0, waits ``LEAD_IN`` s at 125 mm, then descends to 40 mm at v_z. Every cell
(v_z x Omega) runs in one batched Simulator with a per-cell magnet path. Rows give the RMS of
T_est - T_dis over the descent (and against T_dis passed through the DOB's own Q-filter, which
removes the observer's lag from the comparison), and the log-log slope of the 2 Omega
torque amplitude against the gap (the thesis's cubic rise: -3).
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from umd_physics.qfilter import q_filter
from umd_run.experiments import common
from umd_run.experiments.common import CellSpec, Context
from rpm_sim.model import SimOptions

NAME = 'torque-estimation'
HELP = 'thesis Fig. 5/6: held roller, magnet lowered 125 -> 40 mm at v_z while spinning'

TOP, BOTTOM, LEAD_IN = 0.125, 0.040, 1.0
VZ = (0.001, 0.005, 0.010, 0.020)
OMEGAS_HZ = (0.2, 1.0, 2.0, 4.0)
QUICK_VZ, QUICK_OMEGAS_HZ = (0.010, 0.020), (1.0, 4.0)
KEEP = 1500

COLUMNS = [('v_z', 'v_z mm/s', 1e3), ('omega_hz', 'Hz', 1), ('rms_error', 'RMS err mN*m', 1e3),
           ('rms_error_q', 'vs Q(T) mN*m', 1e3), ('rms_true', 'RMS true mN*m', 1e3),
           ('slope_true', 'slope true', 1), ('slope_est', 'slope est', 1),
           ('coupled', 'coupled', 1)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--mismatch', action='store_true',
                   help='observer belief and cogging of the mismatch scenario')


@dataclass(frozen=True)
class _Task:
    cells: list[CellSpec]
    vz: list[float]
    omegas: list[float]          # rad/s
    sim_options: SimOptions
    seed: int


def _slope(gap: np.ndarray, tq: np.ndarray, t: np.ndarray, theta: np.ndarray, omega: float
           ) -> float | None:
    """Log-log slope of the 2 Omega torque amplitude against the gap, None if < 4 windows.

    The amplitude is a least-squares fit of c0 + c1 cos 2 theta + c2 sin 2 theta over each
    half turn (one period of the 2 Omega term), which averages the DOB's noise out instead of
    reading its peaks.
    """
    per = math.pi / omega
    edges = np.arange(t[0], t[-1], per)
    if edges.size < 5:
        return None
    idx = np.searchsorted(t, edges)
    amp, gm = [], []
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a < 8:
            continue
        th = theta[a:b]
        basis = np.stack([np.ones_like(th), np.cos(2 * th), np.sin(2 * th)], axis=1)
        c = np.linalg.lstsq(basis, tq[a:b], rcond=None)[0]
        amp.append(math.hypot(c[1], c[2]))
        gm.append(gap[(a + b) // 2])
    if len(amp) < 4:
        return None
    return float(np.polyfit(np.log(gm), np.log(amp), 1)[0])


def _work(task: _Task, report: Callable[[float], None]) -> dict[str, Any]:
    vz = np.array(task.vz)
    w = np.array(task.omegas)
    travel = TOP - BOTTOM
    n = len(task.cells)

    def path(t: float) -> np.ndarray:
        out = np.zeros((n, 3))
        out[:, 2] = -np.clip(vz * (t - LEAD_IN), 0.0, travel)
        return out

    duration = LEAD_IN + travel / float(vz.min()) + 0.1
    opts = replace(task.sim_options, umd_held=True)
    run = common.run_cells(task.cells, duration=duration, command=lambda t: w,
                           sim_options=opts, magnet_path=path, seed=task.seed, progress=report)
    h = 1.0 / task.cells[0].truth.sample_rate
    rows, traces = [], []
    for i, c in enumerate(task.cells):
        t_end = LEAD_IN + travel / vz[i]
        sel = (run.t >= LEAD_IN) & (run.t <= t_end)
        gap = -run.p_true[i, :, 2]
        est, true = run.torque_est[i], run.torque_true[i]
        q_true = q_filter(true, g=c.belief.observer_cutoff, h=h)
        e = est[sel] - true[sel]
        rows.append({
            'v_z': float(vz[i]), 'omega_hz': float(w[i] / (2.0 * math.pi)),
            'rms_error': float(np.sqrt(np.mean(e * e))),
            'rms_error_q': float(np.sqrt(np.mean((est[sel] - q_true[sel]) ** 2))),
            'rms_true': float(np.sqrt(np.mean(true[sel] ** 2))),
            'slope_true': _slope(gap[sel], true[sel], run.t[sel], run.theta[i, sel], w[i]),
            'slope_est': _slope(gap[sel], est[sel], run.t[sel], run.theta[i, sel], w[i]),
            'coupled': bool(run.slips[i] == 0), 'cell': c.index})
        every = max(1, int(sel.sum()) // KEEP)
        traces.append({'gap': gap[sel][::every], 'est': est[sel][::every],
                       'true': true[sel][::every]})
    return {'rows': rows, 'traces': traces, 'cpu_s': run.cpu_s,
            'sim_seconds': duration * n}


def run(ctx: Context) -> dict[str, Any]:
    vzs, oms = (QUICK_VZ, QUICK_OMEGAS_HZ) if ctx.quick else (VZ, OMEGAS_HZ)
    pairs = [(v, f) for f in oms for v in vzs]
    cells = [common.make_cell(ctx.params.replace(gap=TOP, umd_initial_position=0.0), i,
                              mismatch=ctx.mismatch) for i in range(len(pairs))]
    chunks = common.split(list(range(len(cells))), ctx.jobs)
    tasks = [_Task([cells[i] for i in ch], [pairs[i][0] for i in ch],
                   [2.0 * math.pi * pairs[i][1] for i in ch], ctx.sim_options, ctx.seed)
             for ch in chunks]
    bar = common.Progress(NAME, enabled=ctx.progress)
    parts = common.run_chunks(_work, tasks, jobs=ctx.jobs, progress=bar)
    bar.close()
    rows = [r for p in parts for r in p['rows']]
    traces = [t for p in parts for t in p['traces']]
    slopes = [r['slope_est'] for r in rows if r['slope_est'] is not None]
    summary = {'mean_rms_error': float(np.mean([r['rms_error'] for r in rows])),
               'mean_slope_est': float(np.mean(slopes)) if slopes else None,
               'mean_slope_true': float(np.mean([r['slope_true'] for r in rows
                                                 if r['slope_true'] is not None] or [np.nan]))}
    return {'rows': rows, 'summary': summary, '_traces': traces, 'top': TOP, 'bottom': BOTTOM,
            'lead_in': LEAD_IN, 'cpu_s': sum(p['cpu_s'] for p in parts),
            'sim_seconds': sum(p['sim_seconds'] for p in parts)}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    rows, traces = res['rows'], res['_traces']
    oms = sorted({r['omega_hz'] for r in rows})
    vzs = sorted({r['v_z'] for r in rows})
    files = []
    # Fig. 6: the lowest Omega, one panel per v_z, estimated vs true torque against the gap
    f0 = oms[0]
    fig, axes = plt.subplots(1, len(vzs), figsize=(2.6 * len(vzs), 2.8), dpi=80, sharey=True,
                             squeeze=False)
    for j, v in enumerate(vzs):
        i = next(k for k, r in enumerate(rows) if r['v_z'] == v and r['omega_hz'] == f0)
        ax = axes[0][j]
        tr = traces[i]
        ax.plot(tr['gap'] * 1e3, tr['est'] * 1e3, color='tab:orange', lw=0.5, label='DOB T_est')
        ax.plot(tr['gap'] * 1e3, tr['true'] * 1e3, 'k', lw=0.8, label='true T_dis')
        ax.invert_xaxis()
        ax.set_title(f'v_z = {v * 1e3:g} mm/s', fontsize=8)
        ax.set_xlabel('gap (mm)', fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel('load torque (mN*m)', fontsize=8)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f'torque estimation, |Omega| = {f0:g} Hz (Fig. 6)', fontsize=9)
    fig.tight_layout()
    fig.savefig(ctx.out / 'fig6_torque_vs_gap.png')
    plt.close(fig)
    files.append('fig6_torque_vs_gap.png')
    # Fig. 5: every cell
    fig, axes = plt.subplots(len(oms), len(vzs), figsize=(2.2 * len(vzs), 1.6 * len(oms) + 0.6),
                             dpi=70, sharex=True, squeeze=False)
    for k, r in enumerate(rows):
        ax = axes[oms.index(r['omega_hz'])][vzs.index(r['v_z'])]
        tr = traces[k]
        ax.plot(tr['gap'] * 1e3, tr['est'] * 1e3, color='tab:orange', lw=0.4)
        ax.plot(tr['gap'] * 1e3, tr['true'] * 1e3, 'k', lw=0.6)
        ax.set_title(f"{r['v_z'] * 1e3:g} mm/s, {r['omega_hz']:g} Hz", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0][0].invert_xaxis()
    fig.supxlabel('gap (mm)', fontsize=8)
    fig.supylabel('T_est (orange), T_dis (black), mN*m', fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / 'fig5_torque_grid.png')
    plt.close(fig)
    files.append('fig5_torque_grid.png')
    return files


def summary_text(payload: dict[str, Any]) -> str:
    s = payload['summary']
    se = s['mean_slope_est']
    return (f"mean RMS error {s['mean_rms_error'] * 1e3:.3f} mN*m; log-log slope of the torque "
            f"amplitude vs gap: true {s['mean_slope_true']:.2f}, estimated "
            + (f'{se:.2f}' if se is not None else '-') + ' (cubic: -3)')
