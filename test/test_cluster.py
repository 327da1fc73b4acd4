"""Experiments on a Dask cluster, bit for bit, and ``--resume`` after a kill (issue 15, item 5).

* The quick thesis grid with ``--jobs 1`` and on a Dask scheduler with two single-thread
  workers (scheduler, workers and the ``umd_experiment`` client are processes in a private
  network namespace the test creates; the scheduler listens on its loopback only), one cell per
  chunk: the rows and the summary are equal, float for float.
* A campaign of one cell per chunk is SIGKILLed after its first chunk was saved; the
  ``--resume`` run reuses the saved chunks unchanged (same bytes, same mtime: not recomputed),
  says so, and its rows equal the uninterrupted run's.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

from conftest import require_tool

from fakes.hosts import BIN, Hosts, netns_unavailable

EXP = ['thesis-grid', '--quick', '--no-figures', '--no-crlb']
ADDR = 'tcp://127.0.0.1:8786'


def _exe(name: str) -> str:
    p = BIN / name
    return str(p) if p.exists() else name


def _rows(out: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    res = json.loads((out / 'results.json').read_text())
    return res['rows'], res['summary']


def _local(out: Path, *extra: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run([_exe('umd_experiment'), *EXP, '--out', str(out), *extra],
                          capture_output=True, text=True, timeout=300, check=check)


@pytest.fixture
def dask_host(tmp_path: Path) -> Iterator[Hosts]:
    why = netns_unavailable()
    if why:
        require_tool(why)
    try:
        import distributed  # noqa: F401
    except ImportError:
        require_tool('dask[distributed] is not installed (requirements-dev.txt)')
    h = Hosts(['dask'], tmp_path)
    try:
        h.up()
        env = h.env('dask')
        h.start('dask', ['dask', 'scheduler', '--host', '127.0.0.1', '--port', '8786',
                         '--no-dashboard'], name='scheduler', env=env)
        for k in range(2):
            h.start('dask', ['dask', 'worker', ADDR, '--nthreads', '1', '--nworkers', '1',
                             '--no-dashboard', '--name', f'w{k}'], name=f'worker{k}', env=env)
        wait = (f'from distributed import Client; c = Client({ADDR!r}, timeout=60); '
                'c.wait_for_workers(2, timeout=60); print(len(c.nthreads()))')
        r = subprocess.run(['ip', 'netns', 'exec', h.ns['dask'], sys.executable, '-c', wait],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.strip() == '2', (r.stdout, r.stderr[-2000:])
        yield h
    finally:
        h.close()


@pytest.mark.graph
def test_dask_rows_equal_local_rows_bit_for_bit(dask_host: Hosts, tmp_path: Path) -> None:
    local, remote = tmp_path / 'local', tmp_path / 'dask'
    _local(local, '--jobs', '1', '--no-progress')
    r = subprocess.run(['ip', 'netns', 'exec', dask_host.ns['dask'], _exe('umd_experiment'),
                        *EXP, '--out', str(remote), '--scheduler', ADDR, '--chunk-cells', '1'],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert '100%' in r.stderr                       # the progress bar of the remote run
    rows_l, sum_l = _rows(local)
    rows_d, sum_d = _rows(remote)
    assert len(rows_l) == 3 and rows_l == rows_d
    assert sum_l == sum_d
    assert json.loads((remote / 'results.json').read_text())['executor'] == {
        'scheduler': ADDR}
    assert len(list((remote / 'chunks').glob('*.pkl'))) == 3


@pytest.mark.graph
def test_resume_after_kill_loses_no_finished_chunk(tmp_path: Path) -> None:
    full, cut = tmp_path / 'full', tmp_path / 'cut'
    _local(full, '--jobs', '1', '--chunk-cells', '1', '--no-progress')
    p = subprocess.Popen([_exe('umd_experiment'), *EXP, '--out', str(cut), '--jobs', '1',
                          '--chunk-cells', '1', '--no-progress'],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and not list((cut / 'chunks').glob('*.pkl')) \
                and p.poll() is None:
            time.sleep(0.02)
        p.send_signal(signal.SIGKILL)
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(10)
    saved = {f.name: (f.read_bytes(), f.stat().st_mtime_ns)
             for f in (cut / 'chunks').glob('*.pkl')}
    assert 1 <= len(saved) < 3, sorted(saved)
    assert not (cut / 'results.json').exists()
    r = _local(cut, '--jobs', '1', '--chunk-cells', '1', '--resume')
    assert f'resumed {len(saved)} of 3 chunk(s)' in r.stderr, r.stderr[-2000:]
    for name, (data, mtime) in saved.items():
        f = cut / 'chunks' / name
        assert f.read_bytes() == data and f.stat().st_mtime_ns == mtime
    assert _rows(cut) == _rows(full)
    # without --resume the stored chunks are discarded and everything runs again
    _local(cut, '--jobs', '1', '--chunk-cells', '1', '--no-progress')
    assert all((cut / 'chunks' / n).stat().st_mtime_ns != m for n, (_, m) in saved.items())
