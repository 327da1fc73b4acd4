"""The thesis grid under the *coherent* mismatch: every belief 5 % below the truth.

``umd_experiment thesis-grid --mismatch`` uses M +5 %, m -5 % (their product barely changes);
this script puts all four of rpm_moment, umd_moment, fluid_viscosity and slip_factor 5 % low in
the estimator's belief (the truth 5 % high), so M*m is off by 9.3 %, plus the same kind of
unmodelled cogging. Prints per-cell MAE, 2-sigma coverage and the gap error.

    python bench/mismatch_coherent.py [1d|2d]
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_run.pipeline import run_pipeline
from umd_run.scenarios import triangle_command


def main() -> None:
    mode = sys.argv[1] if len(sys.argv) > 1 else '1d'
    cells = [(g, f) for g in (0.10, 0.12, 0.14, 0.16, 0.18, 0.20) for f in (0.5, 1, 2, 4)]
    belief = [PhysicalParams(gap=g) for g, _ in cells]
    truth = [p.replace(rpm_moment=p.rpm_moment * 1.05, umd_moment=p.umd_moment * 1.05,
                       fluid_viscosity=p.fluid_viscosity * 1.05,
                       slip_factor=p.slip_factor * 1.05) for p in belief]
    w = np.array([2.0 * math.pi * f for _, f in cells])

    def schedule(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([triangle_command(t, x) for x in w]), np.full(len(w), np.nan)

    t0 = time.process_time()
    tr = run_pipeline(truth=truth, belief=belief, sim_options=SimOptions(cogging_torque=2e-5),
                      schedule=schedule, duration=32.0, estimator='ekf',
                      estimator_options={'mode': mode}, record_every=5)
    maes, gaps, covs = [], [], []
    for i, (g, f) in enumerate(cells):
        e = tr.p_est[i, :, 1] - tr.p_true[i, :, 1]
        sd = np.sqrt(np.maximum(tr.cov[i, :, 1, 1], 0.0))
        ez = np.abs(tr.p_est[i, :, 2] - tr.p_true[i, :, 2])
        cov = float(np.mean(np.abs(e) <= 2.0 * sd))
        coupled = tr.slips[i] == 0
        if coupled:
            maes.append(float(np.mean(np.abs(e))))
            gaps.append(float(ez.mean()))
            covs.append(cov)
        print(f'{g * 1e3:4.0f} mm {f:3.1f} Hz {"coupled " if coupled else "STEP-OUT"} '
              f'MAE {np.mean(np.abs(e)) * 1e3:6.3f} mm  max {np.max(np.abs(e)) * 1e3:6.2f} mm  '
              f'2sigma {cov:.2f}  gap MAE {ez.mean() * 1e3:5.2f} mm')
    print(f'mode {mode}, coupled cells: p_y MAE mean {np.mean(maes) * 1e3:.3f} mm, worst '
          f'{np.max(maes) * 1e3:.3f} mm; gap MAE mean {np.mean(gaps) * 1e3:.3f} mm; 2-sigma '
          f'coverage mean {np.mean(covs):.3f}; CPU {time.process_time() - t0:.0f} s')


if __name__ == '__main__':
    main()
