"""Wiring of the ``rpm_sim`` node besides the sample loop: ``rpm/velocity_command`` in, the
timeouts' log lines, the simulated stage's ``rpm/pose`` out and ``rpm/stage_command``
in. The rules are in
:mod:`rpm_sim.driver` and :mod:`rpm_sim.stage`.
"""
from __future__ import annotations

import time
from typing import Any

from geometry_msgs.msg import PoseStamped, TwistStamped
from std_msgs.msg import Float64MultiArray

from msg_defs import convert
from msg_defs.ros_io import PUB_QOS, SUB_QOS
from msg_defs.topics import MAGNET_POSE, STAGE_COMMAND, VELOCITY_COMMAND
from rpm_sim.driver import DriverSample, SimDriver

__all__ = ['Wiring']


class Wiring:
    """Obeys the commands; publishes the magnet's pose (nothing of the stage without one)."""

    def __init__(self, node: Any, drv: SimDriver) -> None:
        self.node, self.drv = node, drv
        self.pub = None
        self._at_limit = False
        node.create_subscription(Float64MultiArray, VELOCITY_COMMAND, self._on_velocity, SUB_QOS)
        if drv.external is not None:        # the magnet follows a stage in another process
            node.create_subscription(PoseStamped, MAGNET_POSE, self._on_pose, SUB_QOS)
            node.get_logger().info('stage external: the magnet follows rpm/pose')
        if drv.stage is None:
            return
        self.pub = node.create_publisher(PoseStamped, MAGNET_POSE, PUB_QOS)
        node.create_subscription(TwistStamped, STAGE_COMMAND, self._on_command, SUB_QOS)
        o = drv.stage_options
        node.get_logger().info(
            f"stage '{o.stage}': travel +-{o.stage_travel:g} m (z +-{o.stage_travel_z:g} m), "
            f'{o.stage_max_speed:g} m/s, {o.stage_max_accel:g} m/s^2; rpm/pose at '
            f'{o.stage_pose_rate:g} Hz; tube half length {drv.options.tube_half_length:g} m')

    def _on_velocity(self, msg: Float64MultiArray) -> None:
        if isinstance(v := convert.velocity_command_of(msg), str):
            return self.node.helper.reject(v)
        self.drv.command(v, time.monotonic())

    def _on_pose(self, msg: PoseStamped) -> None:
        r = convert.magnet_pose_of(msg)
        if isinstance(r, str):
            return self.node.helper.reject(r)
        if reason := self.drv.external.pose(*r):      # type: ignore[union-attr]
            self.node.helper.reject(reason)

    def _on_command(self, msg: TwistStamped) -> None:
        v = convert.stage_command_of(msg)
        if isinstance(v, str):
            return self.node.helper.reject(v)
        self.drv.stage_command(v, time.monotonic())

    def tick(self, now: float) -> bool:
        """Apply both command timeouts; True when a report is due now (a stop began or ended,
        or the stage reached a travel limit)."""
        started, report = self.drv.apply_timeout(now)
        if started:
            self.node.get_logger().warning(
                f'no rpm/velocity_command for {self.drv.rule.config.timeout:g} s: ramping to '
                'zero')
        if self.drv.stage is None:
            return report
        if self.drv.apply_stage_timeout(now):
            self.node.get_logger().warning(
                f'no rpm/stage_command for {self.drv.stage_options.stage_command_timeout:g} s: '
                'stopping the stage')
            report = True
        at = bool(self.drv.stage.at_limit.any())
        if at and not self._at_limit:
            self.node.get_logger().warning('stage at its travel limit: the command pushing '
                                           'against it is not followed')
            report = True
        self._at_limit = at
        return report

    def publish(self, s: DriverSample) -> None:
        if self.pub is not None and s.pose_due and s.magnet is not None:
            self.pub.publish(convert.magnet_pose_msg(s.stamp_ns, s.magnet))
