"""Benchmarks of the bag tools (prints counts and ratios; asserts nothing).

``python bench/bench_record.py`` (``make bench`` runs it):

1. records ``rpm/joint_states`` published at ``--rate`` Hz (1 kHz) for ``--seconds`` (60 s) by
   ``test/fakes/testpub.py`` and prints published / recorded / lost / duplicated counts and whether
   the recorded stamps are complete and in order;
2. re-estimates synthetic 500 Hz bags of ``--reestimate-seconds`` (60 s and 600 s) with each
   estimator, by whole ``umd_reestimate`` commands (best of 3), and prints the real-time
   factors, the fixed cost per command and the rate after it (the issue asks for >= 50x);
   then the bag side alone (an estimator that costs nothing, in this process).

ROS processes get ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_DOMAIN_ID`` from the
environment (default: derived from the pid, as the tests do).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
FAKES = REPO / 'test' / 'fakes'
sys.path.insert(0, str(FAKES))
from synthetic_bag import synthetic_bag  # noqa: E402  (a test fake, shared with the tests)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    env['PYTHONUNBUFFERED'] = '1'
    return env


def bench_record(rate: float, seconds: float, tmp: Path) -> None:
    from bags.messages import stamp_ns_of
    from bags.reader import open_bag

    bag = tmp / 'rec'
    count = int(round(rate * seconds))
    env = _env()
    rec = subprocess.Popen([str(BIN / 'umd_bag_record'), str(bag), '--topics',
                            'rpm/joint_states'], env=env, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    pub = subprocess.run([sys.executable, str(FAKES / 'testpub.py'), '--rate', str(rate),
                          '--count', str(count), '--subscribers', '1', '--wait', '60',
                          '--wait-for-node', 'umd_bag_recorder'], env=env,
                         capture_output=True, text=True)
    wall = time.monotonic() - t0
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    _, rec_err = rec.communicate(timeout=60)
    m = re.search(r'published (\d+)(?: late_by_s ([-\d.]+))?', pub.stdout)
    published = int(m.group(1)) if m else -1
    late = float(m.group(2)) if m and m.group(2) else math.nan
    with open_bag(bag) as b:
        msgs = list(b.messages())
        stamps = [stamp_ns_of(b.decode(x)) for x in msgs]
        span = (msgs[-1].log_ns - msgs[0].log_ns) * 1e-9 if len(msgs) > 1 else 0.0
    t_first = 1000 * 10**9
    period = 1e9 / rate
    expected = [t_first + round(k * period) for k in range(published)]
    got = set(stamps)
    lost = sum(1 for s in expected if s not in got)
    dup = len(stamps) - len(got)
    in_order = stamps == sorted(stamps)
    print(f'record {rate:g} Hz x {seconds:g} s: published {published}, recorded {len(stamps)}, '
          f'lost {lost}, duplicated {dup}, in order {in_order}; publisher late by {late:.2f} s '
          f'(achieved {published / max(span, 1e-9):.0f} Hz over {span:.1f} s of log time), '
          f'wall {wall:.1f} s; recorder exit {rec.returncode}')
    if rec.returncode != 0:
        print(rec_err[-2000:])


def bench_reestimate(durations: list[float], tmp: Path, runs: int = 3) -> None:
    """Whole ``umd_reestimate`` commands, each estimator in its own process as a user runs
    it, ``runs`` times per bag (the first run after an install or a kernel change also
    compiles the kernel, once). The wall time of the whole command includes Python's start-up,
    the imports, numba's initialisation and the Jazzy typestore (a fixed cost per process), so
    two bag lengths give both the fixed cost and the rate per second of bag."""
    from bags.reestimate import reestimate, settings_from_file
    from umd_localizer.registry import ESTIMATORS

    names = sorted(ESTIMATORS)
    best: dict[tuple[str, float, str], float] = {}
    kinds = ('joint states only', 'recorded graph, 5 topics')
    for seconds, kind in [(s_, k_) for k_ in kinds for s_ in durations]:
        bag = tmp / f're_in_{seconds:g}_{kinds.index(kind)}'
        synthetic_bag(bag, seconds, graph=kind != kinds[0])
        for name in names:
            walls: list[float] = []
            inside: list[float] = []
            cores: list[float] = []
            for i in range(runs):
                out = tmp / f're_out_{name}_{seconds:g}_{i}'
                t0 = time.monotonic()
                r = subprocess.run([str(BIN / 'umd_reestimate'), str(bag), '--out', str(out),
                                    '--json', '--estimator', name], capture_output=True,
                                   text=True)
                walls.append(time.monotonic() - t0)
                if r.returncode != 0:
                    print(f'reestimate {name}: exit {r.returncode}: {r.stderr[-500:]}')
                    return
                tm = json.loads(r.stdout)['timing']
                inside.append(tm['total_s'])
                cores.append(tm['compute_s'])
                shutil.rmtree(out, ignore_errors=True)
            best[(name, seconds, kind)] = min(walls)
            print(f'reestimate {seconds:g} s at 500 Hz ({kind}), estimator {name}: whole command '
                  f'{seconds / min(walls):.1f}x real time (best of {runs}: {min(walls):.2f} s; '
                  f'runs {", ".join(f"{x:.2f}" for x in walls)} s); inside the command '
                  f'{seconds / min(inside):.1f}x ({min(inside):.2f} s); observer + localizer '
                  f'cores {seconds / min(cores):.0f}x ({min(cores):.2f} s)')
    if len(durations) >= 2:
        lo, hi = min(durations), max(durations)
        for name, kind in [(n_, k_) for k_ in kinds for n_ in names]:
            w_lo, w_hi = best[(name, lo, kind)], best[(name, hi, kind)]
            rate = (hi - lo) / max(w_hi - w_lo, 1e-9)
            fixed = w_lo - lo / rate
            need = fixed / (1.0 / 50.0 - 1.0 / rate) if rate > 50.0 else math.inf
            print(f'reestimate ({kind}), estimator {name}: {rate:.0f} s of bag per second '
                  f'after a fixed {fixed:.2f} s per command; >= 50x real time for bags of '
                  f'>= {need:.0f} s')
    bag = tmp / f're_in_{durations[0]:g}_0'
    seconds = durations[0]
    # the bag side alone: the same run with an estimator that costs nothing
    from umd_localizer.base import LocalizerOutput
    from umd_localizer.registry import register

    @register('_bench_null')
    class _Null:
        name = '_bench_null'

        def __init__(self, params: list[object], **_: object) -> None:
            self.n = len(params)
            self._out = LocalizerOutput(p=np.zeros((self.n, 3)), cov=np.zeros((self.n, 3, 3)),
                                        coupled=np.ones(self.n, bool),
                                        valid=np.ones(self.n, bool))

        def notify_gap(self, mask: object, seconds: float) -> None:
            pass

        def update(self, theta: object, omega: object, torque: object) -> LocalizerOutput:
            return self._out

    s = reestimate(bag, tmp / 're_out_null', settings=settings_from_file(None, '_bench_null'))
    tm = s['timing']
    print(f'reestimate {seconds:g} s at 500 Hz, zero-cost estimator (bag I/O + DOB + loop): '
          f'{tm["speed_x_total"]:.1f}x real time by wall clock, {tm["speed_x_cpu"]:.1f}x by '
          f'CPU time')


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog='python bench/bench_record.py', description=__doc__)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--reestimate-seconds', type=float, nargs='+', default=[60.0, 600.0],
                    help='bag lengths (s); two or more also give the fixed cost and the rate')
    ap.add_argument('--skip-record', action='store_true')
    ap.add_argument('--skip-reestimate', action='store_true')
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='umd_bench_bags_') as d:
        if not args.skip_record:
            bench_record(args.rate, args.seconds, Path(d))
        if not args.skip_reestimate:
            bench_reestimate(args.reestimate_seconds, Path(d))


if __name__ == '__main__':
    main()
