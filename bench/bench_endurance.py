"""Endurance benchmark: the full graph at 500 Hz in separate processes for ``--minutes``.

Not a unit test (pytest does not collect ``bench_*.py``). It starts rpm_observer,
umd_localizer, umd_controller and then rpm_sim as their own OS processes, drives the loop with a
goal that alternates between +-``--amplitude`` every ``--period`` s, and a monitor in this
process listens to the contract topics. At the end it prints:

* messages lost per topic, counted by stamp at the monitor: joint states missing from the stamp
  sequence (minus the samples the simulator itself reports it skipped when it fell behind real
  time), joint states without their torque, torques without their estimate (minus the
  localizer's warm-up), and the controller's command count;
* resident memory (VmRSS from /proc/<pid>/status) per node after the warm-up and at the end,
  sampled every minute, and each node's CPU use;
* the latency from a joint state's stamp to the arrival of the estimate with that stamp (p50, p99,
  max), and to its torque.

Run: ``.venv/bin/python bench/bench_endurance.py --minutes 10`` (``--json`` for JSON). Uses
ROS_DOMAIN_ID from the environment (default 30) and LOCALHOST discovery.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

NODES = ('rpm_observer', 'umd_localizer', 'umd_controller', 'rpm_sim')
WINDOW = 5000          # samples (10 s at 500 Hz) a stamp waits for its torque / estimate
BIN = Path(sys.executable).parent


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    try:
        f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


class Matcher:
    """Pairs stamps seen on two topics, in either arrival order, within a window."""

    def __init__(self) -> None:
        self.pending: tuple[OrderedDict[int, None], OrderedDict[int, None]] = (
            OrderedDict(), OrderedDict())
        self.only = [0, 0]        # stamps seen on one side only (evicted unmatched)
        self.matched = 0

    def add(self, side: int, ns: int) -> None:
        other = self.pending[1 - side]
        if ns in other:
            del other[ns]
            self.matched += 1
            return
        mine = self.pending[side]
        mine[ns] = None
        while len(mine) > WINDOW:
            mine.popitem(last=False)
            self.only[side] += 1

    def flush(self, newest_ns: int, keep_s: float = 1.0) -> None:
        """End of run: pending stamps older than ``keep_s`` before the newest are unmatched."""
        for side in (0, 1):
            self.only[side] += sum(1 for k in self.pending[side]
                                   if k < newest_ns - keep_s * 1e9)


class Monitor:
    """Stamp bookkeeping of the graph's topics (rclpy objects are created in :func:`run`)."""

    def __init__(self, h: float) -> None:
        self.h = h
        self.counts = {'rpm/joint_states': 0, 'rpm/disturbance_torque': 0,
                       'umd/pose_estimate': 0, 'rpm/velocity_command': 0, '/diagnostics': 0}
        self.js_last: int | None = None
        self.js_missing = 0          # stamps absent from the joint-state sequence
        self.js_tq = Matcher()       # joint state (0) <-> torque (1)
        self.tq_est = Matcher()      # torque (0) <-> estimate (1)
        self.nonfinite = 0
        self.lat_est: list[float] = []
        self.lat_tq: list[float] = []
        self.diag: dict[str, dict[str, str]] = {}
        self.recording = False
        self.rec_counts = {'rpm/joint_states': 0, 'rpm/disturbance_torque': 0,
                           'umd/pose_estimate': 0}

    def on_js(self, msg: Any) -> None:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.counts['rpm/joint_states'] += 1
        if not self.recording:
            return
        if self.js_last is not None:
            k = round((ns - self.js_last) * 1e-9 / self.h)
            if k > 1:
                self.js_missing += k - 1
        self.js_last = ns
        self.rec_counts['rpm/joint_states'] += 1
        self.js_tq.add(0, ns)

    def on_torque(self, msg: Any) -> None:
        now = time.time_ns()
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.counts['rpm/disturbance_torque'] += 1
        if not math.isfinite(msg.wrench.torque.x):
            self.nonfinite += 1
        if not self.recording:
            return
        self.lat_tq.append((now - ns) * 1e-9)
        self.rec_counts['rpm/disturbance_torque'] += 1
        self.js_tq.add(1, ns)
        self.tq_est.add(0, ns)

    def on_est(self, msg: Any) -> None:
        now = time.time_ns()
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.counts['umd/pose_estimate'] += 1
        p = msg.pose.pose.position
        if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
            self.nonfinite += 1
        if not self.recording:
            return
        self.lat_est.append((now - ns) * 1e-9)
        self.rec_counts['umd/pose_estimate'] += 1
        self.tq_est.add(1, ns)

    def on_cmd(self, msg: Any) -> None:
        self.counts['rpm/velocity_command'] += 1
        if not all(math.isfinite(v) for v in msg.data):
            self.nonfinite += 1

    def on_diag(self, msg: Any) -> None:
        self.counts['/diagnostics'] += 1
        for st in msg.status:
            vals = {kv.key: kv.value for kv in st.values}
            vals['_message'] = st.message
            self.diag[st.name.lstrip('/')] = vals

    def flush(self) -> None:
        newest = self.js_last or 0
        self.js_tq.flush(newest)
        self.tq_est.flush(newest)


def _pct(a: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(a), q)) if a else None


def run(args: argparse.Namespace) -> dict[str, Any]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped, WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import goal_msg
    from msg_defs.ros_io import PUB_QOS, SUB_QOS

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.setdefault('ROS_DOMAIN_ID', '30')
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    logdir = Path(tempfile.mkdtemp(prefix='umd_endurance_'))
    kids: dict[str, subprocess.Popen[bytes]] = {}

    def spawn(name: str) -> None:
        exe = BIN / name
        log = open(logdir / f'{name}.log', 'wb')  # noqa: SIM115
        kids[name] = subprocess.Popen([str(exe) if exe.exists() else name, *args.ros_args],
                                      stdout=log, stderr=subprocess.STDOUT, env=env)

    rclpy.init()
    node = rclpy.create_node('umd_endurance_monitor')
    mon = Monitor(1.0 / args.rate)
    node.create_subscription(JointState, 'rpm/joint_states', mon.on_js, SUB_QOS)
    node.create_subscription(WrenchStamped, 'rpm/disturbance_torque', mon.on_torque, SUB_QOS)
    node.create_subscription(PoseWithCovarianceStamped, 'umd/pose_estimate', mon.on_est,
                             SUB_QOS)
    node.create_subscription(Float64MultiArray, 'rpm/velocity_command', mon.on_cmd, SUB_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', mon.on_diag, SUB_QOS)
    goal_pub = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    try:
        from rclpy.experimental.events_executor import EventsExecutor
        ex: Any = EventsExecutor()
    except ImportError:  # pragma: no cover
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    rss: dict[str, list[tuple[float, int | None]]] = {n: [] for n in NODES}
    cpu0: dict[str, float | None] = {}
    result: dict[str, Any] = {'minutes': args.minutes, 'rate_hz': args.rate, 'logs': str(logdir)}
    try:
        for n in NODES[:-1]:
            spawn(n)
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not {'rpm_observer', 'umd_localizer',
                                              'umd_controller'} <= set(node.get_node_names()):
            spin(0.2)
        spawn('rpm_sim')
        t_goal = time.monotonic()
        sign = 1.0

        def drive(seconds: float) -> None:
            nonlocal sign, t_goal
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                if time.monotonic() - t_goal > args.period:
                    sign, t_goal = -sign, time.monotonic()
                goal_pub.publish(goal_msg(node.get_clock().now().nanoseconds,
                                          [0.0, sign * args.amplitude, -args.gap]))
                spin(min(1.0, max(end - time.monotonic(), 0.0)))

        drive(args.warmup)
        skipped0 = int(mon.diag.get('rpm_sim', {}).get('skipped_samples', 0))
        mon.recording = True
        t0 = time.monotonic()
        for n, p in kids.items():
            rss[n].append((0.0, rss_kb(p.pid)))
            cpu0[n] = cpu_s(p.pid)
        total = args.minutes * 60.0
        while (el := time.monotonic() - t0) < total:
            drive(min(60.0, total - el))
            el = time.monotonic() - t0
            for n, p in kids.items():
                rss[n].append((el, rss_kb(p.pid)))
            dead = [n for n, p in kids.items() if p.poll() is not None]
            if dead:
                result['died'] = dead
                break
            if not args.quiet:
                print(f'  {el / 60:5.1f} min: js {mon.counts["rpm/joint_states"]}, est '
                      f'{mon.counts["umd/pose_estimate"]}, est p99 so far '
                      f'{(_pct(mon.lat_est, 99) or 0) * 1e3:.1f} ms', file=sys.stderr)
        wall = time.monotonic() - t0
        mon.recording = False
        mon.flush()
        cpu = {n: (None if cpu0.get(n) is None or cpu_s(p.pid) is None
                   else (cpu_s(p.pid) - cpu0[n]) / wall) for n, p in kids.items()}  # type: ignore
        sim = mon.diag.get('rpm_sim', {})
        loc = mon.diag.get('umd_localizer', {})
        skipped = int(sim.get('skipped_samples', 0)) - skipped0
        result.update({
            'wall_s': wall,
            'counts': mon.counts, 'recorded_counts': mon.rec_counts,
            'matched': {'js_torque': mon.js_tq.matched, 'torque_estimate': mon.tq_est.matched},
            'lost': {
                'rpm/joint_states': max(mon.js_missing - skipped, 0),
                'rpm/disturbance_torque': mon.js_tq.only[0],
                'umd/pose_estimate': mon.tq_est.only[0],
            },
            'sim_skipped_samples': skipped, 'sim_backlog_note': sim.get('_message'),
            'js_missing_in_stamps': mon.js_missing,
            'torque_without_js': mon.js_tq.only[1],
            'estimate_without_torque': mon.tq_est.only[1],
            'localizer_invalid_estimates': loc.get('invalid_estimates'),
            'localizer_unmatched': loc.get('unmatched'), 'localizer_gaps': loc.get('gaps'),
            'rejected': {n: d.get('rejected_total') for n, d in mon.diag.items()},
            'nonfinite_published': mon.nonfinite,
            'rss_kb': {n: v for n, v in rss.items()},
            'rss_growth_mb': {n: ((v[-1][1] or 0) - (v[0][1] or 0)) / 1024.0
                              for n, v in rss.items() if v},
            'cpu_fraction': cpu,
            'latency_estimate_s': {'p50': _pct(mon.lat_est, 50), 'p99': _pct(mon.lat_est, 99),
                                   'max': max(mon.lat_est) if mon.lat_est else None,
                                   'n': len(mon.lat_est)},
            'latency_torque_s': {'p50': _pct(mon.lat_tq, 50), 'p99': _pct(mon.lat_tq, 99),
                                 'n': len(mon.lat_tq)},
            'load_average': os.getloadavg(),
        })
    finally:
        for n in reversed(list(kids)):
            p = kids[n]
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for n, p in kids.items():
            try:
                codes[n] = p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = p.wait(5)
        result['exit_codes'] = codes
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return result


def _ms(v: float | None) -> str:
    return 'n/a' if v is None else f'{v * 1e3:.2f} ms'


def format_result(r: dict[str, Any]) -> str:
    lines = [f"endurance: {r['minutes']:g} min requested, {r.get('wall_s', 0) / 60:.2f} min "
             f"recorded at {r['rate_hz']:g} Hz (load average {r.get('load_average')})"]
    if 'died' in r:
        lines.append(f"  NODE(S) DIED: {r['died']} (logs in {r['logs']})")
    lines.append('  messages lost per topic (target 0):')
    for t, n in r.get('lost', {}).items():
        lines.append(f'    {t:26s} {n:8d}   (received while recording '
                     f'{r["recorded_counts"].get(t, 0)}, in all {r["counts"].get(t, 0)})')
    n_cmd = r['counts'].get('rpm/velocity_command')
    lines.append(f"    rpm/velocity_command       received {n_cmd}"
                 f" (one per estimate once a goal is set, plus watchdog commands)")
    lines.append(f"  simulator skipped {r.get('sim_skipped_samples')} samples itself (fell behind "
                 f"real time); stamps missing at the monitor {r.get('js_missing_in_stamps')}; "
                 f"localizer warm-up/invalid {r.get('localizer_invalid_estimates')}, unmatched "
                 f"{r.get('localizer_unmatched')}, gaps {r.get('localizer_gaps')}; at the monitor "
                 f"torques without joint state {r.get('torque_without_js')}, estimates without "
                 f"torque {r.get('estimate_without_torque')}")
    lines.append(f"  rejected per node: {r.get('rejected')}; non-finite published: "
                 f"{r.get('nonfinite_published')}")
    lines.append('  resident memory (VmRSS) per node, start -> end (growth; target < 10 MB), CPU:')
    for n, v in r.get('rss_kb', {}).items():
        if not v:
            continue
        a, b = v[0][1] or 0, v[-1][1] or 0
        c = r.get('cpu_fraction', {}).get(n)
        cpu = 'n/a' if c is None else f'{100 * c:.0f} %'
        lines.append(f'    {n:16s} {a / 1024:7.1f} MB -> {b / 1024:7.1f} MB '
                     f'({(b - a) / 1024:+.1f} MB)   CPU {cpu} of a core')
    le, lt = r.get('latency_estimate_s', {}), r.get('latency_torque_s', {})
    lines.append(f"  latency joint-state stamp -> estimate: p50 {_ms(le.get('p50'))}, p99 "
                 f"{_ms(le.get('p99'))}, max {_ms(le.get('max'))} (n={le.get('n')})")
    lines.append(f"  latency joint-state stamp -> torque:   p50 {_ms(lt.get('p50'))}, p99 "
                 f"{_ms(lt.get('p99'))} (n={lt.get('n')})")
    lines.append(f"  exit codes: {r.get('exit_codes')}; logs in {r['logs']}")
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros = argv[:i], argv[i:]
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--warmup', type=float, default=10.0, help='s before recording starts')
    ap.add_argument('--rate', type=float, default=500.0, help="the simulator's sample_rate")
    ap.add_argument('--amplitude', type=float, default=0.02, help='goal +-p_y (m)')
    ap.add_argument('--period', type=float, default=30.0, help='s between goal flips')
    ap.add_argument('--gap', type=float, default=0.12)
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--quiet', action='store_true')
    args = ap.parse_args(argv)
    args.ros_args = ros
    r = run(args)
    print(json.dumps(r, indent=1, default=str) if args.json else format_result(r))
    return 1 if 'died' in r else 0


if __name__ == '__main__':
    sys.exit(main())
