"""CPU per sample of the acquiring localizer against the single EKF, in the same run.

    python bench/acquire_cost.py [--seconds S]

One simulated recording (120 mm, 2 Hz search motion, the roller 30 mm off the prior's centre,
the mismatch truth), fed sample by sample as the live node does (``update``) and as a whole
recording as ``umd_reestimate`` does (``run_sequence``), to ``ekf`` and ``acquire``, each
per sample on its numpy path (``compiled=False``, the baseline) and through the compiled
kernel (the default). Prints the CPU per sample, its ratio to the numpy EKF's per-sample path
and the share of one core at the sample rate. Ratios, not wall-clock bounds: a figure, not a
test.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_controller.search import search_command
from umd_localizer.registry import make_estimator
from umd_run.experiments import common
from umd_run.experiments.acquisition import TRUTH_EFFECTS, draw_run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=30.0)
    args = ap.parse_args(argv)
    cell = draw_run(PhysicalParams(), 0.12, 0, 0, prior_half=0.08, gap_error=0.002,
                    belief_sigma=0.05)
    cell = replace(cell, truth=cell.truth.replace(umd_initial_position=0.03))
    opts = replace(common.mismatch_drive(SimOptions()), **TRUTH_EFFECTS)
    w = np.array([4 * np.pi])
    run = common.run_cells([cell], duration=args.seconds, estimators=[], sim_options=opts,
                           command=lambda t: search_command(t, w, 2.0), record_raw=True)
    th, om, tq = run.raw['theta'][0], run.raw['omega'][0], run.torque_est[0]
    rate = cell.belief.sample_rate
    rows = {}
    for name, compiled in (('ekf', False), ('ekf', True), ('acquire', False), ('acquire', True)):
        paths = ('update',) if not compiled else ('update', 'run_sequence')
        for path in paths:
            make_estimator(name, [cell.belief], 1).run_sequence(th[:50], om[:50], tq[:50])
            est = make_estimator(name, [cell.belief], 1, compiled=compiled)
            label = path if path == 'run_sequence' else (
                'update' if compiled else 'update (numpy)')
            t0 = time.process_time()
            if path == 'update':
                split = {False: [0.0, 0], True: [0.0, 0]}     # acquiring / acquired
                for j in range(th.size):
                    t1 = time.process_time()
                    o = est.update([th[j]], [om[j]], [tq[j]])
                    acc = split[o.acquired is None or bool(o.acquired[0])]
                    acc[0] += time.process_time() - t1
                    acc[1] += 1
                if name == 'acquire':
                    for key, (c, k) in split.items():
                        if k:
                            sub = f"{label}, {'acquired' if key else 'acquiring'}"
                            rows[(name, sub)] = c / k
            else:
                est.run_sequence(th, om, tq)
            rows[(name, label)] = (time.process_time() - t0) / th.size
    base = rows[('ekf', 'update (numpy)')]
    for (name, path), c in rows.items():
        print(f'{name:8s} {path:26s} {c * 1e6:8.1f} us/sample  x{c / base:5.2f} of the numpy '
              f'ekf update  {100 * c * rate:5.1f} % of a core at {rate:g} Hz  '
              f'{1.0 / (c * rate):7.0f}x real time')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
