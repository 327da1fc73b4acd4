"""Test-only stand-in for a vendor motor driver (ODrive/Dynamixel-like), used by graph tests.

It wraps the simulator, which the test starts remapped to private topics
(``rpm/joint_states:=sim/joint_states``, ``rpm/velocity_command:=sim/velocity_command``), and
speaks a vendor's conventions to the outside:

* ``sim/joint_states`` (contract) -> ``vendor/joint_states``: joint ``motor0``, angle in turns,
  velocity in turns/s, effort as a current in mA (by default);
* ``vendor/velocity_command`` (Float64MultiArray, turns/s) -> ``sim/velocity_command`` (rad/s).

Run: ``python test/fakes/fake_vendor_driver.py [--angle-unit turns] [--velocity-unit turns/s]
[--effort-kind current_mA] [--joint motor0] [--torque-constant 0.0302] [--ros-args ...]``.
"""
from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs.ros_io import PUB_QOS, SUB_QOS
from rpm_driver.units import DriverUnits


class FakeVendor(Node):
    def __init__(self, units: DriverUnits, joint: str) -> None:
        super().__init__('fake_vendor_driver')
        self.units, self.joint = units, joint
        self.pub = self.create_publisher(JointState, 'vendor/joint_states', PUB_QOS)
        self.cmd = self.create_publisher(Float64MultiArray, 'sim/velocity_command', PUB_QOS)
        self.create_subscription(JointState, 'sim/joint_states', self.on_js, SUB_QOS)
        self.create_subscription(Float64MultiArray, 'vendor/velocity_command', self.on_cmd,
                                 SUB_QOS)

    def on_js(self, msg: JointState) -> None:
        a, v, e = self.units.from_contract(theta=msg.position[0], omega=msg.velocity[0],
                                           effort=msg.effort[0])
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = 'vendor'
        out.name = [self.joint]
        out.position, out.velocity, out.effort = [a], [v], [e]
        self.pub.publish(out)

    def on_cmd(self, msg: Float64MultiArray) -> None:
        out = Float64MultiArray()
        out.data = [self.units.command_from_driver(float(x)) for x in msg.data]
        self.cmd.publish(out)


def main() -> None:
    argv = sys.argv
    ap = argparse.ArgumentParser()
    ap.add_argument('--angle-unit', default='turns')
    ap.add_argument('--velocity-unit', default='turns/s')
    ap.add_argument('--effort-kind', default='current_mA')
    ap.add_argument('--torque-constant', type=float, default=30.2e-3)
    ap.add_argument('--joint', default='motor0')
    a = ap.parse_args(remove_ros_args(argv)[1:])
    units = DriverUnits(angle_unit=a.angle_unit, velocity_unit=a.velocity_unit,
                        effort_kind=a.effort_kind, torque_constant=a.torque_constant)
    rclpy.init(args=argv)
    node = FakeVendor(units, a.joint)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
