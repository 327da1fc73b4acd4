"""The knobs the arrival-bias benches share: truth effects to turn off and belief errors to
remove, patched where the experiments read them. Imported by ``bench/follow_arrival_bias.py``
and ``bench/step_arrival_bias.py`` (run as ``python bench/NAME.py``, so this file is on the
path)."""
from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any, Callable

TUBE = ('slip_speed', 'slip_variation', 'tube_tilt', 'magnet_shape')
EFFECTS = ('ripple', 'cogging', *TUBE)
#: belief errors that --belief-right removes: the gap, the physics (every BELIEF_FIELDS entry)
BELIEF = ('gap', 'physics')


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument('--belief-ripple', choices=('calibrated', 'none', 'exact'),
                    default='calibrated')
    ap.add_argument('--truth-off', default='',
                    help='comma-separated effects: ' + ','.join(EFFECTS))
    ap.add_argument('--belief-right', default='',
                    help='comma-separated belief errors to remove: ' + ','.join(BELIEF))
    ap.add_argument('--belief-inertia', choices=('drawn', 'calibrated'), default='drawn',
                    help="the belief's J: drawn about the truth's (the experiments), or what "
                    "the drive's calibration identified (the sensors' effective J)")


def _set(ap: argparse.ArgumentParser, text: str, allowed: tuple[str, ...], what: str) -> set[str]:
    out = {o for o in text.split(',') if o}
    if out - set(allowed):
        ap.error(f'unknown {what} {sorted(out - set(allowed))}')
    return out


def apply(ap: argparse.ArgumentParser, a: argparse.Namespace,
          draw: Callable[..., list[Any]]) -> tuple[Callable[..., list[Any]], str]:
    """Patch the truth's effects (module dicts) and return ``draw`` wrapped so that its cells'
    beliefs follow ``--belief-ripple`` and ``--belief-right``, and a one-line description."""
    from umd_run.experiments import acquisition, common
    off = _set(ap, a.truth_off, EFFECTS, 'effects')
    right = _set(ap, a.belief_right, BELIEF, 'belief errors')
    for o in off & set(TUBE):
        acquisition.TRUTH_EFFECTS[o] = 'dipole' if o == 'magnet_shape' else 0.0
    truth_ripple = tuple(common.MISMATCH_DRIVE['ripple_harmonics'])
    if 'ripple' in off:
        common.MISMATCH_DRIVE['ripple_harmonics'] = (0.0,) * len(truth_ripple)
    if 'cogging' in off:
        common.MISMATCH_DRIVE['sim_cogging_harmonics'] = ()

    def belief(c: Any) -> Any:
        """The cell's belief with the requested errors removed (later keys win)."""
        kw: dict[str, Any] = {}
        if a.belief_ripple != 'calibrated':
            kw['torque_ripple_harmonics'] = () if a.belief_ripple == 'none' else truth_ripple
        if 'physics' in right:
            kw.update({k: getattr(c.truth, k) for k in acquisition.BELIEF_FIELDS})
        if a.belief_inertia == 'calibrated':
            kw['rotor_inertia'] = common.drive_calibration(c.truth)['rotor_inertia']
        if 'gap' in right:
            kw['gap'] = c.truth.gap
        return c.belief.replace(**kw) if kw else c.belief

    def cells(*args: Any, **kw: Any) -> list[Any]:
        return [replace(c, belief=belief(c), cogging=0.0 if 'cogging' in off else c.cogging)
                for c in draw(*args, **kw)]

    what = (f'belief ripple {a.belief_ripple}; truth off: {",".join(sorted(off)) or "nothing"}; '
            f'belief right: {",".join(sorted(right)) or "nothing"}; belief J {a.belief_inertia}')
    return cells, what
