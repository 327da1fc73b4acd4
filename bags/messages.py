"""Contract messages built and serialized with a rosbags typestore (no rclpy, no ROS wheels).

The field semantics are exactly those of :mod:`msg_defs.convert` (frames, orientation, the
6x6 covariance layout); ``test/test_bags_io.py`` checks that both produce equal decoded values.
"""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.cdr import PoseEncoder, TorqueEncoder, decode_joint_state
from msg_defs.cdr import joint_state_arrays as _joint_state_arrays
from msg_defs.cdr import joint_state_layout as _joint_state_layout
from msg_defs.topics import FRAME_BASE, FRAME_RPM

__all__ = ['UNKNOWN_ORIENTATION_VARIANCE', 'torque_cdr', 'pose_estimate_cdr', 'joint_state_cdr',
           'stamp_ns_of', 'FastEncoders', 'decode_joint_state', 'decode_joint_states',
           'decode_stamped']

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
# which alone would cap re-estimation near 20x real time at 500 Hz. The encoders patch a
# template serialized once by the typestore (msg_defs.cdr: offsets found with sentinel values,
# so they follow the typestore's layout); the decoder (msg_defs.cdr too) parses the few
# JointState fields needed and returns None for anything unusual, so the caller falls back to
# the typestore. test_bags_io checks both against the typestore. The *_many encoders patch a
# whole run of messages at once through numpy views of the tiled template: well under 1 us per
# message instead of 1-3 us.

_INT32_MAX = 2**31 - 1
_INT64_MAX = 2**63 - 1


class FastEncoders:
    """Template-based CDR encoders for WrenchStamped and PoseWithCovarianceStamped."""

    def __init__(self, ts: Any) -> None:
        te = TorqueEncoder(lambda ns, x: torque_cdr(ts, ns, x))
        pe = PoseEncoder(lambda ns, p, c: pose_estimate_cdr(ts, ns, p, c))
        self.torque, self.pose = te.encode, pe.encode   # one message each (msg_defs.cdr)
        self._tq, self._ps = te.template, pe.template
        # The same offsets as numpy record layouts over one template-sized item, for the
        # *_many encoders (fields may be unaligned; numpy handles that).
        self._tq_dtype = np.dtype({'names': ['sec', 'nsec', 'x'],
                                   'formats': ['<i4', '<u4', '<f8'],
                                   'offsets': [te.stamp_at, te.stamp_at + 4, te.x_at],
                                   'itemsize': len(self._tq)})
        self._ps_dtype = np.dtype({'names': ['sec', 'nsec', 'p', 'cov'],
                                   'formats': ['<i4', '<u4', ('<f8', (3,)), ('<f8', (6, 6))],
                                   'offsets': [pe.stamp_at, pe.stamp_at + 4, pe.p_at,
                                               pe.cov_at],
                                   'itemsize': len(self._ps)})

    @staticmethod
    def _stamps(stamp_ns: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
        """(sec, nsec) arrays of ``_stamp``, or None when only the scalar path is exact (not
        integers, or a stamp the int32 seconds field cannot hold: the scalar path raises)."""
        a = np.asarray(stamp_ns)
        if a.ndim != 1 or a.dtype.kind not in 'iu' or (a.size and int(a.max()) > _INT64_MAX):
            return None
        ns = np.maximum(a.astype(np.int64), 0)
        sec, nsec = np.divmod(ns, 1_000_000_000)
        if sec.size and int(sec.max()) > _INT32_MAX:
            return None
        return sec, nsec

    @staticmethod
    def _tiled(template: bytes, dtype: np.dtype[Any], k: int
               ) -> tuple[bytearray, NDArray[Any]]:
        """``k`` copies of ``template`` and a record view of them for writing the fields.

        The bytes are kept in the bytearray and read back from it: numpy's copy and tobytes
        of a record type with gaps between its fields need not keep the gap bytes.
        """
        buf = bytearray(template) * k         # one allocation (bytes * k, then a copy: two)
        return buf, np.frombuffer(buf, dtype=dtype)

    @staticmethod
    def _split(buf: bytearray, size: int) -> list[bytes]:
        raw = bytes(buf)
        return [raw[i:i + size] for i in range(0, len(raw), size)]

    def torque_many(self, stamp_ns: ArrayLike, torque_x: ArrayLike) -> list[bytes]:
        """``[torque(s, x) for s, x in zip(stamp_ns, torque_x)]``, built in one pass.

        Parameters
        ----------
        stamp_ns : array_like of int, shape (k,), ns
        torque_x : array_like of float, shape (k,), N*m
        """
        buf = self.torque_block(stamp_ns, torque_x)
        if buf is None:
            return [self.torque(s, v)
                    for s, v in zip(stamp_ns, torque_x, strict=True)]  # type: ignore
        return self._split(buf, len(self._tq))

    def torque_block(self, stamp_ns: ArrayLike, torque_x: ArrayLike) -> bytearray | None:
        """The payloads of :meth:`torque_many` back to back (each ``len(self.torque(0, 0))``
        bytes), or None where only the per-message path is exact."""
        st = self._stamps(stamp_ns)
        x = np.asarray(torque_x, dtype=float)
        if st is None or x.shape != (st[0].size,):
            return None
        buf, rec = self._tiled(self._tq, self._tq_dtype, x.size)
        rec['sec'], rec['nsec'], rec['x'] = st[0], st[1], x
        return buf

    def pose_many(self, stamp_ns: ArrayLike, p: ArrayLike, cov: ArrayLike | None
                  ) -> list[bytes]:
        """``[pose(s, p_i, cov_i) ...]`` over a run, built in one pass.

        Parameters
        ----------
        stamp_ns : array_like of int, shape (k,), ns
        p : array_like, shape (k, 3), m
        cov : array_like, shape (k, 3, 3), m^2, or None (zeros for all)
        """
        buf = self.pose_block(stamp_ns, p, cov)
        if buf is None:
            pa = np.asarray(p, dtype=float)
            covs = [None] * len(pa) if cov is None else cov
            return [self.pose(s, pi, ci) for s, pi, ci in
                    zip(stamp_ns, pa, covs, strict=True)]  # type: ignore[call-overload]
        return self._split(buf, len(self._ps))

    def pose_block(self, stamp_ns: ArrayLike, p: ArrayLike, cov: ArrayLike | None
                   ) -> bytearray | None:
        """The payloads of :meth:`pose_many` back to back, or None where only the
        per-message path is exact."""
        st = self._stamps(stamp_ns)
        pa = np.asarray(p, dtype=float)
        k = -1 if st is None else st[0].size
        ca = None if cov is None else np.asarray(cov, dtype=float)
        if st is None or pa.shape != (k, 3) or (ca is not None and ca.shape != (k, 3, 3)):
            return None
        buf, rec = self._tiled(self._ps, self._ps_dtype, k)
        rec['sec'], rec['nsec'], rec['p'] = st[0], st[1], pa  # type: ignore[index]
        rec['cov'][:, :3, :3] = 0.0 if ca is None else ca
        return buf


_Decoded = tuple[NDArray[np.int64], list[list[str] | None], NDArray[np.float64],
                 NDArray[np.float64], NDArray[np.float64]]


def decode_joint_states(bufs: list[bytes], joint_name: str | None = None) -> _Decoded:
    """:func:`decode_joint_state` over many messages at once (``joint_name`` as there).

    A driver publishes the same joint names, frame and array lengths in every message, so
    most buffers are one template with only the stamp and the three values changed: those are
    decoded together through numpy views (~0.1 us per message instead of ~4 us); every buffer
    that differs from the template in any other byte goes through :func:`decode_joint_state`.

    Returns stamps (ns), names per message (None where the caller must use the typestore; the
    template's list is shared by the rows that match it), position, velocity, effort (each
    array's first element, or the selected joint's with ``joint_name``; NaN where there is no
    value or the message is undecodable).
    """
    k = len(bufs)
    stamps = np.zeros(k, dtype=np.int64)
    th, w, tau = np.full(k, math.nan), np.full(k, math.nan), np.full(k, math.nan)
    names: list[list[str] | None] = [None] * k
    done = np.zeros(k, dtype=bool)
    if k:
        lengths = np.fromiter((len(b) for b in bufs), dtype=np.int64, count=k)
        size = int(np.bincount(lengths).argmax())
        rows = np.flatnonzero(lengths == size)
        template = bufs[int(rows[0])]
        layout = _joint_state_layout(template, joint_name)
        if layout is not None and size >= 12:
            tnames, offs = layout
            arr = np.frombuffer(b''.join([bufs[i] for i in rows.tolist()]),
                                dtype=np.uint8).reshape(rows.size, size)
            fixed = np.ones(size, dtype=bool)
            fixed[4:12] = False
            for o in offs:
                if o is not None:
                    fixed[o:o + 8] = False
            if joint_name is not None:
                # the other joints' values may change from message to message too
                _, starts, counts = _joint_state_arrays(template)  # type: ignore[misc]
                for a, c in zip(starts, counts):
                    fixed[a:a + 8 * c] = False
            same = (arr[:, fixed] == arr[0, fixed]).all(axis=1)
            sel = rows[same]
            a = arr[same]
            sec = a[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
            nsec = a[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
            stamps[sel] = sec * 1_000_000_000 + nsec
            for out, o in zip((th, w, tau), offs):
                if o is not None:
                    out[sel] = a[:, o:o + 8].copy().view('<f8')[:, 0]
            for i in sel.tolist():
                names[i] = tnames
            done[sel] = True
    for i in np.flatnonzero(~done).tolist():
        fast = decode_joint_state(bufs[i], joint_name)
        if fast is not None:
            stamps[i], names[i], th[i], w[i], tau[i] = fast
    return stamps, names, th, w, tau


#: Offsets (bytes after the header's aligned end) and counts of the float64 values that
#: ``decode_stamped`` returns, and the message's total size after the header: every field
#: after std_msgs/Header in these types is a float64, so the layout is fixed once the
#: frame_id's length is known.
_STAMPED_LAYOUT = {
    'geometry_msgs/msg/WrenchStamped': (24, 1, 48),                # wrench.torque.x
    'geometry_msgs/msg/PoseStamped': (0, 3, 56),                   # pose.position
    'geometry_msgs/msg/PoseWithCovarianceStamped': (0, 3, 56 + 288),   # pose.pose.position
}


_Stamped = tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]


def decode_stamped(bufs: list[bytes], msgtype: str) -> _Stamped:
    """Header stamps and the values the offline tools read (torque.x of a WrenchStamped, the
    position of a PoseStamped / PoseWithCovarianceStamped) of many little-endian CDR messages.

    Decoded together through numpy views (~0.2 us per message instead of ~40 us with the
    typestore) for the messages with the most common length and frame_id; ``ok`` is False for
    every other message, which the caller decodes with the typestore.
    """
    k = len(bufs)
    off, width, tail = _STAMPED_LAYOUT[msgtype]
    stamps = np.zeros(k, dtype=np.int64)
    vals = np.full((k, width), math.nan)
    ok = np.zeros(k, dtype=bool)
    if not k:
        return stamps, vals, ok
    lengths = np.fromiter((len(b) for b in bufs), dtype=np.int64, count=k)
    size = int(np.bincount(lengths).argmax())
    rows = np.flatnonzero(lengths == size)
    first = bufs[int(rows[0])]
    if size < 16 or first[0:2] != b'\x00\x01':
        return stamps, vals, ok
    (n,) = struct.unpack_from('<I', first, 12)
    pos = 16 + n
    pos += (-(pos - 4)) % 8              # CDR aligns the first float64 to 8 from byte 4
    if pos + tail != size:
        return stamps, vals, ok
    arr = np.frombuffer(b''.join([bufs[i] for i in rows.tolist()]),
                        dtype=np.uint8).reshape(rows.size, size)
    # the same encapsulation and frame_id (length and text) as the first: the same layout
    head = arr[:, 12:16 + n] == arr[0, 12:16 + n]
    same = (arr[:, :4] == arr[0, :4]).all(axis=1) & head.all(axis=1)
    sel = rows[same]
    a = arr[same]
    sec = a[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = a[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
    stamps[sel] = sec * 1_000_000_000 + nsec
    vals[sel] = a[:, pos + off:pos + off + 8 * width].copy().view('<f8')
    ok[sel] = True
    return stamps, vals, ok
