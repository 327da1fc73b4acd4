"""acquisition: find the roller from an unknown start, on a truth that is not the model.

A Monte-Carlo run over the thesis grid's gaps and speeds (``--speeds``: other speeds, or
``search``, the controller node's own search speed at each gap). Each run draws

* the roller's true start uniformly over +-``--prior-half`` (default 80 mm) around the prior's
  centre, p_y = 0, which is all the estimator is told (``umd_initial_position = 0``);
* the user's belief: |M|, |m|, eta, a, J, B and K_t each off by a normal 5 % (``--belief-sigma``),
  the gap measured to +-2 mm (uniform, ``--gap-error``), the drive's friction as ``umd_calibrate``
  identified it;

and the truth has what the estimator does not model: the real drive (Coulomb friction with a
Stribeck rise, cogging, ripple), a slip factor that varies +-5 % along the tube and falls with
speed, a tube that is not level (the gap changes +-2 mm over its length) and a finite magnet
(the exact field of a diametrically magnetised 25 x 45 mm cylinder, not the dipole).

The magnet runs the search motion (:func:`umd_controller.search.search_command`): |Omega| of
the cell, reversing every ``--reverse`` seconds. The estimators see only the belief. One row per
run and estimator; a lock is when |error| <= 2 mm from then on, a false lock is ``acquired``
while |error| > 5 mm, the settled MAE is from 10 s after the lock. Dead reckoning runs on the
same data from the same prior, and always stands beside.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_run.experiments import common
from umd_run.experiments.common import CellSpec, Context, EstimatorSpec

NAME = 'acquisition'
HELP = 'Monte-Carlo acquisition from an unknown start, mismatch on (issue 14)'
DEFAULT_ESTIMATOR = ('acquire:mode=2d,gap_sigma=0.002+ekf:mode=2d,sigma_p0=0.046,sigma_gap0=0.002'
                     '+deadreckoning:sigma_p0=0.046')

GAPS = (0.10, 0.12, 0.14, 0.16, 0.18, 0.20)
OMEGAS_HZ = (0.5, 1.0, 2.0, 4.0)
QUICK = ((0.12, 2.0), (0.18, 1.0))
LOCK, FALSE_LOCK, SETTLE = 2e-3, 5e-3, 10.0
#: s, the end window of the late_* fields (the last 10 s of a run)
LATE = 10.0
#: what the truth adds beyond the real drive (SimOptions fields), on in every acquisition run:
#: a slip varying along the tube and with speed, a tube that is not level, a finite magnet
TRUTH_EFFECTS: dict[str, Any] = {'slip_variation': 0.05, 'slip_speed': 0.002, 'tube_tilt': 0.002,
                                 'magnet_shape': 'cylinder'}
BELIEF_FIELDS = ('rpm_moment', 'umd_moment', 'fluid_viscosity', 'slip_factor', 'rotor_inertia',
                 'viscous_friction', 'torque_constant')

COLUMNS = [('estimator', 'estimator', 1), ('gap', 'gap mm', 1e3), ('omega_hz', 'Hz', 1),
           ('start_error', 'start err mm', 1e3), ('lock_time', 'lock s', 1),
           ('acquired_time', 'acq s', 1), ('false_lock', 'false', 1),
           ('settled_mae', 'settled MAE mm', 1e3), ('max_after_lock', 'max mm', 1e3),
           ('mae', 'MAE mm', 1e3), ('coverage_2sigma', 'in 2sigma', 1),
           ('crlb_10s', 'CRLB10 mm', 1e3), ('slips', 'slips', 1)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--runs', type=int, default=400, help='runs in all (spread over the cells)')
    p.add_argument('--duration', type=float, default=25.0, help='seconds per run')
    p.add_argument('--reverse', type=float, default=2.0, help='search reversal period, s')
    p.add_argument('--prior-half', type=float, default=0.08, help='start drawn over +- this, m')
    p.add_argument('--gap-error', type=float, default=0.002, help='gap belief off by U(+-this)')
    p.add_argument('--belief-sigma', type=float, default=0.05, help='relative belief errors')
    p.add_argument('--no-crlb', action='store_true', help='skip the Cramer-Rao bounds')
    p.add_argument('--speeds', default=None,
                   help="search speeds in Hz, comma-separated (default the thesis grid's "
                        "0.5,1,2,4), GAP:HZ pairs (one speed per gap, e.g. 0.1:2,0.16:1), or "
                        "'search': at each gap the speed the controller node's search chooses "
                        "for the nominal belief and a search range of --prior-half")
    p.add_argument('--search-encoder-counts', type=int, default=None,
                   help="with --speeds search: round each speed down to a whole number of counts "
                        "per sample of this encoder, as the node's search_encoder_counts does "
                        "(default the node's default; 0: off)")
    p.add_argument('--search-calibration', action='store_true',
                   help="the drive's calibration also measures the observer's 2 theta residual "
                        'at the search speeds (umd_calibrate --residual-speeds '
                        '0.5,0.75,...,2), which the beliefs then carry')
    p.add_argument('--search-margin', type=float, default=None,
                   help="with --speeds search: the node's search_margin (default its default), "
                        'the fraction of the step-out frequency at the far edge of the prior')


def search_hz(params: PhysicalParams, gap: float, search_range: float,
              encoder_counts: int | None = None, margin: float | None = None) -> float:
    """The controller node's search speed (Hz) at ``gap`` for the belief ``params``, with the
    node's default search settings (``encoder_counts``: its ``search_encoder_counts``,
    ``margin`` its ``search_margin``; None: its default) and ``safe``'s clamp
    (:func:`node_search_speed`)."""
    from umd_controller.safe import SafeConfig
    from umd_controller.search import node_search_speed
    from umd_controller.stream import StreamConfig
    live = StreamConfig()
    w = node_search_speed(params.replace(gap=gap), speed=live.search_speed,
                          search_range=search_range,
                          margin=live.search_margin if margin is None else margin,
                          speed_max=live.search_speed_max, omega_max=SafeConfig().omega_max,
                          encoder_counts=(live.search_encoder_counts if encoder_counts is None
                                          else encoder_counts))
    return w / (2 * math.pi)


def grid(ctx: Context) -> list[tuple[float, float]]:
    """The (gap m, speed Hz) cells: the thesis grid, ``--speeds`` at every gap, or the node's
    search speed at each gap (``--speeds search``)."""
    if ctx.quick:
        return list(QUICK)
    spec = ctx.extra.get('speeds')
    if spec is None:
        return [(g, f) for g in GAPS for f in OMEGAS_HZ]
    spec = str(spec).strip()
    if spec == 'search':
        half = float(ctx.extra.get('prior_half', 0.08))
        counts = ctx.extra.get('search_encoder_counts')
        if counts is not None and counts < 0:
            msg = f'--search-encoder-counts {counts}: must be >= 0'
            raise ParameterError(msg)
        margin = ctx.extra.get('search_margin')
        if margin is not None and not 0.0 < margin <= 1.0:
            msg = f'--search-margin {margin}: must be in (0, 1]'
            raise ParameterError(msg)
        return [(g, search_hz(ctx.params, g, half, counts, margin)) for g in GAPS]
    if ':' in spec:
        return _per_gap(spec)
    try:
        hz = [float(x) for x in spec.split(',')]
    except ValueError:
        hz = []
    if not hz or not all(math.isfinite(f) and f > 0 for f in hz):
        msg = (f"--speeds {spec!r}: give positive speeds in Hz, comma-separated, GAP:HZ pairs "
               "(GAP in m, one of the grid's), or 'search'")
        raise ParameterError(msg)
    return [(g, f) for g in GAPS for f in hz]


def _per_gap(spec: str) -> list[tuple[float, float]]:
    """``--speeds 0.1:2,0.12:1.5,...``: one speed per grid gap, in the grid's gap order (so a
    full list draws the same runs per gap as ``--speeds search``)."""
    cells: dict[float, float] = {}
    for item in spec.split(','):
        try:
            g_s, f_s = item.split(':')
            g, f = float(g_s), float(f_s)
        except ValueError:
            g = f = math.nan
        gap = next((x for x in GAPS if abs(x - g) < 1e-9), None)
        if gap is None or not (math.isfinite(f) and f > 0) or gap in cells:
            msg = (f"--speeds {spec!r}: {item!r} is not GAP:HZ with GAP one of the grid's "
                   f"{', '.join(f'{x:g}' for x in GAPS)} m (each once) and HZ > 0")
            raise ParameterError(msg)
        cells[gap] = f
    return [(g, cells[g]) for g in GAPS if g in cells]


def draw_run(base: PhysicalParams, gap: float, index: int, seed: int, *, prior_half: float,
             gap_error: float, belief_sigma: float,
             drive: dict[str, Any] | None = None,
             residual_speeds: tuple[float, ...] = ()) -> CellSpec:
    """One run's truth and belief, from its own seed (independent of chunking). ``drive``:
    the truth's drive when it is not :data:`common.MISMATCH_DRIVE` (diagnoses only);
    ``residual_speeds`` (Hz): the calibration also measures the observer's speed residual at
    those speeds (:func:`common.drive_calibration`)."""
    rng = common.cell_rng(seed, index, common.STREAM_DRAW)
    start = float(rng.uniform(-prior_half, prior_half))
    truth = base.replace(gap=gap, umd_initial_position=start)
    errs = {k: getattr(truth, k) * (1.0 + belief_sigma * float(rng.standard_normal()))
            for k in BELIEF_FIELDS}
    identified = {k: v for k, v in common.drive_calibration(
        truth, drive, residual_speeds=residual_speeds,
        residual_keep=tuple(k for k in BELIEF_FIELDS if k in ('rotor_inertia',
                                                              'viscous_friction'))).items()
                  if k not in errs}
    belief = truth.replace(**errs, **identified, umd_initial_position=base.umd_initial_position,
                           gap=gap + float(rng.uniform(-gap_error, gap_error)))
    return CellSpec(truth, belief, common.MISMATCH_COGGING * common.coupling_amplitude(truth),
                    index)


@dataclass(frozen=True)
class _Task:
    cells: list[CellSpec]
    omegas: list[float]
    duration: float
    reverse: float
    estimators: list[EstimatorSpec]
    sim_options: SimOptions
    seed: int


def lock_time(t: np.ndarray, err: np.ndarray, bound: float = LOCK) -> float:
    """The first time from which |err| stays <= bound to the end (NaN: never)."""
    bad = np.nonzero(np.abs(err) > bound)[0]
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == err.size - 1:
        return math.nan
    return float(t[bad[-1] + 1])


def _work(task: _Task, report: Callable[[float], None]) -> dict[str, Any]:
    from umd_controller.search import search_command
    w = np.array(task.omegas)
    cmd = lambda t: search_command(t, w, task.reverse)  # noqa: E731
    run = common.run_cells(task.cells, duration=task.duration, command=cmd,
                           estimators=task.estimators, sim_options=task.sim_options,
                           seed=task.seed, progress=report)
    rows = []
    t = run.t
    for i, c in enumerate(task.cells):
        py = run.p_true[i, :, 1]
        for spec in task.estimators:
            lab = spec.label
            pe = run.p_est[lab][i]
            valid = run.valid[lab][i]
            err = pe[:, 1] - py
            sig = np.sqrt(np.maximum(run.var[lab][i, :, 1], 0.0))
            acq = run.acquired.get(lab)
            lk = lock_time(t[valid], err[valid])
            if acq is not None:
                a = acq[i]
                t_acq = float(t[np.argmax(a)]) if a.any() else math.nan
                false = bool(np.any(a & (np.abs(err) > FALSE_LOCK)))
            else:
                a = np.zeros_like(valid)
                t_acq, false = math.nan, False
            inside = np.abs(err) <= 2 * sig
            held = valid & a                      # the samples declared acquired
            settled = valid & (t >= lk + SETTLE) if math.isfinite(lk) else np.zeros_like(valid)
            after = valid & (t >= lk) if math.isfinite(lk) else np.zeros_like(valid)
            gap_err = pe[:, 2] - run.p_true[i, :, 2]           # p_z = -gap in both
            late = valid & (t >= t[-1] - LATE)    # every run's last seconds, locked or not
            rows.append({
                'estimator': lab, 'gap': c.truth.gap, 'omega_hz': task.omegas[i] / (2 * math.pi),
                'run': c.index, 'start': c.truth.umd_initial_position,
                'start_error': c.belief.umd_initial_position - c.truth.umd_initial_position,
                'gap_belief_error': c.belief.gap - c.truth.gap,
                'lock_time': lk, 'acquired_time': t_acq, 'false_lock': false,
                'settled_mae': float(np.abs(err[settled]).mean()) if settled.any() else None,
                'max_after_lock': float(np.abs(err[after]).max()) if after.any() else None,
                'mae': float(np.abs(err[valid]).mean()) if valid.any() else None,
                'gap_mae': float(np.abs(gap_err[valid]).mean()) if valid.any() else None,
                # the gap's error over the same settled samples as settled_mae, and both errors
                # over every run's last LATE seconds (no survivors' choice: unlocked runs too)
                'settled_gap_mae': (float(np.abs(gap_err[settled]).mean()) if settled.any()
                                    else None),
                'late_mae': float(np.abs(err[late]).mean()) if late.any() else None,
                'late_gap_mae': float(np.abs(gap_err[late]).mean()) if late.any() else None,
                'coverage_2sigma': float(np.mean(inside[valid])) if valid.any() else None,
                # the same over the samples the localizer declared acquired only: the filter's
                # own sigma, without the acquisition's hypothesis-spanning one
                'coverage_acquired': float(np.mean(inside[held])) if held.any() else None,
                'sigma_acquired': float(np.median(sig[held])) if held.any() else None,
                'abs_err_acquired': float(np.median(np.abs(err[held]))) if held.any() else None,
                'slips': int(run.slips[i])})
    env = {}
    k = max(1, t.size // 300)
    for spec in task.estimators:
        env[spec.label] = np.abs(run.p_est[spec.label][:, ::k, 1] - run.p_true[:, ::k, 1])
    return {'rows': rows, 'cpu_s': run.cpu_s, 'sim_seconds': task.duration * len(task.cells),
            'envelope': env, 't': t[::k]}


def cells_for(ctx: Context) -> tuple[list[CellSpec], list[float]]:
    ex = ctx.extra
    pairs = grid(ctx)
    runs = int(ex.get('runs') or 400)
    if ctx.quick:
        runs = min(runs, 2 * len(pairs))
    per = max(1, -(-runs // len(pairs)))
    cells, omegas = [], []
    for j in range(per):
        for g, f in pairs:
            idx = len(cells)
            if idx >= runs:
                break
            cells.append(draw_run(ctx.params, g, idx, ctx.seed,
                                  prior_half=float(ex.get('prior_half', 0.08)),
                                  gap_error=float(ex.get('gap_error', 0.002)),
                                  belief_sigma=float(ex.get('belief_sigma', 0.05)),
                                  residual_speeds=(common.SEARCH_RESIDUAL_SPEEDS_HZ
                                                   if ex.get('search_calibration') else ())))
            omegas.append(2 * math.pi * f)
    return cells, omegas


def run(ctx: Context) -> dict[str, Any]:
    cells, omegas = cells_for(ctx)
    dur = float(ctx.extra.get('duration') or 25.0)
    if ctx.quick:
        dur = min(dur, 12.0)
    opts = replace(common.mismatch_drive(ctx.sim_options), **TRUTH_EFFECTS)
    chunks = common.split(list(range(len(cells))), max(ctx.jobs, -(-len(cells) // 40)))
    tasks = [_Task([cells[i] for i in ch], [omegas[i] for i in ch], dur,
                   float(ctx.extra.get('reverse') or 2.0), ctx.estimators, opts, ctx.seed)
             for ch in chunks]
    bar = common.Progress(NAME, enabled=ctx.progress)
    parts = common.run_chunks(_work, tasks, jobs=ctx.jobs, progress=bar)
    bar.close()
    rows = [r for p in parts for r in p['rows']]
    rows.sort(key=lambda r: ([s.label for s in ctx.estimators].index(r['estimator']), r['run']))
    bounds = {} if ctx.extra.get('no_crlb') else cell_bounds(
        ctx, sorted({(r['gap'], r['omega_hz']) for r in rows}), dur)
    for r in rows:
        b = bounds.get((r['gap'], r['omega_hz']))
        (r['crlb_5s'], r['crlb_10s'], r['crlb_end'], r['crlb_gap_10s'],
         r['crlb_gap_end']) = b if b else (None,) * 5
    summary = summarise(rows, ctx.estimators, dur)
    env = {s.label: np.concatenate([p['envelope'][s.label] for p in parts])
           for s in ctx.estimators}
    return {'rows': rows, 'summary': summary, 'duration': dur, 'truth_effects': TRUTH_EFFECTS,
            'mismatch_drive': True, '_env': env, '_t': parts[0]['t'],
            'cpu_s': sum(p['cpu_s'] for p in parts),
            'sim_seconds': sum(p['sim_seconds'] for p in parts)}


def cell_bounds(ctx: Context, cells: list[tuple[float, float]], duration: float
                ) -> dict[tuple[float, float], tuple[float, ...]]:
    """The Cramer-Rao bound of p_y (m) at 5 s, 10 s and the run's end for a filter that knows
    the model exactly, from the prior (uniform over +-prior_half: sigma = prior_half / sqrt 3;
    the gap's sigma gap_error / sqrt 3), under the search motion, the roller starting at the
    prior's centre (2-D: p_y, gap and the nuisance scales unknown); then the gap's bound at
    10 s and at the end. p_y's bound takes the filter's own priors on the nuisance scales; the
    gap's, which those priors set (a, gap and p_y scale together, :func:`ekf_crlb_series`),
    takes the spread the beliefs are drawn from (:func:`belief_nuisance_sd`), so it bounds
    the gap's MSE over this experiment's draws."""
    from umd_controller.search import search_command
    from umd_run.crlb import ekf_crlb_series
    half = float(ctx.extra.get('prior_half', 0.08))
    gerr = float(ctx.extra.get('gap_error', 0.002))
    rev = float(ctx.extra.get('reverse') or 2.0)
    bsig = float(ctx.extra.get('belief_sigma', 0.05))
    out = {}
    for gap, hz in cells:
        w = 2.0 * math.pi * hz
        kw = dict(duration=duration, mode='2d', causal=True,
                  command=lambda tt, w=w: float(search_command(tt, w, rev)),
                  sigma_p0=half / math.sqrt(3.0), sigma_gap0=max(gerr, 1e-4) / math.sqrt(3.0),
                  current_noise=ctx.sim_options.current_noise)
        t, sd = ekf_crlb_series(ctx.params.replace(gap=gap), **kw)
        tg, sg = ekf_crlb_series(ctx.params.replace(gap=gap), **kw, **belief_nuisance_sd(bsig))
        at = lambda x: float(sd[min(np.searchsorted(t, x), t.size - 1), 0])  # noqa: E731
        out[(gap, hz)] = (at(5.0), at(10.0), float(sd[-1, 0]),
                          float(sg[min(np.searchsorted(tg, 10.0), tg.size - 1), 1]),
                          float(sg[-1, 1]))
    return out


def belief_nuisance_sd(belief_sigma: float) -> dict[str, float]:
    """The spread of the filter's nuisance states over the drawn beliefs, as the EKF's
    options: the torque's log scale (ls) carries |M|, |m| and K_t, the lag's (lc) |M|, |m| and
    eta, each drawn at ``belief_sigma``; the slip factor a at ``belief_sigma`` (relative)."""
    three = math.sqrt(3.0) * belief_sigma
    return {'sigma_ls0': three, 'sigma_lc0': three, 'sigma_a0': belief_sigma}


def lock_limit(gap: float) -> float:
    """The lock-time limit of the acquisition targets: 5 s at gaps <= 160 mm, 10 s beyond."""
    return 5.0 if gap <= 0.16 + 1e-9 else 10.0


def _pct(v: list[float], q: float) -> float | None:
    """Percentile where a run that never locked counts as infinitely late."""
    if not v:
        return None
    a = np.array([x if math.isfinite(x) else np.inf for x in v])
    r = float(np.percentile(a, q, method='higher'))
    return r if math.isfinite(r) else None


def summarise(rows: list[dict[str, Any]], estimators: list[EstimatorSpec], duration: float
              ) -> dict[str, Any]:
    out: dict[str, Any] = {}
    gaps = sorted({r['gap'] for r in rows})
    for spec in estimators:
        per: dict[str, Any] = {}
        for g in gaps + [None]:
            every = [r for r in rows if r['estimator'] == spec.label
                     and (g is None or r['gap'] == g)]
            # a run whose roller stepped out (the truth's pole slips) has nothing to acquire
            sel = [r for r in every if r['slips'] == 0]
            if not sel:
                continue
            b10 = [r['crlb_10s'] for r in sel if r.get('crlb_10s') is not None]
            locks = [r['lock_time'] for r in sel]
            settled = [r['settled_mae'] for r in sel if r['settled_mae'] is not None]
            lim = 5.0 if g is None else lock_limit(g)
            per['all' if g is None else f'{g * 1e3:.0f}'] = {
                'runs': len(sel), 'stepped_out_runs': len(every) - len(sel),
                'p50_lock_s': _pct(locks, 50), 'p95_lock_s': _pct(locks, 95),
                'crlb_10s_median': float(np.median(b10)) if b10 else None,
                'max_cell_settled_mae': max(settled) if settled else None,
                'locked_in_limit': float(np.mean([math.isfinite(x) and x <= lim for x in locks])),
                'lock_limit_s': lim,
                'never_locked': int(sum(not math.isfinite(x) for x in locks)),
                'false_locks': int(sum(r['false_lock'] for r in sel)),
                'settled_mae': float(np.mean(settled)) if settled else None,
                'mae': float(np.mean([r['mae'] for r in sel if r['mae'] is not None])),
                'coverage_2sigma': float(np.mean([r['coverage_2sigma'] for r in sel
                                                  if r['coverage_2sigma'] is not None])),
                'coverage_acquired': _mean_of(sel, 'coverage_acquired')}
        out[spec.label] = per
    return out


def _pct1(v: float | None) -> str:
    return '-' if v is None else f'{100 * v:.1f}'


def _mean_of(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(vals)) if vals else None


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    files = []
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=90)
    lab0 = ctx.estimators[0].label
    gaps = sorted({r['gap'] for r in res['rows']})
    for g in gaps:
        lk = [r['lock_time'] for r in res['rows'] if r['estimator'] == lab0 and r['gap'] == g]
        lk = np.sort([x if math.isfinite(x) else np.inf for x in lk])
        ax.step(lk, np.arange(1, lk.size + 1) / lk.size, where='post', label=f'{g * 1e3:.0f} mm')
    ax.set_xlabel('lock time (s)')
    ax.set_ylabel('fraction of runs locked')
    ax.set_title(f'{lab0}: lock time (|error| <= 2 mm from then on)', fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ctx.out / 'acquisition_lock_time.png')
    plt.close(fig)
    files.append('acquisition_lock_time.png')
    fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=90)
    t = res['_t']
    for lab, e in res['_env'].items():
        ax.semilogy(t, np.percentile(e, 50, axis=0) * 1e3, label=f'{lab} p50')
        ax.semilogy(t, np.percentile(e, 95, axis=0) * 1e3, '--', label=f'{lab} p95')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('|error| (mm)')
    ax.set_title('error envelope over all runs', fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(ctx.out / 'acquisition_envelope.png')
    plt.close(fig)
    files.append('acquisition_envelope.png')
    return files


def summary_text(payload: dict[str, Any]) -> str:
    lines = []
    for lab, per in payload['summary'].items():
        for g, s in per.items():
            f = lambda v, k=1.0: '-' if v is None else f'{v * k:.2f}'  # noqa: E731
            lines.append(f"{lab} gap {g}: runs {s['runs']} (+{s['stepped_out_runs']} stepped "
                         f"out), CRLB(10 s) {f(s['crlb_10s_median'], 1e3)} mm, lock p50 "
                         f"{f(s['p50_lock_s'])} s "
                         f"p95 {f(s['p95_lock_s'])} s, within {s['lock_limit_s']:.0f} s "
                         f"{s['locked_in_limit'] * 100:.1f} %, never {s['never_locked']}, "
                         f"false locks {s['false_locks']}, settled MAE "
                         f"{f(s['settled_mae'], 1e3)} mm, MAE {f(s['mae'], 1e3)} mm, "
                         f"2sigma {s['coverage_2sigma'] * 100:.1f} % "
                         f"(acquired {_pct1(s.get('coverage_acquired'))} %)")
    return '\n'.join(lines)
