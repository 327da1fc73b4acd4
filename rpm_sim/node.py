"""``rpm_sim``: the simulated motor driver as a ROS 2 node (wiring around
:class:`rpm_sim.model.Simulator`, paced by :class:`rpm_sim.pacing.Pacer`).

Publishes ``rpm/joint_states`` and ``umd/pose_true`` at ``sample_rate`` (and ``/clock`` before
every sample when ``publish_clock`` is true), obeys ``rpm/velocity_command`` (holding the last
command) and reports on ``/diagnostics``. Stamps are the node clock at start plus
``k / sample_rate``, or ``k / sample_rate`` (sim time) with ``publish_clock``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from rclpy.node import Node
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs import convert
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, PhysicalParams, specs_of
from msg_defs.ros_io import PUB_QOS, SUB_QOS, NodeHelper, declare_specs, main_for
from msg_defs.topics import CLOCK, JOINT_NAME, JOINT_STATES, POSE_TRUE, VELOCITY_COMMAND
from rpm_sim.model import Sample, SimOptions, Simulator
from rpm_sim.pacing import Pacer

__all__ = ['SimNode', 'main', 'SIM_SPECS']

_OPTIONS = tuple(s.name for s in specs_of(SimOptions))
SIM_SPECS: tuple[ParamSpec, ...] = (
    *PHYSICAL_SPECS, *specs_of(SimOptions),
    ParamSpec('publish_clock', False, '', 'publish /clock; stamps start at 0 (sim time) instead '
              'of the node clock'),
    ParamSpec('start_subscribers', 0, '', 'hold the first sample until rpm/joint_states has '
              'this many matched subscribers (0: start at once)', 0, 1000),
)
#: Changing these needs a restart (they fix the time base and the discretisation).
_RESTART_ONLY = ('sample_rate', 'substeps', 'seed', 'publish_clock')


class SimNode(Node):
    """The simulated driver: motor, magnet, roller and sensors at ``sample_rate``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_sim', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_sim')
        v = self.vals = declare_specs(self, SIM_SPECS)
        self.params = PhysicalParams.from_mapping(v)
        self.options = SimOptions(**{k: v[k] for k in _OPTIONS})
        self.helper.add_validator(self._on_params)
        self.sim = Simulator(self.params, self.options, n=1)
        self._pub_js = self.create_publisher(JointState, JOINT_STATES, PUB_QOS)
        self._pub_true = self.create_publisher(PoseStamped, POSE_TRUE, PUB_QOS)
        self._pub_clock = (self.create_publisher(Clock, CLOCK, PUB_QOS)
                           if v['publish_clock'] else None)
        self.create_subscription(Float64MultiArray, VELOCITY_COMMAND, self._on_command, SUB_QOS)
        self.omega_des, self.commands = 0.0, 0
        self.pacer = Pacer(self.sim.h, now=time.monotonic(), drop_backlog=not v['publish_clock'])
        self._t0_ns = 0 if v['publish_clock'] else self.get_clock().now().nanoseconds
        self._coupled: bool | None = None
        self._last: Sample | None = None
        self._rate_k, self._rate_wall, self._rate = 0, time.monotonic(), 0.0
        self.create_timer(self.sim.h, self._on_timer)
        self.create_timer(1.0, self._report)
        self.get_logger().info(
            f'simulating at {self.params.sample_rate:g} Hz, gap {self.params.gap:g} m, start '
            f"p_y {self.params.umd_initial_position:g} m, clock "
            f"{'sim (/clock)' if v['publish_clock'] else 'node'}")

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        for name in _RESTART_ONLY:
            if name in changes and changes[name] != self.vals[name]:
                return f'parameter {name!r} cannot change while running; restart the node'
        vals = {**self.vals, **{s.name: s.check(changes[s.name]) for s in SIM_SPECS
                                if s.name in changes}}
        params = PhysicalParams.from_mapping(vals)
        options = SimOptions(**{k: vals[k] for k in _OPTIONS})
        if params != self.params or options != self.options:
            sim = Simulator(params, options, n=1)
            st = dataclasses.replace(self.sim.state)          # the run continues
            if params.gap != self.params.gap:
                st.p_rob = st.p_rob.copy()
                st.p_rob[:, 2] = -params.gap                  # the magnet was moved
            sim.state = st
            self.sim, self.params, self.options = sim, params, options
            self.get_logger().info('simulator parameters changed; state carried over')
        self.vals = vals
        return None

    def _on_command(self, msg: Float64MultiArray) -> None:
        v = convert.velocity_command_of(msg)
        if isinstance(v, str):
            self.helper.reject(v)
            return
        self.omega_des = v
        self.commands += 1

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self.pacer.k == 0 and self.vals['start_subscribers']:
            if self._pub_js.get_subscription_count() < self.vals['start_subscribers']:
                self.pacer.restart(now)
                return
            self.vals['start_subscribers'] = 0
            self.get_logger().info('subscribers matched: starting')
        steps, dropped = self.pacer.due(now)
        if dropped:
            self.sim.reset_count()
            self.get_logger().warning(
                f'{dropped * self.sim.h:.3f} s behind the wall clock: dropped {dropped} samples '
                f'({self.pacer.backlog_resets} time(s)); stamps jump')
        for _ in range(steps):
            self._step_once()

    def _step_once(self) -> None:
        s = self._last = self.sim.step(self.omega_des)
        stamp = self.pacer.next_stamp_ns(self._t0_ns)
        if self._pub_clock is not None:
            self._pub_clock.publish(convert.clock_msg(stamp))
        th, w, eff = float(s.theta[0]), float(s.omega[0]), float(s.effort[0])
        p = s.p[0].tolist()
        if all(math.isfinite(x) for x in (th, w, eff, *p)):
            self._pub_js.publish(convert.joint_state(stamp, th, w, eff, JOINT_NAME))
            self._pub_true.publish(convert.pose_true_msg(stamp, p, float(s.psi[0])))
        else:  # pragma: no cover - the integrator is stable; never publish NaN anyway
            self.helper.reject('non-finite simulator state')
        coupled, was = bool(s.coupled[0]), self._coupled
        self._coupled = coupled
        if was is not None and coupled != was:
            self.get_logger().warning('roller ' + ('re-coupled' if coupled else
                                                   'stepped out (pole slip)'))
            self._report()

    def _report(self) -> None:
        now, pc = time.monotonic(), self.pacer
        if now - self._rate_wall > 0.5:
            self._rate = (pc.k - self._rate_k) / (now - self._rate_wall)
            self._rate_k, self._rate_wall = pc.k, now
        coupled = True if self._coupled is None else self._coupled
        msg = ('coupled' if coupled else 'stepped out') + (
            f', fell behind real time {pc.backlog_resets} time(s)' if pc.backlog_resets else '')
        self.helper.publish_diagnostics(0 if coupled and not pc.backlog_resets else 1, msg, {
            'rate_hz': f'{self._rate:.1f}', 'sample_rate_hz': self.params.sample_rate,
            'samples': pc.k, 'skipped_samples': pc.skipped,
            'sim_time_s': f'{self.sim.state.t:.3f}', 'coupled': coupled,
            'slips': int(self._last.slips[0]) if self._last is not None else 0,
            'omega_des': f'{self.omega_des:.4f}', 'commands': self.commands,
            'rejected_commands': self.helper.rejections.total,
        })


main = main_for(SimNode)
