"""Contract messages built and serialized with a rosbags typestore (no rclpy, no ROS wheels).

The field semantics are exactly those of :mod:`msg_defs.convert` (frames, orientation, the
6x6 covariance layout); ``test/test_bags_io.py`` checks that both produce equal decoded values.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from msg_defs.topics import FRAME_BASE, FRAME_RPM

__all__ = ['UNKNOWN_ORIENTATION_VARIANCE', 'torque_cdr', 'pose_estimate_cdr', 'joint_state_cdr',
           'stamp_ns_of']

#: Same value as ``msg_defs.convert.UNKNOWN_ORIENTATION_VARIANCE`` (rad^2); kept here so the
#: offline tools need no ROS message packages. A test asserts both are equal.
UNKNOWN_ORIENTATION_VARIANCE = 1e6


def _header(ts: Any, stamp_ns: int, frame_id: str) -> Any:
    t = ts.types
    ns = max(int(stamp_ns), 0)
    stamp = t['builtin_interfaces/msg/Time'](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    return t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)


def stamp_ns_of(msg: Any) -> int:
    """header.stamp of a decoded message -> int ns."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def torque_cdr(ts: Any, stamp_ns: int, torque_x: float) -> bytes:
    """geometry_msgs/WrenchStamped: ``wrench.torque.x`` = T_est (N*m), frame ``rpm``."""
    t = ts.types
    v3 = t['geometry_msgs/msg/Vector3']
    msg = t['geometry_msgs/msg/WrenchStamped'](
        header=_header(ts, stamp_ns, FRAME_RPM),
        wrench=t['geometry_msgs/msg/Wrench'](force=v3(x=0.0, y=0.0, z=0.0),
                                             torque=v3(x=float(torque_x), y=0.0, z=0.0)))
    return bytes(ts.serialize_cdr(msg, 'geometry_msgs/msg/WrenchStamped'))


def pose_estimate_cdr(ts: Any, stamp_ns: int, p: ArrayLike, cov: ArrayLike | None) -> bytes:
    """geometry_msgs/PoseWithCovarianceStamped in ``rpm_base``.

    p : array_like, shape (3,), m. cov : array_like, shape (3, 3), m^2, or None (zeros).
    Orientation is identity with variance :data:`UNKNOWN_ORIENTATION_VARIANCE`.
    """
    t = ts.types
    pv = np.asarray(p, dtype=float).reshape(3)
    c = np.zeros((6, 6))
    if cov is not None:
        c[:3, :3] = np.asarray(cov, dtype=float).reshape(3, 3)
    c[3, 3] = c[4, 4] = c[5, 5] = UNKNOWN_ORIENTATION_VARIANCE
    pose = t['geometry_msgs/msg/Pose'](
        position=t['geometry_msgs/msg/Point'](x=float(pv[0]), y=float(pv[1]), z=float(pv[2])),
        orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
    msg = t['geometry_msgs/msg/PoseWithCovarianceStamped'](
        header=_header(ts, stamp_ns, FRAME_BASE),
        pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=c.ravel()))
    return bytes(ts.serialize_cdr(msg, 'geometry_msgs/msg/PoseWithCovarianceStamped'))


def joint_state_cdr(ts: Any, stamp_ns: int, theta: float, omega: float, effort: float,
                    name: str = 'rpm_joint') -> bytes:
    """sensor_msgs/JointState of one contract sample (for tests and synthetic bags)."""
    t = ts.types
    msg = t['sensor_msgs/msg/JointState'](
        header=_header(ts, stamp_ns, ''), name=[name],
        position=np.array([theta], dtype=float), velocity=np.array([omega], dtype=float),
        effort=np.array([effort], dtype=float))
    return bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
