"""Throughput of experiment cells per worker core, and the projected wall time of a campaign.

    python bench/bench_cluster.py [--duration 32] [--cells 3] [--estimator thesis]
                                  [--scheduler tcp://HOST:8786] [--runs 10000]

Runs the thesis grid's quick cells (``--cells`` of them, 32 s of simulated time each by
default, one cell per chunk) with ``umd_experiment`` locally (``--jobs 1``), and, given
``--scheduler``, on that Dask cluster too, and prints:

* CPU seconds per cell (the sum of the chunks' own CPU time, from ``results.json``) and cells
  per CPU second: the throughput of one worker core;
* for the cluster run: wall time, worker threads and parallel efficiency
  (cpu / (wall x threads));
* the projected wall time of ``--runs`` cells on N cores, N in 1, 2, 8, 32, 128, at the
  measured throughput and efficiency (1.0 when no cluster was measured: an upper bound).

The rows of the two runs are compared too (they must be equal). Figures depend on the machine
and its load: run it on the machine that will do the campaign. Not a test.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent


def _run(out: Path, args: argparse.Namespace, *extra: str) -> dict[str, Any]:
    exe = BIN / 'umd_experiment'
    cmd = [str(exe) if exe.exists() else 'umd_experiment', 'thesis-grid', '--quick',
           '--duration', str(args.duration), '--estimator', args.estimator, '--no-figures',
           '--no-crlb', '--no-progress', '--chunk-cells', '1', '--out', str(out), *extra]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / 'results.json').read_text())


def _hours(s: float) -> str:
    return f'{s / 3600:8.2f} h' if s >= 3600 else f'{s / 60:8.1f} min'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=32.0)
    ap.add_argument('--estimator', default='thesis')
    ap.add_argument('--scheduler', default=None)
    ap.add_argument('--runs', type=int, default=10000)
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix='umd_bench_cluster_'))
    local = _run(tmp / 'local', args, '--jobs', '1')
    n = len({r['cell'] for r in local['rows']})
    cpu = float(local['timing']['cpu_s'])
    per_cell = cpu / n
    print(f'load average {os.getloadavg()[0]:.2f}; {n} cells x {args.duration:g} s simulated, '
          f'estimator {args.estimator}')
    print(f'local --jobs 1: wall {local["timing"]["wall_s"]:.1f} s, CPU {cpu:.1f} s = '
          f'{per_cell:.2f} CPU s per cell = {1.0 / per_cell:.3f} cells per CPU second '
          f'({args.duration / per_cell:.1f} x real time per core)')
    eff = 1.0
    if args.scheduler:
        from distributed import Client
        c = Client(args.scheduler, timeout=30)
        threads = sum(c.nthreads().values())
        c.close()
        remote = _run(tmp / 'dask', args, '--scheduler', args.scheduler)
        wall = float(remote['timing']['wall_s'])
        rcpu = float(remote['timing']['cpu_s'])
        eff = rcpu / (wall * threads)
        print(f'dask ({threads} worker threads): wall {wall:.1f} s, CPU {rcpu:.1f} s, '
              f'{n / wall:.3f} cells per wall second, parallel efficiency {eff:.2f}; rows '
              f'equal to local: {remote["rows"] == local["rows"]}')
    print(f'projected wall time of {args.runs} cells of {args.duration:g} s '
          f'(efficiency {eff:.2f}):')
    for cores in (1, 2, 8, 32, 128):
        print(f'  {cores:4d} cores {_hours(args.runs * per_cell / (cores * eff))}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
