"""Two complete graphs, ``/rig1`` and ``/rig2``, on one domain: each reaches its own goal, with no
cross-talk (issue 15, item 4).

Each rig is rpm_sim, rpm_observer, umd_localizer, umd_controller and umd_graph's scenario player
(8 s open-loop triangle, then closed loop), all with ``-r __ns:=/rigN``. Rig 1's roller starts at
+15 mm and goes to +25 mm, rig 2's at -15 mm and goes to -25 mm, and each localizer is told only
the default prior (centred at 0, 15 mm off), so a controller fed by the other rig would go the
wrong way. Both rigs run at 250 Hz: ten 500 Hz processes overload two cores (a rig then ended
9.7 mm from its goal at 93 % of the rate), and what is tested here, the namespacing, does not
depend on the rate. Checked:

* every contract topic of a rig has publishers from that rig's namespace only, and nothing is
  published on the un-namespaced topics;
* each roller ends within :data:`GOAL_BOUND` of its own goal (the graph tests' definition of
  reaching the goal; a rig driven by the other's estimates would end about 20 mm off);
* a step-out reported on ``/rig1/umd/estimate_state`` stops rig 1's controller and not rig 2's
  (each controller follows its own namespace's localizer state).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from conftest import REPO, Procs, spin_for

PLAYER = str(REPO / 'test' / 'fakes' / 'station_player.py')
NODES = ('rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller')
STARTS = {'rig1': 0.015, 'rig2': -0.015}
GOALS = {'rig1': 0.025, 'rig2': -0.025}
RATE = 250.0
#: The roller must end this close to its goal, m (as in test_graph).
GOAL_BOUND = 5e-3
TOPICS = ('rpm/joint_states', 'rpm/disturbance_torque', 'umd/pose_estimate', 'umd/pose_true',
          'rpm/velocity_command', 'umd/goal')


@pytest.mark.graph
def test_two_rigs_one_domain_no_cross_talk(procs: Procs, rclpy_node: Any,
                                           tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from msg_defs.ros_io import SUB_QOS

    node = rclpy_node
    players = {}
    for rig, goal in GOALS.items():
        ns = ['--ros-args', '-r', f'__ns:=/{rig}']
        for n in NODES:
            extra = (['-p', 'start_subscribers:=3', '-p', f'umd_initial_position:={STARTS[rig]}']
                     if n == 'rpm_sim' else [])
            procs.start(n, *ns, '-p', f'sample_rate:={RATE}', *extra, name=f'{rig}_{n}')
        players[rig] = procs.start(sys.executable, PLAYER, '--open-loop', '8', '--flips', '2,6',
                                   '--hold', '30', '--start', str(STARTS[rig]), '--goal-offset',
                                   str(goal - STARTS[rig]), '--sample-rate', str(RATE),
                                   '--timeout', '150', *ns, name=f'{rig}_player')
    ctl_diag: dict[str, dict[str, str]] = {}

    def on_diag(m: Any) -> None:
        for st in m.status:
            name = st.name.strip('/')
            if name.endswith('umd_controller'):
                ctl_diag[name] = {kv.key: kv.value for kv in st.values}
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, SUB_QOS)
    # wait until both rigs run, then check who publishes what
    assert spin_for(node, 60.0, until=lambda: all(
        node.count_publishers(f'/{r}/umd/pose_estimate') == 1 for r in GOALS))
    spin_for(node, 3.0)
    owners: dict[str, set[str]] = {}
    for rig in GOALS:
        for topic in TOPICS:
            infos = node.get_publishers_info_by_topic(f'/{rig}/{topic}')
            owners[f'/{rig}/{topic}'] = {i.node_namespace for i in infos}
    stray = {t: node.count_publishers(f'/{t}') for t in TOPICS}
    deadline = time.monotonic() + 150.0
    for rig, p in players.items():
        while p.poll() is None and time.monotonic() < deadline:
            spin_for(node, 0.2)
        assert p.returncode == 0, procs.log(f'{rig}_player')[-3000:]
    summaries = {rig: json.loads(procs.log(f'{rig}_player').strip().splitlines()[-1])
                 for rig in GOALS}
    # a step-out reported for rig 1's localizer: rig 1's controller follows, rig 2's does not
    from std_msgs.msg import UInt8

    from msg_defs.ros_io import LATCHED_QOS
    from msg_defs.topics import EstimateState
    fake = node.create_publisher(UInt8, '/rig1/umd/estimate_state', LATCHED_QOS)

    def inject() -> None:
        fake.publish(UInt8(data=int(EstimateState.STEPPED_OUT)))
    timer = node.create_timer(0.05, inject)
    ok = spin_for(node, 10.0, until=lambda: ctl_diag.get('rig1/umd_controller', {}).get(
        'localizer_coupled') == 'False')
    spin_for(node, 1.2)        # at least one more report of each controller
    node.destroy_timer(timer)
    print('\nrigs: final error ' + ', '.join(
        f"{r} {s['final_error'] * 1e3:.3f} mm (goal {GOALS[r] * 1e3:+.0f} mm)"
        for r, s in summaries.items()) + '; rate ' + ', '.join(
        f"{r} {100 * s['rate_ratio']:.1f} %" for r, s in summaries.items()))
    for rig in GOALS:
        for topic in TOPICS:
            mine = owners[f'/{rig}/{topic}'] - {node.get_namespace()}
            assert mine == {f'/{rig}'}, (rig, topic, owners[f'/{rig}/{topic}'])
    assert all(n == 0 for n in stray.values()), stray
    for rig, s in summaries.items():
        assert abs(s['final_error']) <= GOAL_BOUND, (rig, s['final_error'])
        assert s['nan_published'] == 0
        assert s['goal_y'] == pytest.approx(GOALS[rig])
    assert ok, ctl_diag
    assert ctl_diag['rig2/umd_controller']['localizer_coupled'] == 'True', ctl_diag
