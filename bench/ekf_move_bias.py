"""EKF bias during a one-way move: the DOB's acceleration residual and the encoder (issue 12).

    python bench/ekf_move_bias.py [--gap G] [--speed W] [--hold S] [--ekf K=V,...]
                                  [--sim K=V,...] [--inertia-scale F] [--cells N]

Open loop, ideal physics (the belief is the truth, except the rotor inertia when
``--inertia-scale`` is given, as a calibration would report it): a trapezoid from rest to W
rad/s at 2.5 rad/s^2, held S s, back to rest. The EKF starts at the true start (a diagnostic of
the filter's model, not an accuracy figure). The script prints the estimate's mean error and its
spread over N cells (different noise seeds) at the end of the ramp-up, at the end of the hold
and 2 s after the stop. ``--ekf accel_tau=0.6`` or ``--sim encoder_counts=1000000`` show what
the bias depends on (docs/localizer.md, *The DOB's acceleration residual*). A figure, not a
test.
"""
from __future__ import annotations

import argparse

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_run.experiments import common

ACCEL = 2.5


def _kv(text: str) -> dict[str, float]:
    return {k: common._value(v) for k, v in (kv.split('=') for kv in text.split(',') if kv)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--gap', type=float, default=0.12)
    ap.add_argument('--speed', type=float, default=20.0, help='rad/s')
    ap.add_argument('--hold', type=float, default=20.0, help='s')
    ap.add_argument('--ekf', default='', help='EKF options K=V,...')
    ap.add_argument('--sim', default='', help='SimOptions K=V,...')
    ap.add_argument('--inertia-scale', type=float, default=1.0)
    ap.add_argument('--cells', type=int, default=4)
    a = ap.parse_args(argv)
    prm = PhysicalParams(gap=a.gap)
    belief = prm.replace(rotor_inertia=prm.rotor_inertia * a.inertia_scale)
    cells = [common.CellSpec(prm, belief, 0.0, i) for i in range(a.cells)]
    ta = a.speed / ACCEL

    def profile(t: float) -> float:
        if t < ta:
            return ACCEL * t
        if t < ta + a.hold:
            return a.speed
        return max(a.speed - ACCEL * (t - ta - a.hold), 0.0)
    spec = common.EstimatorSpec('ekf', _kv(a.ekf))
    run = common.run_cells(cells, duration=2 * ta + a.hold + 2.0,
                           command=lambda t: np.full(len(cells), profile(t)),
                           estimators=[spec], sim_options=SimOptions(**_kv(a.sim)), seed=0)
    out = []
    for name, when in (('ramp-up end', ta), ('hold end', ta + a.hold),
                       ('2 s after stop', 2 * ta + a.hold + 2.0)):
        i = min(int(np.searchsorted(run.t, when)), run.t.size - 1)
        e = (run.p_est[spec.label][:, i, 1] - run.p_true[:, i, 1]) * 1e3
        out.append(f'{name} (p_y {run.p_true[0, i, 1] * 1e3:.1f} mm): '
                   f'{e.mean():+.2f} +- {e.std():.2f} mm')
    print(f'{spec.label} sim {a.sim or "default"} J x {a.inertia_scale:g}: ' + '; '.join(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
