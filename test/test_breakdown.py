"""The breakdowns of stored results that the docs quote (umd_run.experiments.breakdown)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from umd_run.experiments import breakdown

pytestmark = pytest.mark.unit
RESULTS = Path(__file__).resolve().parents[1] / 'docs' / 'results'


def _row(gap: float, hz: float, lock: float | None, *, slips: int = 0, false: bool = False,
         cov: float = 0.95, settled: float | None = 5e-4) -> dict[str, object]:
    return {'estimator': 'bank', 'gap': gap, 'omega_hz': hz, 'lock_time': lock, 'slips': slips,
            'false_lock': false, 'coverage_2sigma': cov, 'settled_mae': settled, 'mae': 1e-3}


def test_a_synthetic_result_gives_the_figures_worked_out_by_hand() -> None:
    rows = [_row(0.10, 1.0, 1.0), _row(0.10, 1.0, 6.0),           # 5 s limit: one of two
            _row(0.18, 1.0, 8.0),                                 # 10 s limit at 180 mm: in
            _row(0.10, 4.0, None, false=True, cov=0.2, settled=None),
            _row(0.18, 4.0, 1.0, slips=3)]                        # stepped out: left out
    lines = breakdown.acquisition_breakdown({'summary': {'bank': {}}, 'rows': rows})
    text = '\n'.join(lines)
    assert '4 coupled runs, 1 stepped out' in lines[0]
    assert '1 Hz: locked in the limit 66.7 % of 3, false locks 0' in text
    assert '4 Hz: locked in the limit 0.0 % of 1, false locks 1, 2sigma coverage 20.0 %' in text
    assert 'gaps <= 140 mm at <= 2 Hz: 50.0 % of 2 locked within 5 s' in text
    assert 'false locks: 1 at (gap mm, Hz) [(100, 4.0)]' in text
    assert 'while acquired' not in text        # rows stored before the field: nothing made up
    rows[0].update(coverage_acquired=1.0, sigma_acquired=8e-4, abs_err_acquired=2e-4)
    rows[1].update(coverage_acquired=0.8, sigma_acquired=6e-4, abs_err_acquired=4e-4)
    text = '\n'.join(breakdown.acquisition_breakdown({'summary': {'bank': {}}, 'rows': rows}))
    assert ('1 Hz: locked in the limit 66.7 % of 3, false locks 0, 2sigma coverage 95.0 % '
            '(90.0 % while acquired, 2 runs: sigma 0.70 mm, |error| 0.30 mm, medians)') in text
    assert 'settled (from 10 s' not in text and 'last 10 s' not in text
    for r, (gm, sg, lm, lg) in zip(rows, ((1e-3, 2e-3, 4e-4, 1e-3), (3e-3, None, 6e-4, 5e-3),
                                          (2e-3, 4e-3, 8e-4, 3e-3), (9e-3, None, 2e-2, 9e-3),
                                          (1e-3, 1e-3, 1e-3, 1e-3))):
        r.update(gap_mae=gm, settled_gap_mae=sg, late_mae=lm, late_gap_mae=lg,
                 gap_belief_error=0.01)
    rows[1]['settled_mae'] = None
    text = '\n'.join(breakdown.acquisition_breakdown({'summary': {'bank': {}}, 'rows': rows}))
    # coupled rows only: settled over rows 0 and 2; late over rows 0-3
    assert ('settled (from 10 s after the lock), 2 runs that locked: gap MAE 3.00 mm, '
            'p_y MAE 0.50 mm; gap MAE by gap: 100 mm 2.00 (1), 180 mm 4.00 (1)') in text
    assert 'Cramer-Rao' not in text                 # no bound stored, none printed
    assert ('last 10 s of every coupled run (4, locked or not): gap MAE 4.50 mm, '
            'p_y MAE 5.45 mm') in text
    with pytest.raises(ValueError, match='no rows'):
        breakdown.acquisition_breakdown({'summary': {'bank': {}}, 'rows': rows}, 'other')


def test_the_stored_acquisition_result_agrees_with_its_own_summary() -> None:
    payload = json.loads((RESULTS / 'acquisition.json').read_text())
    lab = next(iter(payload['summary']))
    s = payload['summary'][lab]['all']
    lines = breakdown.acquisition_breakdown(payload)
    assert lines[0].startswith(f'{lab}: {s["runs"]} coupled runs, {s["stepped_out_runs"]} stepped')
    text = '\n'.join(lines)
    assert f'false locks: {s["false_locks"]} at' in text
    assert f'settled {s["settled_mae"] * 1e3:.2f} mm' in text


def test_the_command_reads_a_long_run_and_refuses_other_experiments(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert breakdown.main([str(RESULTS / 'long_run.json')]) == 0
    out = capsys.readouterr().out
    assert 'acquire: first lock' in out and '200-400 s max' in out
    # inside the step-out windows, from the same trace: the largest |error| there
    payload = json.loads((RESULTS / 'long_run.json').read_text())
    row = payload['rows'][0]
    e = np.abs(np.asarray(row['error_trace_mm']))
    t = np.linspace(0.0, payload['duration'], e.size)
    ts, tc = payload['stepouts'][0], payload['recoupled_at'][0]
    peak = e[(t >= ts) & (t < tc + 5.0)].max()
    assert f'step-out at {ts:.0f} s: max {peak:.2f} mm' in out
    other = tmp_path / 'r.json'
    other.write_text(json.dumps({'experiment': 'thesis-grid'}))
    assert breakdown.main([str(other)]) == 2
