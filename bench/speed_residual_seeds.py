"""How well one calibration measures the observer's speed residual: its table on several seeds.

    python bench/speed_residual_seeds.py [--seeds 101,102,...] [--hold 16]

``umd_calibrate --residual-speeds 0.5,0.75,...,2`` on the experiments' mismatch drive (the
acquisition experiment's search calibration: the observer with the datasheet J and B), once per
noise seed. Per entry it prints the mean residual over the seeds (amplitude in uN*m @ phase
atan2(b, a)), the scatter between the seeds (rms of the complex deviation), the first seed's
entry as measured and as written (shrunk by its own sigma), and that sigma. A diagnosis, not a
test: docs/calibration.md quotes its output.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from bags.calibrate import calibrate, simulate_run
from msg_defs.params import PhysicalParams
from rpm_calib.core import MotionConfig
from rpm_sim.model import SimOptions
from umd_run.experiments import common


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', default='101,102,103,104,105,106')
    ap.add_argument('--hold', type=float, default=common.SEARCH_RESIDUAL_HOLD)
    a = ap.parse_args(argv)
    truth = PhysicalParams()
    motion = MotionConfig(residual_speeds_hz=common.SEARCH_RESIDUAL_SPEEDS_HZ,
                          residual_hold=a.hold)
    raw, written, sig = [], [], []
    speeds = np.zeros(0)
    for seed in (int(s) for s in a.seeds.split(',')):
        run = simulate_run(truth, replace(SimOptions(seed=seed), **common.MISMATCH_DRIVE),
                           motion=motion)
        cal = calibrate(run, motion=motion, base=truth, keep=('rotor_inertia', 'viscous_friction'))
        r = np.asarray(cal.speed_residual_raw).reshape(-1, 3)
        w = np.asarray(cal.speed_residual_table).reshape(-1, 3)
        speeds = r[:, 0]
        raw.append(r[:, 1] + 1j * r[:, 2])
        written.append(w[:, 1] + 1j * w[:, 2])
        sig.append(np.asarray(cal.sigma['speed_residual_table']))
    rr = np.array(raw)
    print(f'{len(rr)} seeds, {a.hold:g} s per plateau; uN*m')
    print('| speed Hz | mean residual | scatter between seeds | first seed measured | '
          'written | its sigma |')
    print('|---|---|---|---|---|---|')
    for i, w in enumerate(speeds):
        m = rr[:, i].mean()
        sd = math.sqrt(float(np.mean(np.abs(rr[:, i] - m) ** 2)))
        r0, w0 = raw[0][i], written[0][i]
        print(f'| {w / (2 * math.pi):+.2f} | {abs(m) * 1e6:.1f} @ {np.angle(m):+.2f} | '
              f'{sd * 1e6:.1f} | {abs(r0) * 1e6:.1f} @ {np.angle(r0):+.2f} | '
              f'{abs(w0) * 1e6:.1f} | {sig[0][i] * 1e6:.1f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
