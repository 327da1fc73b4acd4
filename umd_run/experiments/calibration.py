"""calibrated-localization (issue 16): localize on a real drive, with and without calibrating it.

The drive has what a real one has and the observer's datasheet model does not: Coulomb
friction (``--friction``, 2 mN*m by default, 10 % asymmetric), a Stribeck rise near rest (not
identified, not compensated), and cogging at 1x, 2x and 6x per turn. Per cell (gap, Omega):

1. *clean motor*: the same roller run on a friction-free, cogging-free motor, localized with
   the datasheet parameters (the reference);
2. *friction motor, datasheet*: the run on the real drive, localized with the datasheet
   parameters;
3. *friction motor, calibrated*: the same bag, localized with the parameter file written by
   the calibration of a no-roller run of that drive (:func:`bags.calibrate.calibrate`, once per
   invocation, with its own noise seed).

Every run goes through the path a user takes: the run is written as a bag, the parameter file
as YAML, and :func:`bags.reestimate.reestimate` re-estimates the bag. The estimator's belief is
the issue-4 mismatch (``rpm_moment`` +5 %, ``umd_moment`` -5 %, ``fluid_viscosity`` +5 %,
``slip_factor`` -5 % against the truth) and its prior starts ``--prior-offset`` (5 mm) from the
truth. The error is the mean |p - p_true| over the run; dead reckoning p0 + a (theta - theta0)
from the same prior and slip factor, on the same samples, and the estimator's Cramer-Rao bound
on p_y stand beside it.
"""
from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from msg_defs.params import PhysicalParams
from rpm_calib.core import Calibration, MotionConfig
from rpm_calib.report import params_yaml, yaml_float
from rpm_sim.model import SimOptions
from umd_run.experiments import common
from umd_run.experiments.common import Context, EstimatorSpec
from umd_run.scenarios import triangle_command

from bags.calibrate import calibrate, simulate_run, write_run
from bags.reestimate import reestimate, settings_from_file

NAME = 'calibrated-localization'
HELP = 'issue 16: localization on a friction motor, datasheet vs calibrated parameters'
DEFAULT_ESTIMATOR = 'ekf'

CELLS = ((0.10, 1.0), (0.12, 1.0), (0.12, 2.0), (0.16, 1.0), (0.16, 2.0))
QUICK_CELLS = ((0.12, 1.0),)
DURATION, FLIPS = 32.0, (8.0, 24.0)
#: the drive's cogging, N*m, [a1, b1, a2, b2, ...]: 1x, 2x (magnet, holder) and 6x (poles)
DRIVE_COGGING = tuple(1e-3 * v for v in (0.1, -0.05, 0.3, 0.8, 0, 0, 0, 0, 0, 0, 0.6, -0.2))

COLUMNS = [('gap', 'gap mm', 1e3), ('omega_hz', 'Hz', 1),
           ('clean_mae', 'clean motor mm', 1e3), ('datasheet_mae', 'friction+datasheet mm', 1e3),
           ('calibrated_mae', 'friction+calibrated mm', 1e3), ('ratio', 'calibrated/clean', 1),
           ('dr_mae', 'dead reckoning mm', 1e3), ('crlb_py', 'CRLB p_y mm', 1e3)]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument('--friction', type=float, default=2e-3,
                   help='Coulomb friction of the drive, N*m (default 2e-3)')
    p.add_argument('--prior-offset', type=float, default=0.005,
                   help="the estimator's prior start minus the true start, m (default 0.005)")


def drive_options(sensors: SimOptions, friction: float) -> SimOptions:
    """The real drive: ``sensors`` plus Coulomb friction (10 % asymmetric), Stribeck, cogging."""
    return replace(sensors, sim_coulomb_friction=friction,
                   sim_coulomb_asymmetry=0.1 * friction, stribeck_torque=0.25 * friction,
                   stribeck_velocity=0.5, sim_cogging_harmonics=DRIVE_COGGING)


def belief_of(truth: PhysicalParams, prior_offset: float) -> PhysicalParams:
    """The issue-4 mismatch belief (:data:`common.MISMATCH`) with a prior ``prior_offset`` m
    from the true start."""
    b = truth.replace(**{k: getattr(truth, k) * (1.0 + d) for k, d in common.MISMATCH.items()})
    return b.replace(umd_initial_position=truth.umd_initial_position + prior_offset)


def calibrate_drive(truth: PhysicalParams, drive: SimOptions, *, seed: int = 101,
                    motion: MotionConfig | None = None) -> Calibration:
    """The calibration a user would run on ``drive``: the motion, no roller."""
    return calibrate(simulate_run(truth, replace(drive, seed=seed), motion=motion))


def _yaml(prm: PhysicalParams) -> str:
    vals = [f'    {k}: {yaml_float(getattr(prm, k))}\n' for k in prm.__dataclass_fields__
            if k != 'extra' and not isinstance(getattr(prm, k), tuple)]
    return '/**:\n  ros__parameters:\n' + ''.join(vals)


def localization_cell(gap: float, omega_hz: float, *, cal: Calibration, friction: float,
                      sensors: SimOptions, estimator: str = DEFAULT_ESTIMATOR,
                      duration: float = DURATION, flips: tuple[float, float] = FLIPS,
                      prior_offset: float = 0.005, seed: int = 0,
                      workdir: Path | None = None) -> dict[str, Any]:
    """The three localizations of the module docstring for one cell; errors in m."""
    truth = PhysicalParams(gap=gap)
    prior = belief_of(truth, prior_offset)
    w = 2.0 * math.pi * omega_hz

    def cmd(t: float) -> float:
        return triangle_command(t, w, flips)

    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        d = Path(tmp)
        (d / 'datasheet.yaml').write_text(_yaml(prior))
        (d / 'calibrated.yaml').write_text(params_yaml(cal, prior, source='a no-roller run'))
        out: dict[str, Any] = {'gap': gap, 'omega_hz': omega_hz}
        runs = {'clean': replace(sensors, seed=seed), 'friction': drive_options(
            replace(sensors, seed=seed), friction)}
        for motor, opts in runs.items():
            r = simulate_run(truth, opts, roller=True, command=cmd, duration=duration)
            write_run(d / motor, r)
            for label, yml in (('datasheet', 'datasheet.yaml'), ('calibrated', 'calibrated.yaml')):
                if motor == 'clean' and label == 'calibrated':
                    continue
                s = reestimate(d / motor, None,
                               settings=settings_from_file(d / yml, estimator=estimator))
                key = 'clean' if motor == 'clean' else label
                out[f'{key}_mae'] = float(s['error_vs_true']['mean_m'])
                out[f'{key}_final'] = float(s['error_vs_true']['final_m'])
            p_dr = prior.umd_initial_position + prior.slip_factor * (r.theta - r.theta[0])
            assert r.p_true is not None
            out[f'dr_{motor}_mae'] = float(np.mean(np.abs(p_dr - r.p_true[:, 1])))
    out['dr_mae'] = out['dr_friction_mae']
    out['ratio'] = out['calibrated_mae'] / out['clean_mae']
    py, _ = common.crlb_hook(EstimatorSpec(estimator), prior, omega=w, duration=duration,
                             sim_options=sensors, flips=flips)
    out['crlb_py'] = py
    return out


def run(ctx: Context) -> dict[str, Any]:
    cells = QUICK_CELLS if ctx.quick else CELLS
    dur, flips = (16.0, (4.0, 12.0)) if ctx.quick else (DURATION, FLIPS)
    friction = float(ctx.extra.get('friction', 2e-3))
    offset = float(ctx.extra.get('prior_offset', 0.005))
    spec = ctx.estimators[0]
    truth_motor = ctx.params
    cal = calibrate_drive(truth_motor, drive_options(ctx.sim_options, friction),
                          seed=ctx.seed + 101)
    bar = common.Progress(NAME, enabled=ctx.progress)
    rows = []
    for i, (gap, hz) in enumerate(cells):
        rows.append(localization_cell(gap, hz, cal=cal, friction=friction,
                                      sensors=ctx.sim_options, estimator=spec.name,
                                      duration=dur, flips=flips, prior_offset=offset,
                                      seed=ctx.seed + i, workdir=None))
        bar.update((i + 1) / len(cells))
    bar.close()
    ratios = [r['ratio'] for r in rows]
    return {'rows': rows, 'estimator': spec.name, 'duration': dur, 'flips': flips,
            'friction': friction, 'prior_offset': offset,
            'calibration': {'rotor_inertia': cal.rotor_inertia,
                            'viscous_friction': cal.viscous_friction,
                            'coulomb_friction': cal.coulomb_friction,
                            'coulomb_friction_asymmetry': cal.coulomb_friction_asymmetry,
                            'cogging_harmonics': list(cal.cogging_harmonics),
                            'torque_ripple_harmonics': list(cal.torque_ripple_harmonics)},
            'summary': {'max_ratio': max(ratios), 'mean_ratio': float(np.mean(ratios))},
            'sim_seconds': dur * len(cells) * 2}


def plot(res: dict[str, Any], ctx: Context) -> list[str]:
    plt = common.plt()
    rows = res['rows']
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=100)
    for j, (key, lab) in enumerate((('clean_mae', 'clean motor'),
                                    ('datasheet_mae', 'friction motor, datasheet'),
                                    ('calibrated_mae', 'friction motor, calibrated'),
                                    ('dr_mae', 'dead reckoning'))):
        ax.bar(x + (j - 1.5) * 0.2, [1e3 * r[key] for r in rows], 0.2, label=lab)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{1e3 * r['gap']:.0f} mm / {r['omega_hz']:g} Hz" for r in rows],
                       fontsize=7)
    ax.set_ylabel('mean error (mm)')
    ax.set_yscale('log')
    ax.set_title(f"{res['estimator']}, drive with {1e3 * res['friction']:g} mN m Coulomb "
                 'friction + cogging', fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ctx.out / 'calibrated_localization.png')
    plt.close(fig)
    return ['calibrated_localization.png']


def summary_text(payload: dict[str, Any]) -> str:
    s = payload['summary']
    return (f"calibrated / clean-motor error: max {s['max_ratio']:.2f}, mean "
            f"{s['mean_ratio']:.2f} (issue 16 asks <= 1.2)")
