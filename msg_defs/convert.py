"""Converters between contract messages and plain numbers/arrays.

These import ROS message classes (from the ROS wheels) but not rclpy, so offline tools can use
them too. Stamps are integer nanoseconds throughout.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (PointStamped, PoseStamped, PoseWithCovarianceStamped,
                               TwistStamped, WrenchStamped)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_defs.topics import FRAME_BASE, FRAME_RPM, FRAME_WORLD, JOINT_NAME
from msg_defs.validate import JointSample, check_joint_state

__all__ = [
    'stamp_to_ns', 'ns_to_stamp', 'joint_state', 'joint_fields', 'joint_sample', 'torque_msg',
    'torque_of',
    'pose_estimate_msg', 'pose_estimate_of', 'pose_true_msg', 'pose_true_quaternion',
    'pose_stamped_msg', 'velocity_command_msg',
    'velocity_command_of', 'goal_msg', 'goal_of', 'clock_msg', 'diagnostic_array',
    'UNKNOWN_ORIENTATION_VARIANCE', 'magnet_pose_msg', 'magnet_pose_of', 'stage_command_msg',
    'stage_command_of',
]

#: Variance put on the unknown orientation in PoseWithCovariance (rad^2).
UNKNOWN_ORIENTATION_VARIANCE = 1e6


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> int ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """int ns -> builtin_interfaces/Time (non-negative)."""
    ns = max(int(ns), 0)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def joint_state(stamp_ns: int, theta: float, omega: float, effort: float,
                name: str = JOINT_NAME) -> JointState:
    """Contract JointState for one sample."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = ''
    msg.name = [name]
    msg.position = [float(theta)]
    msg.velocity = [float(omega)]
    msg.effort = [float(effort)]
    return msg


def joint_fields(msg: Any) -> dict[str, Any]:
    """A JointState's (rclpy or rosbags object) fields as the keywords the validators take."""
    return {'stamp_ns': stamp_to_ns(msg.header.stamp), 'names': list(msg.name),
            'position': list(msg.position), 'velocity': list(msg.velocity),
            'effort': list(msg.effort)}


def joint_sample(msg: Any, last_stamp_ns: int | None, joint_name: str = JOINT_NAME
                 ) -> JointSample | str:
    """Validate a JointState (rclpy or rosbags object); return a sample or a reason."""
    return check_joint_state(**joint_fields(msg), last_stamp_ns=last_stamp_ns,
                             joint_name=joint_name)


def torque_msg(stamp_ns: int, torque_x: float) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_RPM
    msg.wrench.torque.x = float(torque_x)
    return msg


def torque_of(msg: Any) -> tuple[int, float]:
    return stamp_to_ns(msg.header.stamp), float(msg.wrench.torque.x)


def pose_estimate_msg(stamp_ns: int, p: Sequence[float], cov: NDArray[np.float64] | None,
                      frame_id: str = FRAME_BASE) -> PoseWithCovarianceStamped:
    """PoseWithCovarianceStamped with position p (3,) and its 3x3 covariance (m^2)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.pose.position.x = float(p[0])
    msg.pose.pose.position.y = float(p[1])
    msg.pose.pose.position.z = float(p[2])
    msg.pose.pose.orientation.w = 1.0
    c = np.zeros((6, 6))
    if cov is not None:
        c[:3, :3] = cov
    c[3, 3] = c[4, 4] = c[5, 5] = UNKNOWN_ORIENTATION_VARIANCE
    msg.pose.covariance = c.ravel()      # a float64 array of 36: no per-element check (~10 us)
    return msg


def pose_estimate_of(msg: Any) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
    """-> (stamp_ns, p (3,), position covariance (3, 3))."""
    pos = msg.pose.pose.position
    cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)[:3, :3]
    return stamp_to_ns(msg.header.stamp), np.array([pos.x, pos.y, pos.z]), cov


def pose_true_quaternion(roll_angle: float) -> tuple[float, float]:
    """(w, x) of the roller's rolling angle as a rotation about x."""
    return float(np.cos(roll_angle / 2.0)), float(np.sin(roll_angle / 2.0))


def pose_stamped_msg(stamp_ns: int, p: Sequence[float], q: Sequence[float],
                     frame_id: str = FRAME_BASE) -> PoseStamped:
    """PoseStamped at position p (3,) with orientation q = (w, x, y, z)."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = (float(v) for v in q)
    return msg


def pose_true_msg(stamp_ns: int, p: Sequence[float], roll_angle: float) -> PoseStamped:
    """Ground truth: position and the roller's rolling angle as a rotation about x."""
    return pose_stamped_msg(stamp_ns, p, (*pose_true_quaternion(roll_angle), 0.0, 0.0))


def magnet_pose_msg(stamp_ns: int, position: Sequence[float]) -> PoseStamped:
    """``rpm/pose``: the magnet centre in ``world`` (orientation: identity, the rotation axis
    stays along world x)."""
    return pose_stamped_msg(stamp_ns, position, (1.0, 0.0, 0.0, 0.0), FRAME_WORLD)


def magnet_pose_of(msg: Any) -> tuple[int, NDArray[np.float64]] | str:
    """(stamp_ns, position (3,)) of an ``rpm/pose`` message, or why it is rejected."""
    if msg.header.frame_id not in (FRAME_WORLD, ''):
        return f'rpm/pose frame_id {msg.header.frame_id!r} is not {FRAME_WORLD!r}'
    pos = msg.pose.position
    p = np.array([pos.x, pos.y, pos.z], dtype=float)
    if not np.isfinite(p).all():
        return f'rpm/pose position {p.tolist()} is not finite'
    return stamp_to_ns(msg.header.stamp), p


def stage_command_msg(stamp_ns: int, velocity: Sequence[float]) -> TwistStamped:
    """``rpm/stage_command``: the carrier's linear velocity set point in ``world`` (m/s)."""
    msg = TwistStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_WORLD
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(v) for v in velocity)
    return msg


def stage_command_of(msg: Any) -> NDArray[np.float64] | str:
    """The linear velocity (3,) of an ``rpm/stage_command``, or why it is rejected."""
    if msg.header.frame_id not in (FRAME_WORLD, ''):
        return f'rpm/stage_command frame_id {msg.header.frame_id!r} is not {FRAME_WORLD!r}'
    lin, ang = msg.twist.linear, msg.twist.angular
    v = np.array([lin.x, lin.y, lin.z], dtype=float)
    if not np.isfinite(v).all():
        return f'rpm/stage_command velocity {v.tolist()} is not finite'
    if (ang.x, ang.y, ang.z) != (0.0, 0.0, 0.0):
        return 'rpm/stage_command asks for a rotation; the carrier only translates'
    return v


def velocity_command_msg(omega_des: float) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = [float(omega_des)]
    return msg


def velocity_command_of(msg: Any) -> float | str:
    """Omega_des, or a reason why the command is rejected."""
    data = list(msg.data)
    if len(data) != 1:
        return f'velocity command has {len(data)} values, expected 1'
    v = float(data[0])
    if not np.isfinite(v):
        return f'velocity command {v} is not finite'
    return v


def goal_msg(stamp_ns: int, p: Sequence[float]) -> PointStamped:
    msg = PointStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_BASE
    msg.point.x, msg.point.y, msg.point.z = (float(v) for v in p)
    return msg


def goal_of(msg: Any) -> NDArray[np.float64]:
    return np.array([msg.point.x, msg.point.y, msg.point.z], dtype=float)


def clock_msg(stamp_ns: int) -> Clock:
    msg = Clock()
    msg.clock = ns_to_stamp(stamp_ns)
    return msg


def diagnostic_array(stamp_ns: int, name: str, hardware_id: str, level: int, message: str,
                     values: dict[str, Any]) -> DiagnosticArray:
    """One DiagnosticStatus in a DiagnosticArray. level: 0 OK, 1 WARN, 2 ERROR, 3 STALE."""
    st = DiagnosticStatus()
    st.level = bytes([level])
    st.name = name
    st.hardware_id = hardware_id
    st.message = message
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = ns_to_stamp(stamp_ns)
    arr.status = [st]
    return arr
