"""The graph on a ros2_control system, remapped exactly as ``docs/real-motor.md`` says.

``test/fakes/fake_ros2_control.py`` publishes as ``joint_state_broadcaster`` does
(``/joint_states``, three joints, reliable, keep-last 10) and takes
``/velocity_controller/commands`` as a ForwardCommandController on the velocity interface;
the hardware behind it is ``rpm_sim``. The observer and the localizer pick ``magnet_joint``
out of the multi-joint message; the controller's commands go to the forward controller. The
loop closes through it: the roller reaches the goal within the graph test's bound.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import pytest

from conftest import REPO, Procs, spin_for

from msg_defs import convert
from msg_defs.ros_io import PUB_QOS, SUB_QOS

#: Same as test_graph.GOAL_BOUND (m).
GOAL_BOUND = 5e-3
GOAL_Y = 0.02
START_Y = -0.015   #: the true start (m); the localizer is told only its prior, centred on 0
GAP = 0.12
#: The graph's side of docs/real-motor.md's recipe (## ros2_control).
OBSERVER_ARGS = ('--ros-args', '-r', 'rpm/joint_states:=/joint_states',
                 '-p', 'joint_name:=magnet_joint')
LOCALIZER_ARGS = OBSERVER_ARGS
CONTROLLER_ARGS = ('--ros-args', '-r', 'rpm/velocity_command:=/velocity_controller/commands')


@pytest.mark.unit
def test_recipe_is_the_one_in_the_docs() -> None:
    text = (REPO / 'docs' / 'real-motor.md').read_text()
    assert '-r rpm/joint_states:=/joint_states -p joint_name:=magnet_joint' in text
    assert '-r rpm/velocity_command:=/velocity_controller/commands' in text


@pytest.mark.graph
def test_loop_closes_through_a_ros2_control_system(procs: Procs, rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped, PoseStamped

    node = rclpy_node
    true_y: list[tuple[float, float]] = []
    node.create_subscription(PoseStamped, 'umd/pose_true',
                             lambda m: true_y.append((time.monotonic(), m.pose.position.y)),
                             SUB_QOS)
    goal_pub = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    cfg = str(REPO / 'config' / 'default.yaml')
    procs.start('rpm_observer', *OBSERVER_ARGS, '--params-file', cfg)
    believed = ('-p', f'gap:={GAP + 0.0015}')     # a measured gap, 1.5 mm off the truth
    procs.start('umd_localizer', *LOCALIZER_ARGS, '--params-file', cfg, *believed)
    procs.start('umd_controller', *CONTROLLER_ARGS, '--params-file', cfg, *believed)
    procs.start(sys.executable, str(Path(__file__).parent / 'fakes' / 'fake_ros2_control.py'),
                name='controller_manager')
    assert spin_for(node, 60.0, lambda: node.count_subscribers('/joint_states') >= 2
                    and node.count_subscribers('hw/joint_states') >= 1
                    and node.count_publishers('/velocity_controller/commands') >= 1
                    and goal_pub.get_subscription_count() >= 1)
    # the roller is not where the localizer's prior is centred (0): nobody knows the start
    procs.start('rpm_sim', '--ros-args', '--params-file', cfg,
                '-p', f'umd_initial_position:={START_Y}',
                '-r', 'rpm/joint_states:=hw/joint_states',
                '-r', 'rpm/velocity_command:=hw/velocity_command',
                '-p', 'start_subscribers:=1')
    assert spin_for(node, 60.0, lambda: len(true_y) > 0)
    end = time.monotonic() + 25.0
    last_goal = 0.0
    while time.monotonic() < end:
        if time.monotonic() - last_goal > 1.0:
            goal_pub.publish(convert.goal_msg(0, (0.0, GOAL_Y, -GAP)))
            last_goal = time.monotonic()
        spin_for(node, 0.05)
    for name, p in procs.procs:
        assert p.poll() is None, f'{name} ended: {procs.log(name)[-2000:]}'
    y0 = true_y[0][1]
    final = true_y[-1][1]
    assert abs(y0 - GOAL_Y) > 3 * GOAL_BOUND        # it had to move
    assert abs(final - GOAL_Y) < GOAL_BOUND, (final, procs.log('umd_controller')[-1500:])
