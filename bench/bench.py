"""Real-time factors of the offline cores (``make bench``): simulated time / CPU time.

    python bench/bench.py [--seconds S] [--full] [--jobs N]

Every figure is a ratio, measured with ``time.process_time`` (CPU time of this process, so the
load of other processes on a shared machine matters less than with wall time). For the batched
runs the simulated time counts every cell: 24 cells for 4 s are 96 cell-seconds.

Targets (issue 3): simulator + observer >= 100x real time on one core for the thesis grid; the
whole thesis grid with the thesis estimator in <= 77 s on 2 cores (``--full`` measures it by
running ``umd_experiment thesis-grid --jobs 2`` in-process and reports its wall time). A 1 mm
roller at a 30 mm gap must simulate >= 10x faster than real time. Issue 4: an estimator must keep
up live at 500 Hz with <= 25 % of one core; the n = 1 lines print CPU time / real time.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_observer.dob import DisturbanceObserver, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_localizer.registry import ESTIMATORS, make_estimator

GAPS = (0.10, 0.12, 0.14, 0.16, 0.18, 0.20)
OMEGAS_HZ = (0.5, 1.0, 2.0, 4.0)


def _grid() -> tuple[list[PhysicalParams], np.ndarray]:
    plist = [PhysicalParams(gap=g) for g in GAPS for _ in OMEGAS_HZ]
    w = np.array([2.0 * math.pi * f for _ in GAPS for f in OMEGAS_HZ])
    return plist, w


def _cpu(fn: Callable[[], None]) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def _line(label: str, sim_s: float, cpu_s: float, note: str = '') -> None:
    rtf = sim_s / cpu_s if cpu_s > 0 else math.inf
    print(f'{label:<52s} {rtf:9.1f} x real time   ({sim_s:7.1f} s simulated in {cpu_s:6.2f} s CPU)'
          + (f'  {note}' if note else ''))


def _record(plist: list[PhysicalParams], w: np.ndarray, k: int) -> dict[str, np.ndarray]:
    sim = Simulator(plist, SimOptions())
    n = len(plist)
    out = {key: np.zeros((k, n)) for key in ('theta', 'omega', 'effort')}
    for i in range(k):
        s = sim.step(w)
        out['theta'][i], out['omega'][i], out['effort'][i] = s.theta, s.omega, s.effort
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=4.0, help='simulated seconds per test')
    ap.add_argument('--full', action='store_true', help='also time the full thesis grid')
    ap.add_argument('--jobs', type=int, default=2, help='processes for --full (default 2)')
    args = ap.parse_args(argv)
    plist, w = _grid()
    n = len(plist)
    h = 1.0 / plist[0].sample_rate
    k = int(round(args.seconds / h))
    print(f'bench: {n} cells (thesis grid), {args.seconds:g} s each, sample rate '
          f'{plist[0].sample_rate:g} Hz, CPU time of one process')

    sim = Simulator(plist, SimOptions())
    _line('simulator, thesis grid batched (n=24)', n * args.seconds,
          _cpu(lambda: [sim.step(w) for _ in range(k)]))
    one = Simulator(plist[0], SimOptions())
    _line('simulator, one cell (n=1, live path)', args.seconds,
          _cpu(lambda: [one.step(w[0]) for _ in range(k)]))

    rec = _record(plist, w, k)
    dob = DisturbanceObserver(DobConfig.from_params(plist[0]), n)
    t_dob = _cpu(lambda: [dob.update(rec['effort'][i], rec['omega'][i]) for i in range(k)])
    _line('observer (DOB), recursive, n=24', n * args.seconds, t_dob)

    def sim_dob() -> None:
        sim2 = Simulator(plist, SimOptions())
        dob2 = DisturbanceObserver(DobConfig.from_params(plist[0]), n)
        for _ in range(k):
            s = sim2.step(w)
            dob2.update(s.effort, s.omega)
    # the target line: best and median of 5 (a shared VM's noise only ever adds time)
    t_all = sorted(_cpu(sim_dob) for _ in range(5))
    _line('simulator + observer, n=24 (target >= 100x)', n * args.seconds, t_all[0],
          f'best of 5; median {n * args.seconds / t_all[2]:.1f}x, worst '
          f'{n * args.seconds / t_all[-1]:.1f}x')
    sim5 = Simulator(plist, SimOptions(substeps=5))
    dob5 = DisturbanceObserver(DobConfig.from_params(plist[0]), n)

    def sim_dob5() -> None:
        for _ in range(k):
            s = sim5.step(w)
            dob5.update(s.effort, s.omega)
    _line('simulator + observer, n=24, substeps=5 (not default)', n * args.seconds,
          _cpu(sim_dob5))

    torque = DisturbanceObserver(DobConfig.from_params(plist[0]), n).run(
        rec['effort'].T, rec['omega'].T).T
    for name in sorted(ESTIMATORS):
        if name.startswith('_'):
            continue
        for cells in (n, 1):
            try:
                est = make_estimator(name, plist[:cells], cells)
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f'estimator {name}: cannot build ({exc})')
                break
            c = slice(0, cells)
            t_e = _cpu(lambda: [est.update(rec['theta'][i, c], rec['omega'][i, c],
                                           torque[i, c]) for i in range(k)])
            note = (f'live cost {100.0 * t_e / args.seconds:.1f} % of one core'
                    if cells == 1 else '')
            _line(f'estimator {name!r}, n={cells}', cells * args.seconds, t_e, note)

    from umd_run.experiments import common
    for name in sorted(e for e in ESTIMATORS if not e.startswith('_')):
        cellspecs = [common.CellSpec(p, p, 0.0, i) for i, p in enumerate(plist)]
        tw = w.copy()
        t_p = _cpu(lambda: common.run_cells(
            cellspecs, duration=args.seconds,
            command=lambda t: np.where((2.0 <= t) & (t < 6.0), -tw, tw),
            estimators=[common.EstimatorSpec(name)]))
        _line(f'offline pipeline (sim+DOB+{name}), n=24', n * args.seconds, t_p,
              f'-> full grid (768 s) ~{768.0 * t_p / (n * args.seconds):.0f} s CPU')

    rad = 0.5e-3
    small = PhysicalParams(umd_radius=rad, umd_moment=0.9 * (rad / 6e-3) ** 3,
                           slip_factor=0.0294 * rad, gap=0.03)
    for model in ('overdamped', 'inertial'):
        s1 = Simulator(small, SimOptions(roller_model=model))
        t_s = _cpu(lambda: [s1.step(4.0 * math.pi) for _ in range(k)])
        ok = bool(np.all(np.isfinite(s1.state.p_rob)) and s1.state.slips[0] == 0)
        _line(f'1 mm roller at 30 mm, {model}, n=1 (target >= 10x)', args.seconds, t_s,
              'stable, coupled' if ok else 'UNSTABLE or stepped out')
        sv = Simulator([small, small], SimOptions(roller_model=model))
        t_v = _cpu(lambda: [sv.step(4.0 * math.pi) for _ in range(k)])
        _line(f'1 mm roller at 30 mm, {model}, vector path n=2', 2 * args.seconds, t_v)

    if args.full:
        from umd_run import experiments
        with tempfile.TemporaryDirectory() as tmp:
            ctx = common.Context(out=Path(tmp), jobs=args.jobs, progress=False,
                                 extra={'no_figures': True})
            t0 = time.monotonic()
            res = experiments.run_experiment('thesis-grid', ctx)
            wall = time.monotonic() - t0
        print(f"full thesis grid (768 s simulated), thesis estimator, --jobs {args.jobs}: "
              f"{wall:.1f} s wall = {768.0 / wall:.1f} x real time (target <= 77 s); "
              f"workers' CPU {res['timing']['cpu_s']:.1f} s")
    return 0


if __name__ == '__main__':
    sys.exit(main())
