"""What a calibration writes: the parameter file every node reads, a JSON summary, a figure.

Pure (no ROS); matplotlib is imported inside :func:`write_figure` only.
"""
from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from msg_defs.params import ARRAY_SPECS, PHYSICAL_SPECS, PhysicalParams
from rpm_calib.core import Calibration
from umd_physics.friction import cogging_torque

__all__ = ['params_yaml', 'summary_dict', 'write_figure', 'yaml_float', 'IDENTIFIED']

#: The shared parameters a calibration sets; every other value is copied from the base.
IDENTIFIED = ('rotor_inertia', 'viscous_friction', 'coulomb_friction',
              'coulomb_friction_asymmetry', 'cogging_harmonics', 'torque_ripple_harmonics',
              'speed_residual_table')
_ARRAYS = {'speed_residual_table': "[W1, a1, b1, ...]: the observer's 2 theta residual a cos 2 "
                                   'theta + b sin 2 theta at the speed W (rad/s)',
           'cogging_harmonics': '[a1, b1, a2, b2, ...] of sum a_k cos(k theta) + b_k sin(k theta)',
           'torque_ripple_harmonics': '[c1, d1, c2, d2, ...] of the ripple r = sum c_k cos(k '
                                      'theta) + d_k sin(k theta): K_t I (1 + r)'}


def yaml_float(v: float) -> str:
    """A float YAML 1.1 readers (PyYAML) also parse as a float: '8.0e-05', not '8e-05'."""
    text = repr(float(v))
    mant, e, exp = text.partition('e')
    if e and '.' not in mant:
        text = f'{mant}.0e{exp}'
    return text


def params_yaml(cal: Calibration, base: PhysicalParams, *, source: str = '') -> str:
    """A ``/**: ros__parameters:`` file: ``base`` with the identified values, commented.

    ``cogging_harmonics`` and ``torque_ripple_harmonics`` are left out when empty (a ROS
    parameter file cannot hold ``[]``; absent means none).
    """
    prm = cal.apply(base)
    units = {s.name: s.unit for s in PHYSICAL_SPECS}
    units.update({s.name: s.unit for s in ARRAY_SPECS})
    lines = ['# Drive calibration by umd_calibrate' + (f' from {source}' if source else '') + '.',
             '# Identified (one-sigma): ' + ', '.join(IDENTIFIED[:3]) + ',',
             '# ' + ', '.join(IDENTIFIED[3:]) + '; every other value is copied from the base.',
             '# torque_constant is NOT identified (no torque reference): it is the datasheet',
             '# value, and every identified torque scales with it.',
             '/**:', '  ros__parameters:']
    for f in dataclasses.fields(PhysicalParams):
        if f.name == 'extra':
            continue
        v = getattr(prm, f.name)
        mark = ''
        if f.name in IDENTIFIED and f.name not in _ARRAYS:
            mark = f', identified +- {float(cal.sigma[f.name]):.3g}'
        if f.name in _ARRAYS:
            if not v:
                continue
            body = ', '.join(yaml_float(x) for x in v)
            lines.append(f'    # {_ARRAYS[f.name]}, {units[f.name]}, theta the encoder angle')
            lines.append(f'    {f.name}: [{body}]  # identified')
            continue
        lines.append(f'    {f.name}: {yaml_float(v)}  # [{units.get(f.name, "")}]{mark}')
    return '\n'.join(lines) + '\n'


def summary_dict(cal: Calibration) -> dict[str, Any]:
    """JSON-ready summary: values, sigmas, residual, speeds, roller check, notes."""
    return {'values': cal.shared_values(), 'sigma': {k: (list(v) if isinstance(v, tuple) else v)
                                                     for k, v in cal.sigma.items()},
            'coulomb_positive': cal.coulomb_positive, 'coulomb_negative': cal.coulomb_negative,
            'residual_rms': cal.residual_rms, 'speeds': list(cal.speeds),
            'roller_deviation': cal.roller_deviation,
            'roller_deviation_sigma': cal.roller_deviation_sigma,
            'n_windows': cal.n_windows, 'n_samples': cal.n_samples, 'notes': list(cal.notes)}


def write_figure(cal: Calibration, theta: ArrayLike, path: str | Path, *,
                 title: str = '') -> Path:
    """Three panels of the fits: friction against speed, J from the velocity steps, the
    cogging map against the encoder angle (each with the data it was fitted to).

    ``theta`` (rad, shape (k,)) is the angle the calibration was computed from.
    """
    os.environ.setdefault('MPLBACKEND', 'Agg')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    win = cal.windows
    if win is None or cal.residuals is None:
        msg = 'write_figure needs a Calibration returned by identify()'
        raise ValueError(msg)
    th = np.asarray(theta, dtype=float)
    x = np.array([cal.rotor_inertia, cal.viscous_friction, cal.coulomb_friction,
                  cal.coulomb_friction_asymmetry, *cal.cogging_harmonics,
                  *cal.torque_ripple_harmonics])
    k_cog = 4 + len(cal.cogging_harmonics)
    reg, dur = win.regressors, win.duration
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    # (1) friction: the window mean torque minus the J and cogging parts, against speed
    fr = (win.y - reg[:, 0] * x[0] - reg[:, 4:] @ x[4:]) / dur
    for sgn in (1.0, -1.0):
        w = sgn * np.linspace(0.5, max(float(np.max(sgn * win.speed)), 1.0), 200)
        ax[0].plot(w, 1e3 * (x[1] * w + x[2] * sgn + x[3]), 'k-', lw=1,
                   label='B w + T_c sign w + dT' if sgn > 0 else None)
    ax[0].plot(win.speed, 1e3 * fr, 'o', ms=2.5, alpha=0.5, label='windows')
    ax[0].set_xlabel('speed [rad/s]')
    ax[0].set_ylabel('friction torque [mN m]')
    ax[0].set_title(f'B = {cal.viscous_friction:.3g} N m s, '
                    f'T_c+ = {1e3 * cal.coulomb_positive:.3f}, '
                    f'T_c- = {1e3 * cal.coulomb_negative:.3f} mN m', fontsize=8)
    ax[0].legend(fontsize=7)
    # (2) inertia: the integral minus friction and cogging, against the velocity change
    jpart = win.y - reg[:, 1:] @ x[1:]
    big = np.abs(reg[:, 0]) > 1.0
    ax[1].plot(reg[big, 0], 1e3 * jpart[big], 'o', ms=3, label='windows with a step')
    dv = np.linspace(reg[:, 0].min(), reg[:, 0].max(), 2)
    ax[1].plot(dv, 1e3 * x[0] * dv, 'k-', lw=1, label=f'J = {cal.rotor_inertia:.4g} kg m^2')
    ax[1].set_xlabel('velocity change over the window [rad/s]')
    ax[1].set_ylabel('int K_t I dt - friction - cogging [mN m s]')
    ax[1].legend(fontsize=7)
    # (3) cogging: slow windows' torque minus friction, at the window's mean angle
    k_max = max(len(cal.cogging_harmonics) // 2, 1)
    slow = np.abs(reg[:, 1]) * k_max < 0.5 * math.pi
    cog_data = (win.y - reg[:, :4] @ x[:4] - reg[:, k_cog:] @ x[k_cog:]) / dur
    mid = 0.5 * (th[win.a] + th[win.b]) % (2 * math.pi)
    ax[2].plot(mid[slow], 1e3 * cog_data[slow], '.', ms=2, alpha=0.4, label='slow windows')
    grid = np.linspace(0.0, 2 * math.pi, 720)
    ax[2].plot(grid, 1e3 * cogging_torque(grid, cal.cogging_harmonics), 'k-', lw=1,
               label=f'harmonics 1..{len(cal.cogging_harmonics) // 2}')
    ax[2].set_xlabel('encoder angle mod 2 pi [rad]')
    ax[2].set_ylabel('cogging torque [mN m]')
    ax[2].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
