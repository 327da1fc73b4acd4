"""Every node SIGKILLed and restarted 10 times; its peers resume within 2 s every time.

The graph (rpm_sim, rpm_observer, umd_localizer, umd_controller) runs as four processes with
the project's Fast DDS profile (``config/fastdds.xml``, loaded by every entry point); the probe
publishes a goal at 5 Hz so the controller is active. Round robin over the nodes, ten rounds:
SIGKILL one node, restart the same entry point, and time from the restart (process spawn, so
Python's start-up is included) until the data flowing through it resumes at its consumer:

* ``rpm_sim``: an estimate of a sample stamped after the restart (the observer and the
  localizer both took the new simulator's samples);
* ``rpm_observer``: an estimate of a sample stamped after the restart (the localizer paired
  the new observer's torque);
* ``umd_localizer``: an estimate of a sample stamped after the restart, at the probe;
* ``umd_controller``: ten commands from the new controller (it got the estimates and the
  goal; one command per estimate).

The project's profile keeps discovery short (0.5 s announcements) and sends the topics over
UDP, not shared memory: with shared-memory topics several of the 40 restarts of a run took
2-6.7 s on the 2-core development machine (docs/deployment.md, section 3). A restart slower
than 2 s prints the restarted node's log tail. ``UMD_RESTART_ROUNDS`` changes the number of
rounds.
"""
from __future__ import annotations

import os
import re
import signal
import time
from typing import Any

import pytest

from conftest import Procs, ros_env, spin_for

NODES = ('rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller')
ROUNDS = int(os.environ.get('UMD_RESTART_ROUNDS', '10'))
RESUME_BOUND = 2.0


@pytest.mark.graph
def test_every_node_restart_resumes_within_2_s(procs: Procs, rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import goal_msg
    from msg_defs.ros_io import PUB_QOS, SUB_QOS

    node = rclpy_node
    # The probe takes every estimate and command (500 Hz each): on the EventsExecutor, as the
    # nodes run, it costs a fraction of the SingleThreadedExecutor's CPU, which on two cores
    # would otherwise be taken from the restarting node.
    from rclpy.experimental.events_executor import EventsExecutor
    node.executor_for_test.remove_node(node)
    events = EventsExecutor(context=node.context)
    events.add_node(node)
    node.executor_for_test = events
    est: list[tuple[float, int]] = []      # (receipt s, stamp ns)
    cmds: list[float] = []

    def on_est(m: Any) -> None:
        est.append((time.monotonic(), m.header.stamp.sec * 1_000_000_000
                    + m.header.stamp.nanosec))
    node.create_subscription(PoseWithCovarianceStamped, 'umd/pose_estimate', on_est, SUB_QOS)
    node.create_subscription(Float64MultiArray, 'rpm/velocity_command',
                             lambda m: cmds.append(time.monotonic()), SUB_QOS)
    goal = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    node.create_timer(0.2, lambda: goal.publish(goal_msg(node.get_clock().now().nanoseconds,
                                                         (0.0, 0.01, -0.12))))
    env = ros_env(RCUTILS_LOGGING_BUFFERED_STREAM='0')     # log lines time the start-up
    live = {n: procs.start(n, env=env) for n in NODES}
    assert spin_for(node, 60.0, until=lambda: len(est) > 100 and len(cmds) > 100), \
        (len(est), len(cmds))
    times: dict[str, list[float]] = {n: [] for n in NODES}
    #: spawn -> the node's first log line (the end of its constructor), where it logs one
    startup: dict[str, list[float]] = {n: [] for n in NODES}
    slow: list[str] = []
    for _ in range(ROUNDS):
        for name in NODES:
            procs.stop(live[name], signal.SIGKILL)
            spin_for(node, 0.3)
            t0 = time.monotonic()
            t0_ns = time.time_ns()
            live[name] = procs.start(name, env=env)
            if name != 'umd_controller':
                # an estimate of a sample taken after the restart: nothing queued before it
                done = lambda: any(s > t0_ns for _, s in est[-50:])  # noqa: E731
            else:
                # a stream of commands (the controller publishes one per estimate), not a
                # stray message delivered late
                done = lambda: sum(t > t0 for t in cmds[-20:]) >= 10  # noqa: E731
            ok = spin_for(node, 15.0, until=done)
            times[name].append(time.monotonic() - t0 if ok else float('inf'))
            log = procs.log(name)
            if not ok or times[name][-1] > RESUME_BOUND:
                slow.append(f'{name} round {len(times[name])}: {times[name][-1]:.2f} s; '
                            f'log:\n' + '\n'.join(log.splitlines()[-40:]))
            first = re.search(r'\[(?:INFO|WARN)\] \[(\d+\.\d+)\]', log)
            if first:
                startup[name].append(float(first.group(1)) - t0_ns * 1e-9)
            spin_for(node, 0.3)
    print('\nrestart -> peers resumed [s]:')
    for name, ts in times.items():
        print(f'  {name:15s} max {max(ts):.2f}  ' + ' '.join(f'{t:.2f}' for t in ts))
        if startup[name]:
            ups = ' '.join(f'{t:.2f}' for t in startup[name])
            print(f'  {"  start-up":15s}           {ups}')
    for s in slow:
        print(s)
    for name, ts in times.items():
        assert all(t <= RESUME_BOUND for t in ts), (name, ts)
        assert len(ts) == ROUNDS
    assert all(p.poll() is None for p in live.values())
    events.shutdown()
