"""The house: import layers, thin nodes, one definition per rule, generated parameter docs,
a README that fits on a page, and a wheel that installs and runs anywhere."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import venv
from pathlib import Path

import pytest

from conftest import REPO, ros_env

pytestmark = pytest.mark.unit

BIN = Path(sys.executable).parent
PACKAGES = ('umd_run', 'bags', 'rpm_driver', 'umd_viz', 'rpm_sim', 'rpm_observer', 'umd_localizer',
            'umd_controller', 'umd_physics', 'msg_defs')
#: "about 80 lines" of wiring is the aim; this is the hard limit a test holds.
NODE_MAX_LINES = 125


def _tracked(pattern: str) -> list[Path]:
    out = subprocess.run(['git', 'ls-files', pattern], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    return [REPO / p for p in out]


def test_import_layers_and_no_cycles() -> None:
    r = subprocess.run([str(BIN / 'lint-imports'), str(REPO / '.importlinter')], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert r.stdout.count('KEPT') == 3


def test_every_package_is_layered() -> None:
    """A new top-level package must be given its floor in .importlinter."""
    cfg = (REPO / '.importlinter').read_text()
    pkgs = {p.parent.name for p in REPO.glob('*/__init__.py')} - {'test', 'bench'}
    missing = [p for p in sorted(pkgs) if not re.search(rf'^\s+{p}\b', cfg, re.M)]
    assert not missing, missing


def test_nodes_are_wiring() -> None:
    nodes = [*REPO.glob('*/node.py'), *REPO.glob('*/*_node.py'),
             REPO / 'rpm_driver' / 'adapter.py']
    assert len(nodes) >= 4
    long = {p.relative_to(REPO).as_posix(): n for p in nodes
            if (n := len(p.read_text().splitlines())) > NODE_MAX_LINES}
    assert not long, long


def test_each_rule_has_one_definition() -> None:
    rules = {r'^GAP_PERIODS\s*=': 1, r'^def check_joint_state\(': 1, r'^def missing_time\(': 1,
             r'^PAIR_BUFFER\s*=': 1, r'^def joint_fields\(': 1}
    srcs = [p for pkg in PACKAGES for p in (REPO / pkg).rglob('*.py')]
    for pat, want in rules.items():
        hits = [p.relative_to(REPO).as_posix() for p in srcs
                if re.search(pat, p.read_text(), re.M)]
        assert len(hits) == want, (pat, hits)


def test_parameter_docs_are_generated_from_the_declarations() -> None:
    r = subprocess.run([sys.executable, '-m', 'umd_run.paramdoc', '--check'], cwd=REPO,
                       capture_output=True, text=True, env=ros_env(), timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_readme_fits_on_a_page_and_nothing_cites_outside() -> None:
    readme = (REPO / 'README.md').read_text()
    assert len(readme.splitlines()) <= 300
    assert readme.count('make run') >= 1 and readme.count('make test') >= 1
    cites = [p.relative_to(REPO).as_posix() for p in
             _tracked('*.py') + _tracked('*.md') + _tracked('*.yaml') + _tracked('Makefile')
             if re.search(r'shared/(PHYSICS|INTERFACE|STYLE|thesis)', p.read_text())]
    assert not cites, cites


def test_doc_links_resolve() -> None:
    bad = []
    for md in [REPO / 'README.md', *sorted((REPO / 'docs').glob('*.md'))]:
        for target in re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', md.read_text()):
            if '://' in target:
                continue
            if not (md.parent / target).exists():
                bad.append(f'{md.relative_to(REPO)} -> {target}')
    assert not bad, bad


@pytest.fixture(scope='module')
def wheel_env(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the package installed from a wheel, not editable. Its dependencies
    come from this venv's site-packages (added by a .pth file, whose own .pth files, such as
    the editable install's, are not processed), so no network is needed."""
    tmp = tmp_path_factory.mktemp('wheel')
    subprocess.run([sys.executable, '-m', 'pip', 'wheel', '--no-deps', '--no-build-isolation',
                    '-q', '-w', str(tmp / 'dist'), str(REPO)], check=True, timeout=300,
                   capture_output=True)
    whl = next((tmp / 'dist').glob('umd_rpm-*.whl'))
    env_dir = tmp / 'venv'
    venv.EnvBuilder(with_pip=False).create(env_dir)
    site = next(env_dir.glob('lib/python*/site-packages'))
    deps = next(p for p in sys.path if p.endswith('site-packages') and Path(p).is_dir())
    (site / 'zz_deps.pth').write_text(deps + '\n')
    subprocess.run([sys.executable, '-m', 'pip', '--python', str(env_dir / 'bin' / 'python'),
                    'install', '--no-deps', '--no-index', '-q', str(whl)], check=True,
                   timeout=300, capture_output=True)
    return env_dir


def _run(env_dir: Path, exe: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = ros_env()
    env.pop('PYTHONPATH', None)
    return subprocess.run([str(env_dir / 'bin' / exe), *args], cwd=cwd, capture_output=True,
                          text=True, env=env, timeout=120)


def test_wheel_installs_every_package(wheel_env: Path, tmp_path: Path) -> None:
    py = wheel_env / 'bin' / 'python'
    r = subprocess.run([str(py), '-c', 'import umd_run.experiments.thesis_grid as m; '
                        'print(m.__file__)'], cwd=tmp_path, capture_output=True, text=True,
                       env={k: v for k, v in os.environ.items() if k != 'PYTHONPATH'})
    assert r.returncode == 0, r.stderr
    assert str(wheel_env) in r.stdout and str(REPO) not in r.stdout


@pytest.mark.parametrize('tool', ['umd_graph', 'umd_experiment', 'umd_bag_record',
                                  'umd_bag_play', 'umd_bag_info', 'umd_reestimate',
                                  'umd_driver_check'])
def test_wheel_tools_run(wheel_env: Path, tmp_path: Path, tool: str) -> None:
    r = _run(wheel_env, tool, '--help', cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert 'usage' in r.stdout.lower()


@pytest.mark.parametrize('node,param', [
    ('rpm_sim', 'torque_constant'), ('rpm_observer', 'torque_constant'),
    ('umd_localizer', 'torque_constant'), ('umd_controller', 'sample_rate'),
    ('rpm_driver_adapter', 'torque_constant')])
def test_wheel_nodes_refuse_a_bad_parameter(wheel_env: Path, tmp_path: Path, node: str,
                                            param: str) -> None:
    r = _run(wheel_env, node, '--ros-args', '-p', f'{param}:=-1.0', cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert param in r.stderr and 'Traceback' not in r.stderr


def test_wheel_runs_an_experiment(wheel_env: Path, tmp_path: Path) -> None:
    r = _run(wheel_env, 'umd_experiment', 'torque-estimation', '--quick', '--no-progress',
             '--no-figures', '--out', str(tmp_path / 'out'), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / 'out' / 'results.json').exists()
