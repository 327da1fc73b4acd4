"""``rpm_stage``: a simulated linear stage in its own process, as a lab's stage controller is:
publishes ``rpm/pose`` (the magnet centre in ``world``) at ``stage_pose_rate`` and obeys
``rpm/stage_command`` (:class:`rpm_sim.stage.StageDriver`: velocity loop, speed, acceleration
and travel limits, command timeout). Run ``rpm_sim`` with ``stage:=external`` beside it, so
that the simulated magnet follows the poses.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import PoseStamped, TwistStamped

from msg_defs import convert
from msg_defs.ros_io import PUB_QOS, SUB_QOS, NodeHelper, declare_specs, main_for
from msg_defs.topics import MAGNET_POSE, STAGE_COMMAND
from rpm_sim.stage import STAGE_SPECS, StageDriver, StageOptions

__all__ = ['StageNode', 'main']

#: the stage node's parameters: the stage's, with 'y' as the default axis set
STAGE_NODE_SPECS = tuple(s if s.name != 'stage' else dataclasses.replace(
    s, default='y', description="the stage's axes: 'y' or 'yz'", choices=('y', 'yz'))
    for s in STAGE_SPECS)


class StageNode(Node):
    """The stage: rpm/stage_command in, rpm/pose out, /diagnostics at 1 Hz."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_stage', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_stage')
        v = declare_specs(self, STAGE_NODE_SPECS)
        self.drv = StageDriver(StageOptions.from_mapping(v))
        self.helper.add_validator(lambda changes: 'the stage parameters are read at start-up; '
                                  'restart the node')
        self._pub = self.create_publisher(PoseStamped, MAGNET_POSE, PUB_QOS)
        self.create_subscription(TwistStamped, STAGE_COMMAND, self._on_command, SUB_QOS)
        self._last = time.monotonic()
        self._at_limit = False
        self.create_timer(1.0 / self.drv.options.stage_pose_rate, self._tick)
        self.create_timer(1.0, self._report)
        o = self.drv.options
        self.get_logger().info(
            f"stage '{o.stage}' at y = {o.stage_start:g} m: travel +-{o.stage_travel:g} m, "
            f'{o.stage_max_speed:g} m/s, {o.stage_max_accel:g} m/s^2; rpm/pose at '
            f'{o.stage_pose_rate:g} Hz')

    def _on_command(self, msg: TwistStamped) -> None:
        v = convert.stage_command_of(msg)
        if isinstance(v, str):
            return self.helper.reject(v)
        self.drv.command(v, time.monotonic())

    def _tick(self) -> None:
        now = time.monotonic()
        if self.drv.apply_timeout(now):
            self.get_logger().warning(
                f'no rpm/stage_command for {self.drv.options.stage_command_timeout:g} s: '
                'stopping the stage')
            self._report()
        dt = min(max(now - self._last, 0.0), 0.1)      # a stalled timer does not teleport
        self._last = now
        pos = self.drv.stage.step(dt)[0]
        self._pub.publish(convert.magnet_pose_msg(self.get_clock().now().nanoseconds, pos))
        at = bool(self.drv.stage.at_limit.any())
        if at and not self._at_limit:
            self.get_logger().warning('stage at its travel limit: the command pushing against '
                                      'it is not followed')
            self._report()
        self._at_limit = at

    def _report(self) -> None:
        warn = self.drv.warning
        self.helper.publish_diagnostics(1 if warn else 0, warn or 'ok', self.drv.status())


main = main_for(StageNode)
