"""The simulated motor driver as a ROS 2 node (thin shell around :class:`rpm_sim.model.Simulator`).

Publishes ``rpm/joint_states`` and ``umd/pose_true`` at ``sample_rate`` (and ``/clock`` before
every sample when ``publish_clock`` is true), obeys ``rpm/velocity_command`` and reports on
``/diagnostics``. The last command is held for ``command_timeout`` s (default 0.5; 0 holds it
forever); then the magnet is ramped to zero at ``command_ramp_rate`` (rad/s^2), as a real driver
must do when its commander goes silent (:mod:`msg_defs.command`).

Timing: a timer at ``sample_rate`` steps, in each callback, as many samples as the wall clock
says are due (at most :data:`MAX_CATCH_UP`), so the average rate holds even when a callback is
late. Stamps are ``start + k / sample_rate`` (node clock at start), or ``k / sample_rate`` (sim
time) with ``publish_clock``. If the node falls more than :data:`MAX_BACKLOG_S` behind the wall
clock, the backlog is dropped and the stamps jump: a data gap the consumers can see.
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
from msg_defs.command import COMMAND_SPECS, CommandTimeout, CommandTimeoutConfig
from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, PhysicalParams
from msg_defs.ros_io import (NODE_EXECUTOR, PUB_QOS, SUB_QOS, NodeHelper, declare_specs,
                             declare_value, main_for)
from msg_defs.topics import CLOCK, JOINT_NAME, JOINT_STATES, POSE_TRUE, VELOCITY_COMMAND
from rpm_sim.model import Sample, SimOptions, Simulator

__all__ = ['SimNode', 'main', 'MAX_CATCH_UP', 'MAX_BACKLOG_S']

#: Most samples stepped in one timer callback.
MAX_CATCH_UP = 50
#: Backlog (s) beyond which the simulator gives up catching up and lets the stamps jump.
MAX_BACKLOG_S = 0.5

_OPTION_DOC = {
    'substeps': 'integration sub-steps per sample [-]',
    'current_noise': 'current-sense noise, rms per sample [A]',
    'encoder_counts': 'encoder counts per revolution [-]',
    'supply_voltage': 'PI output saturation +-V [V]',
    'velocity_kp': 'velocity-loop proportional gain [V*s/rad]',
    'velocity_ki': 'velocity-loop integral gain [V/rad]',
    'roller_model': "roller rotation model: 'overdamped' or 'inertial'",
    'umd_density': 'roller density, inertial model only [kg/m^3]',
    'cogging_torque': 'amplitude of an unmodelled cogging torque [N*m]',
    'cogging_order': 'cogging periods per revolution [-]',
    'tube_half_length': 'the roller stops at |p_y| = this [m]',
    'umd_held': 'roller translation constrained (thesis Fig. 5)',
    'stepout_window': "seconds without a pole slip before 'coupled' again [s]",
    'seed': 'random seed of the sensor noise [-]',
}
#: Changing these needs a restart (they fix the time base and the discretisation).
_RESTART_ONLY = ('sample_rate', 'substeps', 'seed')


def _option_value(name: str, value: Any, default: Any) -> Any:
    """Coerce one SimOptions value to the field's type, or raise ParameterError naming it."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            msg = f'parameter {name!r} must be a bool, got {value!r}'
            raise ParameterError(msg)
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            msg = f'parameter {name!r} must be an integer, got {value!r}'
            raise ParameterError(msg)
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            msg = f'parameter {name!r} must be a number, got {value!r}'
            raise ParameterError(msg)
        return float(value)
    if not isinstance(value, str):
        msg = f'parameter {name!r} must be a string, got {value!r}'
        raise ParameterError(msg)
    return value


class SimNode(Node):
    """The simulated driver: motor, magnet, roller and sensors at ``sample_rate``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rpm_sim', **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_sim')
        # ---- parameters: all declared here
        self.params = PhysicalParams(**declare_specs(self, PHYSICAL_SPECS))
        defaults = SimOptions()
        opts: dict[str, Any] = {}
        for f in dataclasses.fields(SimOptions):
            d = getattr(defaults, f.name)
            raw = declare_value(self, f.name, d, _OPTION_DOC.get(f.name, f.name))
            opts[f.name] = _option_value(f.name, raw, d)
        self.options = SimOptions(**opts)
        self.publish_clock = bool(declare_value(
            self, 'publish_clock', False,
            'publish /clock; stamps start at 0 (sim time) instead of the node clock'))
        self.start_subscribers = int(declare_value(
            self, 'start_subscribers', 0, 'hold the first sample until rpm/joint_states has '
            'this many matched subscribers (0: start at once)'))
        if self.start_subscribers < 0:
            msg = f'parameter start_subscribers = {self.start_subscribers} must be >= 0'
            raise ParameterError(msg)
        self.cmd_rule = CommandTimeout(CommandTimeoutConfig.from_mapping(
            declare_specs(self, COMMAND_SPECS)))
        self.helper.add_validator(self._validate)
        # ---- core and I/O
        self.sim = Simulator(self.params, self.options, n=1)
        self._pub_js = self.create_publisher(JointState, JOINT_STATES, PUB_QOS)
        self._pub_true = self.create_publisher(PoseStamped, POSE_TRUE, PUB_QOS)
        self._pub_clock = (self.create_publisher(Clock, CLOCK, PUB_QOS)
                           if self.publish_clock else None)
        self.create_subscription(Float64MultiArray, VELOCITY_COMMAND, self._on_command, SUB_QOS)
        self.omega_des = 0.0
        self.k = 0                        # samples stepped
        self.skipped = 0                  # samples dropped when too far behind
        self.backlog_resets = 0
        self.commands = 0
        self._t0_ns = 0 if self.publish_clock else self.get_clock().now().nanoseconds
        self._wall0 = time.monotonic()
        self._coupled: bool | None = None
        self._last: Sample | None = None
        self._rate_k, self._rate_wall = 0, self._wall0
        self._rate = 0.0
        self._cmd_timed_out = False
        self.command_timeouts = 0
        self._timer = self.create_timer(1.0 / self.params.sample_rate, self._on_timer)
        self.create_timer(1.0, self._report)
        self.get_logger().info(
            f'simulating at {self.params.sample_rate:g} Hz, gap {self.params.gap:g} m, start '
            f'p_y {self.params.umd_initial_position:g} m, clock '
            f"{'sim (/clock)' if self.publish_clock else 'node'}")

    # ------------------------------------------------------------------ parameters
    def _validate(self, changes: dict[str, Any]) -> str | None:
        for name in _RESTART_ONLY:
            if name in changes and changes[name] != self.get_parameter(name).value:
                return f'parameter {name!r} cannot change while running; restart the node'
        if 'start_subscribers' in changes and (
                not isinstance(changes['start_subscribers'], int)
                or changes['start_subscribers'] < 0):
            return "parameter 'start_subscribers' must be an integer >= 0"
        if 'publish_clock' in changes:
            return "parameter 'publish_clock' cannot change while running; restart the node"
        if 'command_timeout' in changes or 'command_ramp_rate' in changes:
            cfg = self.cmd_rule.config
            self.cmd_rule.set_config(CommandTimeoutConfig(   # raises ParameterError if bad
                timeout=float(changes.get('command_timeout', cfg.timeout)),
                ramp_rate=float(changes.get('command_ramp_rate', cfg.ramp_rate))))
        phys = {k: v for k, v in changes.items() if k in PhysicalParams.__dataclass_fields__}
        optf = {f.name: f for f in dataclasses.fields(SimOptions)}
        defaults = SimOptions()
        opts = {k: _option_value(k, v, getattr(defaults, k)) for k, v in changes.items()
                if k in optf}
        for k, v in phys.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f'parameter {k!r} must be a number, got {v!r}'
        new_params = self.params.replace(**{k: float(v) for k, v in phys.items()})
        new_options = dataclasses.replace(self.options, **opts)
        if phys or opts:
            self._rebuild(new_params, new_options)
        return None

    def _rebuild(self, params: PhysicalParams, options: SimOptions) -> None:
        """Apply new truth/options, carrying the simulated state over (the run continues)."""
        old = self.sim.state
        sim = Simulator(params, options, n=1)
        st = dataclasses.replace(old)
        if params.gap != self.params.gap:
            st.p_rob = old.p_rob.copy()
            st.p_rob[:, 2] = -params.gap         # the magnet was moved
        sim.state = st
        self.sim, self.params, self.options = sim, params, options
        self.get_logger().info('simulator parameters changed; state carried over')

    # ------------------------------------------------------------------ I/O
    def _on_command(self, msg: Float64MultiArray) -> None:
        v = convert.velocity_command_of(msg)
        if isinstance(v, str):
            self.helper.reject(v)
            return
        self.cmd_rule.feed(v, time.monotonic())
        self.omega_des = v
        self.commands += 1

    def _on_timer(self) -> None:
        if self.k == 0 and self.skipped == 0 and self.start_subscribers:
            if self._pub_js.get_subscription_count() < self.start_subscribers:
                self._wall0 = time.monotonic()
                return
            self.start_subscribers = 0
            self.get_logger().info('subscribers matched: starting')
        self._apply_command_rule()
        h = self.sim.h
        due = int((time.monotonic() - self._wall0) / h) - (self.k + self.skipped)
        if due * h > MAX_BACKLOG_S and not self.publish_clock:
            drop = due - 1
            self.skipped += drop
            self.backlog_resets += 1
            self.sim.reset_count()
            self.get_logger().warning(
                f'{drop * h:.3f} s behind the wall clock: dropped {drop} samples '
                f'({self.backlog_resets} time(s)); stamps jump')
            due = 1
        for _ in range(min(max(due, 0), MAX_CATCH_UP)):
            self._step_once()

    def _apply_command_rule(self) -> None:
        """The command to apply now: the last one, or the timeout's stop ramp."""
        now = time.monotonic()
        # only a non-zero command that went silent is overridden (and reported)
        timed_out = self.cmd_rule.timed_out(now) and self.cmd_rule.command != 0.0
        before = self.omega_des
        self.omega_des = self.cmd_rule.value(now)
        if timed_out and not self._cmd_timed_out:
            self.command_timeouts += 1
            self.get_logger().warning(
                f'no rpm/velocity_command for {self.cmd_rule.config.timeout:g} s: ramping the '
                f'magnet from {before:.3f} rad/s to zero')
        if timed_out != self._cmd_timed_out or (timed_out and before != 0.0
                                                and self.omega_des == 0.0):
            self._cmd_timed_out = timed_out
            self._report()         # the stamps of these reports time the stop

    def _step_once(self) -> None:
        s = self.sim.step(self.omega_des)
        self.k += 1
        stamp = self._t0_ns + round((self.k + self.skipped) * 1e9 * self.sim.h)
        if self._pub_clock is not None:
            self._pub_clock.publish(convert.clock_msg(stamp))
        th, w, eff = float(s.theta[0]), float(s.omega[0]), float(s.effort[0])
        p = s.p[0].tolist()
        if all(math.isfinite(v) for v in (th, w, eff, *p)):
            self._pub_js.publish(convert.joint_state(stamp, th, w, eff, JOINT_NAME))
            self._pub_true.publish(convert.pose_true_msg(stamp, p, float(s.psi[0])))
        else:  # pragma: no cover - the integrator is stable; never publish NaN anyway
            self.helper.reject('non-finite simulator state')
        self._last = s
        coupled = bool(s.coupled[0])
        if coupled != self._coupled:
            was = self._coupled
            self._coupled = coupled
            if was is not None:
                self.get_logger().warning('roller ' + ('re-coupled' if coupled else
                                                       'stepped out (pole slip)'))
                self._report()

    def _report(self) -> None:
        now = time.monotonic()
        if now - self._rate_wall > 0.5:
            self._rate = (self.k - self._rate_k) / (now - self._rate_wall)
            self._rate_k, self._rate_wall = self.k, now
        s = self._last
        coupled = True if self._coupled is None else self._coupled
        level = 0 if coupled and self.backlog_resets == 0 else 1
        msg = 'coupled' if coupled else 'stepped out'
        if self.backlog_resets:
            msg += f', fell behind real time {self.backlog_resets} time(s)'
        if self._cmd_timed_out:
            level = max(level, 1)
            msg += ', command timed out: stopping' if self.omega_des else ', command timed out'
        self.helper.publish_diagnostics(level, msg, {
            'rate_hz': f'{self._rate:.1f}', 'sample_rate_hz': self.params.sample_rate,
            'samples': self.k, 'skipped_samples': self.skipped,
            'sim_time_s': f'{self.sim.state.t:.3f}', 'coupled': coupled,
            'slips': int(s.slips[0]) if s is not None else 0,
            'omega_des': f'{self.omega_des:.4f}', 'commands': self.commands,
            'rejected_commands': self.helper.rejections.total,
            'command_timed_out': self._cmd_timed_out, 'command_timeouts': self.command_timeouts,
            'command_age_s': f'{min(self.cmd_rule.age(time.monotonic()), 1e9):.3f}',
        })


main = main_for(SimNode, NODE_EXECUTOR)
