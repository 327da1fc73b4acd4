"""The live graph without the start: ``umd_graph`` with its real entry points, DDS and the
default estimator (``acquire``), on scenarios whose roller is not where the localizer is told.

* ``search``: a goal from the first second, the roller 45 mm off the prior's centre; the
  controller runs the search motion until the localizer has acquired, then reaches the goal.
* ``short`` with a step of uncalibrated Coulomb friction at 12 s (``fault_friction``): the
  localizer reports ``lost``, the controller stops driving toward the goal and searches, the
  localizer re-acquires and the goal is reached.
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from conftest import BIN, REPO, ros_env

pytestmark = pytest.mark.graph


def _graph(tmp_path: Path, *args: str) -> tuple[dict, str]:
    exe = BIN / 'umd_graph'
    cmd = [str(exe) if exe.exists() else 'umd_graph', *args]
    r = subprocess.run(cmd, capture_output=True, text=True, env=ros_env(), cwd=str(REPO),
                       timeout=240)
    (tmp_path / 'err.log').write_text(r.stderr)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout), r.stderr


def test_search_then_goal(tmp_path: Path) -> None:
    s, log = _graph(tmp_path, '--scenario', 'search', '--json')
    assert s['nan_published'] == 0
    assert 'localizer state: ACQUIRING: searching' in log, log[-2000:]
    acq = s['acquired_after_s']
    assert acq is not None and acq < 8.0, acq
    e = s['error_after_acquired']
    assert e['n'] > 1000 and e['max'] < 5e-3, e
    # the dead reckoning from the prior's centre is 45 mm off all along: the torque found it
    assert s['deadreckoning_all']['mean'] > 0.03
    assert abs(s['final_error']) < 3e-3, s['final_error']


def test_unexplained_friction_is_lost_then_recovered(tmp_path: Path) -> None:
    s, log = _graph(tmp_path, '--scenario', 'short', '--json', '--ros-args',
                    '-p', 'fault_friction:=0.001', '-p', 'fault_time:=12.0')
    assert s['nan_published'] == 0
    assert 'estimator: lost' in log and 'localizer state: LOST: searching' in log, log[-2000:]
    vals = s['diagnostic_values']['umd_localizer']
    assert int(vals['losses']) >= 1 and int(vals['acquisitions']) >= 2, vals
    assert vals['acquired'] == 'True' and vals['lost'] == 'False', vals
    # uncompensated friction stays in the loop, so the goal is reached less well than without
    # (measured: -2.3 mm); the bound is what a user can rely on here
    assert abs(s['final_error']) < 5e-3, s['final_error']
