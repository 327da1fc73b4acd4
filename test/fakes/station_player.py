"""``python test/fakes/station_player.py``: umd_graph's scenario player and monitor, alone.

The multi-host tests run the nodes on their own (namespaced) hosts; this process plays a
scenario into the graph exactly as ``umd_graph`` does (:class:`umd_run.graph.ScenarioNode`, on
the simulator's time axis from :class:`umd_run.graph.MonitorNode`) and, when the scenario is
done, prints the monitor's summary as one JSON line. While it runs it rewrites ``--status``
with ``{"t": sim time s, "closed": bool, "done": bool}`` so the test can time its actions.

Options: ``--open-loop S --hold S --flips A,B --goal-offset M --gap M --start M`` (the Scenario
fields), ``--timeout S`` (wall-clock limit; exit 1 when reached), ``--sample-rate HZ``.
Not an entry point.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException

from msg_defs.dds import use_dds_profile
from msg_defs.ros_io import make_executor
from umd_run.graph import MonitorNode, ScenarioNode, summarise
from umd_run.scenarios import Scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--open-loop', type=float, default=8.0)
    ap.add_argument('--hold', type=float, default=17.0)
    ap.add_argument('--flips', default='2,6')
    ap.add_argument('--goal-offset', type=float, default=0.02)
    ap.add_argument('--gap', type=float, default=0.12)
    ap.add_argument('--start', type=float, default=0.0)
    ap.add_argument('--sample-rate', type=float, default=500.0)
    ap.add_argument('--timeout', type=float, default=120.0)
    ap.add_argument('--status', type=Path, default=None)
    args, ros = ap.parse_known_args(argv)
    a, b = (float(v) for v in args.flips.split(','))
    scen = Scenario('station', gap=args.gap, start=args.start, belief_start=0.0,
                    open_loop=args.open_loop,
                    flips=(a, b), goal_offset=args.goal_offset, hold=args.hold)
    use_dds_profile()
    rclpy.init(args=['station_player', *ros])
    code = 0
    try:
        mon = MonitorNode(scen)
        player = ScenarioNode(scen, goal_z=-args.gap)
        mon.time_listeners.append(player.on_time)
        ex = make_executor('events')
        ex.add_node(mon)
        ex.add_node(player)
        t0 = time.monotonic()
        last_status = 0.0
        while rclpy.ok() and not player.done:
            ex.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            if args.status is not None and now - last_status > 0.1:
                last_status = now
                tmp = args.status.with_suffix('.tmp')
                tmp.write_text(json.dumps({'t': player.t, 'closed': player.closed,
                                           'done': player.done}))
                tmp.replace(args.status)
            if now - t0 > args.timeout:
                print(f'station_player: timeout at sim time {player.t:.2f} s', file=sys.stderr)
                code = 1
                break
        summary = summarise(mon, mode='station', wall_s=time.monotonic() - t0,
                            sample_rate=args.sample_rate)
        print(json.dumps(summary), flush=True)
        if args.status is not None:
            args.status.write_text(json.dumps({'t': player.t, 'closed': player.closed,
                                               'done': True}))
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
