"""``umd_graph``: the whole graph on a named scenario, in one process or as four processes.

In-process (default) the four nodes, a scenario player and a monitor share one
SingleThreadedExecutor. With ``--processes`` the four nodes run as their own OS processes (their
entry points, configured by a temporary parameter file) and the player and monitor run here.

The player publishes the scenario's open-loop commands on ``rpm/velocity_command`` (at
:data:`COMMAND_RATE` Hz and at every change), then the goal on ``umd/goal`` once per second. Its
time axis is the simulator's: the stamps of ``rpm/joint_states`` relative to the first one.
The monitor listens to every contract topic and summarises the run (see :func:`summarise`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt8

from msg_defs import convert, ros_io
from msg_defs.dds import use_dds_profile
from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams, load_params_file
from msg_defs.ros_io import (DEFAULT_EXECUTOR, EXECUTORS, LATCHED_QOS, PUB_QOS, SUB_QOS,
                             make_executor)
from msg_defs.topics import (CLOCK, DIAGNOSTICS, DISTURBANCE_TORQUE, ESTIMATE_STATE, GOAL,
                             JOINT_STATES, MAGNET_POSE, POSE_ESTIMATE, POSE_TRUE,
                             VELOCITY_COMMAND, EstimateState)
from rpm_observer.node import ObserverNode
from rpm_sim.node import SimNode
from rpm_sim.pacing import Delivery
from umd_controller.node import ControllerNode
from umd_localizer.node import LocalizerNode
from umd_physics.magnet_track import MagnetTrack
from umd_run.scenarios import SCENARIOS, Scenario, get_scenario

__all__ = ['ScenarioNode', 'MonitorNode', 'summarise', 'format_summary', 'main', 'NODE_NAMES']

COMMAND_RATE = 50.0
GOAL_PERIOD = 1.0
NODE_NAMES = ('rpm_observer', 'umd_localizer', 'umd_controller', 'rpm_sim')
_EXECUTABLES = {'rpm_sim': 'rpm_sim', 'rpm_observer': 'rpm_observer',
                'umd_localizer': 'umd_localizer', 'umd_controller': 'umd_controller',
                'umd_foxglove': 'umd_foxglove'}


class ScenarioNode(Node):
    """Plays a :class:`Scenario` into the graph on the simulator's time axis.

    The time comes from :meth:`on_time` (the monitor calls it for every joint state it
    receives), so the player adds no 500 Hz subscription of its own.
    """

    def __init__(self, scenario: Scenario, *, goal_z: float, **kwargs: Any) -> None:
        kwargs.setdefault('start_parameter_services', False)
        super().__init__('umd_scenario', **kwargs)
        self.scenario = scenario
        self.goal_z = goal_z
        self._cmd = self.create_publisher(Float64MultiArray, VELOCITY_COMMAND, PUB_QOS)
        self._goal = self.create_publisher(PointStamped, GOAL, PUB_QOS)
        self.t = 0.0
        self.done = False
        self.closed = False
        self._last_cmd: float | None = None
        self._last_goal_wall = -math.inf
        self.create_timer(1.0 / COMMAND_RATE, self._tick)

    def on_time(self, t: float) -> None:
        """The simulator's time advanced to ``t`` (s)."""
        self.t = t
        if t >= self.scenario.duration:
            self.done = True
        cmd = self.scenario.command(t)
        if cmd is not None and cmd != self._last_cmd:
            self._publish_command(cmd)
        elif cmd is None and not self.closed:
            self._tick()

    def _publish_command(self, cmd: float) -> None:
        self._last_cmd = cmd
        self._cmd.publish(convert.velocity_command_msg(cmd))

    def _tick(self) -> None:
        cmd = self.scenario.command(self.t)
        if cmd is not None:
            self._publish_command(cmd)
            return
        goal = self.scenario.goal
        if goal is None:
            if not self.closed:
                self.closed = True
                self._cmd.publish(convert.velocity_command_msg(0.0))
            return
        self.closed = True
        now = time.monotonic()
        if now - self._last_goal_wall >= GOAL_PERIOD:
            self._last_goal_wall = now
            self._goal.publish(convert.goal_msg(self.get_clock().now().nanoseconds,
                                                (0.0, goal, self.goal_z)))


class _Stats:
    """Running mean/std/max of |error|."""

    def __init__(self) -> None:
        self.n = 0
        self.s = 0.0
        self.s2 = 0.0
        self.max = 0.0

    def add(self, e: float) -> None:
        a = abs(e)
        self.n += 1
        self.s += a
        self.s2 += a * a
        self.max = max(self.max, a)

    def as_dict(self) -> dict[str, Any]:
        if self.n == 0:
            return {'n': 0, 'mean': None, 'std': None, 'max': None}
        mean = self.s / self.n
        var = max(self.s2 / self.n - mean * mean, 0.0)
        return {'n': self.n, 'mean': mean, 'std': math.sqrt(var), 'max': self.max}


class MonitorNode(Node):
    """Listens to every contract topic and gathers what :func:`summarise` reports."""

    TOPICS = (JOINT_STATES, VELOCITY_COMMAND, DISTURBANCE_TORQUE, POSE_ESTIMATE, POSE_TRUE, GOAL,
              CLOCK, DIAGNOSTICS)

    def __init__(self, scenario: Scenario, **kwargs: Any) -> None:
        kwargs.setdefault('start_parameter_services', False)
        super().__init__('umd_monitor', **kwargs)
        self.time_listeners: list[Callable[[float], None]] = []
        self.h = 0.0
        self.scenario = scenario
        self.counts = {t: 0 for t in self.TOPICS}
        self.first_js: int | None = None
        self.last_js: int | None = None
        self.first_js_wall = 0.0
        self.last_js_wall = 0.0
        self.js_stamps: list[int] = []
        self._js_wall: OrderedDict[int, float] = OrderedDict()
        self._truth: OrderedDict[int, tuple[float, float]] = OrderedDict()
        self.latency: list[float] = []
        self.err_open = _Stats()
        self.err_all = _Stats()
        self.err_z = _Stats()
        # dead reckoning from the localizer's prior centre, on the same samples: the baseline
        self.dr_open = _Stats()
        self.dr_all = _Stats()
        self._slip = float(scenario.params.get('slip_factor', PhysicalParams().slip_factor))
        self._theta0: float | None = None
        self._dr: OrderedDict[int, float] = OrderedDict()
        # after the localizer first says COUPLED (acquired): the figures a controller acts on
        self.acquired_ns: int | None = None
        self.err_acq = _Stats()
        self.err_open_acq = _Stats()
        self.nan_published = 0
        self.final_true: tuple[float, float] | None = None
        self.goal_y: float | None = None
        self.diag: dict[str, dict[str, Any]] = {}
        self.t_final_window: list[float] = []
        self.undecodable = 0
        #: a carried magnet (``rpm/pose``; none: fixed at the origin): the truth and the
        #: estimate are relative to it, the goal and dead reckoning in world
        self.magnet = MagnetTrack()
        self.magnet_y: float | None = None
        sub = self.create_subscription
        # the data topics raw, read as the nodes read them (msg_defs.ros_io.raw_*)
        for msg_type, topic, fn in (
                (JointState, JOINT_STATES, self._on_js),
                (Float64MultiArray, VELOCITY_COMMAND, self._on_cmd),
                (WrenchStamped, DISTURBANCE_TORQUE, self._on_torque),
                (PoseWithCovarianceStamped, POSE_ESTIMATE, self._on_est),
                (PoseStamped, POSE_TRUE, self._on_true),
                (PoseStamped, MAGNET_POSE, self._on_magnet)):
            sub(msg_type, topic, fn, SUB_QOS, raw=True)
        sub(PointStamped, GOAL, self._on_goal, SUB_QOS)
        sub(UInt8, ESTIMATE_STATE, self._on_state, LATCHED_QOS)
        sub(Clock, CLOCK, self._on_clock, SUB_QOS)
        sub(DiagnosticArray, DIAGNOSTICS, self._on_diag, SUB_QOS)

    def _read(self, value: Any) -> Any:
        """A raw reader's value, or None (counted) for bytes that are not the topic's type."""
        if isinstance(value, str):
            self.undecodable += 1
            return None
        return value

    def _t(self, ns: int) -> float:
        return 0.0 if self.first_js is None else (ns - self.first_js) * 1e-9

    def _on_js(self, raw: bytes) -> None:
        now = time.monotonic()
        self.counts[JOINT_STATES] += 1
        f = self._read(ros_io.raw_joint_fields(raw))
        if f is None:
            return
        ns, values = f['stamp_ns'], (*f['position'], *f['velocity'], *f['effort'])
        if self.first_js is None:
            self.first_js, self.first_js_wall = ns, now
        elif self.h == 0.0 and ns > self.first_js:
            self.h = (ns - self.first_js) * 1e-9
        self.last_js, self.last_js_wall = ns, now
        self.js_stamps.append(ns)
        t = (ns - self.first_js) * 1e-9 + self.h
        for fn in self.time_listeners:
            fn(t)
        if not all(math.isfinite(v) for v in values):
            self.nan_published += 1
        elif values:
            if self._theta0 is None:
                self._theta0 = values[0]
            self._dr[ns] = self.scenario.prior_centre + self._slip * (values[0] - self._theta0)
            while len(self._dr) > 2000:
                self._dr.popitem(last=False)
        self._js_wall[ns] = now
        while len(self._js_wall) > 2000:
            self._js_wall.popitem(last=False)

    def _on_cmd(self, raw: bytes) -> None:
        self.counts[VELOCITY_COMMAND] += 1
        data = self._read(ros_io.raw_float64_array(raw))
        if data is not None and not all(math.isfinite(v) for v in data):
            self.nan_published += 1

    def _on_torque(self, raw: bytes) -> None:
        self.counts[DISTURBANCE_TORQUE] += 1
        torque = self._read(ros_io.raw_torque(raw))
        if torque is not None and not math.isfinite(torque[1]):
            self.nan_published += 1

    def _on_true(self, raw: bytes) -> None:
        self.counts[POSE_TRUE] += 1
        pose = self._read(ros_io.raw_pose_stamped(raw))
        if pose is None:
            return
        ns, p = pose
        self._truth[ns] = (p[1], p[2])          # relative to the magnet, as the estimate
        while len(self._truth) > 2000:
            self._truth.popitem(last=False)
        m = self.magnet.at(ns)
        self.final_true = (p[1] + m[1], p[2] + m[2])    # in world: the goal's frame
        if self.goal_y is not None and self._t(ns) >= self.scenario.duration - 2.0:
            self.t_final_window.append(abs(self.final_true[0] - self.goal_y))

    def _on_magnet(self, raw: bytes) -> None:
        pose = self._read(ros_io.raw_pose_stamped(raw))
        if pose is not None and self.magnet.push(pose[0], np.asarray(pose[1])) is None:
            self.magnet_y = pose[1][1]

    def _on_est(self, raw: bytes) -> None:
        now = time.monotonic()
        self.counts[POSE_ESTIMATE] += 1
        est = self._read(ros_io.raw_pose_estimate(raw))
        if est is None:
            return
        ns, p, cov = est
        if not (np.isfinite(p).all() and np.isfinite(cov).all()):
            self.nan_published += 1
            return
        t_js = self._js_wall.get(ns)
        if t_js is not None:
            self.latency.append(now - t_js)
        truth = self._truth.get(ns)
        if truth is None:
            return
        e = float(p[1] - truth[0])
        self.err_all.add(e)
        self.err_z.add(float(p[2] - truth[1]))
        dr = self._dr.get(ns)
        if dr is not None:             # dead reckoning is in world, the truth relative
            dr -= self.magnet.at(ns)[1] + truth[0]
            self.dr_all.add(dr)
        acq = self.acquired_ns is not None and ns >= self.acquired_ns
        if acq:
            self.err_acq.add(e)
        if self._t(ns) < self.scenario.open_loop:
            self.err_open.add(e)
            if acq:
                self.err_open_acq.add(e)
            if dr is not None:
                self.dr_open.add(dr)

    def _on_goal(self, msg: PointStamped) -> None:
        self.counts[GOAL] += 1
        self.goal_y = float(msg.point.y)

    def _on_state(self, msg: UInt8) -> None:
        if (self.acquired_ns is None and msg.data == EstimateState.COUPLED
                and self.last_js is not None):
            self.acquired_ns = self.last_js

    def _on_clock(self, msg: Clock) -> None:
        self.counts[CLOCK] += 1

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.counts[DIAGNOSTICS] += 1
        for st in msg.status:
            self.diag[st.name] = {'level': int.from_bytes(bytes(st.level), 'little')
                                  if not isinstance(st.level, int) else st.level,
                                  'message': st.message,
                                  'values': {kv.key: kv.value for kv in st.values}}


def summarise(mon: MonitorNode, *, mode: str, wall_s: float, sample_rate: float
              ) -> dict[str, Any]:
    """The run's figures as a JSON-ready dict (errors in m, rates in Hz, latencies in s)."""
    n_js = mon.counts[JOINT_STATES]
    rate = rate_wall = None
    if n_js > 1 and mon.last_js is not None and mon.first_js is not None:
        span = (mon.last_js - mon.first_js) * 1e-9
        rate = (n_js - 1) / span if span > 0 else None
        wspan = mon.last_js_wall - mon.first_js_wall
        rate_wall = (n_js - 1) / wspan if wspan > 0 else None
    # received / what the driver published (its own backlog drops are the machine's load)
    dl = Delivery.of(mon.js_stamps, 1.0 / sample_rate)
    lat = np.asarray(mon.latency)
    final = None
    if mon.final_true is not None and mon.scenario.goal is not None:
        final = mon.final_true[0] - mon.scenario.goal
    rejected = {name.lstrip('/'): int(d['values'].get('rejected_total', 0))
                for name, d in mon.diag.items()}
    return {
        'scenario': mon.scenario.name, 'mode': mode, 'wall_s': wall_s,
        'sample_rate': sample_rate,
        'joint_state_rate_stamps': rate, 'joint_state_rate_wall': rate_wall,
        'rate_ratio': None if rate is None else rate / sample_rate,
        'joint_state_delivered': dl.delivered, 'sim_backlog_drops': dl.backlog_drops,
        'sim_backlog_missing': dl.backlog_missing,
        'error_open_loop': mon.err_open.as_dict(), 'error_all': mon.err_all.as_dict(),
        'error_z_all': mon.err_z.as_dict(),
        'acquired_after_s': None if mon.acquired_ns is None or mon.first_js is None else
        (mon.acquired_ns - mon.first_js) * 1e-9,
        'error_after_acquired': mon.err_acq.as_dict(),
        'error_open_loop_after_acquired': mon.err_open_acq.as_dict(),
        'deadreckoning_open_loop': mon.dr_open.as_dict(),
        'deadreckoning_all': mon.dr_all.as_dict(),
        'prior_centre': mon.scenario.prior_centre, 'true_start': mon.scenario.start,
        'goal_y': mon.scenario.goal,
        'final_true_y': None if mon.final_true is None else mon.final_true[0],
        'final_magnet_y': mon.magnet_y,
        'final_error': final,
        'final_window_max_error': max(mon.t_final_window) if mon.t_final_window else None,
        'latency_p50': float(np.percentile(lat, 50)) if lat.size else None,
        'latency_p99': float(np.percentile(lat, 99)) if lat.size else None,
        'latency_n': int(lat.size),
        'counts': dict(mon.counts), 'nan_published': mon.nan_published,
        'undecodable': mon.undecodable,
        'rejected': rejected,
        'diagnostics': {k.lstrip('/'): f"{d['level']} {d['message']}"
                        for k, d in mon.diag.items()},
        'diagnostic_values': {k.lstrip('/'): d['values'] for k, d in mon.diag.items()},
    }


def _mm(v: float | None) -> str:
    return '   n/a' if v is None else f'{v * 1e3:7.3f}'


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable summary table."""
    lines = [f"umd_graph summary: scenario {s['scenario']!r}, {s['mode']}, "
             f"{s['wall_s']:.1f} s wall"]
    rate = s['joint_state_rate_stamps']
    rw = s['joint_state_rate_wall']
    lines.append(f"  joint-state rate     {rate or 0:8.1f} Hz from stamps "
                 f"({100 * (s['rate_ratio'] or 0):.1f} % of {s['sample_rate']:g} Hz), "
                 f"{rw or 0:.1f} Hz wall")
    if s.get('joint_state_delivered') is not None:
        lines.append(f"  delivered            {100 * s['joint_state_delivered']:.2f} % of what "
                     f"the driver published; it dropped {s['sim_backlog_missing']} samples in "
                     f"{s['sim_backlog_drops']} backlog(s) (fell behind the wall clock)")
    if s.get('prior_centre') is not None:
        lines.append(f"  start: true p_y {s['true_start'] * 1e3:.1f} mm, the localizer's prior "
                     f"centred at {s['prior_centre'] * 1e3:.1f} mm")
    lines.append('  |p_y error| [mm]        mean     std     max       n')
    if s.get('acquired_after_s') is not None:
        lines.append(f"  the localizer acquired the roller {s['acquired_after_s']:.2f} s after the "
                     'first sample')
    for key, label in (('error_open_loop', 'open loop'), ('error_all', 'whole run'),
                       ('error_open_loop_after_acquired', 'open, acquired'),
                       ('error_after_acquired', 'all, acquired'),
                       ('error_z_all', '|p_z error| all'),
                       ('deadreckoning_open_loop', 'dead reckoning, open'),
                       ('deadreckoning_all', 'dead reckoning, all')):
        e = s.get(key)
        if e is None:
            continue
        lines.append(f"    {label:18s} {_mm(e['mean'])} {_mm(e['std'])} {_mm(e['max'])} "
                     f"{e['n']:7d}")
    if s['goal_y'] is not None:
        lines.append(f"  goal p_y {s['goal_y'] * 1e3:.2f} mm, final true p_y "
                     f"{(s['final_true_y'] or 0) * 1e3:.3f} mm, final error "
                     f"{_mm(s['final_error'])} mm (max over last 2 s "
                     f"{_mm(s['final_window_max_error'])} mm)"
                     + ('' if s.get('final_magnet_y') is None else
                        f"; the magnet (on its stage) at {s['final_magnet_y'] * 1e3:.1f} mm"))
    if 'cpu_s' in s:
        lines.append(f"  CPU of this process {s['cpu_s']:.1f} s = {s['cpu_per_sample_ms']:.3f} ms "
                     f"per joint-state sample (budget {1e3 / s['sample_rate']:.3f} ms)")
    if s.get('child_cpu_per_sample_ms'):
        lines.append('  CPU per sample of each node process [ms]: ' + ', '.join(
            f'{k} {v:.3f}' for k, v in s['child_cpu_per_sample_ms'].items() if v is not None))
    p50, p99 = s['latency_p50'], s['latency_p99']
    if p50 is not None:
        lines.append(f'  joint state -> estimate latency p50 {p50 * 1e3:.2f} ms, '
                     f'p99 {p99 * 1e3:.2f} ms (n={s["latency_n"]})')
    lines.append('  messages per topic:')
    for topic, n in s['counts'].items():
        lines.append(f'    {topic:26s} {n:8d}')
    lines.append(f"  NaN published: {s['nan_published']}; undecodable: {s['undecodable']}; "
                 "rejected per node: "
                 + ', '.join(f'{k}={v}' for k, v in sorted(s['rejected'].items())))
    for k, v in sorted(s['diagnostics'].items()):
        lines.append(f'    diag {k}: {v}')
    return '\n'.join(lines)


# ---------------------------------------------------------------------- command line
def _parse(argv: Sequence[str]) -> tuple[argparse.Namespace, list[str]]:
    argv = list(argv)
    ros: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros = argv[:i], argv[i:]
    ap = argparse.ArgumentParser(prog='umd_graph', description=__doc__.split('\n')[0])
    ap.add_argument('--scenario', default='default', choices=sorted(SCENARIOS))
    ap.add_argument('--processes', action='store_true',
                    help='run the four nodes as separate OS processes')
    ap.add_argument('--params-file', help='ROS parameter YAML applied to every node')
    ap.add_argument('--estimator', help='umd_localizer estimator (thesis, ekf, ...)')
    ap.add_argument('--mode', choices=('1d', '2d'), help='umd_localizer mode')
    ap.add_argument('--json', action='store_true', help='print the summary as JSON')
    ap.add_argument('--foxglove', action='store_true',
                    help='also run umd_foxglove (a process): the graph on a Foxglove WebSocket, '
                    'ws://127.0.0.1:8765 unless -p port:=..., and its scene on umd/markers')
    ap.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                    help="rclpy executor of every node: 'events' (rclpy.experimental."
                    "EventsExecutor, default) or 'single' (SingleThreadedExecutor); both run all "
                    "callbacks in one thread")
    ap.add_argument('--timeout', type=float, default=None,
                    help='wall-clock limit in s (default: 2 x duration + 30)')
    return ap.parse_args(argv), ros


def _write_yaml(path: Path, blocks: dict[str, dict[str, Any]]) -> None:
    import yaml

    class Quoted(yaml.SafeDumper):
        """Strings always quoted: ROS reads the file as YAML 1.1, where a bare y is true."""
    Quoted.add_representer(str, lambda d, v: d.represent_scalar('tag:yaml.org,2002:str', v,
                                                                style="'"))
    path.write_text(yaml.dump({k: {'ros__parameters': v} for k, v in blocks.items() if v},
                              Dumper=Quoted, sort_keys=False))


def _exe(name: str) -> list[str]:
    local = Path(sys.executable).parent / name
    if local.exists():
        return [str(local)]
    found = shutil.which(name)
    if found:
        return [found]
    return [sys.executable, '-c', f'import sys; from {name}.node import main; sys.exit(main())']


def _param_files(args: argparse.Namespace, scen: Scenario, tmp: Path) -> list[Path]:
    """Scenario defaults < the user's --params-file < --estimator/--mode.

    The truth is the simulator's; the localizer gets only its prior's centre, and it and the
    controller a measured gap, the scenario's ``belief_gap_error`` off the true one. A gap in
    the user's file (for any node) replaces the scenario's for every node, without that error:
    a node-specific block here would otherwise shadow the user's ``/**`` value.
    """
    user_gap = args.params_file and any(
        'gap' in load_params_file(args.params_file, n) for n in NODE_NAMES)
    believed = {} if user_gap else {'gap': scen.gap + scen.belief_gap_error}
    base = tmp / 'scenario.yaml'
    own = scen.node_params
    _write_yaml(base, {'/**': {'gap': scen.gap, 'umd_initial_position': scen.start,
                               **scen.params},
                       'rpm_sim': own.get('rpm_sim', {}),
                       'rpm_observer': own.get('rpm_observer', {}),
                       'umd_localizer': {'umd_initial_position': scen.prior_centre, **believed,
                                         **own.get('umd_localizer', {})},
                       'umd_controller': {**believed, **own.get('umd_controller', {})}})
    files = [base]
    if args.params_file:
        files.append(Path(args.params_file))
    loc = {k: v for k, v in (('estimator', args.estimator), ('mode', args.mode)) if v}
    if loc:
        flags = tmp / 'flags.yaml'
        _write_yaml(flags, {'umd_localizer': loc})
        files.append(flags)
    return files


def _merged(files: list[Path], ros: list[str], name: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in files:
        out.update(load_params_file(f, name))
    for i, a in enumerate(ros[:-1]):
        if a in ('-p', '--param') and ':=' in ros[i + 1]:
            k, v = ros[i + 1].split(':=', 1)
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v
    return out


_LOGS: dict[str, Path] = {}


def _cpu_s(pid: int) -> float | None:
    """CPU time (user + system, s) used so far by a running child, from /proc."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def _log_tail(name: str, lines: int = 3) -> str:
    path = _LOGS.get(name)
    if path is None or not path.exists():
        return '(no log)'
    tail = [ln for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    return ' | '.join(tail[-lines:]) or '(empty log)'


def _spawn(name: str, ros: list[str], log_dir: Path, executor: str) -> subprocess.Popen[bytes]:
    _LOGS[name] = log_dir / f'{name}.log'
    log = open(_LOGS[name], 'wb')  # noqa: SIM115
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    return subprocess.Popen([*_exe(_EXECUTABLES[name]), *ros, '-p', f'executor:={executor}'],
                            stdout=log,
                            stderr=subprocess.STDOUT, env=env)


def _stop_children(kids: list[tuple[str, subprocess.Popen[bytes]]]) -> dict[str, int | None]:
    """SIGINT, then SIGTERM after 10 s (rclpy stops cleanly on either), then SIGKILL after 10 s
    more; a child that needed more than SIGINT is named on stderr with its log's tail."""
    for _, p in kids:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes: dict[str, int | None] = {}
    for name, p in kids:
        for sig in (signal.SIGTERM, signal.SIGKILL, None):
            try:
                codes[name] = p.wait(10)
                break
            except subprocess.TimeoutExpired:
                if sig is None:
                    codes[name] = None
                    break
                print(f'umd_graph: {name} did not stop within 10 s; sending {sig.name} '
                      f'({_log_tail(name)})', file=sys.stderr)
                p.send_signal(sig)
    return codes


def run(argv: Sequence[str]) -> int:
    args, ros_user = _parse(argv)
    scen = get_scenario(args.scenario)
    tmpdir = Path(tempfile.mkdtemp(prefix='umd_graph_'))
    files = _param_files(args, scen, tmpdir)
    ros = ['--ros-args']
    for f in files:
        ros += ['--params-file', str(f)]
    ros += [a for a in ros_user if a != '--ros-args']
    merged = _merged(files, ros, 'rpm_sim')
    sample_rate = float(merged.get('sample_rate', 500.0))
    goal_z = -float(merged.get('gap', scen.gap))
    timeout = args.timeout if args.timeout is not None else 2.0 * scen.duration + 30.0

    kids: list[tuple[str, subprocess.Popen[bytes]]] = []
    nodes: list[Node] = []
    code = 0
    keep_logs = False
    use_dds_profile()
    rclpy.init(args=['umd_graph', *ros])
    t_start = time.monotonic()
    try:
        if args.processes:
            kids = [(name, _spawn(name, ros, tmpdir, args.executor))
                    for name in NODE_NAMES[:-1]]
        else:
            nodes += [ObserverNode(), LocalizerNode(), ControllerNode()]
        if args.foxglove:
            kids.append(('umd_foxglove', _spawn('umd_foxglove', ros, tmpdir, args.executor)))
        mon = MonitorNode(scen)
        player = ScenarioNode(scen, goal_z=goal_z)
        mon.time_listeners.append(player.on_time)
        nodes += [mon, player]
        ex = make_executor(args.executor)
        for n in nodes:
            ex.add_node(n)
        if args.processes:
            _wait_for_nodes(ex, mon, kids, NODE_NAMES[:-1], 90.0)
            n_js = _wait_for_endpoints(ex, mon, 30.0)
            # the driver holds its first sample until every joint-state subscriber seen here
            # (the observer, the localizer, the monitor and any outside listener) has matched
            # it, so no node loses the start of the run; a bare count of 3 could be met by an
            # outside listener before the observer had matched
            kids.append(('rpm_sim', _spawn('rpm_sim', [*ros, '-p', f'start_subscribers:={n_js}'],
                                           tmpdir, args.executor)))
        else:
            sim = SimNode()
            nodes.append(sim)
            ex.add_node(sim)
        t_start = time.monotonic()
        cpu_start = time.process_time()
        child_cpu0: dict[str, float | None] = {}
        while rclpy.ok() and not player.done:
            ex.spin_once(timeout_sec=0.05)
            if kids and not child_cpu0 and mon.first_js is not None:
                child_cpu0 = {name: _cpu_s(p.pid) for name, p in kids}
            if time.monotonic() - t_start > timeout:
                print(f'error: the scenario did not finish within {timeout:.0f} s wall '
                      f'(sim time {player.t:.1f} s of {scen.duration:.1f} s)', file=sys.stderr)
                code = 1
                break
            if kids and any(p.poll() is not None for _, p in kids):
                dead = [f'{n} (exit {p.returncode})' for n, p in kids if p.poll() is not None]
                print(f'error: node process ended early: {", ".join(dead)}; logs in {tmpdir}',
                      file=sys.stderr)
                code = 1
                break
        wall = time.monotonic() - t_start
        cpu = time.process_time() - cpu_start
        summary = summarise(mon, mode=('processes' if args.processes else 'in-process')
                            + f', {args.executor} executor',
                            wall_s=wall, sample_rate=sample_rate)
        n_js = max(summary['counts'][JOINT_STATES], 1)
        summary['cpu_s'] = cpu
        summary['cpu_per_sample_ms'] = 1e3 * cpu / n_js
        if kids:   # CPU of each node process during the run (start-up excluded)
            cpu_of = {name: (_cpu_s(p.pid), child_cpu0.get(name)) for name, p in kids}
            summary['child_cpu_per_sample_ms'] = {
                k: None if a is None or b is None else 1e3 * (a - b) / n_js
                for k, (a, b) in cpu_of.items()}
        codes = _stop_children(kids)
        kids = []
        if codes:
            summary['exit_codes'] = codes
            # a child that did not stop cleanly: its log's tail goes into the summary (the
            # logs directory is kept too), so a failed run can be read without a rerun
            unclean = {n: _log_tail(n, 25) for n, c in codes.items() if c != 0}
            if unclean:
                summary['unclean_exit_logs'] = unclean
                keep_logs = True
        print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
        sys.stdout.flush()
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        _stop_children(kids)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
        if code == 0 and not keep_logs:
            shutil.rmtree(tmpdir, ignore_errors=True)
        else:
            print(f'parameter files and child logs kept in {tmpdir}', file=sys.stderr)
    return code


#: (topic, subscribers, publishers) the graph needs before the driver starts (--processes).
_ENDPOINTS = ((JOINT_STATES, 3, 0), (DISTURBANCE_TORQUE, 2, 1), (POSE_ESTIMATE, 2, 1),
              (VELOCITY_COMMAND, 1, 2))


def _joint_state_readers(node: Node) -> set[str]:
    return {i.node_name for i in node.get_subscriptions_info_by_topic(JOINT_STATES)}


def _wait_for_endpoints(ex: Executor, node: Node, timeout: float) -> int:
    """Spin until this process sees every endpoint of :data:`_ENDPOINTS`, with the observer,
    the localizer and ``node`` itself among the joint-state readers, plus a short settle time so
    the other processes have matched each other too.  Returns the number of joint-state readers
    then seen (the driver waits for that many)."""
    need = {'rpm_observer', 'umd_localizer', node.get_name()}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
        if all(node.count_subscribers(t) >= s and node.count_publishers(t) >= p
               for t, s, p in _ENDPOINTS) and need <= _joint_state_readers(node):
            settle = time.monotonic() + 0.5
            while time.monotonic() < settle:
                ex.spin_once(timeout_sec=0.05)
            return max(3, node.count_subscribers(JOINT_STATES))
    node.get_logger().warning('not every endpoint was discovered in time; starting anyway')
    return 3


def _wait_for_nodes(ex: Executor, node: Node,
                    kids: list[tuple[str, subprocess.Popen[bytes]]], names: Sequence[str],
                    timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
        if set(names) <= set(node.get_node_names()):
            return
        dead = [n for n, p in kids if p.poll() is not None]
        if dead:
            time.sleep(0.2)
            logs = '; '.join(f'{n}: {_log_tail(n)}' for n in dead)
            msg = f'node process(es) {dead} exited at start: {logs}'
            raise ParameterError(msg)
    msg = f'nodes {list(names)} did not all appear within {timeout:.0f} s'
    raise ParameterError(msg)


def main(argv: Sequence[str] | None = None) -> None:
    sys.exit(run(sys.argv[1:] if argv is None else argv))
