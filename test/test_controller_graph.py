"""Graph tests of the controller's safety paths (issue 6), with real node processes.

* The localizer reports a step-out on umd/estimate_state: the controller's command ramps to zero
  within :data:`STOP_BOUND` and holds there while the roller is stepped out; it resumes when the
  localizer reports coupled again.
* The estimates stop (the localizer process is stopped): the command ramps to zero within
  ``stale_timeout`` plus the ramp time.
* A real step-out (200 mm, 4 Hz, open loop): the live localizer flags it on /diagnostics, its
  estimate stays in the tube and its uncertainty grows.
"""
from __future__ import annotations

import pytest

import math
import signal
import time

from conftest import spin_for

from msg_defs import convert
from msg_defs.ros_io import LATCHED_QOS, PUB_QOS, SUB_QOS
from msg_defs.topics import (DIAGNOSTICS, ESTIMATE_STATE, GOAL, POSE_ESTIMATE,
                             VELOCITY_COMMAND, EstimateState)

pytestmark = pytest.mark.graph

#: From the step-out report to a zero command: watchdog period + ramp (|u| / max_accel) + DDS.
STOP_BOUND = 0.5
MAX_ACCEL = 200.0


class Probe:
    def __init__(self, node: object) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from std_msgs.msg import Float64MultiArray
        self.node = node
        self.cmds: list[tuple[float, float]] = []
        self.diag: dict[str, dict[str, str]] = {}
        self.poses: list[tuple[float, float]] = []
        node.create_subscription(Float64MultiArray, VELOCITY_COMMAND,  # type: ignore
                                 lambda m: self.cmds.append((time.monotonic(), m.data[0])),
                                 SUB_QOS)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._diag, SUB_QOS)  # type: ignore
        node.create_subscription(PoseWithCovarianceStamped, POSE_ESTIMATE,  # type: ignore
                                 self._pose, SUB_QOS)

    def _diag(self, msg: object) -> None:
        for st in msg.status:  # type: ignore[attr-defined]
            self.diag[st.name.lstrip('/')] = {kv.key: kv.value for kv in st.values}

    def _pose(self, msg: object) -> None:
        _, p, cov = convert.pose_estimate_of(msg)
        self.poses.append((float(p[1]), math.sqrt(max(float(cov[1, 1]), 0.0))))


def _localizer_state(coupled: bool) -> object:
    from std_msgs.msg import UInt8
    return UInt8(data=int(EstimateState.COUPLED if coupled else EstimateState.STEPPED_OUT))


def test_stepout_report_stops_the_command(procs: object, rclpy_node: object) -> None:
    from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
    from std_msgs.msg import UInt8
    import numpy as np

    probe = Probe(rclpy_node)
    procs.start('umd_controller', '--ros-args', '-p', f'max_accel:={MAX_ACCEL}')  # type: ignore
    goal_pub = rclpy_node.create_publisher(PointStamped, GOAL, PUB_QOS)  # type: ignore
    est_pub = rclpy_node.create_publisher(PoseWithCovarianceStamped, POSE_ESTIMATE,  # type: ignore
                                          PUB_QOS)
    diag_pub = rclpy_node.create_publisher(UInt8, ESTIMATE_STATE, LATCHED_QOS)  # type: ignore
    assert spin_for(rclpy_node, 60.0, lambda: goal_pub.get_subscription_count() >= 1
                    and est_pub.get_subscription_count() >= 1
                    and diag_pub.get_subscription_count() >= 1)
    cov = np.diag([1e-12, 1e-8, 1e-12])
    stamp = [1_000_000_000]

    def estimates(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            stamp[0] += 10_000_000
            est_pub.publish(convert.pose_estimate_msg(stamp[0], (0.0, 0.0, -0.12), cov))
            spin_for(rclpy_node, 0.01)

    goal_pub.publish(convert.goal_msg(0, (0.0, 0.05, -0.12)))
    estimates(3.0)
    moving = [u for _, u in probe.cmds[-20:]]
    assert moving and min(moving) > 1.0, moving          # driving toward the goal
    t_report = time.monotonic()
    diag_pub.publish(_localizer_state(False))
    estimates(2.0)                                         # estimates keep coming meanwhile
    after = [(t, u) for t, u in probe.cmds if t > t_report]
    zero_t = next((t for t, u in after if u == 0.0), None)
    assert zero_t is not None, after[-5:]
    assert zero_t - t_report < STOP_BOUND, zero_t - t_report
    assert all(u == 0.0 for t, u in after if t > zero_t), 'did not hold at zero'
    assert probe.diag.get('umd_controller', {}).get('localizer_coupled') == 'False'
    t_back = time.monotonic()
    diag_pub.publish(_localizer_state(True))
    estimates(2.0)
    assert any(u > 1.0 for t, u in probe.cmds if t > t_back + 0.5), 'did not resume'
    assert all(math.isfinite(u) for _, u in probe.cmds)


def test_stale_estimates_stop_the_command(procs: object, rclpy_node: object) -> None:
    from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
    import numpy as np

    probe = Probe(rclpy_node)
    procs.start('umd_controller', '--ros-args', '-p', f'max_accel:={MAX_ACCEL}',  # type: ignore
                '-p', 'stale_timeout:=0.2')
    goal_pub = rclpy_node.create_publisher(PointStamped, GOAL, PUB_QOS)  # type: ignore
    est_pub = rclpy_node.create_publisher(PoseWithCovarianceStamped, POSE_ESTIMATE,  # type: ignore
                                          PUB_QOS)
    assert spin_for(rclpy_node, 60.0, lambda: goal_pub.get_subscription_count() >= 1
                    and est_pub.get_subscription_count() >= 1)
    goal_pub.publish(convert.goal_msg(0, (0.0, 0.05, -0.12)))
    cov = np.diag([1e-12, 1e-8, 1e-12])
    for k in range(300):
        est_pub.publish(convert.pose_estimate_msg(1_000_000_000 + k * 10_000_000,
                                                  (0.0, 0.0, -0.12), cov))
        spin_for(rclpy_node, 0.01)
    u_last = probe.cmds[-1][1]
    assert u_last > 1.0
    t_stop = time.monotonic()                  # the estimates stop here
    spin_for(rclpy_node, 2.0)
    zero_t = next((t for t, u in probe.cmds if t > t_stop and u == 0.0), None)
    assert zero_t is not None
    bound = 0.2 + abs(u_last) / MAX_ACCEL + 0.3
    assert zero_t - t_stop < bound, (zero_t - t_stop, bound)


def test_live_localizer_flags_a_real_stepout_known_start(procs: object, rclpy_node: object
                                                          ) -> None:
    """200 mm / 4 Hz steps out (the thesis's missing cell): the live localizer says so, and its
    uncertainty grows. It starts from a point prior at the true start (the name says so), so
    that the growth is the step-out's, not the end of an acquisition."""
    from std_msgs.msg import Float64MultiArray

    probe = Probe(rclpy_node)
    gap = ['-p', 'gap:=0.2']
    procs.start('rpm_sim', '--ros-args', *gap)  # type: ignore[attr-defined]
    procs.start('rpm_observer', '--ros-args', *gap)  # type: ignore[attr-defined]
    loc = procs.start('umd_localizer', '--ros-args', *gap,  # type: ignore[attr-defined]
                      '-p', 'acquire.initial_position_sigma:=0.001')
    cmd_pub = rclpy_node.create_publisher(Float64MultiArray, VELOCITY_COMMAND,  # type: ignore
                                          PUB_QOS)
    assert spin_for(rclpy_node, 60.0, lambda: cmd_pub.get_subscription_count() >= 1
                    and len(probe.poses) > 10)
    sd0 = probe.poses[-1][1]
    end = time.monotonic() + 12.0
    flagged = False
    while time.monotonic() < end:
        cmd_pub.publish(convert.velocity_command_msg(2.0 * math.pi * 4.0))
        spin_for(rclpy_node, 0.02)
        if probe.diag.get('umd_localizer', {}).get('coupled') == 'False':
            flagged = True
    assert flagged, probe.diag.get('umd_localizer')
    ys = [y for y, _ in probe.poses]
    assert all(abs(y) <= 0.25 for y in ys)
    assert probe.poses[-1][1] > 3.0 * sd0, (sd0, probe.poses[-1])
    assert loc.poll() is None
    procs.stop(loc, signal.SIGINT)  # type: ignore[attr-defined]
