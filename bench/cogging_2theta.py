"""Where the drive's 2x cogging enters the acquisition (issue 14): the observer or the roller.

    python bench/cogging_2theta.py [--gap G] [--start Y] [--hz 1.25,2] [--seeds N]

Two measurements on the acquisition experiment's real drive (``common.MISMATCH_DRIVE``) and
truth effects, the observer configured as the experiment's belief centre (the calibrated
friction, cogging and ripple; the datasheet J and B):

* ``observer``: with no roller, the magnet spun at each speed in each direction for 6 s, the
  2-theta Fourier component of the observer's output over the last 4 s (against the encoder
  angle; ``acquisition_4hz.residual_2theta`` on its ``baseline`` drive), on ``--seeds`` noise
  seeds, with their mean and the rms scatter about it: what the calibrated cogging leaves at
  the coupling's own frequency, and how much of it is the same from run to run;
* ``roller``: with the roller at ``--start`` and ``--gap``, 8 s at each speed, the 2-theta
  components (against the true angle, over the last 5 s) of the true speed and of the true
  magnetic load torque, with the drive's cogging and without it.

A diagnosis, not a test: docs/acquisition.md quotes its output.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator
from umd_run.experiments import acquisition as acq
from umd_run.experiments import common

from acquisition_4hz import residual_2theta


def _c2(x: np.ndarray, theta: np.ndarray) -> complex:
    return complex(2 * np.mean((x - x.mean()) * np.exp(-2j * theta)))


def roller_components(hz: float, gap: float, start: float, cogging: bool
                      ) -> tuple[complex, complex]:
    """(true speed, true magnetic load torque) 2-theta components with the roller."""
    drive = dict(common.MISMATCH_DRIVE)
    if not cogging:
        drive.pop('sim_cogging_harmonics')
    prm = PhysicalParams().replace(gap=gap, umd_initial_position=start)
    sim = Simulator(prm, replace(SimOptions(seed=3), **drive, **acq.TRUTH_EFFECTS))
    w = 2 * math.pi * hz
    n = int(8 * prm.sample_rate)
    th, om, tm = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(n):
        s = sim.step(w)
        th[i], om[i], tm[i] = s.theta_true[0], s.omega_true[0], s.t_mag[0]
    k = int(3 * prm.sample_rate)
    return _c2(om[k:], th[k:]), _c2(tm[k:], th[k:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--gap', type=float, default=0.14, help='m')
    ap.add_argument('--start', type=float, default=-0.065, help='m, the roller (roller part)')
    ap.add_argument('--hz', default='1.25,2', help='speeds, Hz, comma-separated')
    ap.add_argument('--seeds', type=int, default=6, help='noise seeds (observer part)')
    a = ap.parse_args(argv)
    speeds = [float(v) for v in a.hz.split(',') if v.strip()]
    if not speeds or a.seeds < 1:
        ap.error('--hz needs a speed and --seeds at least 1')
    print(f'observer, no roller: 2-theta output, uN*m @ rad, seeds 1..{a.seeds}')
    for hz in speeds:
        for d in (1, -1):
            cs = np.array([residual_2theta('baseline', hz, d, seed=seed)
                           for seed in range(1, a.seeds + 1)])
            mean = complex(cs.mean())
            scatter = float(np.sqrt(np.mean(np.abs(cs - mean) ** 2)))
            print(f'  {d * hz:+g} Hz: ' + '  '.join(f'{abs(c) * 1e6:5.1f} @ {np.angle(c):+.2f}'
                                                    for c in cs)
                  + f'  | mean {abs(mean) * 1e6:.1f} @ {np.angle(mean):+.2f}, scatter about it '
                  f'{scatter * 1e6:.1f} rms', flush=True)
    print(f'roller at {a.start * 1e3:+.0f} mm, gap {a.gap * 1e3:.0f} mm: 2-theta components')
    for hz in speeds:
        for cog in (True, False):
            wc, tc = roller_components(hz, a.gap, a.start, cog)
            print(f"  {hz:g} Hz, cogging {'on ' if cog else 'off'}: true speed "
                  f'{abs(wc):.4f} rad/s ({100 * abs(wc) / (2 * math.pi * hz):.2f} %), '
                  f'magnetic load {abs(tc) * 1e3:.3f} mN*m @ {np.angle(tc):+.3f}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
