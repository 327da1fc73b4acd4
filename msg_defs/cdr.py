"""The hot topics' serialized (CDR) bytes, read and written without building message objects.

A 500 Hz node that takes its messages as Python objects spends more time building them than
computing: rclpy deserialises a JointState in ~28 us and a WrenchStamped in ~45 us, and building
and serialising a PoseWithCovarianceStamped costs ~45 us. These readers and encoders do the same
in a few microseconds, on the bytes DDS delivers (a subscription created with ``raw=True``) and
publishes (``publish`` of ``bytes``). One definition serves the live nodes, the graph's monitor
and the bag tools.

* Readers handle little-endian XCDR1, which every ROS 2 middleware writes on these machines; for
  anything else (big-endian, XCDR2, an unusual layout) they return None and the caller falls
  back to a full deserialisation, so nothing valid is refused by them.
* Encoders patch a template serialized once by a real serializer (rclpy's, or a rosbags
  typestore's): the offsets of the fields are found with sentinel values, so the bytes follow
  that serializer's layout exactly. ``test/test_cdr.py`` compares every reader and encoder with
  rclpy's own serialisation.

No rclpy here (the offline tools use this module too).
"""
from __future__ import annotations

import math
import struct
from typing import Any, Callable

import numpy as np

__all__ = ['decode_joint_state', 'joint_state_arrays', 'joint_state_layout',
           'read_joint_fields', 'read_torque', 'read_pose_estimate', 'read_pose_stamped',
           'read_float64_array', 'FieldEncoder',
           'TorqueEncoder', 'PoseEncoder']

_LE = b'\x00\x01'             # encapsulation: CDR (XCDR1), little endian
_I32 = struct.Struct('<iI')
_F64 = struct.Struct('<d')
_P3 = struct.Struct('<3d')
#: The upper-left 3x3 block of the row-major 6x6 covariance, from its first element: each row's
#: 3 values, then the 3 zeros that complete rows 0 and 1 (pad bytes pack as zeros; they are
#: zeros in the template too). Row 2's tail and rows 3-5 keep the template's values.
_COV3 = struct.Struct('<3d24x3d24x3d')
_ZEROS9 = (0.0,) * 9


# -- sensor_msgs/JointState ---------------------------------------------------------------------
def _al(p: int, k: int) -> int:
    """Offset ``p`` aligned to ``k`` (CDR aligns from the end of the 4-byte encapsulation)."""
    return p + (-(p - 4)) % k


def joint_state_arrays(buf: bytes) -> tuple[list[str], list[int], list[int]] | None:
    """Names, and the byte offsets and lengths of position, velocity and effort, of a
    little-endian CDR JointState (None if it is not one this parser reads)."""
    try:
        if buf[0:2] != _LE:
            return None
        (n,) = struct.unpack_from('<I', buf, 12)
        pos = _al(16 + n, 4)
        (count,) = struct.unpack_from('<I', buf, pos)
        pos += 4
        names = []
        for _ in range(count):
            pos = _al(pos, 4)
            (n,) = struct.unpack_from('<I', buf, pos)
            if n == 0 or pos + 4 + n > len(buf) or buf[pos + 3 + n] != 0:
                return None
            names.append(buf[pos + 4:pos + 3 + n].decode())
            pos += 4 + n
        starts: list[int] = []
        counts: list[int] = []
        for _ in range(3):
            pos = _al(pos, 4)
            (count,) = struct.unpack_from('<I', buf, pos)
            pos += 4
            if count:
                pos = _al(pos, 8)
            starts.append(pos)
            counts.append(count)
            pos += 8 * count
        if pos > len(buf):
            return None
    except (struct.error, UnicodeDecodeError, IndexError):
        return None
    return names, starts, counts


def read_joint_fields(buf: bytes) -> dict[str, Any] | None:
    """A serialized JointState's fields as the keywords the validators take (the same dict as
    :func:`msg_defs.convert.joint_fields` of the message), or None: deserialise it instead."""
    arrays = joint_state_arrays(buf)
    if arrays is None:
        return None
    names, starts, counts = arrays
    sec, nsec = _I32.unpack_from(buf, 4)
    pos, vel, eff = (list(struct.unpack_from(f'<{c}d', buf, s)) if c else []
                     for s, c in zip(starts, counts))
    return {'stamp_ns': sec * 1_000_000_000 + nsec, 'names': names, 'position': pos,
            'velocity': vel, 'effort': eff}


def joint_state_layout(buf: bytes, joint_name: str | None = None
                       ) -> tuple[list[str], list[int | None]] | None:
    """Names and the byte offsets of the three values (None for none) that
    :func:`decode_joint_state` returns for a little-endian CDR JointState."""
    arrays = joint_state_arrays(buf)
    if arrays is None:
        return None
    names, starts, counts = arrays
    if joint_name is None:
        return names, [s if c else None for s, c in zip(starts, counts)]
    if names.count(joint_name) != 1 or any(c != len(names) for c in counts):
        return names, [None, None, None]          # select_joint refuses: NaN values
    j = names.index(joint_name)
    return [joint_name], [s + 8 * j for s in starts]


def decode_joint_state(buf: bytes, joint_name: str | None = None
                       ) -> tuple[int, list[str], float, float, float] | None:
    """(stamp ns, names, position, velocity, effort) of a little-endian CDR JointState, or
    None when the caller should deserialise it another way.

    Without ``joint_name`` the values are each array's first element (NaN for an empty array)
    and ``names`` are the message's. With it, the joint is selected as
    :func:`msg_defs.validate.select_joint` does: ``names`` is ``[joint_name]`` and the values
    are that joint's; where no value can be selected (joint missing or named twice, an array
    length differing from the number of names) ``names`` are the message's and the values NaN,
    so :func:`msg_defs.validate.check_joint_state` rejects the row.
    """
    layout = joint_state_layout(buf, joint_name)
    if layout is None:
        return None
    names, offs = layout
    sec, nsec = _I32.unpack_from(buf, 4)
    th, w, tau = (math.nan if o is None else _F64.unpack_from(buf, o)[0] for o in offs)
    return sec * 1_000_000_000 + nsec, names, th, w, tau


# -- stamped messages of float64 fields: WrenchStamped, PoseWithCovarianceStamped ---------------
def _stamped(buf: bytes, body: int) -> tuple[int, int] | None:
    """(stamp ns, offset of the body) of a little-endian CDR message that is a std_msgs/Header
    then ``body`` bytes of float64 fields, or None."""
    if buf[0:2] != _LE:
        return None
    sec, nsec = _I32.unpack_from(buf, 4)
    (n,) = struct.unpack_from('<I', buf, 12)
    pos = _al(16 + n, 8)
    if n == 0 or pos + body != len(buf) or buf[15 + n] != 0:
        return None
    return sec * 1_000_000_000 + nsec, pos


def read_torque(buf: bytes) -> tuple[int, float] | None:
    """(stamp ns, ``wrench.torque.x``) of a little-endian CDR WrenchStamped, or None."""
    try:
        h = _stamped(buf, 48)
        return None if h is None else (h[0], _F64.unpack_from(buf, h[1] + 24)[0])
    except (struct.error, IndexError):
        return None


def read_pose_estimate(buf: bytes) -> tuple[int, Any, Any] | None:
    """(stamp ns, position (3,), position covariance (3, 3)) of a little-endian CDR
    PoseWithCovarianceStamped (as :func:`msg_defs.convert.pose_estimate_of`), or None."""
    try:
        h = _stamped(buf, 344)
        if h is None:
            return None
        v = np.frombuffer(buf, dtype='<f8', count=43, offset=h[1])
        return h[0], v[:3].copy(), v[7:].reshape(6, 6)[:3, :3].copy()
    except (struct.error, IndexError, ValueError):
        return None


def read_pose_stamped(buf: bytes) -> tuple[int, tuple[float, float, float]] | None:
    """(stamp ns, position (x, y, z)) of a little-endian CDR PoseStamped, or None."""
    try:
        h = _stamped(buf, 56)
        return None if h is None else (h[0], _P3.unpack_from(buf, h[1]))
    except (struct.error, IndexError):
        return None


def read_float64_array(buf: bytes) -> tuple[float, ...] | None:
    """``data`` of a little-endian CDR Float64MultiArray with no layout dimensions (what
    :func:`msg_defs.convert.velocity_command_msg` publishes), or None."""
    try:
        if buf[0:2] != _LE or struct.unpack_from('<2I', buf, 4) != (0, 0):
            return None
        (n,) = struct.unpack_from('<I', buf, 12)         # dim is empty, data_offset is 0
        pos = _al(16, 8) if n else 16
        if not pos + 8 * n <= len(buf) < pos + 8 * n + 8:       # the end may be padded
            return None
        return struct.unpack_from(f'<{n}d', buf, pos)
    except (struct.error, IndexError):
        return None


# -- encoders -----------------------------------------------------------------------------------
_SEC, _NSEC = 0x5E_C0_12_34, 0x0A_BC_DE_F1
_SENTINEL_STAMP = _SEC * 1_000_000_000 + _NSEC
_SENT = [1.0e-300 * (i + 1) for i in range(13)]


def _find(buf: bytes, packed: bytes) -> int:
    i = buf.find(packed)
    if i < 0 or buf.find(packed, i + 1) >= 0:
        msg = 'sentinel not found exactly once in the template'
        raise RuntimeError(msg)
    return i


def _stamp(ns: int) -> tuple[int, int]:
    ns = max(int(ns), 0)
    return ns // 1_000_000_000, ns % 1_000_000_000


class FieldEncoder:
    """Bytes from a template serialized once with sentinel values.

    ``serialize(stamp_ns, v1, ..., vn) -> bytes`` (``serialize(v1, ..., vn)`` when not
    ``stamped``) builds and serializes the message with those float fields; ``encode`` with the
    same arguments gives the same message, without building it.
    """

    def __init__(self, serialize: Callable[..., bytes], n_values: int, *,
                 stamped: bool = True) -> None:
        values = _SENT[:n_values]
        t = bytes(serialize(_SENTINEL_STAMP, *values) if stamped else serialize(*values))
        self.template = t
        self.stamp_at = _find(t, _I32.pack(_SEC, _NSEC)) if stamped else None
        self.value_at = [_find(t, _F64.pack(v)) for v in values]

    def encode(self, *args: Any) -> bytes:
        b = bytearray(self.template)
        if self.stamp_at is not None:
            _I32.pack_into(b, self.stamp_at, *_stamp(args[0]))
            args = args[1:]
        for at, v in zip(self.value_at, args, strict=True):
            _F64.pack_into(b, at, float(v))
        return bytes(b)


class TorqueEncoder(FieldEncoder):
    """``rpm/disturbance_torque`` bytes: ``encode(stamp_ns, torque_x)`` equals
    ``serialize(stamp_ns, torque_x)``."""

    def __init__(self, serialize: Callable[[int, float], bytes]) -> None:
        super().__init__(serialize, 1)
        self.x_at = self.value_at[0]


class PoseEncoder:
    """``umd/pose_estimate`` bytes from ``serialize(stamp_ns, p, cov) -> bytes``'s template
    (p (3,) m, cov (3, 3) m^2 or None): ``encode`` equals ``serialize``."""

    def __init__(self, serialize: Callable[[int, Any, Any], bytes]) -> None:
        cov = np.array(_SENT[4:13]).reshape(3, 3)
        t = bytes(serialize(_SENTINEL_STAMP, _SENT[1:4], cov))
        self.template = t
        self.stamp_at = _find(t, _I32.pack(_SEC, _NSEC))
        self.p_at = _find(t, _P3.pack(*_SENT[1:4]))
        self.cov_at = _find(t, _P3.pack(*_SENT[4:7]))   # row 0 of the 6x6 matrix

    def encode(self, stamp_ns: int, p: Any, cov: Any) -> bytes:
        b = bytearray(self.template)
        _I32.pack_into(b, self.stamp_at, *_stamp(stamp_ns))
        _P3.pack_into(b, self.p_at, float(p[0]), float(p[1]), float(p[2]))
        # only the 3x3 block varies; the orientation variances are in the template already
        if cov is None:
            vals = _ZEROS9
        elif isinstance(cov, np.ndarray) and cov.shape == (3, 3) and cov.dtype.kind == 'f':
            vals = cov.ravel().tolist()             # the common case, without a new array
        else:                                       # what c[:3, :3] = cov accepts
            vals = np.broadcast_to(np.asarray(cov, dtype=float), (3, 3)).ravel().tolist()
        _COV3.pack_into(b, self.cov_at, *vals)
        return bytes(b)
