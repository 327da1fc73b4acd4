"""The thin ROS layer shared by every node: QoS, parameter declaration, diagnostics, main().

This is the only module of msg_defs that imports rclpy.
"""
from __future__ import annotations

import math
import sys
import time
import traceback
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message, serialize_message
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult

from msg_defs import cdr
from msg_defs.convert import (diagnostic_array, joint_fields, joint_state, pose_estimate_msg,
                              pose_estimate_of, pose_stamped_msg, stamp_to_ns, torque_msg,
                              velocity_command_msg)
from msg_defs.convert import torque_of as torque_of_msg
from msg_defs.dds import use_dds_profile
from msg_defs.errors import ParameterError
from msg_defs.params import ArraySpec, ParamSpec
from msg_defs.topics import DIAGNOSTICS, FRAME_BASE, JOINT_NAME, QOS_DEPTH
from msg_defs.validate import RejectionCounter

__all__ = ['PUB_QOS', 'SUB_QOS', 'SENSOR_QOS', 'LATCHED_QOS', 'declare_specs',
           'declare_array_specs', 'declare_value', 'NodeHelper', 'run_nodes', 'main_for',
           'make_executor', 'EXECUTORS', 'DEFAULT_EXECUTOR', 'EXECUTOR_SPEC',
           'raw_joint_fields', 'raw_torque', 'raw_pose_estimate', 'torque_encoder',
           'pose_encoder', 'command_encoder', 'joint_state_encoder', 'pose_true_encoder']

#: Executor kinds: 'single' = rclpy SingleThreadedExecutor; 'events' =
#: rclpy.experimental.EventsExecutor (also one thread, ~3x less overhead per message).
EXECUTORS = ('events', 'single')
#: Executor of the graph's own nodes unless their ``executor`` parameter says otherwise.
DEFAULT_EXECUTOR = 'events'
#: s, how long an exception during a stop may precede the end of the context (run_nodes)
SHUTDOWN_RACE_S = 1.0
#: The parameter every node declares (through :class:`NodeHelper`), read at start-up.
EXECUTOR_SPEC = ParamSpec('executor', DEFAULT_EXECUTOR, '', 'executor the node spins on, at '
                          'start-up: events | single', choices=EXECUTORS)

#: Publisher QoS of the contract: reliable, volatile, keep-last 100.
PUB_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                     history=HistoryPolicy.KEEP_LAST, depth=QOS_DEPTH)
#: Subscriber QoS for data that must not be lost (reliable, deep queue).
SUB_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                     history=HistoryPolicy.KEEP_LAST, depth=QOS_DEPTH * 10)
SENSOR_QOS = qos_profile_sensor_data
#: Latched state topics (``umd/estimate_state``): reliable, transient local, the last value.
LATCHED_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST, depth=1)


# -- the 500 Hz topics as bytes (subscriptions with raw=True, publish(bytes)): msg_defs.cdr ------
def _deserialize(raw: bytes, msg_type: type) -> Any:
    try:
        return deserialize_message(raw, msg_type)
    except RuntimeError as exc:          # rclpy's RMWError: not a message of this type
        raise ValueError(f'undecodable {msg_type.__name__}: {exc}') from None


def _read(raw: bytes, fast: Callable[[bytes], Any], msg_type: type, of: Callable[[Any], Any],
          what: str) -> Any:
    """``fast(raw)`` (msg_defs.cdr, in place), else ``of`` the message rclpy deserialises, else
    why the bytes are not a ``what``."""
    v = fast(raw)
    if v is None:
        try:
            v = of(_deserialize(raw, msg_type))
        except (TypeError, ValueError, AttributeError) as exc:
            return f'malformed {what}: {exc}'
    return v


def raw_joint_fields(raw: bytes) -> dict[str, Any] | str:
    """A serialized JointState's fields, as :func:`msg_defs.convert.joint_fields` gives them
    for the message (read in place; any other encoding is deserialised by rclpy), or why the
    bytes are not a JointState (the reason a node counts the rejection under)."""
    return _read(raw, cdr.read_joint_fields, JointState, joint_fields, 'joint state')


def raw_torque(raw: bytes) -> tuple[int, float] | str:
    """(stamp ns, torque.x) of a serialized WrenchStamped, or why it is not one."""
    return _read(raw, cdr.read_torque, WrenchStamped, torque_of_msg, 'torque')


def raw_pose_estimate(raw: bytes) -> tuple[int, Any, Any] | str:
    """(stamp ns, p (3,), cov (3, 3)) of a serialized PoseWithCovarianceStamped, as
    :func:`msg_defs.convert.pose_estimate_of` gives them, or why it is not one."""
    return _read(raw, cdr.read_pose_estimate, PoseWithCovarianceStamped, pose_estimate_of,
                 'estimate')


def raw_pose_stamped(raw: bytes) -> tuple[int, tuple[float, float, float]] | str:
    """(stamp ns, position (x, y, z)) of a serialized PoseStamped (``umd/pose_true``,
    ``rpm/pose``), unchecked, or why the bytes are not one."""
    return _read(raw, cdr.read_pose_stamped, PoseStamped, lambda m: (
        stamp_to_ns(m.header.stamp), (m.pose.position.x, m.pose.position.y,
                                      m.pose.position.z)), 'pose')


def raw_float64_array(raw: bytes) -> tuple[float, ...] | str:
    """``data`` of a serialized Float64MultiArray (``rpm/velocity_command``), unchecked, or why
    the bytes are not one."""
    return _read(raw, cdr.read_float64_array, Float64MultiArray, lambda m: tuple(m.data),
                 'Float64MultiArray')


def command_encoder() -> cdr.FieldEncoder:
    """``encode(omega)``: the bytes rclpy would publish for
    :func:`msg_defs.convert.velocity_command_msg`."""
    return cdr.FieldEncoder(lambda w: serialize_message(velocity_command_msg(w)), 1,
                            stamped=False)


def joint_state_encoder(name: str = JOINT_NAME) -> cdr.FieldEncoder:
    """``encode(stamp_ns, theta, omega, effort)``: the bytes of
    :func:`msg_defs.convert.joint_state` (one joint, ``name``)."""
    return cdr.FieldEncoder(lambda ns, th, w, e: serialize_message(joint_state(ns, th, w, e,
                                                                               name)), 3)


def pose_true_encoder() -> cdr.FieldEncoder:
    """``encode(stamp_ns, x, y, z, qw, qx)``: the bytes of
    :func:`msg_defs.convert.pose_true_msg` (``qw, qx = pose_true_quaternion(roll)``)."""
    return cdr.FieldEncoder(lambda ns, x, y, z, qw, qx: serialize_message(
        pose_stamped_msg(ns, (x, y, z), (qw, qx, 0.0, 0.0))), 5)


def torque_encoder() -> cdr.TorqueEncoder:
    """``encode(stamp_ns, torque_x)``: the bytes rclpy would publish for
    :func:`msg_defs.convert.torque_msg`."""
    return cdr.TorqueEncoder(lambda ns, x: serialize_message(torque_msg(ns, x)))


def pose_encoder(frame_id: str = FRAME_BASE) -> cdr.PoseEncoder:
    """``encode(stamp_ns, p, cov)``: the bytes rclpy would publish for
    :func:`msg_defs.convert.pose_estimate_msg` in ``frame_id``."""
    return cdr.PoseEncoder(lambda ns, p, c: serialize_message(pose_estimate_msg(ns, p, c,
                                                                                frame_id)))


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.describe())
    if spec.kind is float and math.isfinite(spec.lo) and math.isfinite(spec.hi):
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo),
                                                     to_value=float(spec.hi), step=0.0)]
    if spec.choices:
        d.additional_constraints = f'one of {list(spec.choices)}'
    return d


def declare_specs(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare parameters with descriptors and ranges; return their validated values.

    Raises :class:`ParameterError` naming the parameter when a start value is invalid. (rclpy's
    own range check is bypassed at declaration so the error says which parameter and why.)
    Numbers are dynamically typed, so ``-p sample_rate:=500`` and ``-p block:=15.0`` both work;
    :meth:`ParamSpec.check` converts them.
    """
    out: dict[str, Any] = {}
    for spec in specs:
        desc = _descriptor(spec)
        desc.floating_point_range = []
        default: Any = spec.default
        if spec.kind is float:
            default = float(default)
        elif spec.kind is tuple:
            default = [float(v) for v in default]
        # numbers may come as either type; a choice may come as a YAML boolean (ParamSpec.check)
        desc.dynamic_typing = spec.kind in (float, int) or (spec.kind is str
                                                           and bool(spec.choices))
        if spec.kind is tuple and not default:     # an empty list has no type of its own
            default = Parameter.Type.DOUBLE_ARRAY
        val = node.declare_parameter(spec.name, default, desc).value
        if spec.kind is tuple:
            val = [] if val is None else list(val)
        if spec.kind is float and isinstance(val, int) and not isinstance(val, bool):
            val = float(val)
        out[spec.name] = spec.check(val)
    return out


def declare_array_specs(node: Node, specs: Iterable[ArraySpec]) -> dict[str, tuple[float, ...]]:
    """Declare flat double-array parameters; return validated tuples (empty when not set).

    Declared with dynamic typing and no default value, because a ROS parameter file cannot
    hold an empty list: a node started without the parameter sees ``()``. Integer arrays from
    YAML (``[0, 1]``) are accepted as doubles. Raises :class:`ParameterError` naming the
    parameter when a start value is invalid.
    """
    out: dict[str, tuple[float, ...]] = {}
    for spec in specs:
        desc = ParameterDescriptor(description=f'{spec.description} [{spec.unit}]',
                                   dynamic_typing=True)
        val = node.declare_parameter(spec.name, None, desc).value
        out[spec.name] = spec.check(None if val is None else list(val))
    return out


def declare_value(node: Node, name: str, default: Any, description: str) -> Any:
    """Declare a non-numeric (or free) parameter and return its value."""
    return node.declare_parameter(name, default, ParameterDescriptor(description=description)
                                  ).value


class NodeHelper:
    """Per-node helpers: rejection counting with rate-limited logs, diagnostics, and a
    set-parameters validator that refuses bad values with a reason."""

    def __init__(self, node: Node, *, hardware_id: str = 'rpm') -> None:
        self.node = node
        self.hardware_id = hardware_id
        self.rejections = RejectionCounter()
        self._diag_pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, PUB_QOS)
        self._validators: list[Callable[[dict[str, Any]], str | None]] = []
        if not node.has_parameter('executor'):
            declare_specs(node, [EXECUTOR_SPEC])
        node.add_on_set_parameters_callback(self._on_set)

    def now_s(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def reject(self, reason: str) -> None:
        line = self.rejections.reject(reason, self.now_s())
        if line is not None:
            self.node.get_logger().warning(line)

    def publish_diagnostics(self, level: int, message: str, values: dict[str, Any]) -> None:
        vals = {'rejected_total': self.rejections.total, **values}
        for k, v in self.rejections.by_reason.items():
            vals[f'rejected_{k}'] = v
        self._diag_pub.publish(diagnostic_array(
            self.node.get_clock().now().nanoseconds, self.node.get_fully_qualified_name(),
            self.hardware_id, level, message, vals))

    def add_validator(self, fn: Callable[[dict[str, Any]], str | None]) -> None:
        """``fn(changes) -> reason or None``; ``changes`` maps names to new values."""
        self._validators.append(fn)

    def _on_set(self, params: Sequence[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        for fn in self._validators:
            try:
                reason = fn(changes)
            except ParameterError as exc:
                reason = str(exc)
            if reason:
                self.node.get_logger().warning(f'parameter change refused: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)


def make_executor(kind: str = 'single') -> Executor:
    """A single-threaded executor of the given kind (see :data:`EXECUTORS`)."""
    if kind == 'events':
        from rclpy.experimental.events_executor import EventsExecutor
        return EventsExecutor()
    if kind == 'single':
        return SingleThreadedExecutor()
    msg = f'executor {kind!r} is not one of {list(EXECUTORS)}'
    raise ParameterError(msg)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None,
              executor: str | None = None) -> int:
    """Init rclpy, build nodes, spin them on one single-threaded executor until shutdown.

    ``executor`` is 'single' (SingleThreadedExecutor) or 'events' (EventsExecutor); by default
    the first node's ``executor`` parameter (:class:`NodeHelper` declares it).
    Returns a process exit code: 0 on a normal stop (Ctrl-C, SIGTERM), 2 on a parameter error.
    """
    use_dds_profile()
    rclpy.init(args=args)
    nodes: list[Node] = []
    code = 0
    try:
        for f in factories:
            nodes.append(f())
        if executor is None:
            first = nodes[0] if nodes else None
            executor = (str(first.get_parameter('executor').value)
                        if first is not None and first.has_parameter('executor')
                        else DEFAULT_EXECUTOR)
        ex = make_executor(executor)
        for n in nodes:
            ex.add_node(n)
        if executor == 'events':
            # EventsExecutor.spin() neither yields to Python signal handlers nor sleeps when
            # idle; short spin_once calls do both.
            while rclpy.ok():
                ex.spin_once(timeout_sec=0.1)
        else:
            ex.spin()
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A callback, or the EventsExecutor's own dispatch, raced the shutdown: e.g. a publish
        # on a context SIGINT had just invalidated, or spin_once raising "Unable to convert
        # call argument '0' to Python object" (seen 1 in 16 four-process runs). rclpy's signal
        # handler ends the context from its own thread, so rclpy.ok() can still be True for a
        # moment: wait briefly for it. A stop is a normal stop, not a failure of the node; an
        # exception with the context still up after that is one, and propagates.
        end = time.monotonic() + SHUTDOWN_RACE_S
        while rclpy.ok() and time.monotonic() < end:
            time.sleep(0.01)
        if rclpy.ok():
            raise
        traceback.print_exc()
        print('(raised while the node was being stopped; treated as a normal stop)',
              file=sys.stderr)
    finally:
        for n in nodes:
            closer = getattr(n, 'close', None)
            if callable(closer):
                closer()
            n.destroy_node()
        rclpy.try_shutdown()
    return code


def main_for(factory: Callable[[], Node], executor: str | None = None
             ) -> Callable[[list[str] | None], None]:
    """Build a console-script ``main(argv)`` that runs one node (on its ``executor``)."""
    def main(argv: list[str] | None = None) -> None:
        sys.exit(run_nodes([factory], argv if argv is not None else sys.argv, executor))
    return main
