"""``umd_bag_info BAG``: topics, types, counts, duration and rates, like ``ros2 bag info``.

No rclpy. Counts and rates come from reading every message's log time (not only from
``metadata.yaml``), so a damaged bag is detected here too. ``--salvage`` reports what can be
recovered from a damaged MCAP bag and, with ``--repair OUT``, writes the recovered messages
into a new, finalised bag.
"""
from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from msg_defs.errors import BagError

from bags.reader import Bag, check_contract, open_bag

__all__ = ['bag_summary', 'format_summary', 'repair', 'main']


def bag_summary(bag: Bag) -> dict[str, Any]:
    """Plain-data description of ``bag``; rates are count / span of log times (Hz)."""
    times: dict[str, list[int]] = {name: [] for name in bag.topics}
    for m in bag.messages():
        times[m.topic].append(m.log_ns)
    topics = []
    for name, t in bag.topics.items():
        ts = np.asarray(times[name], dtype=np.int64)
        n = int(ts.size)
        span = float(ts[-1] - ts[0]) * 1e-9 if n > 1 else 0.0
        topics.append({
            'name': name, 'type': t.msgtype, 'count': n,
            'rate_hz': (n - 1) / span if span > 0 else 0.0,
            'max_gap_s': float(np.max(np.diff(ts))) * 1e-9 if n > 1 else 0.0,
            'metadata_count': t.count,
            'offered_qos': [q.reliability.name.lower() + '/' + q.durability.name.lower()
                            for q in t.qos],
        })
    all_t = [x for v in times.values() for x in v]
    start = min(all_t) if all_t else 0
    end = max(all_t) if all_t else 0
    size = sum(f.stat().st_size for f in bag.files if f.exists())
    out: dict[str, Any] = {
        'path': str(bag.path), 'files': [f.name for f in bag.files], 'size_bytes': size,
        'storage': bag.storage, 'messages': len(all_t), 'start_ns': start, 'end_ns': end,
        'duration_s': (end - start) * 1e-9, 'topics': topics,
    }
    if bag.salvage is not None:
        out['salvage'] = {'summary': bag.salvage.summary(), 'problems': list(bag.salvage.problems),
                          'chunks_ok': bag.salvage.chunks_ok,
                          'chunks_bad': bag.salvage.chunks_bad}
    try:
        check_contract(bag)
        out['contract'] = 'ok'
    except BagError as exc:
        out['contract'] = str(exc)
    return out


def _when(ns: int) -> str:
    d = datetime.fromtimestamp(ns * 1e-9, tz=timezone.utc)
    return f'{d:%b %d %Y %H:%M:%S.%f} UTC ({ns * 1e-9:.9f})'


def format_summary(s: dict[str, Any]) -> str:
    """The ``ros2 bag info`` layout."""
    lines = [
        f'Files:             {", ".join(s["files"])}',
        f'Bag size:          {s["size_bytes"] / 1024:.1f} KiB',
        f'Storage id:        {s["storage"]}',
        f'Duration:          {s["duration_s"]:.9f}s',
        f'Start:             {_when(s["start_ns"])}',
        f'End:               {_when(s["end_ns"])}',
        f'Messages:          {s["messages"]}',
    ]
    w = max((len(t['name']) for t in s['topics']), default=0)
    wt = max((len(t['type']) for t in s['topics']), default=0)
    for i, t in enumerate(s['topics']):
        head = 'Topic information: ' if i == 0 else ' ' * 19
        lines.append(f'{head}Topic: {t["name"]:<{w}} | Type: {t["type"]:<{wt}} | '
                     f'Count: {t["count"]:>7} | Rate: {t["rate_hz"]:9.2f} Hz | '
                     f'Serialization Format: cdr')
    if not s['topics']:
        lines.append('Topic information: ')
    if s.get('contract') != 'ok':
        lines.append(f'WARNING: {s["contract"]}')
    if 'salvage' in s:
        lines.append(f'SALVAGED: {s["salvage"]["summary"]}')
        lines += [f'  problem: {p}' for p in s['salvage']['problems']]
    return '\n'.join(lines)


def repair(bag: Bag, out: str | Path, *, overwrite: bool = False) -> int:
    """Copy every readable message of ``bag`` into a new finalised bag; returns the count."""
    from bags.writer import BagWriter

    n = 0
    with BagWriter(out, overwrite=overwrite, chunk_seconds=0.0) as w:
        if bag.salvage is not None:   # the output says it is partial
            w._w.set_custom_data('umd_bag_info.salvaged_from', str(bag.path))
            w._w.set_custom_data('umd_bag_info.salvage', bag.salvage.summary())
        handles = {name: w.add_topic(name, t.msgtype, qos=t.qos, msgdef=t.msgdef or None,
                                     digest=t.digest or None)
                   for name, t in bag.topics.items() if t.msgtype}
        for m in bag.messages():
            w.write(handles[m.topic], m.log_ns, m.data)
            n += 1
    return n


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog='umd_bag_info', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='bag directory, .mcap or .db3 file')
    ap.add_argument('--json', action='store_true', help='print the summary as JSON')
    ap.add_argument('--salvage', action='store_true',
                    help='read a damaged MCAP bag chunk by chunk, keeping every intact chunk')
    ap.add_argument('--repair', metavar='OUT', default=None,
                    help='with --salvage: write the recovered messages to a new bag OUT')
    ap.add_argument('--overwrite', action='store_true', help='replace an existing OUT')
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.repair and not args.salvage:
            msg = '--repair needs --salvage'
            raise BagError(msg)
        with open_bag(args.bag, salvage=args.salvage) as bag:
            s = bag_summary(bag)
            if args.repair:
                s['repaired'] = {'out': args.repair,
                                 'messages': repair(bag, args.repair, overwrite=args.overwrite)}
    except BagError as exc:
        print(f'umd_bag_info: error: {exc}', file=sys.stderr)
        sys.exit(2)
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(format_summary(s))
        if 'repaired' in s:
            print(f'Repaired bag:      {s["repaired"]["out"]} '
                  f'({s["repaired"]["messages"]} messages)')
    if 'salvage' in s:
        print(f'umd_bag_info: warning: {s["salvage"]["summary"]}', file=sys.stderr)
