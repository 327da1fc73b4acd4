"""How well ``umd_calibrate`` identifies the torque constant's ripple, over noise seeds.

    python bench/calibration_ripple.py [--seeds 101-108] [--turns 2,8]

The simulated drive is the mismatch scenario's (2 mN*m Coulomb friction, Stribeck, cogging at
1x, 2x and 6x, and a 0.5 % ripple of K_t at 2 theta). For each slow-turn length of the
calibration motion (the rest of it at its defaults) it calibrates one no-roller run per seed
and prints the identified 2 theta ripple (c2, d2; the truth is 0.5 %, 0) as mean and standard
deviation over the seeds, the 4 theta ripple's spread (the truth is 0), the calibration's own
one-sigma, and how long the motion takes. A printout, not a test.
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition('-')
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    from bags.calibrate import calibrate, simulate_run
    from msg_defs.params import PhysicalParams
    from rpm_calib.core import MotionConfig
    from rpm_sim.model import SimOptions
    from umd_run.experiments.common import MISMATCH_DRIVE

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', default='101-108', help='noise seeds, LO-HI (%(default)s)')
    ap.add_argument('--turns', default='2,8', help='slow-turn revolutions (%(default)s)')
    a = ap.parse_args()
    truth = PhysicalParams()
    print('| slow turns | motion s | c2 % (truth 0.5) | d2 % (truth 0) | 4 theta sd % | '
          'the calibration\'s sigma % |')
    print('|---|---|---|---|---|---|')
    for turns in (float(v) for v in a.turns.split(',')):
        motion = MotionConfig(slow_turns=turns)
        got = []
        for seed in _seeds(a.seeds):
            run = simulate_run(truth, replace(SimOptions(seed=seed), **MISMATCH_DRIVE),
                               motion=motion)
            cal = calibrate(run)
            r = 100.0 * np.asarray(cal.torque_ripple_harmonics)
            sd = cal.sigma['torque_ripple_harmonics']
            got.append((r[2], r[3], r[6], r[7], 100.0 * float(sd[2])))  # type: ignore[index]
        g = np.array(got)
        secs = run.stamps.size / truth.sample_rate
        print(f'| {turns:g} | {secs:.1f} | {g[:, 0].mean():.3f} +- {g[:, 0].std():.3f} | '
              f'{g[:, 1].mean():+.3f} +- {g[:, 1].std():.3f} | '
              f'{np.hypot(g[:, 2], g[:, 3]).std():.3f} | {g[:, 4].mean():.3f} |')


if __name__ == '__main__':
    main()
