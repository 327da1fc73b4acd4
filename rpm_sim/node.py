"""``rpm_sim``: the simulated driver, wiring around :class:`rpm_sim.driver.SimDriver`. Publishes
``rpm/joint_states`` and ``umd/pose_true`` at ``sample_rate`` (``/clock`` first with
``publish_clock``), obeys ``rpm/velocity_command`` until ``command_timeout`` ramps it to zero;
with a ``stage``, also ``rpm/pose`` and ``rpm/stage_command`` (:mod:`rpm_sim.wiring`).
"""
from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msg_defs import convert
from msg_defs.command import COMMAND_SPECS, CommandTimeoutConfig
from msg_defs.liveness import Liveness
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, PhysicalParams, arrays_of, specs_of
from msg_defs.ros_io import (PUB_QOS, NodeHelper, declare_array_specs, declare_specs,
                             joint_state_encoder, main_for, pose_true_encoder)
from msg_defs.topics import CLOCK, JOINT_NAME, JOINT_STATES, POSE_TRUE
from rpm_sim.driver import SimDriver
from rpm_sim.model import SimOptions
from rpm_sim.stage import STAGE_SPECS, StageOptions
from rpm_sim.wiring import Wiring

__all__ = ['SimNode', 'main', 'SIM_SPECS']

_ARRAYS = arrays_of(SimOptions)
_OPTIONS = tuple(s.name for s in (*specs_of(SimOptions), *_ARRAYS))
SIM_SPECS: tuple[ParamSpec, ...] = (
    *PHYSICAL_SPECS, *specs_of(SimOptions),
    ParamSpec('publish_clock', False, '', 'publish /clock; stamps start at 0 (sim time) instead '
              'of the node clock'),
    ParamSpec('start_subscribers', 0, '', 'hold the first sample until rpm/joint_states has '
              'this many matched subscribers (0: start at once)', 0, 1000),
    *COMMAND_SPECS, *STAGE_SPECS,
)
_RESTART_ONLY = ('sample_rate', 'substeps', 'seed', 'publish_clock',  # fix the time base
                 *(s.name for s in STAGE_SPECS))


class SimNode(Node):
    """The simulated driver: motor, magnet, roller and sensors at ``sample_rate``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_sim', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_sim')
        v = self.vals = {**declare_specs(self, SIM_SPECS), **declare_array_specs(self, _ARRAYS)}
        self.drv = SimDriver(PhysicalParams.from_mapping(v),
                             SimOptions(**{k: v[k] for k in _OPTIONS}),
                             t0_ns=0 if v['publish_clock'] else self.get_clock().now().nanoseconds,
                             drop_backlog=not v['publish_clock'], now=time.monotonic(),
                             timeout=CommandTimeoutConfig.from_mapping(v),
                             stage=StageOptions.from_mapping(v))
        self.helper.add_validator(self._on_params)
        self._pub_js = self.create_publisher(JointState, JOINT_STATES, PUB_QOS)
        self._pub_true = self.create_publisher(PoseStamped, POSE_TRUE, PUB_QOS)
        self._enc_js, self._enc_true = joint_state_encoder(JOINT_NAME), pose_true_encoder()
        self._pub_clock = (self.create_publisher(Clock, CLOCK, PUB_QOS)
                           if v['publish_clock'] else None)
        self.wiring = Wiring(self, self.drv)
        self.live = Liveness(math.inf, time.monotonic())            # the output rate
        self.create_timer(self.drv.sim.h, self._on_timer)
        self.create_timer(1.0, self._report)
        self.get_logger().info(f"simulating at {v['sample_rate']:g} Hz, gap {v['gap']:g} m, clock "
                               f"{'sim (/clock)' if v['publish_clock'] else 'node'}")

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        for name in _RESTART_ONLY:
            if name in changes and changes[name] != self.vals[name]:
                return f'parameter {name!r} cannot change while running; restart the node'
        vals = {**self.vals, **{s.name: s.check(changes[s.name]) for s in (*SIM_SPECS, *_ARRAYS)
                                if s.name in changes}}
        self.drv.rule.set_config(CommandTimeoutConfig.from_mapping(vals))
        if self.drv.reconfigure(PhysicalParams.from_mapping(vals),
                                SimOptions(**{k: vals[k] for k in _OPTIONS})):
            self.get_logger().info('simulator parameters changed; state carried over')
        self.vals = vals
        return None

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self.vals['start_subscribers']:
            origin = None if self.vals['publish_clock'] else self.get_clock().now().nanoseconds
            if not self.drv.start_when(self._pub_js.get_subscription_count(),
                                       self.vals['start_subscribers'], now, origin):
                return
            self.vals['start_subscribers'] = 0
            self.get_logger().info('subscribers matched: starting')
        if self.wiring.tick(now):    # the stamps of these reports time the stops
            self._report()
        steps, dropped = self.drv.due(now)
        if dropped:
            self.get_logger().warning(
                f'{dropped * self.drv.sim.h:.3f} s behind the wall clock: dropped {dropped} '
                f'samples ({self.drv.pacer.backlog_resets} time(s)); stamps jump')
        for _ in range(steps):
            s = self.drv.step()
            if self._pub_clock is not None:
                self._pub_clock.publish(convert.clock_msg(s.stamp_ns))
            if not s.finite:  # pragma: no cover - the integrator is stable; never publish NaN
                self.helper.reject('non-finite simulator state')
                continue
            self._pub_js.publish(self._enc_js.encode(s.stamp_ns, s.theta, s.omega, s.effort))
            self._pub_true.publish(self._enc_true.encode(s.stamp_ns, *s.p,
                                                         *convert.pose_true_quaternion(s.psi)))
            self.wiring.publish(s)
            if s.coupled_changed:
                self.get_logger().warning('roller ' + ('re-coupled' if self.drv.coupled else
                                                       'stepped out (pole slip)'))
                self._report()

    def _report(self) -> None:
        now = time.monotonic()
        level, msg, vals = self.drv.status(self.live.update_rate(now, self.drv.pacer.k), now)
        self.helper.publish_diagnostics(level, msg, {**vals, 'rejected_commands':
                                                     self.helper.rejections.total})


main = main_for(SimNode)
