"""``python test/fakes/fake_ros2_control.py``: what a ros2_control system puts on the wire.

Stands in for ``controller_manager`` with a ``joint_state_broadcaster`` and a
``ForwardCommandController`` (``interface_name: velocity``, ``joints: [magnet_joint]``):

* every ``hw/joint_states`` sample of the hardware (here ``rpm_sim``, remapped) is republished
  on ``/joint_states`` as the broadcaster does: all joints of the robot in one message
  (``arm_joint``, ``magnet_joint``, ``stage_joint``; the other joints' velocity NaN, as an
  unread interface is), reliable, keep-last 10;
* every ``/velocity_controller/commands`` (Float64MultiArray, one value per joint, rad/s) is
  handed to the hardware on ``hw/velocity_command``.
Not an entry point; ``test/test_ros2_control.py`` runs it.
"""
from __future__ import annotations

import math
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs.ros_io import PUB_QOS, SUB_QOS

__all__ = ['main', 'JOINTS']

JOINTS = ('arm_joint', 'magnet_joint', 'stage_joint')
#: joint_state_broadcaster's publisher: reliable, keep-last 10 (rclcpp's SystemDefaultsQoS)
BROADCASTER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def main() -> None:
    rclpy.init(args=sys.argv)
    node = rclpy.create_node('controller_manager')
    out = node.create_publisher(JointState, '/joint_states', BROADCASTER_QOS)
    hw_cmd = node.create_publisher(Float64MultiArray, 'hw/velocity_command', PUB_QOS)

    def on_js(m: JointState) -> None:
        js = JointState()
        js.header = m.header
        js.name = list(JOINTS)
        js.position = [0.3, float(m.position[0]), -0.1]
        js.velocity = [math.nan, float(m.velocity[0]), math.nan]
        js.effort = [0.0, float(m.effort[0]), 0.0]
        out.publish(js)

    def on_cmd(m: Float64MultiArray) -> None:
        if len(m.data) == 1:          # ForwardCommandController: one value per joint
            hw_cmd.publish(m)

    node.create_subscription(JointState, 'hw/joint_states', on_js, SUB_QOS)
    node.create_subscription(Float64MultiArray, '/velocity_controller/commands', on_cmd,
                             BROADCASTER_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
