"""long-move: the magnet rides a stage and follows the roller 0.5 m and 0.9 m along a 1 m tube.

A fixed magnet reaches about +-15 cm (the step-out frequency falls with the cube of the
distance). Here the magnet is carried by a simulated linear stage (:mod:`rpm_sim.stage`:
``--stage-speed``, ``--stage-accel``, travel +-0.5 m) and the ``follow`` controller
(:mod:`umd_controller.follow`) keeps it above the roller while it rolls the roller to the goal.
The roller starts at ``--start`` (world, default -0.45 m) with the stage above it; the
localizer is told only a prior (the acquisition experiment's belief: the start within +-20 mm,
the gap to +-2 mm, |M|, |m|, eta, a, J, B, K_t each off by 5 %). With the mismatch on (the
default) the truth has the real drive, the varying slip, the tilted tube and the finite magnet;
``--ideal`` turns those off and makes the belief the truth, except the start, which stays
unknown. The first ``--search`` seconds run the search motion open loop (the
stage holds); then the controller drives to the goal.

Rows, one per goal: reached (within +-1 mm of the goal at the end and settled), final error,
settling time (from the hand-over to the controller), ``t_min_stepout`` (the step-out-limited
rest-to-rest minimum with the magnet above the roller: the trapezoid at margin Omega_c(gap) on
the TRUE physics) and ``t_min_stage`` (the stage's own trapezoid at its speed and acceleration
limits), their maximum ``t_min`` and ``settle_over_t_min``; the largest |command| / Omega_c at
the TRUE relative position; pole slips; the stage's travel-limit hits; the estimator's final
error and dead reckoning's from the same prior on the same data.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import Any

import numpy as np

from umd_run.experiments import common
from umd_run.experiments.common import Context, EstimatorSpec

NAME = 'long-move'
HELP = 'the magnet rides a stage: follow the roller 0.5 m and 0.9 m along a 1 m tube (issue 12)'
DEFAULT_ESTIMATOR = 'acquire:initial_position_sigma=0.02+deadreckoning:sigma_p0=0.012'
SETTLE = 1e-3
TRAVEL = 0.5
COLUMNS = [('distance', 'move m', 1), ('reached', 'reached', 1),
           ('final_error', 'final err mm', 1e3), ('settling_time', 'settle s', 1),
           ('t_min_stepout', 't_min step-out s', 1), ('t_min_stage', 't_min stage s', 1),
           ('settle_over_t_min', 'settle/t_min', 1), ('stepout_ratio_max', 'max |cmd|/Wc', 1),
           ('slips', 'slips', 1), ('estimate_error', 'est err mm', 1e3),
           ('deadreckoning_error', 'DR err mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--gap', type=float, default=0.15, help='m (default 0.15)')
    p.add_argument('--moves', default='0.5,0.9', help='move lengths, m, comma-separated')
    p.add_argument('--start', type=float, default=-0.45, help='true start in world, m')
    p.add_argument('--search', type=float, default=10.0, help='search motion first, s')
    p.add_argument('--stage-speed', type=float, default=0.05, help='m/s (default 0.05)')
    p.add_argument('--stage-accel', type=float, default=0.5, help='m/s^2 (default 0.5)')
    p.add_argument('--duration', type=float, default=None,
                   help='s (default: search + 1.3 x the longest t_min + 20 s)')
    p.add_argument('--ideal', action='store_true', help='no truth effects, no belief errors')


def minimum_times(truth: Any, distance: float, *, stage_speed: float, stage_accel: float
                  ) -> tuple[float, float]:
    """(t_min of the step-out limit with the magnet above the roller, t_min of the stage)."""
    from umd_controller.profile import time_optimal
    from umd_controller.safe import SafeConfig
    from umd_physics.stepout import StepoutModel
    c = SafeConfig()
    oc = float(StepoutModel.from_params(truth, eps_c=c.eps_c).omega_c(truth.gap))
    spin = time_optimal(0.0, distance, gap=truth.gap, coefficient=1e9, margin=1.0,
                        omega_max=min(c.omega_max, c.margin * oc),
                        slip_factor=truth.slip_factor, accel_limit=c.accel_limit).t_min
    vs, acc = stage_speed, stage_accel
    stage = (2.0 * math.sqrt(distance / acc) if distance < vs * vs / acc
             else distance / vs + vs / acc)
    return spin, stage


def _cells(ctx: Context, gap: float, start: float, n: int, ideal: bool) -> list[Any]:
    from umd_run.experiments.acquisition import draw_run
    cells = []
    for i in range(n):
        c = draw_run(ctx.params, gap, i, ctx.seed, prior_half=0.02, gap_error=0.002,
                     belief_sigma=0.0 if ideal else 0.05)
        # the prior is in world: the draw's start offset about the true start
        off = c.truth.umd_initial_position
        truth = c.truth.replace(umd_initial_position=start)
        belief = (truth if ideal else c.belief).replace(umd_initial_position=start - off)
        cells.append(replace(c, truth=truth, belief=belief,
                             cogging=0.0 if ideal else c.cogging))
    return cells


def run(ctx: Context) -> dict[str, Any]:
    from rpm_sim.stage import StageOptions
    from umd_physics.stepout import StepoutModel
    from umd_run.experiments.acquisition import TRUTH_EFFECTS
    ex = ctx.extra
    gap = float(ex.get('gap') or 0.15)
    moves = [float(v) for v in str(ex.get('moves') or '0.5,0.9').split(',') if v]
    start = float(ex.get('start') if ex.get('start') is not None else -0.45)
    search = float(ex.get('search') if ex.get('search') is not None else 10.0)
    vs = float(ex.get('stage_speed') or 0.05)
    acc = float(ex.get('stage_accel') or 0.5)
    ideal = bool(ex.get('ideal'))
    if ctx.quick:
        moves, search = [0.05], 6.0
    cells = _cells(ctx, gap, start, len(moves), ideal)
    goals = np.array([start + d for d in moves])
    if np.any(np.abs(goals) > TRAVEL):
        msg = f'goals {goals.tolist()} are outside the stage travel +-{TRAVEL} m'
        raise ValueError(msg)
    tmins = [minimum_times(c.truth, d, stage_speed=vs, stage_accel=acc)
             for c, d in zip(cells, moves)]
    dur = float(ex.get('duration') or search + 1.3 * max(max(t) for t in tmins) + 20.0)
    opts = ctx.sim_options if ideal else replace(common.mismatch_drive(ctx.sim_options),
                                                 **TRUTH_EFFECTS)
    stage = StageOptions(stage='y', stage_max_speed=vs, stage_max_accel=acc,
                         stage_travel=TRAVEL)
    ests = [replace(s, options={'tube_half_length': TRAVEL, **s.options})
            for s in ctx.estimators]
    w = 2.0 * math.pi * 1.0                        # the search: 1 Hz, reversing every 2 s
    from umd_controller.search import search_command

    def command(t: float) -> np.ndarray:
        return np.full(len(cells), float(search_command(t, w, 2.0)) if t < search else np.nan)
    bar = common.Progress(NAME, enabled=ctx.progress)
    run_ = common.run_cells(cells, duration=dur, command=command, goal=lambda t: goals,
                            estimators=ests, controller='follow',
                            controller_options={'stage_speed_limit': vs,
                                                'stage_travel': TRAVEL},
                            sim_options=opts, stage=stage,
                            stage_start=np.array([[0.0, start, 0.0]] * len(cells)),
                            seed=ctx.seed, progress=bar.update, record_every=10)
    bar.close()
    t = run_.t
    lab, dr = ests[0].label, next((s.label for s in ests if s.name == 'deadreckoning'), None)
    rows = []
    for i, (c, d) in enumerate(zip(cells, moves)):
        mag = run_.magnet[i, :, 1]
        world = run_.p_true[i, :, 1] + mag
        err = world - goals[i]
        out = np.nonzero((np.abs(err) > SETTLE) | (t < search))[0]
        settled = out.size == 0 or out[-1] < t.size - 1
        settle = (float(t[out[-1] + 1]) - search) if settled and out.size else None
        oc = StepoutModel.from_params(c.truth).omega_c_at(run_.p_true[i])
        ratio = float(np.max(np.abs(run_.command[i]) / oc))
        t_spin, t_stage = tmins[i]
        t_min = max(t_spin, t_stage)
        est_w = run_.p_est[lab][i, :, 1] + mag
        row = {'distance': d, 'goal': float(goals[i]), 'gap': gap,
               'reached': bool(settled and abs(err[-1]) <= SETTLE and run_.coupled_true[i, -1]),
               'final_error': float(err[-1]), 'settling_time': settle,
               't_min_stepout': t_spin, 't_min_stage': t_stage, 't_min': t_min,
               'settle_over_t_min': settle / t_min if settle is not None else None,
               'stepout_ratio_max': ratio, 'slips': int(run_.slips[i]),
               'stage_limit_hits': run_.stage_limit_hits,
               'estimate_error': float(est_w[-1] - world[-1]),
               'estimator': lab, 'start_error': float(c.belief.umd_initial_position - start)}
        if dr is not None:
            row['deadreckoning_error'] = float(run_.p_est[dr][i, -1, 1] + mag[-1] - world[-1])
            row['deadreckoning_mae'] = float(np.mean(np.abs(
                run_.p_est[dr][i, :, 1] + mag - world)))
        row['estimate_mae'] = float(np.mean(np.abs(est_w - world)[t >= search]))
        rows.append(row)
    return {'rows': rows, 'duration': dur, 'search_s': search, 'stage_speed': vs,
            'stage_accel': acc, 'mismatch': not ideal, 'start': start,
            '_t': t, '_world': run_.p_true[:, :, 1] + run_.magnet[:, :, 1],
            '_magnet': run_.magnet[:, :, 1],
            '_est': run_.p_est[lab][:, :, 1] + run_.magnet[:, :, 1], '_goals': goals,
            'cpu_s': run_.cpu_s, 'sim_seconds': dur * len(cells)}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    n = len(res['rows'])
    fig, axes = plt.subplots(n, 1, figsize=(7.0, 2.4 * n), dpi=90, squeeze=False, sharex=True)
    t = res['_t']
    for i, r in enumerate(res['rows']):
        ax = axes[i][0]
        ax.plot(t, res['_world'][i], 'k', lw=1.0, label='roller (true)')
        ax.plot(t, res['_est'][i], color='tab:orange', lw=0.7, label='roller (estimate)')
        ax.plot(t, res['_magnet'][i], color='tab:blue', lw=0.8, ls='--', label='magnet')
        ax.axhline(res['_goals'][i], color='g', lw=0.8, ls=':', label='goal')
        ax.axvline(res['search_s'], color='0.6', lw=0.6)
        ax.set_ylabel('y in world (m)', fontsize=8)
        ax.set_title(f"{r['distance']:g} m: " + ('reached' if r['reached'] else 'NOT reached')
                     + f", final error {r['final_error'] * 1e3:+.2f} mm", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6)
    axes[-1][0].set_xlabel('t (s)', fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / 'long_move.png')
    plt.close(fig)
    return ['long_move.png']
