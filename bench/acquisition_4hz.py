"""What makes the acquisition bank lock falsely at 4 Hz (issue 14): the truth's effects one by one.

    python bench/acquisition_4hz.py [--gap G] [--hz F] [--runs N] [--jobs N] [--variants A,B]
                                    [--starts LO,HI] [--subtract-residual]
                                    [--search-calibration]
    python bench/acquisition_4hz.py --residual [--variants A,B] [--residual-hz 2,4,8,16]

The acquisition experiment's runs (``umd_experiment acquisition``: a start drawn over +-80 mm, a
belief drawn per run, the search motion at F Hz reversing every 2 s, 25 s, the bank
``acquire:mode=2d,gap_sigma=0.002``) at one cell, with the truth's unmodelled effects switched
off or the encoder made finer, one variant at a time. Every variant runs the same N draws
(starts, beliefs, noise). Per variant it prints the false locks (``acquired`` while |error| >
5 mm), the runs locked within 5 s, the mean |error| over the whole run and the 2-sigma coverage,
beside dead reckoning from the same prior on the same data;
runs whose roller stepped out in the truth are left out, as in the experiment. A diagnosis, not
a test: docs/acquisition.md quotes its output. ``--starts LO,HI`` (m) keeps only the draws whose
start lies in that window (the first N of them, in draw order), to look at one part of the
prior. ``--subtract-residual`` is a prototype of a search-speed calibration, in this bench only:
before the runs, the observer's 2-theta output with no roller is measured at +-F Hz on the
row's drive (the mean over four noise seeds that no run uses, the observer at the belief
centre, as ``--residual`` does), and in the runs each observer output at more than half the
search speed has that component, for its direction, subtracted.

``--search-calibration`` is the real thing that replaced it: every run's belief carries the
speed-residual table that ``umd_calibrate --residual-speeds`` measures at the node's search
speeds (``umd_experiment acquisition --search-calibration``), and the observer subtracts it.

``--residual`` prints what each variant leaves in the observer's torque without the roller: the
magnet spun at 2 and 4 Hz in each direction for 6 s on that variant's drive and encoder, the
observer configured as the experiment's belief centre (the calibrated friction and cogging, the
datasheet J and B), and the 2-theta Fourier component of its output over the last 4 s, against
the encoder angle (amplitude in mN*m @ phase in rad). The coupling's own 2-theta amplitude is
about 0.5 mN*m at 160 mm.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import Any

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_run.experiments import acquisition as acq
from umd_run.experiments import common

FINE = 16384   #: counts/rev of the finer encoder (a 4096-line quadrature encoder)
DRIVE_PARTS = {
    'coulomb': ('sim_coulomb_friction', 'sim_coulomb_asymmetry'),
    'stribeck': ('stribeck_torque',),
    'cogging': ('sim_cogging_harmonics',),
    'ripple': ('ripple_harmonics',),
}
#: key -> (what it is, encoder counts, drive parts off, truth effects off, belief errors on)
VARIANTS: dict[str, tuple[str, int, tuple[str, ...], tuple[str, ...], bool]] = {
    'baseline': ('as in the experiment', 2000, (), (), True),
    'fine': (f'encoder {FINE} counts/rev', FINE, (), (), True),
    'effects-off': ('tube and magnet effects off', 2000, (), tuple(acq.TRUTH_EFFECTS), True),
    'tilt-off': ('tube level', 2000, (), ('tube_tilt',), True),
    'slip-off': ('slip constant', 2000, (), ('slip_variation', 'slip_speed'), True),
    'magnet-off': ('dipole magnet', 2000, (), ('magnet_shape',), True),
    'belief-exact': ('no belief errors', 2000, (), (), False),
    'drive-off': ('the real drive off', 2000, tuple(DRIVE_PARTS), (), True),
    'fine-drive-off': (f'the real drive off, encoder {FINE}', FINE, tuple(DRIVE_PARTS), (),
                       True),
    'coulomb-off': ('Coulomb friction off', 2000, ('coulomb',), (), True),
    'stribeck-off': ('Stribeck rise off', 2000, ('stribeck',), (), True),
    'cogging-off': ('cogging off', 2000, ('cogging',), (), True),
    'ripple-off': ('torque ripple off', 2000, ('ripple',), (), True),
    'cogging-ripple-off': ('cogging and ripple off', 2000, ('cogging', 'ripple'), (), True),
    'cogging-1x-off': ('cogging at 1x off', 2000, ('cogging@1',), (), True),
    'cogging-2x-off': ('cogging at 2x off', 2000, ('cogging@2',), (), True),
    'cogging-6x-off': ('cogging at 6x off', 2000, ('cogging@6',), (), True),
    'fine-cogging-off': (f'cogging off, encoder {FINE}', FINE, ('cogging',), (), True),
    'coulomb-only': ('Coulomb friction only', 2000, ('stribeck', 'cogging', 'ripple'), (), True),
}


def _drive(drive_off: tuple[str, ...]) -> dict[str, Any]:
    """The experiment's real drive without the parts in ``drive_off`` (``cogging@K``: the
    cogging's K-th harmonic only)."""
    off = {f for part in drive_off if '@' not in part for f in DRIVE_PARTS[part]}
    drive = {k: v for k, v in common.MISMATCH_DRIVE.items() if k not in off}
    for part in drive_off:
        if part.startswith('cogging@'):
            k = int(part.split('@')[1])
            h = list(drive['sim_cogging_harmonics'])
            h[2 * k - 2:2 * k] = [0.0, 0.0]
            drive['sim_cogging_harmonics'] = tuple(h)
    return drive


def _options(counts: int, drive: dict[str, Any], effects_off: tuple[str, ...]) -> SimOptions:
    default = SimOptions()   # an effect switched off is the simulator's default
    effects = acq.TRUTH_EFFECTS | {k: getattr(default, k) for k in effects_off}
    return replace(SimOptions(encoder_counts=counts), **drive, **effects)


def _draws(base: PhysicalParams, gap: float, runs: int, seed: int, sigma: float,
           gap_err: float, drive: dict[str, Any],
           starts: tuple[float, float] | None, search: bool = False) -> list[Any]:
    """The first ``runs`` draws of the experiment (whose start lies in ``starts``, if given)."""
    cells, i = [], 0
    while len(cells) < runs:
        c = acq.draw_run(base, gap, i, seed, prior_half=0.08, gap_error=gap_err,
                         belief_sigma=sigma, drive=drive,
                         residual_speeds=common.SEARCH_RESIDUAL_SPEEDS_HZ if search else ())
        i += 1
        if starts is None or starts[0] <= c.truth.umd_initial_position <= starts[1]:
            cells.append(c)
        if i > 1000 * runs:
            raise SystemExit(f'no {runs} draws with a start in {starts}')
    return cells


def run_variant(name: str, *, gap: float, hz: float, runs: int, jobs: int,
                seed: int = 0, options: str = '',
                starts: tuple[float, float] | None = None, search: bool = False
                ) -> dict[str, Any]:
    _, counts, drive_off, effects_off, beliefs = VARIANTS[name]
    base = PhysicalParams()
    sigma, gap_err = (0.05, 0.002) if beliefs else (0.0, 0.0)
    drive = _drive(drive_off)
    # the belief's drive is what a calibration of this drive identifies (at the default sensors)
    cells = _draws(base, gap, runs, seed, sigma, gap_err, drive, starts, search)
    # dead reckoning from the same prior on the same data stands beside the bank
    extra = f',{options}' if options else ''
    est = (f'acquire:mode=2d,gap_sigma=0.002,encoder_counts={counts}{extra}'
           '+deadreckoning:sigma_p0=0.046')
    specs = common.parse_estimators(est)
    opts = _options(counts, drive, effects_off)
    chunks = common.split(list(range(runs)), max(1, jobs))
    tasks = [acq._Task([cells[i] for i in ch], [2 * math.pi * hz] * len(ch), 25.0, 2.0,
                       specs, opts, seed) for ch in chunks]
    parts = common.run_chunks(acq._work, tasks, jobs=jobs)
    coupled = [r for p in parts for r in p['rows'] if r['slips'] == 0]
    rows = [r for r in coupled if r['estimator'] == specs[0].label]
    dead = [r['mae'] for r in coupled if r['estimator'] == specs[1].label]
    lock = [r['lock_time'] for r in rows]
    locked2 = [math.isfinite(t) and t <= acq.lock_limit(gap) for t in lock]
    err = [r['late_mae'] for r in rows]
    return {'variant': VARIANTS[name][0], 'runs': len(rows),
            'locked_limit': float(np.mean(locked2)), 'late_mae': float(np.mean(err)),
            'false_locks': sum(bool(r['false_lock']) for r in rows),
            'locked_5s': float(np.mean([math.isfinite(t) and t <= 5.0 for t in lock])),
            'locked': float(np.mean([math.isfinite(t) for t in lock])),
            'mae': float(np.mean([r['mae'] for r in rows])),
            'coverage': float(np.mean([r['coverage_2sigma'] for r in rows])),
            'deadreckoning_mae': float(np.mean(dead))}


def subtract_residual(name: str, hz: float, seeds: tuple[int, ...] = (11, 12, 13, 14)) -> None:
    """Patch the experiments' observers (this process and the forked workers) to subtract the
    no-roller 2-theta residual measured at +-``hz`` on variant ``name``'s drive."""
    c = {d: complex(np.mean([residual_2theta(name, hz, d, seed=s) for s in seeds]))
         for d in (1, -1)}
    w0 = 2 * math.pi * hz
    orig = common.CellObservers.update

    def update(self: Any, effort: Any, omega: Any, h: float | None = None,
               theta: Any = None) -> np.ndarray:
        out = orig(self, effort, omega, h=h, theta=theta)
        if theta is None:
            return out
        w = np.broadcast_to(np.asarray(omega, dtype=float), out.shape)
        th = np.broadcast_to(np.asarray(theta, dtype=float), out.shape)
        corr = np.where(w > 0, c[1], c[-1]) * np.exp(2j * th)
        return out - np.where(np.abs(w) > 0.5 * w0, corr.real, 0.0)

    common.CellObservers.update = update
    print(f'subtracting the 2-theta residual: {abs(c[1]) * 1e6:.1f} uN*m @ '
          f'{np.angle(c[1]):+.2f} at +{hz:g} Hz, {abs(c[-1]) * 1e6:.1f} @ '
          f'{np.angle(c[-1]):+.2f} at -{hz:g} Hz')


def residual_2theta(name: str, hz: float, direction: int, seed: int = 3) -> complex:
    """The observer's 2-theta residual (N*m, complex, against the encoder angle) without the
    roller at a constant ``direction * hz``, on variant ``name``'s drive and encoder."""
    from bags.calibrate import simulate_run
    from rpm_observer.dob import DisturbanceObserver, DobConfig
    _, counts, drive_off, _, _ = VARIANTS[name]
    base = PhysicalParams()
    drive = _drive(drive_off)
    cal = common.drive_calibration(base, drive)
    belief = base.replace(**{k: v for k, v in cal.items()
                             if k not in acq.BELIEF_FIELDS})
    w = direction * 2 * math.pi * hz
    run = simulate_run(base, replace(SimOptions(seed=seed, encoder_counts=counts), **drive),
                       command=lambda t: w, duration=6.0)
    torque = DisturbanceObserver(DobConfig.from_params(belief)).run(
        run.effort, run.omega, run.theta)
    k = int(2 * base.sample_rate)
    t, th = torque[k:] - torque[k:].mean(), run.theta[k:]
    return complex(2 * np.mean(t * np.exp(-2j * th)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--gap', type=float, default=0.16, help='m')
    ap.add_argument('--hz', type=float, default=4.0, help='search speed, Hz')
    ap.add_argument('--runs', type=int, default=60)
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--variants', default='',
                    help='comma-separated keys (default: all): ' + ', '.join(VARIANTS))
    ap.add_argument('--starts', default='',
                    help='LO,HI: only the draws whose start (m) lies in this window')
    ap.add_argument('--subtract-residual', action='store_true',
                    help="prototype: subtract the observer's no-roller 2-theta residual at the "
                         'search speed (one variant only)')
    ap.add_argument('--search-calibration', action='store_true',
                    help="the beliefs' calibration measures the observer's speed residual at the "
                         'search speeds (umd_calibrate --residual-speeds), as '
                         "umd_experiment acquisition --search-calibration")
    ap.add_argument('--options', default='',
                    help="extra options of the bank, 'key=value,key=value' (default: none)")
    ap.add_argument('--residual', action='store_true',
                    help="the observer's 2-theta residual without the roller, per variant")
    ap.add_argument('--residual-hz', default='2,4',
                    help='with --residual: the speeds, Hz, comma-separated (default: 2,4)')
    a = ap.parse_args(argv)
    names = [v.strip() for v in a.variants.split(',') if v.strip()] or list(VARIANTS)
    for n in names:
        if n not in VARIANTS:
            ap.error(f'unknown variant {n!r}; known: {", ".join(VARIANTS)}')
    if a.residual:
        speeds = [float(v) for v in a.residual_hz.split(',') if v.strip()]
        print('| variant | ' + ' | '.join(f'{s * f:+g} Hz' for f in speeds for s in (1, -1))
              + ' |')
        print('|---|' + '---|' * (2 * len(speeds)))
        for n in names:
            cs = [residual_2theta(n, hz, d) for hz in speeds for d in (1, -1)]
            print(f'| {VARIANTS[n][0]} | ' + ' | '.join(
                f'{abs(c) * 1e3:.3f} @ {np.angle(c):+.2f}' for c in cs) + ' |', flush=True)
        prm = PhysicalParams()
        sig_q = 2 * math.pi / 2000 / math.sqrt(12.0)
        g = prm.observer_cutoff
        form = [prm.rotor_inertia * (4 * math.pi * f) ** 2 * sig_q * g / math.hypot(
            g, 4 * math.pi * f) for f in speeds for _ in (1, -1)]
        print('| closed form J (2 Omega)^2 sigma_q abs(Q(2 Omega)), 2000 counts | '
              + ' | '.join(f'{v * 1e3:.3f}' for v in form) + ' |')
        return 0
    starts = None
    if a.starts:
        lo, hi = (float(v) for v in a.starts.split(','))
        starts = (lo, hi)
    if a.subtract_residual:
        if len(names) != 1:
            ap.error('--subtract-residual takes one variant')
        subtract_residual(names[0], a.hz)
    limit = acq.lock_limit(a.gap)
    print(f'gap {a.gap * 1e3:.0f} mm, {a.hz:g} Hz, {a.runs} draws'
          + (f', starts in [{starts[0] * 1e3:g}, {starts[1] * 1e3:g}] mm' if starts else ''))
    print('| variant | runs | false locks | locked within 5 s | locked within the limit '
          f'({limit:g} s) | locked in 25 s | MAE mm | MAE last 10 s mm | in 2σ '
          '| dead reckoning MAE mm |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for n in names:
        r = run_variant(n, gap=a.gap, hz=a.hz, runs=a.runs, jobs=a.jobs, options=a.options,
                        starts=starts, search=a.search_calibration)
        print(f"| {r['variant']} | {r['runs']} | {r['false_locks']} | {r['locked_5s']:.0%} | "
              f"{r['locked_limit']:.0%} | {r['locked']:.0%} | {r['mae'] * 1e3:.2f} | "
              f"{r['late_mae'] * 1e3:.2f} | {r['coverage']:.0%} | "
              f"{r['deadreckoning_mae'] * 1e3:.1f} |", flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
