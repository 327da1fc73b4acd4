"""Two hosts over a real UDP path, and a 2 s link cut (issue 15, items 1 and 2).

Two network namespaces joined by a veth pair (10.213.0.1/24 and 10.213.0.2/24, a subnet that
exists only inside them). The "motor" host runs ``rpm_sim`` and ``rpm_observer`` (and, as the
test's instrument, a recorder of what the motor side saw); the "station" host runs
``umd_localizer``, ``umd_controller``, ``umd_bag_record`` and the scenario player of
``umd_graph`` (8 s open-loop triangle, then 30 s of closed loop to +10 mm). Discovery is
SUBNET with static peers, Fast DDS UDPv4 only (no shared memory): every sample crosses the veth.

One second into the closed loop the link goes down for 2 s. Everything is judged afterwards
from the two bags:

* delivery: the station recorded >= 99 % of the joint states the motor host recorded, before
  the cut and after the recovery; the veth carried at least that traffic. The rate against
  ``sample_rate`` (which drops when the machine's load starves the simulator) is printed;
* latency: stamp -> estimate at the station (recorder receipt time minus the estimate's stamp,
  one clock), p50 and p99, printed;
* driver side: the simulator's applied command is zero within ``command_timeout`` + 0.2 s of
  the cut, and the magnet stays stopped while the link is down;
* station side: the localizer reports the stall, the controller reports a stale estimate and
  commands zero while the link is down;
* after the link returns: estimates resume, and the roller ends within ``GOAL_TOL`` (2 mm) of
  the goal;
* the station bag reads back intact with an independent MCAP reader, has the gap, and every
  process ran to the end and stopped cleanly.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

from rpm_sim.pacing import MAX_BACKLOG_S, Delivery

from conftest import DOMAIN_ID, REPO, require_tool, resolved_speed

from fakes.hosts import Hosts, netns_unavailable

#: Hz. 250 by default: on a slow 2-core machine (the in-process graph at 2.2 ms of CPU per
#: sample, against 1.4 ms on a fast one) the six processes at 500 Hz ran the station 1.9 s behind
#: the motor host, and the controller still drove on that backlog 2 s into the link cut.
#: UMD_TWO_HOSTS_RATE=500 runs it at the nominal rate (docs/deployment.md has both).
SAMPLE_RATE = float(os.environ.get('UMD_TWO_HOSTS_RATE', '250'))
RATE_ARGS = ['-p', f'sample_rate:={SAMPLE_RATE:g}']
COMMAND_TIMEOUT = 0.5
CUT_S = 3.0
GOAL_OFFSET = 0.01
START_Y = 0.015    #: m, the true start; the localizer's prior is centred on 0
GAP_ERROR = 0.001  #: m, the station's believed gap minus the true gap
#: m. What this test judges is the recovery, not the arrival's accuracy (that is
#: ``umd_experiment pid-steps``'s): the arrival after the cut is the estimate's, from a start
#: 15 mm off the prior and a gap 1 mm off. Eleven runs on 2026-12-25 (2 cores) ended 0.04, 0.08,
#: 0.12, 0.17, 0.17, 0.23, 0.52, 0.72, 0.92, 1.00 and 1.04 mm off, about uniform over 0-1 mm,
#: so 1 mm failed one run in eleven; 2 mm is the acquisition's own lock criterion. A recovery
#: that drove on a wrong estimate ends many millimetres off.
GOAL_TOL = 0.002
PLAYER = str(REPO / 'test' / 'fakes' / 'station_player.py')


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    why = netns_unavailable()
    if why:
        require_tool(why)
    h = Hosts(['station', 'motor'], tmp_path)
    try:
        h.up()
        yield h
    finally:
        h.close()


def _bag(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log ns, decoded message)] with the project's reader (no salvage)."""
    from bags.reader import open_bag
    out: dict[str, list[tuple[int, Any]]] = {}
    with open_bag(path) as bag:
        for m in bag.messages():
            out.setdefault(m.topic.lstrip('/'), []).append((m.log_ns, bag.decode(m)))
    return out


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _diag(bag: dict[str, list[tuple[int, Any]]], node: str
          ) -> list[tuple[int, int, str, dict[str, str]]]:
    """[(stamp ns, level, message, values)] of one node's statuses."""
    out = []
    for _, m in bag.get('diagnostics', []):
        for st in m.status:
            if st.name.strip('/') == node:
                lvl = st.level if isinstance(st.level, int) else int.from_bytes(st.level,
                                                                                'little')
                out.append((_stamp(m), int(lvl), st.message,
                            {kv.key: kv.value for kv in st.values}))
    return out


def _independent_counts(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    counts: dict[str, int] = {}
    for f in sorted(path.glob('*.mcap')):
        with open(f, 'rb') as fh:
            for _, ch, _, _ in make_reader(fh, decoder_factories=[DecoderFactory()]
                                           ).iter_decoded_messages():
                counts[ch.topic.lstrip('/')] = counts.get(ch.topic.lstrip('/'), 0) + 1
    return counts


def _wait_status(path: Path, cond: Any, timeout: float, procs: list[Any]) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            st = json.loads(path.read_text())
        except (OSError, ValueError):
            st = None
        if st is not None and cond(st):
            return st
        dead = [n for n, p in procs if p.poll() is not None]
        assert not dead, f'process(es) ended early: {dead}'
        time.sleep(0.05)
    raise AssertionError(f'status condition not met within {timeout} s: {st}')


@pytest.mark.graph
def test_two_hosts_rate_latency_and_link_cut(hosts: Hosts, tmp_path: Path) -> None:
    status = tmp_path / 'status.json'
    motor_bag, station_bag = tmp_path / 'motor_bag', tmp_path / 'station_bag'
    dom = {'ROS_DOMAIN_ID': str(DOMAIN_ID)}
    start = hosts.start
    # the roller START_Y off the localizer's prior centre (0): nobody tells it the start
    start('motor', ['rpm_sim', '--ros-args', '-p', 'start_subscribers:=5',
                    '-p', f'umd_initial_position:={START_Y}', *RATE_ARGS], name='rpm_sim',
          env=hosts.env('motor', **dom))
    start('motor', ['rpm_observer', '--ros-args', *RATE_ARGS], name='rpm_observer',
          env=hosts.env('motor', **dom))
    start('motor', ['umd_bag_record', str(motor_bag)], name='motor_record',
          env=hosts.env('motor', **dom))
    # the station is told a measured gap, 1 mm off the true 120 mm
    believed = ['--ros-args', '-p', f'gap:={0.12 + GAP_ERROR}', *RATE_ARGS]
    start('station', ['umd_localizer', *believed], name='umd_localizer',
          env=hosts.env('station', **dom))
    start('station', ['umd_controller', *believed], name='umd_controller',
          env=hosts.env('station', **dom))
    start('station', ['umd_bag_record', str(station_bag)], name='station_record',
          env=hosts.env('station', **dom))
    start('station', [sys.executable, PLAYER, '--status', str(status), '--open-loop', '8',
                      '--flips', '2,6', '--hold', '30', '--goal-offset', str(GOAL_OFFSET),
                      '--start', str(START_Y), '--sample-rate', str(SAMPLE_RATE),
                      '--timeout', '150'],
          name='player', env=hosts.env('station', **dom))
    procs = list(hosts.procs)
    tx0 = hosts.tx_bytes('motor')
    # one second into the closed loop: cut the link for 2 s
    _wait_status(status, lambda s: s['closed'] and s['t'] >= 9.0, 120.0, procs)
    t_down = time.time_ns()
    hosts.set_link('motor', up=False)
    time.sleep(CUT_S)
    hosts.set_link('motor', up=True)
    t_up = time.time_ns()
    _wait_status(status, lambda s: s['done'], 120.0, procs)
    player = next(p for n, p in procs if n == 'player')
    assert player.wait(30) == 0, hosts.log('player')
    tx = hosts.tx_bytes('motor') - tx0
    alive = [n for n, p in procs if n != 'player' and p.poll() is not None]
    assert not alive, f'crashed: {alive}'
    codes = {n: hosts.stop(p) for n, p in reversed(procs) if n != 'player'}
    # the recorders finalise their bags on SIGINT; a node's exit code on SIGINT is printed
    # only (rclpy's EventsExecutor can raise while a signal shuts the context down)
    assert codes['station_record'] == codes['motor_record'] == 0, codes
    summary = json.loads(hosts.log('player').strip().splitlines()[-1])

    st, mo = _bag(station_bag), _bag(motor_bag)
    # ---- the data crossed the veth: at least the joint states' payload
    n_js_station = len(st['rpm/joint_states'])
    assert tx > 100 * n_js_station, (tx, n_js_station)
    # ---- rate before the cut and after the recovery
    js_stamp = np.array([_stamp(m) for _, m in st['rpm/joint_states']])
    assert np.all(np.diff(js_stamp) > 0), 'joint-state stamps not strictly increasing'
    before = js_stamp[(js_stamp > js_stamp[0] + 1e9) & (js_stamp < t_down - int(0.1e9))]
    after = js_stamp[js_stamp > t_up + int(3e9)]
    rates = [(len(w) - 1) / ((w[-1] - w[0]) * 1e-9) for w in (before, after)]
    # what crossed the link, against what the motor host itself recorded in the same windows
    js_motor = np.array([_stamp(m) for _, m in mo['rpm/joint_states']])
    delivered = []
    for w in (before, after):
        sent = js_motor[(js_motor >= w[0]) & (js_motor <= w[-1])]
        delivered.append(np.isin(sent, w).mean())
    drops = Delivery.of(js_motor, 1.0 / SAMPLE_RATE)
    # ---- stamp -> estimate latency at the station
    est = st['umd/pose_estimate']
    lat = np.array([(t - _stamp(m)) * 1e-9 for t, m in est])
    est_stamp = np.array([_stamp(m) for _, m in est])
    steady = lat[(est_stamp < t_down) | (est_stamp > t_up + int(3e9))]
    p50, p99 = np.percentile(steady, [50, 99])
    # ---- the gap is in the bag
    gap = np.diff(js_stamp).max() * 1e-9
    # ---- driver side: applied command zero within command_timeout + 0.2 s of the cut
    sim_diag = _diag(mo, 'rpm_sim')
    stop = next((s for s, _, _, v in sim_diag if s > t_down and v['command_timed_out'] == 'True'
                 and float(v['omega_des']) == 0.0), None)
    assert stop is not None, sim_diag[-5:]
    t_stop = (stop - t_down) * 1e-9
    last_cmd = max(t for t, _ in mo['rpm/velocity_command'] if t < t_down + int(0.3e9))
    # the sim's stamps may lag the wall clock by up to its backlog bound (MAX_BACKLOG_S, 0.5 s)
    # under load, so a sample stamped just before t_up can come after the link returned
    # at rest from 0.3 s after the stop ramp ended until the link returned (a magnet at rest may
    # dither by one encoder count, 1.57 rad/s on that one sample, so the speed is read from the
    # position over 50 ms windows)
    held = [(_stamp(m) * 1e-9, m.position[0]) for _, m in mo['rpm/joint_states']
            if stop + int(0.3e9) < _stamp(m) < t_up - int(MAX_BACKLOG_S * 1e9)]
    omega_cut = resolved_speed(*zip(*held))
    # ---- station side: stall and stale reported, zero commanded, during the cut
    loc = _diag(st, 'umd_localizer')
    ctl = _diag(st, 'umd_controller')
    cut = (t_down + int(0.5e9), t_up)
    cmds_cut = [float(m.data[0]) for t, m in st['rpm/velocity_command'] if cut[0] < t < cut[1]]
    # ---- recovery and goal
    resumed = min(((t - t_up) * 1e-9 for t, _ in est if t > t_up), default=None)
    true_y = mo['umd/pose_true'][-1][1].pose.position.y
    final_err = abs(true_y - (START_Y + GOAL_OFFSET))
    # ---- bag intact: an independent reader decodes every message the project reader found
    counts = _independent_counts(station_bag)
    print(f'\nexit codes on SIGINT: {codes}; load average {os.getloadavg()}')
    print(f"two hosts: joint-state rate before the cut {rates[0]:.1f} Hz, after "
          f"{rates[1]:.1f} Hz ({100 * min(rates) / SAMPLE_RATE:.1f} % of {SAMPLE_RATE:g}; "
          f"the simulator dropped {drops.backlog_missing} samples in {drops.backlog_drops} "
          f"backlog(s)); the station got {100 * delivered[0]:.2f} % / "
          f"{100 * delivered[1]:.2f} % of what the motor host recorded; "
          f"stamp->estimate p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms (n={steady.size}); "
          f"veth tx {tx / 1e6:.1f} MB; gap in bag {gap:.2f} s; sim command zero "
          f"{t_stop:.3f} s after the cut ({(stop - last_cmd) * 1e-9:.3f} s after the last "
          f"command the motor host received), then at most {omega_cut:.3f} rad/s over 50 ms "
          f"({len(held)} samples); estimates resumed {resumed} s after the link "
          f"returned; final |p_y - goal| {final_err * 1e3:.3f} mm "
          f"(player: {summary['final_error']})")
    assert min(delivered) >= 0.99, (delivered, rates)
    assert t_stop <= COMMAND_TIMEOUT + 0.2, t_stop
    assert omega_cut < 0.5, omega_cut
    assert any(v.get('stalled') == 'True' for s, _, _, v in loc if cut[0] < s < cut[1]), loc
    assert any(v.get('stale') == 'True' and lvl == 1 for s, lvl, _, v in ctl
               if cut[0] < s < cut[1]), ctl
    assert cmds_cut and all(c == 0.0 for c in cmds_cut[len(cmds_cut) // 2:]), cmds_cut[-5:]
    assert gap >= CUT_S - 0.5, gap
    assert resumed is not None and resumed < 5.0, resumed
    assert final_err <= GOAL_TOL, final_err
    assert counts == {k: len(v) for k, v in st.items()}, (counts, {k: len(v)
                                                                   for k, v in st.items()})
    assert summary['nan_published'] == 0
