"""Test-only synthetic motor driver with one chosen defect, for the checker's graph tests.

Publishes ``rpm/joint_states`` at ``--rate`` Hz: a motor turning at ``--omega`` rad/s with a
2000-count encoder and the backward-difference velocity of a plain driver, effort K_t*I with
noise. ``--fault`` breaks one thing: good, wrong_name, turns, rpm, mA, wrapped, best_effort,
backwards, nan, empty_effort, zero_stamp.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState

from msg_defs.convert import joint_state, ns_to_stamp
from msg_defs.ros_io import PUB_QOS

FAULTS = ('good', 'wrong_name', 'turns', 'rpm', 'mA', 'wrapped', 'best_effort', 'backwards',
          'nan', 'empty_effort', 'zero_stamp')
Q = 2 * math.pi / 2000


class Broken(Node):
    def __init__(self, fault: str, rate: float, omega: float) -> None:
        super().__init__('broken_driver')
        self.fault, self.h, self.omega = fault, 1.0 / rate, omega
        qos = PUB_QOS
        if fault == 'best_effort':
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pub = self.create_publisher(JointState, 'rpm/joint_states', qos)
        self.k = 0
        self.count = 0
        self.rng = np.random.default_rng(0)
        self.t0 = self.get_clock().now().nanoseconds
        self.w0 = time.monotonic()
        self.create_timer(self.h, self.tick)

    def tick(self) -> None:
        due = int((time.monotonic() - self.w0) / self.h) - self.k
        for _ in range(min(max(due, 0), 50)):
            self.step()

    def step(self) -> None:
        self.k += 1
        t = self.k * self.h
        c = math.floor(self.omega * t / Q)
        th, w = c * Q, (c - self.count) * Q / self.h
        self.count = c
        eff = 30.2e-3 * (0.05 + 3e-3 * self.rng.standard_normal())
        stamp = self.t0 + round(t * 1e9)
        f = self.fault
        if f == 'turns':
            th /= 2 * math.pi
        elif f == 'rpm':
            w *= 60 / (2 * math.pi)
        elif f == 'mA':
            eff = eff / 30.2e-3 * 1e3
        elif f == 'wrapped':
            th = math.remainder(th, 2 * math.pi)
        elif f == 'backwards' and self.k % 50 == 0:
            stamp -= 10_000_000
        elif f == 'nan' and self.k % 100 == 0:
            th = math.nan
        msg = joint_state(stamp, th, w, eff, 'motor0' if f == 'wrong_name' else 'rpm_joint')
        if f == 'empty_effort':
            msg.effort = []
        elif f == 'zero_stamp':
            msg.header.stamp = ns_to_stamp(0)
        self.pub.publish(msg)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--fault', choices=FAULTS, default='good')
    ap.add_argument('--rate', type=float, default=500.0)
    ap.add_argument('--omega', type=float, default=6.0)
    a = ap.parse_args(remove_ros_args(sys.argv)[1:])
    rclpy.init(args=sys.argv)
    node = Broken(a.fault, a.rate, a.omega)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
