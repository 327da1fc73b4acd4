"""``umd_localizer``: (rpm/joint_states, rpm/disturbance_torque[, rpm/pose]) -> umd/pose_estimate,
umd/estimate_state[, umd/pose_estimate_world]; wiring around :class:`LocalizerStream`. The
500 Hz topics go in and out as bytes (:mod:`msg_defs.cdr`)."""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped as PoseCov, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt8

from msg_defs import convert
from msg_defs.liveness import Liveness, Throttle
from msg_defs.ros_io import (LATCHED_QOS, PUB_QOS, SUB_QOS, NodeHelper, declare_specs, main_for,
                             pose_encoder, raw_joint_fields, raw_torque)
from msg_defs.topics import (DISTURBANCE_TORQUE, ESTIMATE_STATE, FRAME_WORLD, JOINT_STATES,
                             MAGNET_POSE, POSE_ESTIMATE, POSE_ESTIMATE_WORLD, EstimateState)
from umd_localizer.ekf import warm_up_kernel_in_background
from umd_localizer.settings import LocalizerSettings, localizer_specs
from umd_localizer.stream import Estimate, LocalizerStream

__all__ = ['LocalizerNode', 'main']

WATCHDOG_PERIOD = 0.02


class LocalizerNode(Node):
    """(rpm/joint_states, rpm/disturbance_torque) -> estimator -> umd/pose_estimate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('umd_localizer', **kwargs)
        self.helper = NodeHelper(self, hardware_id='umd_localizer')
        self.settings = LocalizerSettings.from_values(declare_specs(self, localizer_specs()))
        self.stream = LocalizerStream(self.settings.build(), joint_name=self.settings.joint_name,
                                      sample_rate=self.settings.params.sample_rate,
                                      pose_timeout=self.settings.pose_timeout)
        warm_up_kernel_in_background(self.settings.estimator_options())   # if it will be used
        self.live = Liveness(self.settings.stall_timeout, time.monotonic())
        self._gap_log = Throttle(1.0)     # s: at most one data-gap warning (and report) a second
        self.helper.add_validator(self._on_params)
        self._pub = self.create_publisher(PoseCov, POSE_ESTIMATE, PUB_QOS)
        self._pub_w = self.create_publisher(PoseCov, POSE_ESTIMATE_WORLD, PUB_QOS)
        self._enc, self._enc_w = pose_encoder(), pose_encoder(FRAME_WORLD)
        self.create_subscription(PoseStamped, MAGNET_POSE, self._on_pose, SUB_QOS)
        self._state_pub = self.create_publisher(UInt8, ESTIMATE_STATE, LATCHED_QOS)
        self._state: EstimateState | None = None
        for typ, topic, cb in ((JointState, JOINT_STATES, self._on_joint_state),   # as bytes
                               (WrenchStamped, DISTURBANCE_TORQUE, self._on_torque)):
            self.create_subscription(typ, topic, cb, SUB_QOS, raw=True)
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(1.0, self._report)
        self.get_logger().info(f'estimator {self.settings.estimator!r}, mode {self.settings.mode}')

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        new = self.settings.changed(changes)
        if new.rebuilds(self.settings):
            start = self.stream.restart(lambda y: new.build(umd_initial_position=y),
                                        new.params.umd_initial_position)
            self.get_logger().info(f'estimator rebuilt: {new.estimator!r}, mode {new.mode}, '
                                   f'from p_y {start:.4f} m')
        self.settings, self.stream.sample_rate = new, new.params.sample_rate
        self.stream.joint_name, self.stream.magnet.timeout = new.joint_name, new.pose_timeout
        self.live.stall_timeout = new.stall_timeout
        return None         # accepted

    def _on_joint_state(self, raw: bytes) -> None:
        before = self.stream.last_joint
        f = raw_joint_fields(raw)
        out = f if isinstance(f, str) else self.stream.push_joint(**f)
        if self.stream.last_joint != before and self.live.mark(time.monotonic()):
            self.get_logger().info('inputs resumed')      # an accepted sample ended a stall
            self._report()
        self._handle(out)

    def _on_pose(self, msg: PoseStamped) -> None:
        if isinstance(r := convert.magnet_pose_of(msg), str) or (r := self.stream.push_pose(*r)):
            self.helper.reject(r)

    def _on_torque(self, raw: bytes) -> None:
        t = raw_torque(raw)
        self._handle(t if isinstance(t, str) else self.stream.push_torque(*t))

    def _handle(self, out: Estimate | str | None) -> None:
        if out is None:
            return
        if isinstance(out, str):
            return self.helper.reject(out)
        if out.gap_s > 0.0 and (k := self._gap_log.due(time.monotonic())):
            step = out.gap_s + 1.0 / self.stream.sample_rate
            self.get_logger().warning(f'data gap of {step:.4f} s ({k} since the last report, '
                                      f'{self.stream.gaps} so far)')
            self._report()
        if out.p is None:
            return
        self._pub.publish(self._enc.encode(out.stamp_ns, out.p, out.cov))
        if self.stream.magnet.active:
            self._pub_w.publish(self._enc_w.encode(out.stamp_ns, out.p_world, out.cov))
        self._publish_state()
        if out.event is not None:
            self.get_logger().warning('estimator: ' + out.event)
            self._report()

    def _watchdog(self) -> None:
        if self.live.check(time.monotonic()):
            self.get_logger().warning(f'stall: no valid input for {self.live.stall_timeout:g} s')
            self._report()

    def _publish_state(self, again: bool = False) -> None:   # on change (again: always)
        state = self.stream.state(stalled=self.live.stalled)
        if again or state != self._state:
            self._state = state
            self._state_pub.publish(UInt8(data=int(state)))

    def _report(self) -> None:
        self._publish_state(again=True)
        s = self.settings
        rate = self.live.update_rate(time.monotonic(), self.stream.estimates)
        level, msg, vals = self.stream.status(stalled=self.live.stalled, rate_hz=rate, p0=s.p0)
        self.helper.publish_diagnostics(level, msg, {'estimator': s.estimator, 'mode': s.mode,
                                                     **vals})


main = main_for(LocalizerNode)
