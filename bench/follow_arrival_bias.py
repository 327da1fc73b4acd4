"""Where the ``follow`` controller's arrival error comes from: N draws of one short move.

    python bench/follow_arrival_bias.py [--n 24] [--move 0.1] [--belief-ripple MODE]
                                        [--truth-off EFFECT,...] [--seed 0] [--jobs 2]

The ``long-move`` experiment's set-up (gap 150 mm, the stage at 0.05 m/s, the mismatch truth,
the belief drawn per run, the start unknown within +-20 mm; 6 s of search first), with N moves
of ``--move`` m in one batch, each its own draw. Prints each final error (true roller minus
goal, mm) and their mean, standard deviation and count within +-1 mm.

``--belief-ripple``: what the belief knows of the drive's torque ripple: ``calibrated`` (the
default: what ``umd_calibrate`` identified, as every experiment's belief), ``none`` (the
belief before the calibration modelled it) or ``exact`` (the truth's).
``--truth-off``: truth effects turned off, any of ``ripple`` (the drive's 0.5 % ripple),
``cogging`` (the drive's cogging and the per-run unmodelled cogging), ``slip_speed``,
``slip_variation``, ``tube_tilt``, ``magnet_shape`` (a dipole magnet instead of the finite
cylinder). ``--belief-right gap,physics``: the belief's gap, or its physics, set to the
truth's (``bench/arrival_knobs.py``). A printout, not a test; about 80 s for 24 draws on two
cores.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
import tempfile

import numpy as np

import arrival_knobs


def main() -> None:
    from umd_run.experiments import common, long_move

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--n', type=int, default=24)
    ap.add_argument('--move', type=float, default=0.1, help='m (%(default)s)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--jobs', type=int, default=2)
    arrival_knobs.add_arguments(ap)
    a = ap.parse_args()
    cells, what = arrival_knobs.apply(ap, a, long_move._cells)
    long_move._cells = cells  # type: ignore[assignment]
    ctx = common.Context(out=Path(tempfile.mkdtemp()), jobs=a.jobs, seed=a.seed, progress=False,
                         estimators=common.parse_estimators(long_move.DEFAULT_ESTIMATOR),
                         extra={'moves': ','.join([str(a.move)] * a.n), 'search': 6.0,
                                'start': -0.45 if a.move > 0 else 0.45})
    t0 = time.monotonic()
    res = long_move.run(ctx)
    fe = 1e3 * np.array([r['final_error'] for r in res['rows']])
    print(f'{what}; {a.n} moves of {a.move} m, seed {a.seed} ({time.monotonic() - t0:.0f} s)')
    print('final errors mm: ' + ' '.join(f'{v:+.2f}' for v in fe))
    print(f'mean {fe.mean():+.2f} mm, sd {fe.std():.2f} mm, within +-1 mm: '
          f'{int(np.sum(np.abs(fe) <= 1.0))} of {fe.size}')


if __name__ == '__main__':
    main()
