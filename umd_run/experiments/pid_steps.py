"""pid-steps (thesis Fig. 13, issue 6): closed-loop position steps of 1, 5, 10 and 15 cm.

Each step is one cell of one batched run. Nobody tells the localizer where the roller is: the
roller starts at rest somewhere within +-20 mm of the centre of the localizer's prior (drawn per
cell), the gap is believed to +-2 mm, and with ``--mismatch`` the truth has the real drive, the
varying slip, the tilted tube and the finite magnet, and the belief's |M|, |m|, eta, a, J, B, K_t
are each off by 5 % (the acquisition experiment's draw). Without ``--mismatch`` the belief
is the truth except the start and the gap. The goal is ``true start + step`` from t = 0.
Until the localizer is acquired, the cell runs the search motion (the controller node's rule);
the hand-over to the controller is the first acquired sample, and every timing below is
counted from it.
``--controller safe+thesis`` (the default) runs the step-out-limited controller and the
thesis's unclamped PID (kp = 0.3, the gain that reproduces Fig. 13) on the same steps. The
metrics use the TRUE position:

* ``handover``: the time of the hand-over (s), and ``distance``: goal - p_y there (m);
* ``rise_time``: from 10 % to 90 % of that distance (None if 90 % is never reached);
* ``overshoot``: the largest excursion beyond the goal, in the step's direction (m, >= 0);
* ``settling_time``: the time after which |p_y - goal| stays within ``SETTLE`` (1 mm);
* ``final_error``: p_y - goal at the end (m); ``reached``: |final_error| within the band and
  the roller coupled at the end;
* ``final_estimate_error`` and, beside it, ``deadreckoning_error``: dead reckoning's error at the
  end, from the same prior on the same data;
* ``max_command`` against ``stepout_limit``, the step-out frequency at the start position
  (``umd_physics.stepout``), so the thesis's failure mode (nothing limits the command below
  step-out) is visible in the row;
* ``stepout_ratio_max``: the largest |command| / Omega_c(truth, true position) over the run
  (< 1: never above the TRUE step-out frequency), with ``slips`` the simulator's pole slips;
* ``t_min``: the minimum time of the step-out-limited, acceleration-limited rest-to-rest move
  from the hand-over position to the goal (:func:`umd_controller.profile.time_optimal`) on the
  TRUE physics (Omega_c, slip, gap), at the ``safe`` controller's configured margin,
  acceleration limit and omega_max; and ``settle_over_t_min`` = settling_time / t_min.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from umd_run.experiments import common
from umd_run.experiments.common import CellSpec, Context, EstimatorSpec
from rpm_sim.model import SimOptions

NAME = 'pid-steps'
DEFAULT_ESTIMATOR = 'acquire:initial_position_sigma=0.02+deadreckoning:sigma_p0=0.012'
HELP = 'thesis Fig. 13: closed-loop steps of 1, 5, 10 cm with the position controller'

STEPS = (0.01, 0.05, 0.10, 0.15)
QUICK_STEPS = (0.01, 0.05)
QUICK_DURATION = 12.0
DEFAULT_GAP = 0.12
SETTLE = 1e-3          #: m, the settling band (issue 6: within +-1 mm)
PRIOR_HALF = 0.02      #: m, the true start is uniform within +-this about the prior's centre
GAP_ERROR = 0.002      #: m, the believed gap is uniform within +-this about the truth
BELIEF_SIGMA = 0.05    #: relative sigma of the belief's physical parameters (--mismatch)
SEARCH_TIME = 20.0     #: s, the duration's allowance for the search before the hand-over
#: the thesis's Fig. 13 PID gain (with the project's default 0.5 even 5 cm steps out at 120 mm)
THESIS_OPTIONS = {'kp': 0.3}


def default_duration(gap: float) -> float:
    """Long enough for the search and the slowest step: the safe controller moves slower at
    larger gaps."""
    return SEARCH_TIME + (70.0 if gap <= 0.14 else 120.0)


KEEP = 1000

COLUMNS = [('step', 'step cm', 1e2), ('controller', 'controller', 1),
           ('reached', 'reached', 1), ('handover', 'hand-over s', 1),
           ('rise_time', 'rise s', 1), ('overshoot', 'overshoot mm', 1e3),
           ('settling_time', 'settle s', 1), ('final_error', 'final err mm', 1e3),
           ('max_command', 'max cmd rad/s', 1), ('stepout_limit', 'step-out rad/s', 1),
           ('stepout_ratio_max', 'max |cmd|/Wc_true', 1), ('slips', 'slips', 1),
           ('t_min', 't_min s', 1), ('settle_over_t_min', 'settle/t_min', 1),
           ('final_estimate_error', 'est err mm', 1e3), ('deadreckoning_error', 'DR err mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--controller', default='safe+thesis',
                   help="controller(s) joined by '+': safe (step-out limited), thesis "
                        '(unclamped PID, Fig. 13), pid (default safe+thesis)')
    p.add_argument('--gap', type=float, default=None,
                   help=f'gap, m (default {DEFAULT_GAP})')
    p.add_argument('--steps', type=lambda s: [float(v) for v in s.split(',')], default=None,
                   help='comma-separated step heights, m (default 0.01,0.05,0.10,0.15)')
    p.add_argument('--duration', type=float, default=None, help='run length, s')
    p.add_argument('--mismatch', action='store_true', help='the mismatch scenario')


@dataclass(frozen=True)
class _Task:
    cells: list[CellSpec]
    steps: list[float]
    duration: float
    estimators: list[EstimatorSpec]
    controller: str
    sim_options: SimOptions
    seed: int


def step_metrics(t: np.ndarray, p: np.ndarray, start: float, step: float
                 ) -> dict[str, float | bool | None]:
    """Rise time, overshoot, settling time and final error of one step response (true p)."""
    goal = start + step
    sgn = 1.0 if step >= 0 else -1.0
    x = (p - start) * sgn                     # progress along the step, m
    size = abs(step)

    def first(level: float) -> float | None:
        idx = np.nonzero(x >= level)[0]
        return float(t[idx[0]]) if idx.size else None
    t10, t90 = first(0.1 * size), first(0.9 * size)
    rise = (t90 - t10) if (t10 is not None and t90 is not None) else None
    over = float(max(0.0, (x - size).max()))
    band = SETTLE
    outside = np.nonzero(np.abs(p - goal) > band)[0]
    if outside.size == 0:
        settle: float | None = 0.0
    elif outside[-1] == p.size - 1:
        settle = None
    else:
        settle = float(t[outside[-1] + 1])
    return {'rise_time': rise, 'overshoot': over, 'settling_time': settle,
            'final_error': float(p[-1] - goal)}


def minimum_time(truth: Any, start: float, goal: float) -> float:
    """t_min (s) of the move start -> goal on the true physics, at the safe defaults' limits."""
    from umd_controller.profile import time_optimal
    from umd_controller.safe import SafeConfig
    from umd_physics.stepout import StepoutModel
    cfg = SafeConfig()
    coef = StepoutModel.from_params(truth, eps_c=cfg.eps_c).coefficient
    return time_optimal(start, goal, gap=truth.gap, coefficient=coef, margin=cfg.margin,
                        omega_max=cfg.omega_max, slip_factor=truth.slip_factor,
                        accel_limit=cfg.accel_limit, min_distance=cfg.min_distance).t_min


def draw_cells(base: Any, gap: float, n: int, seed: int, *, mismatch: bool) -> list[CellSpec]:
    """Per-step truth and belief: the start unknown within +-PRIOR_HALF, the gap to +-GAP_ERROR
    and (``mismatch``) the physics to BELIEF_SIGMA; otherwise the belief is the truth but for
    the start and the gap."""
    from umd_run.experiments.acquisition import draw_run
    cells = []
    for i in range(n):
        c = draw_run(base, gap, i, seed, prior_half=PRIOR_HALF, gap_error=GAP_ERROR,
                     belief_sigma=BELIEF_SIGMA if mismatch else 0.0)
        if not mismatch:   # the physics right; the start and the gap still unknown
            c = replace(c, belief=c.truth.replace(
                umd_initial_position=base.umd_initial_position, gap=c.belief.gap), cogging=0.0)
        cells.append(c)
    return cells


def handover_index(run: Any, label: str, i: int) -> int:
    """:func:`common.first_acquired`, or 0 for an estimator that does not acquire and the last
    sample if it never does."""
    if label not in run.acquired:
        return 0
    first = common.first_acquired(run, label, i)
    return run.t.size - 1 if first is None else first


def _work(task: _Task, report: Callable[[float], None]) -> dict[str, Any]:
    from umd_controller.pid import PidConfig
    from umd_controller.safe import SafeConfig
    from umd_controller.search import SearchMotion, node_search_speed
    from umd_controller.stream import StreamConfig
    from umd_physics.stepout import StepoutModel
    n = len(task.cells)
    start = np.array([c.truth.umd_initial_position for c in task.cells])
    goals = start + np.array(task.steps)
    live = StreamConfig()      # the controller node's search settings and rule
    clamp = {'thesis': PidConfig(**THESIS_OPTIONS), 'pid': PidConfig()}.get(
        task.controller, SafeConfig()).omega_max        # the controller's own clamp
    speed = [node_search_speed(c.belief, speed=live.search_speed, search_range=PRIOR_HALF,
                               margin=live.search_margin, speed_max=live.search_speed_max,
                               omega_max=clamp, encoder_counts=live.search_encoder_counts)
             for c in task.cells]
    search = SearchMotion(n, speed=speed, period=live.search_period)
    run = common.run_cells(task.cells, duration=task.duration,
                           command=lambda t: np.full(n, np.nan), goal=lambda t: goals,
                           estimators=task.estimators, controller=task.controller,
                           controller_options=THESIS_OPTIONS if task.controller == 'thesis'
                           else None, search=search,
                           sim_options=task.sim_options, seed=task.seed, progress=report)
    lab = task.estimators[0].label
    dr = next((s.label for s in task.estimators if s.name == 'deadreckoning'), None)
    rows, traces = [], []
    every = max(1, run.t.size // KEEP)
    for i, c in enumerate(task.cells):
        py = run.p_true[i, :, 1]
        h = handover_index(run, lab, i)
        handed = h < run.t.size - 1 or lab not in run.acquired
        p_h = float(py[h])
        met = step_metrics(run.t[h:] - run.t[h], py[h:], p_h, float(goals[i]) - p_h)
        coupled_end = bool(run.coupled_true[i, -1])
        limit = common.stepout_limit(c.belief, [0.0, float(start[i]), -c.truth.gap])
        max_cmd = float(np.abs(run.command[i]).max())
        oc_true = StepoutModel.from_params(c.truth).omega_c_at(run.p_true[i])
        ratio = float(np.max(np.abs(run.command[i]) / oc_true))
        settled = handed and met['settling_time'] is not None
        t_min = minimum_time(c.truth, p_h, float(goals[i]))
        row = {
            'step': task.steps[i], 'reached': bool(abs(met['final_error']) <= SETTLE
                                                   and settled and coupled_end),
            'start_error': float(c.belief.umd_initial_position - start[i]),
            'handover': float(run.t[h]) if handed else None, 'distance': float(goals[i]) - p_h,
            'overshoot_fraction': float(met['overshoot']) / max(abs(float(goals[i]) - p_h),
                                                                 1e-9),
            'stepout_ratio_max': ratio, 't_min': t_min,
            'settle_over_t_min': (float(met['settling_time']) / t_min if settled and t_min > 0
                                  else None),
            **met, 'max_command': max_cmd, 'stepout_limit': limit,
            'command_above_stepout': (max_cmd > limit) if limit is not None else None,
            'slips': int(run.slips[i]), 'coupled_at_end': coupled_end,
            'final_estimate_error': float(run.p_est[lab][i, -1, 1] - py[-1]),
            'controller': task.controller, 'estimator': lab, 'gap': c.truth.gap}
        if not settled:
            row['settling_time'] = None
        if dr is not None:
            row['deadreckoning_error'] = float(run.p_est[dr][i, -1, 1] - py[-1])
        rows.append(row)
        traces.append({'t': run.t[::every], 'p': py[::every],
                       'p_est': run.p_est[lab][i, ::every, 1], 'cmd': run.command[i, ::every],
                       'goal': float(goals[i]), 'handover': float(run.t[h])})
    return {'rows': rows, 'traces': traces, 'cpu_s': run.cpu_s,
            'sim_seconds': task.duration * n}


def run(ctx: Context) -> dict[str, Any]:
    steps = ctx.steps or list(QUICK_STEPS if ctx.quick else STEPS)
    gap = ctx.gap if ctx.gap is not None else DEFAULT_GAP
    dur = float(ctx.extra.get('duration')
                or (QUICK_DURATION if ctx.quick else default_duration(gap)))
    cells = draw_cells(ctx.params, gap, len(steps), ctx.seed, mismatch=ctx.mismatch)
    opts = ctx.sim_options
    if ctx.mismatch:
        from umd_run.experiments.acquisition import TRUTH_EFFECTS
        opts = replace(common.mismatch_drive(opts), **TRUTH_EFFECTS)
    tasks = []
    for ctl in str(ctx.controller).split('+'):
        for ch in common.split(list(range(len(cells))), ctx.jobs):
            tasks.append(_Task([cells[i] for i in ch], [steps[i] for i in ch], dur,
                               list(ctx.estimators), ctl, opts, ctx.seed))
    bar = common.Progress(NAME, enabled=ctx.progress)
    parts = common.run_chunks(_work, tasks, jobs=ctx.jobs, progress=bar)
    bar.close()
    return {'rows': [r for p in parts for r in p['rows']],
            '_traces': [t for p in parts for t in p['traces']], 'gap': gap, 'duration': dur,
            'controller': ctx.controller, 'settle_band': SETTLE, 'mismatch': ctx.mismatch,
            'prior_half': PRIOR_HALF, 'gap_error': GAP_ERROR,
            'cpu_s': sum(p['cpu_s'] for p in parts),
            'sim_seconds': sum(p['sim_seconds'] for p in parts)}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    rows, traces = res['rows'], res['_traces']
    fig, axes = plt.subplots(2, len(rows), figsize=(2.2 * len(rows), 3.6), dpi=80,
                             sharex=True, squeeze=False,
                             gridspec_kw={'height_ratios': [3, 1]})
    for j, (r, tr) in enumerate(zip(rows, traces)):
        ax = axes[0][j]
        ax.axhline(tr['goal'] * 1e2, color='g', ls='--', lw=0.8, label='p_set')
        ax.plot(tr['t'], tr['p'] * 1e2, 'k', lw=1.0, label='p_y (true)')
        ax.plot(tr['t'], tr['p_est'] * 1e2, color='tab:orange', lw=0.8, label='p_y estimate')
        ax.axvline(tr['handover'], color='0.6', lw=0.6)
        ax.set_title(f"{r['controller']} {r['step'] * 1e2:g} cm: "
                     + ('reached' if r['reached'] else 'FAILED'), fontsize=7)
        ax.tick_params(labelsize=7)
        ax2 = axes[1][j]
        ax2.plot(tr['t'], np.abs(tr['cmd']), lw=0.8)
        if r['stepout_limit'] is not None:
            ax2.axhline(r['stepout_limit'], color='r', ls=':', lw=0.8)
        ax2.set_yscale('symlog', linthresh=1.0)
        ax2.tick_params(labelsize=6)
        ax2.set_xlabel('t (s)', fontsize=8)
    axes[0][0].set_ylabel('p_y (cm)', fontsize=8)
    axes[1][0].set_ylabel('|cmd| rad/s', fontsize=7)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"controller {res['controller']}, gap {res['gap'] * 1e3:g} mm (Fig. 13); "
                 'red: step-out limit', fontsize=8)
    fig.tight_layout()
    fig.savefig(ctx.out / 'fig13_pid_steps.png')
    plt.close(fig)
    return ['fig13_pid_steps.png']
