"""The cost of ``umd_foxglove`` at 500 Hz input: CPU per joint-state sample, and the graph's
rate with it on, against the graph without it in the same run.

Runs ``umd_graph --scenario short --json`` three times: without ``--foxglove``; with it and
no viewer; with it and a WebSocket viewer (``websockets``, ``foxglove.sdk.v1``) subscribed to
every advertised channel, counting what it receives, as a Foxglove app showing every topic
would.
Prints both summaries' rate and CPU figures and the ratios. Not a test: the figures depend on
the machine's load. Run it inside a private network namespace:

    unshare -n sh -c 'ip link set lo up; .venv/bin/python bench/bench_foxglove.py'
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent


def _viewer(port: int, stop: threading.Event, counts: dict[str, int]) -> None:
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    ws = None
    while not stop.is_set() and ws is None:
        try:
            ws = connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                         max_size=None)
        except OSError:
            time.sleep(0.2)
    if ws is None:
        return
    topic_of: dict[int, str] = {}
    sid = 0
    try:
        while not stop.is_set():
            try:
                m = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:
                return
            if isinstance(m, str):
                d = json.loads(m)
                if d.get('op') == 'advertise':
                    subs = []
                    for c in d['channels']:
                        sid += 1
                        topic_of[sid] = c['topic']
                        subs.append({'id': sid, 'channelId': c['id']})
                    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
            elif m[0] == 0x01:
                s = struct.unpack_from('<I', m, 1)[0]
                counts[topic_of.get(s, '?')] = counts.get(topic_of.get(s, '?'), 0) + 1
    finally:
        ws.close()


def _run(extra: list[str], port: int | None) -> tuple[dict[str, Any], dict[str, int]]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(60 + os.getpid() % 30))
    stop = threading.Event()
    counts: dict[str, int] = {}
    th = None
    if port is not None:
        th = threading.Thread(target=_viewer, args=(port, stop, counts), daemon=True)
        th.start()
    r = subprocess.run([str(BIN / 'umd_graph'), '--scenario', 'short', '--json', *extra],
                       capture_output=True, text=True, env=env)
    stop.set()
    if th is not None:
        th.join(5)
    if r.returncode != 0:
        sys.exit(f'umd_graph failed: {r.stderr[-2000:]}')
    return json.loads(r.stdout[r.stdout.index('{'):]), counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--port', type=int, default=18765)
    args = ap.parse_args()
    fox_args = ['--foxglove', '--ros-args', '-p', f'port:={args.port}']
    base, _ = _run([], None)
    idle, _ = _run(fox_args, None)
    fox, counts = _run(fox_args, args.port)
    n = fox['counts']['rpm/joint_states']
    print('umd_graph --scenario short, in-process; the same machine, one run after the other')
    for name, s in (('without umd_foxglove', base), ('umd_foxglove, no viewer', idle),
                    ('umd_foxglove + viewer', fox)):
        cpu = (s.get('child_cpu_per_sample_ms') or {}).get('umd_foxglove')
        extra = '' if cpu is None else (
            f'; umd_foxglove {cpu:.3f} ms per sample = {cpu / base["cpu_per_sample_ms"]:.2f} x '
            f'the graph process without it')
        print(f'  {name:24s} joint-state rate {100 * s["rate_ratio"]:5.1f} % of '
              f'{s["sample_rate"]:.0f} Hz (x{s["rate_ratio"] / base["rate_ratio"]:.3f}); graph '
              f'process {s["cpu_per_sample_ms"]:.3f} ms CPU per sample{extra}')
    print(f'  the viewer received {sum(counts.values())} messages for {n} joint states: '
          + ', '.join(f'{k} {v}' for k, v in sorted(counts.items())))


if __name__ == '__main__':
    main()
