"""The acquisition experiment's results side by side, one row per stored result (issue 14: R).

    python bench/acquisition_r.py LABEL=RESULTS.json [LABEL=RESULTS.json ...]

For each ``umd_experiment acquisition`` result (its first estimator, the bank) one row of the
table in docs/acquisition.md ("What R assumes"): false locks (those at <= 2 Hz), the share of
runs locked within 5 s at <= 140 mm and at <= 160 mm (both at <= 2 Hz, the search's speeds),
within 10 s at 180-200 mm (all speeds), the 2-sigma coverage per speed, the runs never declared
``acquired``, the MAE over whole runs and settled, and the gap's MAE. Runs whose roller stepped
out in the truth are left out, as in the experiment. A printout, not a test.
"""
from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def metrics(path: str) -> dict[str, Any]:
    with open(path, encoding='utf-8') as f:
        res = json.load(f)
    lab = list(res['summary'])[0]
    rows = [r for r in res['rows'] if r['estimator'] == lab and r['slips'] == 0]
    lock = np.array([_num(r['lock_time']) for r in rows])
    gap = np.array([r['gap'] for r in rows])
    hz = np.array([r['omega_hz'] for r in rows])
    false = np.array([bool(r['false_lock']) for r in rows])
    cov = np.array([_num(r['coverage_2sigma']) for r in rows])

    def within(mask: np.ndarray, limit: float) -> float:
        return 100.0 * float(np.mean(np.nan_to_num(lock[mask], nan=math.inf) <= limit))

    return {
        'false': int(false.sum()), 'false_slow': int(false[hz <= 2.0].sum()),
        'l140': within((gap <= 0.1401) & (hz <= 2.0), 5.0),
        'l160': within((gap <= 0.1601) & (hz <= 2.0), 5.0),
        'far': within(gap >= 0.1799, 10.0),
        'cov': [100.0 * float(np.nanmean(cov[hz == h])) for h in (0.5, 1.0, 2.0, 4.0)],
        'never': int(sum(r['acquired_time'] is None for r in rows)),
        'mae': 1e3 * float(np.mean([r['mae'] for r in rows])),
        'settled': 1e3 * float(np.nanmean([_num(r['settled_mae']) for r in rows])),
        'gap_mae': 1e3 * float(np.mean([r['gap_mae'] for r in rows])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('results', nargs='+', help='LABEL=path/to/results.json')
    a = ap.parse_args(argv)
    print('| the bank | false locks (≤ 2 Hz) | lock ≤ 5 s, ≤ 140 mm | ≤ 160 mm | ≤ 10 s at '
          '180–200 mm | 2σ coverage at 0.5 / 1 / 2 / 4 Hz | never acquired | MAE / settled mm '
          '| gap MAE mm |')
    print('|---|---|---|---|---|---|---|---|---|')
    for item in a.results:
        label, sep, path = item.partition('=')
        if not sep:
            ap.error(f'{item!r}: expected LABEL=FILE')
        m = metrics(path)
        c = m['cov']
        print(f"| {label} | {m['false']} ({m['false_slow']}) | {m['l140']:.1f} % | "
              f"{m['l160']:.1f} % | {m['far']:.0f} % | {c[0]:.0f} / {c[1]:.0f} / {c[2]:.0f} / "
              f"{c[3]:.0f} % | {m['never']} | {m['mae']:.2f} / {m['settled']:.2f} | "
              f"{m['gap_mae']:.2f} |")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
