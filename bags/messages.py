"""Contract messages built and serialized with a rosbags typestore (no rclpy, no ROS wheels).

The field semantics are exactly those of :mod:`msg_defs.convert` (frames, orientation, the
6x6 covariance layout); ``test/test_bags_io.py`` checks that both produce equal decoded values.
"""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from msg_defs.topics import FRAME_BASE, FRAME_RPM

__all__ = ['UNKNOWN_ORIENTATION_VARIANCE', 'torque_cdr', 'pose_estimate_cdr', 'joint_state_cdr',
           'stamp_ns_of', 'FastEncoders', 'decode_joint_state']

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


# -- fast paths for the offline tools ---------------------------------------------------------
# Serializing with the typestore costs 50-100 us per message and decoding a JointState ~40 us,
# which alone would cap re-estimation near 20x real time at 500 Hz. The encoders below patch a
# template serialized once by the typestore (offsets found with sentinel values, so they follow
# the typestore's layout); the decoder parses the few JointState fields needed and returns None
# for anything unusual, so the caller falls back to the typestore. test_bags_io checks both
# against the typestore.

_I32 = struct.Struct('<iI')
_F64 = struct.Struct('<d')


def _find(buf: bytes, packed: bytes) -> int:
    i = buf.find(packed)
    if i < 0 or buf.find(packed, i + 1) >= 0:
        msg = 'sentinel not found exactly once in the template'
        raise RuntimeError(msg)
    return i


class FastEncoders:
    """Template-based CDR encoders for WrenchStamped and PoseWithCovarianceStamped."""

    SEC, NSEC = 0x5E_C0_12_34, 0x0A_BC_DE_F1

    def __init__(self, ts: Any) -> None:
        sent = [1.0e-300 * (i + 1) for i in range(40)]
        stamp = self.SEC * 1_000_000_000 + self.NSEC
        tq = torque_cdr(ts, stamp, sent[0])
        self._tq = bytes(tq)
        self._tq_stamp = _find(tq, _I32.pack(self.SEC, self.NSEC))
        self._tq_x = _find(tq, _F64.pack(sent[0]))
        cov = np.array(sent[4:13]).reshape(3, 3)
        ps = pose_estimate_cdr(ts, stamp, sent[1:4], cov)
        self._ps = bytes(ps)
        self._ps_stamp = _find(ps, _I32.pack(self.SEC, self.NSEC))
        self._ps_p = _find(ps, struct.pack('<3d', *sent[1:4]))
        self._ps_cov = _find(ps, struct.pack('<3d', *sent[4:7]))   # row 0 of the 6x6 matrix

    @staticmethod
    def _stamp(ns: int) -> tuple[int, int]:
        ns = max(int(ns), 0)
        return ns // 1_000_000_000, ns % 1_000_000_000

    def torque(self, stamp_ns: int, torque_x: float) -> bytes:
        b = bytearray(self._tq)
        _I32.pack_into(b, self._tq_stamp, *self._stamp(stamp_ns))
        _F64.pack_into(b, self._tq_x, float(torque_x))
        return bytes(b)

    def pose(self, stamp_ns: int, p: Any, cov: Any) -> bytes:
        b = bytearray(self._ps)
        _I32.pack_into(b, self._ps_stamp, *self._stamp(stamp_ns))
        struct.pack_into('<3d', b, self._ps_p, float(p[0]), float(p[1]), float(p[2]))
        c = np.zeros((6, 6))
        if cov is not None:
            c[:3, :3] = cov
        c[3, 3] = c[4, 4] = c[5, 5] = UNKNOWN_ORIENTATION_VARIANCE
        b[self._ps_cov:self._ps_cov + 288] = c.astype('<f8').tobytes()
        return bytes(b)


def decode_joint_state(buf: bytes) -> tuple[int, list[str], float, float, float] | None:
    """(stamp ns, names, position[0], velocity[0], effort[0]) of a little-endian CDR
    JointState (NaN for an empty array), or None when the caller should use the typestore."""
    try:
        if buf[0:2] != b'\x00\x01':
            return None
        sec, nsec = _I32.unpack_from(buf, 4)
        (n,) = struct.unpack_from('<I', buf, 12)
        pos = 16 + n

        def al(p: int, k: int) -> int:
            return p + (-(p - 4)) % k

        pos = al(pos, 4)
        (count,) = struct.unpack_from('<I', buf, pos)
        pos += 4
        names = []
        for _ in range(count):
            pos = al(pos, 4)
            (n,) = struct.unpack_from('<I', buf, pos)
            names.append(buf[pos + 4:pos + 3 + n].decode())
            pos += 4 + n
        vals = []
        for _ in range(3):
            pos = al(pos, 4)
            (count,) = struct.unpack_from('<I', buf, pos)
            pos += 4
            if count:
                pos = al(pos, 8)
                vals.append(_F64.unpack_from(buf, pos)[0])
                pos += 8 * count
            else:
                vals.append(math.nan)
        if pos > len(buf):
            return None
        return sec * 1_000_000_000 + nsec, names, vals[0], vals[1], vals[2]
    except (struct.error, UnicodeDecodeError, IndexError):
        return None
