"""Localization on calibrated parameters (issue 16), through the path a user takes.

Calibrate a no-roller run of a drive with 2 mN*m of Coulomb friction (10 % asymmetric, plus a
Stribeck rise that is not compensated) and cogging; then re-estimate a run WITH the roller from
its bag (``bags.reestimate``) with the parameter file the calibration wrote. The estimator's
belief is the issue-4 mismatch and its prior starts 5 mm from the truth. The reference is the
same run on a friction-free motor, localized with the datasheet parameters.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_run.experiments.calibration import (calibrate_drive, drive_options,
                                             localization_cell)
from rpm_calib.core import MotionConfig


@pytest.mark.physics
def test_calibrated_localization_matches_the_friction_free_motor(tmp_path: Path) -> None:
    sensors = SimOptions()
    cal = calibrate_drive(PhysicalParams(), drive_options(sensors, 2e-3), seed=101,
                          motion=MotionConfig(hold=1.0, slow_turns=1.5))
    r = localization_cell(0.12, 1.0, cal=cal, friction=2e-3, sensors=sensors,
                          duration=16.0, flips=(4.0, 12.0), seed=0, workdir=tmp_path)
    print(f"mean error: clean motor {r['clean_mae'] * 1e3:.2f} mm, friction motor with the "
          f"datasheet {r['datasheet_mae'] * 1e3:.2f} mm, calibrated "
          f"{r['calibrated_mae'] * 1e3:.2f} mm; dead reckoning {r['dr_mae'] * 1e3:.2f} mm; "
          f"CRLB p_y {r['crlb_py'] * 1e3:.2f} mm")
    assert r['calibrated_mae'] <= 1.2 * r['clean_mae'], r
    # the check can fail: with the datasheet parameters the same bag is far worse
    assert r['datasheet_mae'] > 2.0 * r['clean_mae'], r
    # and the estimator beats dead reckoning from the same prior
    assert r['calibrated_mae'] < 0.5 * r['dr_mae'], r
