"""``umd_controller``: umd/pose_estimate + umd/goal (+ rpm/pose) -> rpm/velocity_command (+
rpm/stage_command with ``follow``); wiring around :class:`umd_controller.stream.ControlStream`
(the node's rules: drive only while umd/estimate_state says COUPLED, search while ACQUIRING or
LOST) and the controller named by ``controller`` (default ``safe``)."""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped, TwistStamped
from std_msgs.msg import Float64MultiArray, UInt8

from msg_defs import convert
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, specs_of
from msg_defs.ros_io import (LATCHED_QOS, PUB_QOS, SUB_QOS, NodeHelper, command_encoder,
                             declare_specs, main_for, raw_pose_estimate)
from msg_defs.topics import (ESTIMATE_STATE, GOAL, MAGNET_POSE, POSE_ESTIMATE, STAGE_COMMAND,
                             VELOCITY_COMMAND)
from umd_controller.follow import FOLLOW_SPECS
from umd_controller.registry import CONTROLLERS
from umd_controller.safe import SAFE_PHYSICAL, SAFE_SPECS
from umd_controller.stream import ControlStream, StreamConfig, stream_parts

__all__ = ['ControllerNode', 'main', 'CONTROLLER_SPECS']

WATCHDOG_PERIOD = 0.02
_PHYS = ('sample_rate', *SAFE_PHYSICAL)
_STREAM = tuple(s.name for s in specs_of(StreamConfig))
CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name in _PHYS), *SAFE_SPECS, *FOLLOW_SPECS,
    *specs_of(StreamConfig),
    ParamSpec('controller', 'safe', '', f'controller: {" | ".join(CONTROLLERS)}',
              choices=CONTROLLERS),
)


class ControllerNode(Node):
    """umd/pose_estimate + umd/goal (+ umd/estimate_state) -> controller -> velocity command."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_controller', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_controller')
        self.vals = declare_specs(self, CONTROLLER_SPECS)
        ctl, cfg, belief = stream_parts(self.vals)
        self.stream = ControlStream(ctl, cfg, sample_rate=self.vals['sample_rate'],
                                    now=time.monotonic(), belief=belief)
        self.helper.add_validator(self._on_params)
        self._pub = self.create_publisher(Float64MultiArray, VELOCITY_COMMAND, PUB_QOS)
        self._pub_stage = self.create_publisher(TwistStamped, STAGE_COMMAND, PUB_QOS)
        self.create_subscription(PoseStamped, MAGNET_POSE, self._on_pose, SUB_QOS)
        self._enc = command_encoder()             # 500 Hz in and out as bytes (msg_defs.cdr)
        self.create_subscription(PoseWithCovarianceStamped, POSE_ESTIMATE, self._on_estimate,
                                 SUB_QOS, raw=True)
        self.create_subscription(PointStamped, GOAL, self._on_goal, SUB_QOS)
        self.create_subscription(UInt8, ESTIMATE_STATE, self._on_state, LATCHED_QOS)
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        new = {s.name: s.check(changes[s.name]) for s in CONTROLLER_SPECS if s.name in changes}
        vals = {**self.vals, **new}
        ctl, cfg, belief = stream_parts(vals)           # refuses bad values (ParameterError)
        if any(k not in _STREAM for k in new):
            self.stream.ctl = ctl
        self.stream.cfg, self.stream.sample_rate, self.vals = cfg, vals['sample_rate'], vals
        self.stream.configure_search(belief)
        return None

    def _on_state(self, msg: UInt8) -> None:
        if self.stream.set_state(int(msg.data), time.monotonic()):
            line = self.stream.state_line()
            if self.stream.usable:   # one severity per call site (rclpy caches it there)
                self.get_logger().info(line)
            else:
                self.get_logger().warning(line)
            self._report()

    def _on_goal(self, msg: PointStamped) -> None:
        try:
            changed, reason = self.stream.set_goal(convert.goal_of(msg))
        except (TypeError, ValueError, AttributeError) as exc:
            changed, reason = False, self.stream.refuse(f'malformed goal: {exc}')
        if reason:
            self.helper.reject(reason)
            self.get_logger().warning(f'goal refused: {reason}')
        elif changed and self.stream.goal is not None:
            self.get_logger().info(f'goal p_y = {self.stream.goal[1]:.4f} m')
            self._report()

    def _on_pose(self, msg: PoseStamped) -> None:
        if reason := self.stream.on_pose(convert.magnet_pose_of(msg), time.monotonic()):
            self.helper.reject(reason)

    def _publish(self, u: float | None) -> None:
        if u is not None:
            self._pub.publish(self._enc.encode(u))
        if self.stream.stage is not None:
            self._pub_stage.publish(convert.stage_command_msg(
                self.get_clock().now().nanoseconds, self.stream.stage))

    def _on_estimate(self, raw: bytes) -> None:
        e = raw_pose_estimate(raw)
        u, reason, resumed = ((None, e, False) if isinstance(e, str) else
                              self.stream.on_estimate(*e, time.monotonic()))
        if resumed:
            self.get_logger().info('estimates resumed')
            self._report()
        if reason:
            self.helper.reject(reason)
        self._publish(u)

    def _watchdog(self) -> None:
        u, why = self.stream.tick(time.monotonic())
        if why:
            self.get_logger().warning(f'{why}: ramping the command to zero')
            self._report()
        self._publish(u)

    def _report(self) -> None:
        level, msg, vals = self.stream.status()
        self.helper.publish_diagnostics(level, msg, {'controller': self.vals['controller'], **vals})


main = main_for(ControllerNode)
