"""rpm_calib: identify the drive's inertia, friction and cogging from a run without the roller.

A core beside the observer and the estimators (pure numpy/scipy, no ROS): :mod:`rpm_calib.core`
holds the calibration motion and the identification, :mod:`rpm_calib.report` the parameter file,
the text report and the figure, :mod:`rpm_calib.node` the thin live node that drives the motion
through the contract. The command-line tool ``umd_calibrate`` is :mod:`bags.calibrate`.
"""
from __future__ import annotations

__all__ = ['core', 'report']
