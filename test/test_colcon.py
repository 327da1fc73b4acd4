"""Build the package the way ROS users do: a fresh clone, ``colcon build`` without
``--symlink-install``, executables found through the ament index as ``ros2 run`` finds them.

Neither an editable install nor a symlink install can hide a package missing from setup.py
here: the modules run from the colcon install's own copy (checked).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, ros_env, require_tool

BIN = Path(sys.executable).parent
EXECUTABLES = ('rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller', 'umd_graph',
               'umd_experiment', 'umd_bag_record', 'umd_bag_play', 'umd_reestimate',
               'umd_bag_info', 'umd_driver_check', 'rpm_driver_adapter', 'umd_foxglove')


def _colcon() -> str:
    exe = BIN / 'colcon'
    if exe.exists():
        return str(exe)
    found = shutil.which('colcon')
    if not found:
        require_tool('colcon is not installed (pip install colcon-core colcon-ros, as in '
                       'requirements-dev.txt): the colcon build test cannot run')
    return found


def _can_unshare() -> bool:
    return os.geteuid() == 0 and shutil.which('unshare') is not None and subprocess.run(
        ['unshare', '-n', 'true'], capture_output=True).returncode == 0


def _sourced(ws: Path, script: str, timeout: float, *, netns: bool = False
             ) -> subprocess.CompletedProcess[str]:
    """Run ``script`` in sh after sourcing the workspace's setup.sh, as a user would; with
    ``netns``, inside a private network namespace when we may make one (root + unshare)."""
    env = ros_env()
    env['PATH'] = f'{BIN}{os.pathsep}{env.get("PATH", "")}'
    env.pop('AMENT_PREFIX_PATH', None)
    cmd = ['sh', '-c', f'. "{ws}/install/setup.sh" && {script}']
    if netns and _can_unshare():
        cmd = ['unshare', '-n', 'sh', '-c',
               f'ip link set lo up && . "{ws}/install/setup.sh" && {script}']
    return subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.graph
def test_colcon_build_from_a_fresh_clone_and_run_through_the_ament_index(tmp_path: Path
                                                                         ) -> None:
    colcon = _colcon()
    if not (REPO / '.git').exists():
        require_tool(f'{REPO} is not a git checkout: a fresh clone cannot be made')
    ws = tmp_path / 'ws'
    subprocess.run(['git', 'clone', '-q', str(REPO), str(ws / 'src' / 'umd_rpm')], check=True)
    env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ.get("PATH", "")}')
    r = subprocess.run([colcon, 'build', '--base-paths', 'src', '--event-handlers',
                        'console_direct-'], cwd=ws, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # what `ros2 run umd_rpm <exe>` does: the package prefix from the ament index, then
    # <prefix>/lib/umd_rpm/<exe>
    r = _sourced(ws, f'"{sys.executable}" -c "import json, umd_run.experiments, umd_viz; '
                 'from ament_index_python.packages import get_package_prefix; '
                 'print(json.dumps([get_package_prefix(\'umd_rpm\'), '
                 'umd_run.experiments.__file__, umd_viz.__file__]))"', 60)
    assert r.returncode == 0, r.stderr
    prefix, experiments, viz = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(prefix).resolve() == (ws / 'install' / 'umd_rpm').resolve()
    for f in (experiments, viz):      # imported from the install's copy, not this checkout
        assert Path(f).resolve().is_relative_to(Path(prefix).resolve()), f
    missing = [e for e in EXECUTABLES if not (Path(prefix) / 'lib' / 'umd_rpm' / e).exists()]
    assert not missing, f'not installed under lib/umd_rpm: {missing}'
    assert (Path(prefix) / 'share' / 'umd_rpm' / 'package.xml').exists()
    assert (Path(prefix) / 'share' / 'umd_rpm' / 'config' / 'default.yaml').exists()
    lib = Path(prefix) / 'lib' / 'umd_rpm'
    r = _sourced(ws, f'"{lib}/umd_experiment" --help', 120)
    assert r.returncode == 0, r.stderr
    assert 'usage' in r.stdout.lower()
    r = _sourced(ws, f'"{lib}/umd_graph" --scenario short --json', 400, netns=True)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout[r.stdout.index('{'):])
    assert summary['counts']['rpm/joint_states'] > 1000
    assert summary['nan_published'] == 0
    assert summary['error_open_loop']['n'] > 0     # the installed localizer estimated
    # (accuracy and rate are test_graph.py's to assert; this test is about the install)
