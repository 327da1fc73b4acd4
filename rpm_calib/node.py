"""The live calibration run: drive the calibration motion through the contract and record it.

A thin node: it publishes ``rpm/velocity_command`` (std_msgs/Float64MultiArray, ``[Omega_des]``
in rad/s) along :func:`rpm_calib.core.calibration_motion`, and records every valid
``rpm/joint_states`` sample (validated as the observer validates them; rejections are counted,
never fatal). It sends 0 at the end and on any exit. The identification itself is
:func:`rpm_calib.core.identify`, run by ``umd_calibrate`` on what this node recorded.

It moves the motor: only run it with the roller removed (or far away) and the magnet free.
"""
from __future__ import annotations

import time
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs import convert
from msg_defs.errors import ParameterError
from msg_defs.ros_io import PUB_QOS, SUB_QOS, NodeHelper
from msg_defs.topics import JOINT_NAME, JOINT_STATES, VELOCITY_COMMAND
from rpm_calib.core import MotionConfig, Recording, calibration_motion, motion_setpoint

__all__ = ['CalibrationRunNode', 'Recording', 'record_live', 'COMMAND_PERIOD']

#: Period of the velocity commands, s (the set point is the motion at the current time).
COMMAND_PERIOD = 0.002


class CalibrationRunNode(Node):
    """rpm/joint_states -> recorded samples; the calibration motion -> rpm/velocity_command."""

    def __init__(self, motion: MotionConfig, joint_name: str = JOINT_NAME,
                 **kwargs: Any) -> None:
        super().__init__('umd_calibrate', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_calibrate')
        self.joint_name = joint_name
        self.knots_t, self.knots_w = calibration_motion(motion)
        self.duration = float(self.knots_t[-1])
        self._pub = self.create_publisher(Float64MultiArray, VELOCITY_COMMAND, PUB_QOS)
        self.create_subscription(JointState, JOINT_STATES, self._on_js, SUB_QOS)
        self.rows: list[tuple[int, float, float, float]] = []
        self.last_stamp: int | None = None
        self.t0: float | None = None
        self.done = False
        self.create_timer(COMMAND_PERIOD, self._send)

    def start(self) -> None:
        """Begin the motion now."""
        self.t0 = time.monotonic()

    def setpoint(self, t: float) -> float:
        """Omega_des (rad/s) at ``t`` s into the motion; 0 before and after."""
        return motion_setpoint(self.knots_t, self.knots_w, t)

    def _send(self) -> None:
        if self.t0 is None or self.done:
            return
        t = time.monotonic() - self.t0
        self._pub.publish(convert.velocity_command_msg(self.setpoint(t)))
        if t >= self.duration:
            self.done = True

    def _on_js(self, msg: JointState) -> None:
        if self.t0 is None:
            return
        try:
            s = convert.joint_sample(msg, self.last_stamp, self.joint_name)
        except (TypeError, ValueError, AttributeError) as exc:
            self.helper.reject(f'malformed joint state: {exc}')
            return
        if isinstance(s, str):
            self.helper.reject(s)
            return
        self.last_stamp = s.stamp_ns
        self.rows.append((s.stamp_ns, s.theta, s.omega, s.effort))

    def stop_motor(self) -> None:
        for _ in range(5):
            self._pub.publish(convert.velocity_command_msg(0.0))

    def recording(self) -> Recording:
        return Recording.from_rows(self.rows, rejected=self.helper.rejections.total)


def record_live(motion: MotionConfig, *, ros_args: list[str] | None = None,
                wait: float = 10.0, joint_name: str = JOINT_NAME) -> Recording:
    """Run the calibration motion on the live driver and return what it recorded.

    Waits up to ``wait`` s for a joint-state publisher; raises :class:`ParameterError` if
    there is none. The motor is commanded to 0 at the end and on any exit.
    """
    ctx = rclpy.Context()
    rclpy.init(args=ros_args, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    node = None
    try:
        node = CalibrationRunNode(motion, joint_name, context=ctx)
        ex.add_node(node)
        end = time.monotonic() + wait
        while time.monotonic() < end and node.count_publishers(JOINT_STATES) == 0:
            ex.spin_once(timeout_sec=0.05)
        if node.count_publishers(JOINT_STATES) == 0:
            msg = f'no publisher on {node.resolve_topic_name(JOINT_STATES)} within {wait:g} s'
            raise ParameterError(msg)
        node.start()
        while not node.done:
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.2                  # the last samples in flight
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        return node.recording()
    finally:
        if node is not None:
            node.stop_motor()
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
