"""``rpm_driver_adapter``: a driver's JointState in other conventions -> the contract, and the
contract's velocity command -> the driver's unit; wiring around
:class:`rpm_driver.adapter_core.AdapterStream`, where the rules live.

ros2_control's joint_state_broadcaster names the joint after the URDF, ODrive reports turns,
turns/s and a current in A, Dynamixel a current in mA: ``input_topic`` (sensor_msgs/JointState,
the driver's units) -> ``rpm/joint_states`` (every sample validated), ``rpm/velocity_command``
(rad/s) -> ``output_command_topic`` (Float64MultiArray, the driver's velocity unit). When no
command arrived for ``command_timeout`` s, the adapter itself sends the driver a ramp to zero
(every 20 ms, then one final 0), so the magnet stops even if the workstation or the link died.
Topics and QoS cannot change at run time; the rest can.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs.command import COMMAND_SPECS, CommandTimeoutConfig
from msg_defs.convert import joint_state, stamp_to_ns, velocity_command_of, velocity_command_msg
from msg_defs.params import PHYSICAL_SPECS, ParamSpec, specs_of
from msg_defs.ros_io import PUB_QOS, SENSOR_QOS, SUB_QOS, NodeHelper, declare_specs, main_for
from msg_defs.topics import JOINT_STATES, VELOCITY_COMMAND
from rpm_driver.adapter_core import READ_ONLY, AdapterConfig, AdapterStream
from rpm_driver.units import DriverUnits

__all__ = ['DriverAdapter', 'main', 'ADAPTER_SPECS']

_OWN = tuple(s.name for s in specs_of(AdapterConfig))
ADAPTER_SPECS: tuple[ParamSpec, ...] = (
    *(s for s in PHYSICAL_SPECS if s.name == 'torque_constant'), *specs_of(AdapterConfig),
    *COMMAND_SPECS)


def _configs(v: dict[str, Any]) -> tuple[AdapterConfig, DriverUnits, CommandTimeoutConfig]:
    cfg = AdapterConfig(**{k: v[k] for k in _OWN})
    units = DriverUnits(angle_unit=cfg.angle_unit, velocity_unit=cfg.velocity_unit,
                        effort_kind=cfg.effort_kind, torque_constant=v['torque_constant'])
    return cfg, units, CommandTimeoutConfig.from_mapping(v)


class DriverAdapter(Node):
    """The adapter node (see the module docstring)."""

    def __init__(self, *, node_name: str = 'rpm_driver_adapter', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.helper = NodeHelper(self, hardware_id='rpm_driver')
        self.vals = declare_specs(self, ADAPTER_SPECS)
        cfg, units, timeout = _configs(self.vals)
        self.stream = AdapterStream(cfg, units, timeout, now=time.monotonic())
        self.helper.add_validator(self._on_params)
        self._pub = self.create_publisher(JointState, JOINT_STATES, PUB_QOS)
        self._cmd_pub = self.create_publisher(Float64MultiArray, cfg.output_command_topic,
                                              PUB_QOS)
        self.create_subscription(JointState, cfg.input_topic, self._on_joint_state,
                                 SUB_QOS if cfg.input_qos == 'reliable' else SENSOR_QOS)
        self.create_subscription(Float64MultiArray, VELOCITY_COMMAND, self._on_command, SUB_QOS)
        self.create_timer(0.02, self._watchdog)
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(
            f'adapting {self.resolve_topic_name(cfg.input_topic)} ({units.angle_unit}, '
            f'{units.velocity_unit}, {units.effort_kind}, K_t={units.torque_constant}) -> '
            f'{self.resolve_topic_name(JOINT_STATES)}; commands -> '
            f'{self.resolve_topic_name(cfg.output_command_topic)}')

    def _on_params(self, changes: dict[str, Any]) -> str | None:
        for name in READ_ONLY:
            if name in changes and changes[name] != self.vals[name]:
                return f'parameter {name!r} cannot change at run time; restart the node'
        vals = {**self.vals, **{s.name: s.check(changes[s.name]) for s in ADAPTER_SPECS
                                if s.name in changes}}
        self.stream.configure(*_configs(vals))      # refuses bad values (ParameterError)
        self.vals = vals
        return None

    def _on_joint_state(self, msg: JointState) -> None:
        stamp = (stamp_to_ns(msg.header.stamp) if self.stream.cfg.stamp_source == 'header'
                 else self.get_clock().now().nanoseconds)
        res, resumed = self.stream.sample(names=msg.name, position=msg.position,
                                          velocity=msg.velocity, effort=msg.effort,
                                          stamp_ns=stamp, now=time.monotonic())
        if isinstance(res, str):
            return self.helper.reject(res)
        self._pub.publish(joint_state(res.stamp_ns, res.theta, res.omega, res.effort))
        if resumed:
            self.get_logger().info('driver samples resumed')
            self._diagnostics()

    def _on_command(self, msg: Float64MultiArray) -> None:
        if isinstance(v := velocity_command_of(msg), str):
            return self.helper.reject(v)
        self._cmd_pub.publish(velocity_command_msg(self.stream.command(v, time.monotonic())))

    def _watchdog(self) -> None:
        out, started, stalled = self.stream.tick(time.monotonic())
        if started:
            self.get_logger().warning(f'no rpm/velocity_command for '
                                      f"{self.vals['command_timeout']:g} s: ramping the driver "
                                      'to zero')
        if out is not None:
            self._cmd_pub.publish(velocity_command_msg(out))
        if stalled:
            self.get_logger().warning('driver stall: no valid sample for '
                                      f'{self.stream.cfg.stall_timeout} s')
            self._diagnostics()

    def _diagnostics(self) -> None:
        self.helper.publish_diagnostics(*self.stream.status(time.monotonic()))


main = main_for(DriverAdapter)
