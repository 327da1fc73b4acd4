"""Where the fixed-magnet ``safe`` steps' arrival error comes from: N draws of one step.

    python bench/step_arrival_bias.py [--gap 0.18] [--step 0.05] [--n 24] [--duration S]
                                      [--estimator SPEC] [--belief-ripple MODE]
                                      [--truth-off EFFECT,...] [--belief-right gap,physics]
                                      [--seed 0] [--jobs 1] [--crlb] [--trace I]
                                      [--search-ramp A]

The ``pid-steps --mismatch --controller safe`` set-up (the mismatch truth, the belief drawn per
run, the start unknown within +-20 mm, the search first), with N steps of ``--step`` m in one
batch, each its own draw. Prints each final error (true roller minus goal, mm), the estimate's
error at the end, and their mean, standard deviation and count within +-1 mm, with dead
reckoning's end error beside them. ``--crlb`` adds, per draw, the causal Cramer-Rao bound on
p_y at the end (``umd_run.crlb.ekf_crlb_series`` on the truth, driven open loop by the run's own
command, from the start's prior and the filter's default nuisance priors; about 10 s a draw) and
the filter's own sigma there; ``--trace I`` prints draw I's command, true p_y, estimate error,
sigma and the observer's residual against the Q-filtered true load every 0.5 s.
``--search-ramp A`` ramps the search's reversals at A rad/s^2 instead of stepping them (a
diagnosis: the EKF holds stepped reversals off as transients, so its DOB residual j is not
learnt in the search). The knobs are those of ``bench/follow_arrival_bias.py``
(``bench/arrival_knobs.py``). A printout, not a test; about 80 s for 24 draws of a 5 cm step
at 180 mm.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
import tempfile
from typing import Any

import numpy as np

import arrival_knobs


def main() -> None:
    from umd_run.experiments import common, pid_steps

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--n', type=int, default=24)
    ap.add_argument('--gap', type=float, default=0.18, help='m (%(default)s)')
    ap.add_argument('--step', type=float, default=0.05, help='m (%(default)s)')
    ap.add_argument('--duration', type=float, default=0.0,
                    help='s (default: the search allowance + 1.4 x the slowest t_min, roughly)')
    ap.add_argument('--estimator', default=pid_steps.DEFAULT_ESTIMATOR)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--jobs', type=int, default=1,
                    help='worker processes (default 1: the chunking moves the closed loop\'s '
                    'last bits, and so the draws; docs/control.md)')
    ap.add_argument('--crlb', action='store_true', help='the causal CRLB at the end, per draw')
    ap.add_argument('--trace', type=int, default=None, help="print draw I's error over time")
    ap.add_argument('--search-ramp', type=float, default=0.0,
                    help="ramp the search's reversals at this rad/s^2 (0: steps, the node's)")
    arrival_knobs.add_arguments(ap)
    a = ap.parse_args()
    cells, what = arrival_knobs.apply(ap, a, pid_steps.draw_cells)
    pid_steps.draw_cells = cells  # type: ignore[assignment]
    if a.search_ramp > 0.0:
        ramp_search(a.search_ramp)
        what += f'; search reversals ramped at {a.search_ramp:g} rad/s^2'
    dur = a.duration or pid_steps.SEARCH_TIME + 10.0 + 450.0 * abs(a.step) * (a.gap / 0.18) ** 3
    ctx = common.Context(out=Path(tempfile.mkdtemp()), jobs=a.jobs, seed=a.seed, progress=False,
                         estimators=common.parse_estimators(a.estimator), mismatch=True,
                         controller='safe', gap=a.gap, steps=[a.step] * a.n,
                         extra={'duration': dur})
    t0 = time.monotonic()
    runs: list[tuple[list[Any], Any]] = []
    if a.crlb or a.trace is not None:    # keep each chunk's cells and run (in this process)
        ctx.jobs = 1
        run_cells = common.run_cells

        def keep(cs: list[Any], **kw: Any) -> Any:
            runs.append((list(cs), run := run_cells(cs, **kw)))
            return run
        common.run_cells = keep  # type: ignore[assignment]
    res = pid_steps.run(ctx)
    rows = res['rows']
    fe = 1e3 * np.array([r['final_error'] for r in rows])
    ee = 1e3 * np.array([r['final_estimate_error'] for r in rows])
    dr = 1e3 * np.array([r['deadreckoning_error'] or np.nan for r in rows])
    print(f'{what}; {a.n} steps of {a.step} m at {a.gap} m, {dur:.0f} s, seed {a.seed} '
          f'({time.monotonic() - t0:.0f} s)')
    print('final errors mm: ' + ' '.join(f'{v:+.2f}' for v in fe))
    print('estimate errors at the end mm: ' + ' '.join(f'{v:+.2f}' for v in ee))
    print(f'mean {fe.mean():+.2f} mm, sd {fe.std():.2f} mm, mean |err| {np.abs(fe).mean():.2f} '
          f'mm, within +-1 mm: {int(np.sum(np.abs(fe) <= 1.0))} of {fe.size}; settled in '
          f'{sum(bool(r["reached"]) for r in rows)}; dead reckoning mean |err| '
          f'{np.nanmean(np.abs(dr)):.2f} mm')
    if a.trace is not None:
        trace(runs, ctx.estimators[0].label, a.trace)
    if a.crlb:
        crlb(runs, ctx.estimators[0].label)


def ramp_search(accel: float) -> None:
    """Patch :class:`umd_controller.search.SearchMotion` so that each reversal ramps at
    ``accel`` rad/s^2 (the first leg from rest) instead of stepping; the legs' timing and the
    motion's own bookkeeping are kept (its ``update`` runs first)."""
    from umd_controller import search
    step = search.SearchMotion.update

    def update(self: Any, searching: Any, dt: float) -> Any:
        w = step(self, searching, dt)                  # +-speed, or NaN when not searching
        leg = np.floor(self.elapsed / self.period + 0.5)
        since = self.elapsed - np.where(leg == 0, 0.0, (leg - 0.5) * self.period)
        start = np.where(leg == 0, 0.0, self.speed)    # from rest, or from -speed
        return np.sign(w) * np.minimum(self.speed, accel * since - start)
    search.SearchMotion.update = update  # type: ignore[method-assign]


def trace(runs: list[tuple[list[Any], Any]], label: str, index: int) -> None:
    """Draw ``index``'s command, true p_y, estimate error and sigma every 0.5 s, and the
    observer's residual: the mean over the 0.5 s before of its output minus the true load
    torque through the same Q-filter (the belief's cut-off), which the model would predict."""
    from umd_physics.qfilter import q_filter
    k = 0
    for cells, run in runs:
        if index < k + len(cells):
            i = index - k
            h = float(run.t[1] - run.t[0])
            every = max(1, int(round(0.5 / h)))
            resid = run.torque_est[i] - q_filter(run.torque_true[i],
                                                 g=cells[i].belief.observer_cutoff, h=h)
            print(f'draw {index}: t s, command rad/s, true p_y mm, estimate error mm, sigma mm, '
                  'observer residual uN*m')
            for j in range(0, run.t.size, every):
                py = run.p_true[i, j, 1]
                r = float(np.mean(resid[max(0, j - every):j + 1]))
                print(f'{run.t[j]:6.1f} {run.command[i, j]:+7.2f} {1e3 * py:7.2f} '
                      f'{1e3 * (run.p_est[label][i, j, 1] - py):+6.2f} '
                      f'{1e3 * math.sqrt(run.var[label][i, j, 1]):5.2f} {1e6 * r:+8.1f}')
            return
        k += len(cells)


def crlb(runs: list[tuple[list[Any], Any]], label: str) -> None:
    """Print the causal CRLB on p_y at the end of each draw beside the filter's sigma."""
    from umd_run.crlb import ekf_crlb_series
    from umd_run.experiments.pid_steps import PRIOR_HALF
    bound, sigma = [], []
    for cells, run in runs:
        h = float(run.t[1] - run.t[0])
        for i, c in enumerate(cells):
            cmd = run.command[i]

            def command(t: float, cmd: Any = cmd) -> float:   # the run's own, open loop
                k = int(round(t / h)) - 1
                return float(cmd[min(max(k, 0), cmd.size - 1)]) if k >= 0 else 0.0
            _, sd = ekf_crlb_series(c.truth, command=command, duration=float(run.t[-1]),
                                    causal=True, sigma_p0=PRIOR_HALF / math.sqrt(3.0))
            bound.append(1e3 * float(sd[-1, 0]))
            sigma.append(1e3 * math.sqrt(float(run.var[label][i, -1, 1])))
    b, s = np.array(bound), np.array(sigma)
    print('causal CRLB at the end mm: ' + ' '.join(f'{v:.2f}' for v in b))
    print("the filter's sigma at the end mm: " + ' '.join(f'{v:.2f}' for v in s))
    print(f'CRLB mean {b.mean():.2f} mm (rms {math.sqrt(np.mean(b ** 2)):.2f}); the filter '
          f'says {s.mean():.2f} mm')


if __name__ == '__main__':
    main()
