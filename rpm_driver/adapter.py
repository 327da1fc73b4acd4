"""``rpm_driver_adapter``: turns a driver's JointState in other conventions into the contract.

A motor driver that is not the simulator rarely speaks the contract exactly: ros2_control's
joint_state_broadcaster names the joint after the URDF, ODrive reports turns, turns/s and a
current in A, Dynamixel a current in mA. This node converts, by parameters, and nothing else:

* ``input_topic`` (sensor_msgs/JointState in the driver's units) -> ``rpm/joint_states``
  (contract: ``name=['rpm_joint']``, rad, rad/s, K_t*I in N*m), every sample validated;
* ``rpm/velocity_command`` (rad/s) -> ``output_command_topic`` (std_msgs/Float64MultiArray in
  the driver's velocity unit).

Parameters: ``input_topic``, ``output_command_topic``, ``input_joint_name`` ('' = the message's
only joint), ``angle_unit`` (rad|turns|deg), ``velocity_unit`` (rad/s|turns/s|rpm|deg/s),
``effort_kind`` (torque|current_A|current_mA), ``torque_constant`` (N*m/A, shared name),
``input_qos`` (reliable|sensor_data), ``stamp_source`` (header|receipt), ``stall_timeout`` (s),
``command_timeout`` (s, default 0.5; 0 disables) and ``command_ramp_rate`` (rad/s^2).
Units, joint name, torque constant, stall timeout and the command timeout can change at run
time; topics and QoS cannot (the change is refused with the reason).

Command timeout (:mod:`msg_defs.command`): when no ``rpm/velocity_command`` arrived for
``command_timeout`` s, the adapter itself sends the driver a ramp to zero at
``command_ramp_rate`` (every 20 ms, then one final 0), so the magnet stops even if the
workstation or the link died. A new command is forwarded at once, as before.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs.command import COMMAND_SPECS, CommandTimeout, CommandTimeoutConfig
from msg_defs.convert import joint_state, stamp_to_ns, velocity_command_of, velocity_command_msg
from msg_defs.errors import ParameterError
from msg_defs.params import PHYSICAL_SPECS, check_range
from msg_defs.ros_io import PUB_QOS, SENSOR_QOS, SUB_QOS, NodeHelper, \
    declare_specs, declare_value, main_for
from msg_defs.topics import JOINT_NAME, JOINT_STATES, VELOCITY_COMMAND
from rpm_driver.units import DriverUnits
from msg_defs.validate import check_joint_state

__all__ = ['DriverAdapter', 'main']

_READ_ONLY = ('input_topic', 'output_command_topic', 'input_qos')
_QOS_CHOICES = ('reliable', 'sensor_data')
_STAMP_CHOICES = ('header', 'receipt')


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        msg = f'parameter {name!r} = {value!r} must be one of {"|".join(choices)}'
        raise ParameterError(msg)
    return str(value)


def _stall_timeout(value: Any) -> float:
    return check_range('stall_timeout', value, 0.0, 60.0, lo_open=True)


class DriverAdapter(Node):
    """The adapter node (see the module docstring)."""

    def __init__(self, *, node_name: str = 'rpm_driver_adapter', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_driver')
        spec = next(s for s in PHYSICAL_SPECS if s.name == 'torque_constant')
        kt = declare_specs(self, [spec])['torque_constant']
        input_topic = declare_value(self, 'input_topic', 'driver/joint_states',
                                    "the driver's sensor_msgs/JointState topic")
        out_topic = declare_value(self, 'output_command_topic', 'driver/velocity_command',
                                  "the driver's Float64MultiArray velocity-command topic")
        self.joint = str(declare_value(self, 'input_joint_name', '',
                                       "the driver's joint name ('' = the only joint)"))
        angle = declare_value(self, 'angle_unit', 'rad', 'driver angle unit: rad|turns|deg')
        vel = declare_value(self, 'velocity_unit', 'rad/s',
                            'driver velocity unit: rad/s|turns/s|rpm|deg/s')
        eff = declare_value(self, 'effort_kind', 'torque',
                            'driver effort: torque (N*m) | current_A | current_mA')
        qos = _choice('input_qos', declare_value(
            self, 'input_qos', 'reliable', 'QoS of the input subscription: reliable|sensor_data'),
            _QOS_CHOICES)
        self.stamp_source = _choice('stamp_source', declare_value(
            self, 'stamp_source', 'header',
            'header: keep the driver stamp; receipt: stamp on arrival (drivers without stamps)'),
            _STAMP_CHOICES)
        self.stall_timeout = _stall_timeout(declare_value(
            self, 'stall_timeout', 0.15, 'no input for this long is reported as a stall [s]'))
        self.cmd_rule = CommandTimeout(CommandTimeoutConfig.from_mapping(
            declare_specs(self, COMMAND_SPECS)))
        self._sent_command: float | None = None
        self.command_timeouts = 0
        if not isinstance(self.joint, str):
            msg = f'parameter input_joint_name = {self.joint!r} must be a string'
            raise ParameterError(msg)
        self.units = DriverUnits(angle_unit=angle, velocity_unit=vel, effort_kind=eff,
                                 torque_constant=kt)
        self.helper.add_validator(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self._last_stamp: int | None = None
        self._last_rx = time.monotonic()
        self._stalled = False
        self.forwarded = 0
        self.commands = 0
        self._window_count = 0
        self._window_start = time.monotonic()
        self._pub = self.create_publisher(JointState, JOINT_STATES, PUB_QOS)
        self._cmd_pub = self.create_publisher(Float64MultiArray, out_topic, PUB_QOS)
        self.create_subscription(JointState, input_topic, self._on_joint_state,
                                 SUB_QOS if qos == 'reliable' else SENSOR_QOS)
        self.create_subscription(Float64MultiArray, VELOCITY_COMMAND, self._on_command, SUB_QOS)
        self.create_timer(0.02, self._watchdog)
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(
            f'adapting {self.resolve_topic_name(input_topic)} ({self.units.angle_unit}, '
            f'{self.units.velocity_unit}, {self.units.effort_kind}, K_t={kt}) -> '
            f'{self.resolve_topic_name(JOINT_STATES)}; commands -> '
            f'{self.resolve_topic_name(out_topic)}')

    # ---------------------------------------------------------------- parameters
    def _validate(self, changes: dict[str, Any]) -> str | None:
        for name in _READ_ONLY:
            if name in changes and changes[name] != self.get_parameter(name).value:
                return f'parameter {name!r} cannot change at run time; restart the node'
        cur = self.units
        DriverUnits(angle_unit=changes.get('angle_unit', cur.angle_unit),
                    velocity_unit=changes.get('velocity_unit', cur.velocity_unit),
                    effort_kind=changes.get('effort_kind', cur.effort_kind),
                    torque_constant=changes.get('torque_constant', cur.torque_constant))
        if 'input_joint_name' in changes and not isinstance(changes['input_joint_name'], str):
            return f'parameter input_joint_name = {changes["input_joint_name"]!r} must be a string'
        if 'stamp_source' in changes:
            _choice('stamp_source', changes['stamp_source'], _STAMP_CHOICES)
        if 'stall_timeout' in changes:
            _stall_timeout(changes['stall_timeout'])
        if 'command_timeout' in changes or 'command_ramp_rate' in changes:
            cfg = self.cmd_rule.config
            CommandTimeoutConfig(timeout=float(changes.get('command_timeout', cfg.timeout)),
                                 ramp_rate=float(changes.get('command_ramp_rate',
                                                             cfg.ramp_rate)))
        return None

    def _apply(self, params: list[Parameter]) -> None:
        ch = {p.name: p.value for p in params}
        cur = self.units
        self.units = DriverUnits(angle_unit=ch.get('angle_unit', cur.angle_unit),
                                 velocity_unit=ch.get('velocity_unit', cur.velocity_unit),
                                 effort_kind=ch.get('effort_kind', cur.effort_kind),
                                 torque_constant=ch.get('torque_constant', cur.torque_constant))
        self.joint = ch.get('input_joint_name', self.joint)
        self.stamp_source = ch.get('stamp_source', self.stamp_source)
        self.stall_timeout = ch.get('stall_timeout', self.stall_timeout)
        if 'command_timeout' in ch or 'command_ramp_rate' in ch:
            cfg = self.cmd_rule.config
            self.cmd_rule.set_config(CommandTimeoutConfig(
                timeout=float(ch.get('command_timeout', cfg.timeout)),
                ramp_rate=float(ch.get('command_ramp_rate', cfg.ramp_rate))))

    # ---------------------------------------------------------------- data path
    def _on_joint_state(self, msg: JointState) -> None:
        names = list(msg.name)
        if self.joint:
            if self.joint not in names:
                self.helper.reject(f'joint names {names!r} lack {self.joint!r}')
                return
            idx = names.index(self.joint)
        elif len(names) == 1:
            idx = 0
        else:
            self.helper.reject(f'joint names {names!r}: set input_joint_name to pick one')
            return
        if not (len(msg.position) > idx and len(msg.velocity) > idx and len(msg.effort) > idx):
            self.helper.reject(f'array lengths position={len(msg.position)} velocity='
                               f'{len(msg.velocity)} effort={len(msg.effort)} for joint {idx}')
            return
        th, w, tau = self.units.to_contract(position=float(msg.position[idx]),
                                            velocity=float(msg.velocity[idx]),
                                            effort=float(msg.effort[idx]))
        stamp = (stamp_to_ns(msg.header.stamp) if self.stamp_source == 'header'
                 else self.get_clock().now().nanoseconds)
        res = check_joint_state(stamp_ns=stamp, names=[JOINT_NAME], position=[th],
                                velocity=[w], effort=[tau], last_stamp_ns=self._last_stamp)
        if isinstance(res, str):
            self.helper.reject(res)
            return
        self._last_stamp = res.stamp_ns
        self._last_rx = time.monotonic()
        self._window_count += 1
        self.forwarded += 1
        self._pub.publish(joint_state(res.stamp_ns, res.theta, res.omega, res.effort))
        if self._stalled:
            self._stalled = False
            self.get_logger().info('driver samples resumed')
            self._diagnostics()

    def _on_command(self, msg: Float64MultiArray) -> None:
        v = velocity_command_of(msg)
        if isinstance(v, str):
            self.helper.reject(v)
            return
        self.commands += 1
        self.cmd_rule.feed(v, time.monotonic())
        self._send(v)

    def _send(self, v: float) -> None:
        self._sent_command = v
        self._cmd_pub.publish(velocity_command_msg(self.units.command_to_driver(v)))

    # ---------------------------------------------------------------- health
    def _watchdog(self) -> None:
        now = time.monotonic()
        if self.cmd_rule.timed_out(now) and self._sent_command not in (None, 0.0):
            v = self.cmd_rule.value(now)
            if self._sent_command == self.cmd_rule.command:
                self.command_timeouts += 1
                self.get_logger().warning(
                    f'no rpm/velocity_command for {self.cmd_rule.config.timeout:g} s: ramping '
                    f'the driver from {self._sent_command:.3f} rad/s to zero')
            self._send(v)
        if self.forwarded and not self._stalled and \
                time.monotonic() - self._last_rx > self.stall_timeout:
            self._stalled = True
            self.get_logger().warning(f'driver stall: no valid sample for {self.stall_timeout} s')
            self._diagnostics()

    def _diagnostics(self) -> None:
        now = time.monotonic()
        span = max(now - self._window_start, 1e-9)
        rate = self._window_count / span
        self._window_count, self._window_start = 0, now
        age = now - self._last_rx
        if self._stalled:
            level, text = 2, f'stall: no valid driver sample for {age:.3f} s'
        elif self.forwarded == 0:
            level, text = 1, 'waiting for the driver'
        else:
            level, text = 0, 'ok'
        self.helper.publish_diagnostics(level, text, {
            'input_rate_hz': f'{rate:.1f}', 'forwarded': self.forwarded,
            'commands_forwarded': self.commands, 'last_sample_age_s': f'{age:.3f}',
            'command_timeouts': self.command_timeouts,
            'command_timed_out': self.cmd_rule.timed_out(now),
            'angle_unit': self.units.angle_unit, 'velocity_unit': self.units.velocity_unit,
            'effort_kind': self.units.effort_kind, 'torque_constant': self.units.torque_constant})


main = main_for(DriverAdapter)
