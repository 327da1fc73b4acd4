"""EKF near a goal with the magnet dithering or turning slowly (issue 6 investigation).

    python bench/ekf_rest_bias.py GAP P_Y AMPLITUDE PERIOD [--mismatch] [--seconds S]

Open loop: the magnet turns by AMPLITUDE * sin(2 pi t / PERIOD) rad (a dither; the roller
rocks by +-a * AMPLITUDE), or, with a negative AMPLITUDE, at the constant speed -AMPLITUDE rad/s.
Three cells start with the EKF's p_y belief 2 mm below, at, and 2 mm above the truth P_Y; the
script prints the estimate error and the EKF's sigma every S/10 s. A figure, not a test.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from msg_defs.params import PhysicalParams
from umd_run.experiments import common
from rpm_sim.model import SimOptions

OFFSETS = (-2e-3, 0.0, 2e-3)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('gap', type=float)
    ap.add_argument('p_y', type=float)
    ap.add_argument('amplitude', type=float, help='rad (dither), or -rad/s (constant speed)')
    ap.add_argument('period', type=float, help='s, dither period')
    ap.add_argument('--mismatch', action='store_true')
    ap.add_argument('--seconds', type=float, default=80.0)
    args = ap.parse_args(argv)
    cells = []
    for i, off in enumerate(OFFSETS):
        c = common.make_cell(PhysicalParams(gap=args.gap, umd_initial_position=args.p_y), i,
                             mismatch=args.mismatch)
        cells.append(common.CellSpec(
            c.truth, c.belief.replace(umd_initial_position=args.p_y + off), c.cogging, i))
    n, amp, w = len(cells), args.amplitude, 2.0 * math.pi / args.period
    if amp < 0:
        def command(t: float) -> np.ndarray:
            return np.full(n, -amp)
    else:
        def command(t: float) -> np.ndarray:
            return np.full(n, amp * w * math.cos(w * t))
    run = common.run_cells(cells, duration=args.seconds, command=command,
                           estimators=[common.EstimatorSpec('ekf')],
                           sim_options=(common.mismatch_drive(SimOptions()) if args.mismatch
                                        else SimOptions()))
    at = [int(np.searchsorted(run.t, k * args.seconds / 10)) for k in range(10)]
    print('t [s]            ' + ' '.join(f'{run.t[j]:6.1f}' for j in at))
    for i, off in enumerate(OFFSETS):
        err = 1e3 * (run.p_est['ekf'][i, :, 1] - run.p_true[i, :, 1])
        sd = 1e3 * np.sqrt(run.var['ekf'][i, :, 1])
        print(f'start {1e3 * off:+.0f} mm: err ' + ' '.join(f'{err[j]:+6.2f}' for j in at))
        print('             sigma ' + ' '.join(f'{sd[j]:6.3f}' for j in at))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
