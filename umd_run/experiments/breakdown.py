"""Breakdowns of a stored ``acquisition`` or ``long-run`` result, from its rows alone.

    python -m umd_run.experiments.breakdown docs/results/acquisition.json [--estimator LABEL]

The experiments' own summaries are per gap. The docs also quote figures across gaps: by speed,
at the search motion's speeds, the worst (gap, speed) cell, the 2σ coverage per cell, the false
locks, the gap's error of a 2-D bank, and where a long run's error peaks. They are computed
here, from the stored ``rows`` with the same rules as the summary (a run whose roller stepped
out in the truth is left out; the lock limit is 5 s at gaps <= 160 mm and 10 s beyond), so each
figure comes from a named command and reproduces without rerunning the experiment.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from umd_run.experiments.acquisition import lock_limit

__all__ = ['acquisition_breakdown', 'long_run_breakdown', 'main']

#: the search motion's speeds (the controller node searches at <= 2 Hz)
SEARCH_HZ = 2.0


def _locked(r: dict[str, Any], limit: float | None = None) -> bool:
    lt = r['lock_time']
    lim = lock_limit(r['gap']) if limit is None else limit
    return lt is not None and math.isfinite(lt) and lt <= lim


def _mm(v: float) -> str:
    return f'{v * 1e3:.2f}'


def _acquired_sigma(rows: list[dict[str, Any]]) -> str:
    """While acquired: the 2 sigma coverage, and the median sigma against the median |error|
    (rows stored before these fields existed give '')."""
    sel = [r for r in rows if r.get('coverage_acquired') is not None]
    if not sel:
        return ''
    return (f' ({100 * np.mean([r["coverage_acquired"] for r in sel]):.1f} % while acquired, '
            f'{len(sel)} runs: sigma {_mm(float(np.median([r["sigma_acquired"] for r in sel])))} '
            f'mm, |error| {_mm(float(np.median([r["abs_err_acquired"] for r in sel])))} mm, '
            'medians)')


def _by_gap(rows: list[dict[str, Any]], key: str, counts: bool = False) -> str:
    """'100 mm 2.00 (13), 120 mm ...': the mean of ``key`` per gap, in mm (with run counts)."""
    parts = []
    for g in sorted({r['gap'] for r in rows}):
        v = [r[key] for r in rows if r['gap'] == g]
        parts.append(f'{g * 1e3:.0f} mm {_mm(float(np.mean(v)))}'
                     + (f' ({len(v)})' if counts else ''))
    return ', '.join(parts)


def acquisition_breakdown(payload: dict[str, Any], label: str | None = None) -> list[str]:
    """Text lines of the cross-gap figures of one estimator (default: the first)."""
    labels = list(payload['summary'])
    lab = label or labels[0]
    rows = [r for r in payload['rows'] if r['estimator'] == lab]
    if not rows:
        msg = f'no rows of estimator {lab!r}; the file has {labels}'
        raise ValueError(msg)
    coupled = [r for r in rows if r['slips'] == 0]
    out = [f'{lab}: {len(coupled)} coupled runs, {len(rows) - len(coupled)} stepped out in the '
           f'truth at (gap mm, Hz) '
           f'{sorted({(round(r["gap"] * 1e3), r["omega_hz"]) for r in rows if r["slips"]})}']
    for hz in sorted({r['omega_hz'] for r in coupled}):
        sel = [r for r in coupled if r['omega_hz'] == hz]
        out.append(f'  {hz:g} Hz: locked in the limit {100 * np.mean([_locked(r) for r in sel]):.1f} % '
                   f'of {len(sel)}, false locks {sum(r["false_lock"] for r in sel)}, 2sigma '
                   f'coverage {100 * np.mean([r["coverage_2sigma"] for r in sel]):.1f} %'
                   + _acquired_sigma(sel))
    for gmax in (0.14, 0.16):
        sel = [r for r in coupled if r['gap'] <= gmax + 1e-9 and r['omega_hz'] <= SEARCH_HZ]
        if sel:
            out.append(f'  gaps <= {gmax * 1e3:.0f} mm at <= {SEARCH_HZ:g} Hz: '
                       f'{100 * np.mean([_locked(r, 5.0) for r in sel]):.1f} % of {len(sel)} '
                       f'locked within 5 s, false locks {sum(r["false_lock"] for r in sel)}')
    fl = [r for r in coupled if r['false_lock']]
    out.append(f'  false locks: {len(fl)} at (gap mm, Hz) '
               f'{[(round(r["gap"] * 1e3), r["omega_hz"]) for r in fl]}; their MAE '
               f'{[round(r["mae"] * 1e3, 1) for r in fl]} mm, coverage '
               f'{[round(r["coverage_2sigma"], 2) for r in fl]}')
    cells: dict[tuple[int, float], list[dict[str, Any]]] = {}
    for r in coupled:
        cells.setdefault((round(r['gap'] * 1e3), r['omega_hz']), []).append(r)
    settled = {k: [r['settled_mae'] for r in v if r['settled_mae'] is not None]
               for k, v in cells.items()}
    settled = {k: v for k, v in settled.items() if v}
    if settled:
        worst = max(settled, key=lambda k: float(np.mean(settled[k])))
        out.append(f'  worst cell mean settled MAE {_mm(float(np.mean(settled[worst])))} mm at '
                   f'{worst[0]} mm, {worst[1]:g} Hz')
    out.append('  2sigma coverage per cell % (rows: gap mm; columns: Hz '
               f'{sorted({k[1] for k in cells})}):')
    for g in sorted({k[0] for k in cells}):
        out.append(f'    {g}: ' + ', '.join(
            f'{100 * np.mean([r["coverage_2sigma"] for r in cells[(g, hz)]]):.1f}'
            if (g, hz) in cells else '-' for hz in sorted({k[1] for k in cells})))
    if any('gap_mae' in r for r in coupled):
        gm = np.array([r['gap_mae'] for r in coupled])
        locked = [r['settled_mae'] for r in coupled if r['settled_mae'] is not None]
        out.append(f'  gap MAE {_mm(float(gm.mean()))} mm (median {_mm(float(np.median(gm)))}, '
                   f'worst {_mm(float(gm.max()))}); believed gap off by '
                   f'{_mm(float(np.mean([abs(r["gap_belief_error"]) for r in coupled])))} mm '
                   f'on average; by gap: ' + ', '.join(
                       f'{g * 1e3:.0f} mm {_mm(float(np.mean([r["gap_mae"] for r in coupled if r["gap"] == g])))}'
                       for g in sorted({r['gap'] for r in coupled})))
        out.append(f'  p_y MAE {_mm(float(np.mean([r["mae"] for r in coupled])))} mm over whole '
                   f'runs; settled {_mm(float(np.mean(locked))) if locked else "-"} mm in '
                   f'{len(locked)} runs that locked')
        sg = [r for r in coupled if r.get('settled_gap_mae') is not None]
        if sg:
            out.append(f'  settled (from 10 s after the lock), {len(sg)} runs that locked: '
                       f'gap MAE {_mm(float(np.mean([r["settled_gap_mae"] for r in sg])))} mm, '
                       f'p_y MAE {_mm(float(np.mean(locked)))} mm; gap MAE by gap: '
                       + _by_gap(sg, 'settled_gap_mae', counts=True))
        bd = [r for r in coupled if r.get('crlb_gap_end') is not None]
        if bd:
            out.append("  the gap's Cramer-Rao bound at the run's end (sigma, at the beliefs' "
                       f'spread): mean {_mm(float(np.mean([r["crlb_gap_end"] for r in bd])))} '
                       'mm; by gap: ' + _by_gap(bd, 'crlb_gap_end'))
        late = [r for r in coupled if r.get('late_gap_mae') is not None]
        if late:
            out.append(f'  last 10 s of every coupled run ({len(late)}, locked or not): gap MAE '
                       f'{_mm(float(np.mean([r["late_gap_mae"] for r in late])))} mm, p_y MAE '
                       f'{_mm(float(np.mean([r["late_mae"] for r in late])))} mm')
    return out


def long_run_breakdown(payload: dict[str, Any]) -> list[str]:
    """Where each estimator's |error| peaks: before the first lock, between the step-outs and
    inside each step-out's window."""
    dur = float(payload['duration'])
    edges = [0.0, *[float(s) for s in payload['stepouts']], dur]
    out = []
    for r in payload['rows']:
        e = np.asarray(r['error_trace_mm'], dtype=float)
        t = np.linspace(0.0, dur, e.size)
        first = r['first_lock_s']
        head = f"{r['estimator']}: first lock {first} s"
        if first is None:
            out.append(head + '; never locked')
            continue
        parts = []
        pre = (t > 10.0) & (t < first)         # after the 10 s search, before the first lock
        if pre.any():
            i = int(np.argmax(np.where(pre, np.abs(e), -1.0)))
            parts.append(f'before it max {abs(e[i]):.2f} mm at {t[i]:.0f} s')
        for lo, hi in zip(edges[:-1], edges[1:]):
            w = (t >= max(lo + (5.0 if lo > 0 else 0.0), first)) & (t < hi)
            if w.any():
                i = int(np.argmax(np.where(w, np.abs(e), -1.0)))
                parts.append(f'{lo:.0f}-{hi:.0f} s max {abs(e[i]):.2f} mm at {t[i]:.0f} s')
        # inside each step-out window (the burst to 5 s after the truth is coupled again),
        # which the rows' maximum leaves out: how far the estimate went while stepped out
        for ts, tc in zip(payload['stepouts'], payload.get('recoupled_at') or []):
            end = float(tc) + 5.0 if tc is not None and np.isfinite(tc) else dur
            w = (t >= float(ts)) & (t < end)
            if w.any():
                i = int(np.argmax(np.where(w, np.abs(e), -1.0)))
                parts.append(f'step-out at {float(ts):.0f} s: max {abs(e[i]):.2f} mm at '
                             f'{t[i]:.1f} s')
        out.append(head + '; ' + '; '.join(parts) + ' (from the stored 5 Hz error trace)')
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='python -m umd_run.experiments.breakdown',
                                description=__doc__.split('\n')[0])
    p.add_argument('result', type=Path, help='a results.json of acquisition or long-run')
    p.add_argument('--estimator', default=None, help='an estimator label (acquisition)')
    a = p.parse_args(argv)
    payload = json.loads(a.result.read_text())
    kind = payload.get('experiment')
    if kind == 'acquisition':
        lines = acquisition_breakdown(payload, a.estimator)
    elif kind == 'long-run':
        lines = long_run_breakdown(payload)
    else:
        print(f'{a.result}: experiment {kind!r} has no breakdown (acquisition, long-run)',
              file=sys.stderr)
        return 2
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
