"""The hot topics' CDR readers and encoders (msg_defs.cdr, msg_defs.ros_io.raw_*) against rclpy's
own serialisation: what the nodes read from bytes and publish as bytes is what they read from and
published as messages before."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped as PoseCov, WrenchStamped
from sensor_msgs.msg import JointState

from msg_defs import cdr, convert
from msg_defs.ros_io import (command_encoder, joint_state_encoder, pose_encoder, pose_true_encoder,
                             raw_float64_array, raw_joint_fields, raw_pose_estimate,
                             raw_pose_stamped, raw_torque, torque_encoder)
from msg_defs.topics import FRAME_BASE, FRAME_WORLD

pytestmark = pytest.mark.unit

RNG = np.random.default_rng(7)


def _js(names: list[str], pos: list[float], vel: list[float], eff: list[float],
        stamp_ns: int = 1_234_567_891_011, frame: str = '') -> JointState:
    m = JointState()
    m.header.stamp = convert.ns_to_stamp(stamp_ns)
    m.header.frame_id = frame
    m.name, m.position, m.velocity, m.effort = names, pos, vel, eff
    return m


JOINT_STATES = [
    _js(['rpm_joint'], [1.5], [12.5], [3e-4]),
    _js(['rpm_joint'], [math.nan], [-math.inf], [1e300], stamp_ns=0),
    _js(['a', 'rpm_joint', 'ünïcode'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]),
    _js([], [], [], []),
    _js(['rpm_joint'], [], [1.0], []),                       # arrays of unequal length
    _js(['x' * k for k in range(1, 6)], [0.5] * 5, [], [0.25] * 2),
    *[_js(['rpm_joint'], [float(k)], [2.0], [3.0], frame='f' * k) for k in range(9)],
]


@pytest.mark.parametrize('msg', JOINT_STATES)
def test_joint_fields_read_in_place_equal_the_message(msg: JointState) -> None:
    raw = serialize_message(msg)
    fast = cdr.read_joint_fields(raw)
    want = convert.joint_fields(msg)
    assert fast is not None
    assert fast.keys() == want.keys()
    assert fast['stamp_ns'] == want['stamp_ns'] and fast['names'] == want['names']
    for k in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(fast[k], want[k])      # NaN equals NaN here
    assert raw_joint_fields(raw) == fast or any(math.isnan(v) for v in fast['position'])


def test_other_encodings_fall_back_and_garbage_is_a_reason() -> None:
    from bags.reader import jazzy_typestore
    ts = jazzy_typestore()
    msg = _js(['a', 'rpm_joint'], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0], frame='abc')
    t = ts.types
    big = bytes(ts.serialize_cdr(t['sensor_msgs/msg/JointState'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec), frame_id='abc'),
        name=['a', 'rpm_joint'], position=np.array([1.0, 2.0]), velocity=np.array([3.0, 4.0]),
        effort=np.array([5.0, 6.0])), 'sensor_msgs/msg/JointState', little_endian=False))
    assert big[1] == 0 and cdr.read_joint_fields(big) is None   # big endian: not in place
    assert raw_joint_fields(big) == convert.joint_fields(msg)  # ... but decoded by rclpy
    raw = serialize_message(msg)
    for bad in (raw[:20], raw[:-3], b'\x00\x01\x00\x00' + b'\xff' * 12, b''):
        assert cdr.read_joint_fields(bad) is None
        r = raw_joint_fields(bad)
        assert isinstance(r, str) and r.startswith('malformed joint state'), r
    w = serialize_message(convert.torque_msg(5, 1.0))
    for bad in (w[:30], b''):
        assert cdr.read_torque(bad) is None
        r = raw_torque(bad)
        assert isinstance(r, str) and r.startswith('malformed torque'), r
    # trailing bytes: not read in place, but rclpy reads the message (as it would as an object)
    assert cdr.read_torque(w + b'\x00' * 8) is None and raw_torque(w + b'\x00' * 8) == (5, 1.0)


@pytest.mark.parametrize('frame', ['', 'r', 'rpm', 'rpm_base', 'a' * 13])
def test_torque_read_in_place_equals_the_message(frame: str) -> None:
    for x in (0.0, -1.25e-3, math.nan, 7.5e300):
        m = WrenchStamped()
        m.header.stamp = convert.ns_to_stamp(98_765_432_100)
        m.header.frame_id = frame
        m.wrench.torque.x = x
        m.wrench.force.y = 3.0
        m.wrench.torque.z = -2.0
        got = raw_torque(serialize_message(m))
        assert isinstance(got, tuple) and got[0] == 98_765_432_100
        assert got[1] == x or (math.isnan(got[1]) and math.isnan(x))


def _same(got: bytes, want: bytes, msg_type: type) -> None:
    """The same message: equal length, and equal once decoded. (Not bytes: Fast CDR leaves
    its alignment padding uninitialised, so two serialisations of one message can differ there.)
    """
    assert len(got) == len(want)
    assert deserialize_message(got, msg_type) == deserialize_message(want, msg_type)


def test_encoders_give_the_messages_rclpy_publishes() -> None:
    te = torque_encoder()
    for _ in range(50):
        ns = int(RNG.integers(0, 2**31 - 1)) * 1_000_000_000 + int(RNG.integers(0, 10**9))
        x = float(RNG.normal() * 1e-3)
        _same(te.encode(ns, x), serialize_message(convert.torque_msg(ns, x)), WrenchStamped)
    for frame in (FRAME_BASE, FRAME_WORLD):
        pe = pose_encoder(frame)
        for i in range(50):
            ns = int(RNG.integers(0, (2**31 - 1) * 10**9))
            p = RNG.normal(size=3) * 0.1
            a = RNG.normal(size=(3, 3)) * 1e-3
            cov = None if i % 10 == 0 else a @ a.T
            got = pe.encode(ns, p, cov)
            _same(got, serialize_message(convert.pose_estimate_msg(ns, p, cov, frame)), PoseCov)
            assert cdr.read_pose_estimate(got)[0] == ns


def test_bag_tools_and_nodes_share_the_template_rule() -> None:
    """bags.messages.FastEncoders (rosbags typestore templates) and the nodes' encoders (rclpy
    templates) are the one rule of msg_defs.cdr, and give the same messages."""
    from bags.messages import FastEncoders
    from bags.reader import jazzy_typestore
    fe = FastEncoders(jazzy_typestore())
    cov = np.diag([1e-6, 2e-6, 3e-6])
    _same(fe.pose(10**12, [0.0, 0.01, -0.12], cov),
          pose_encoder().encode(10**12, [0.0, 0.01, -0.12], cov), PoseCov)
    _same(fe.torque(10**12, 2.5e-4), torque_encoder().encode(10**12, 2.5e-4), WrenchStamped)


@pytest.mark.parametrize('frame', ['', 'rpm_base', 'world', 'a' * 12])
def test_pose_estimate_read_in_place_equals_the_message(frame: str) -> None:
    for i in range(20):
        p = RNG.normal(size=3) * 0.1
        a = RNG.normal(size=(3, 3)) * 1e-3
        cov = None if i == 0 else a @ a.T
        msg = convert.pose_estimate_msg(int(RNG.integers(0, 2**40)), p, cov, frame)
        raw = serialize_message(msg)
        want = convert.pose_estimate_of(msg)
        for got in (cdr.read_pose_estimate(raw), raw_pose_estimate(raw)):
            assert isinstance(got, tuple) and got[0] == want[0]
            np.testing.assert_array_equal(got[1], want[1])
            np.testing.assert_array_equal(got[2], want[2])
            assert got[1].shape == (3,) and got[2].shape == (3, 3)
    for bad in (raw[:100], b''):
        assert cdr.read_pose_estimate(bad) is None
        r = raw_pose_estimate(bad)
        assert isinstance(r, str) and r.startswith('malformed estimate'), r


def test_command_encoder_gives_the_message_rclpy_publishes() -> None:
    from std_msgs.msg import Float64MultiArray
    ce = command_encoder()
    for w in (0.0, -12.566370614359172, 1e-300, 25.0):
        got = ce.encode(w)
        _same(got, serialize_message(convert.velocity_command_msg(w)), Float64MultiArray)
        assert convert.velocity_command_of(deserialize_message(got, Float64MultiArray)) == w


def test_simulator_encoders_give_the_messages_rclpy_publishes() -> None:
    from geometry_msgs.msg import PoseStamped
    for name in ('rpm_joint', 'motor0', 'a'):
        je = joint_state_encoder(name)
        for _ in range(20):
            ns = int(RNG.integers(0, (2**31 - 1) * 10**9))
            th, w, e = RNG.normal(size=3) * (100.0, 12.0, 1e-3)
            got = je.encode(ns, th, w, e)
            _same(got, serialize_message(convert.joint_state(ns, th, w, e, name)), JointState)
            assert cdr.read_joint_fields(got) == convert.joint_fields(convert.joint_state(
                ns, th, w, e, name))
    pe = pose_true_encoder()
    for _ in range(20):
        ns = int(RNG.integers(0, (2**31 - 1) * 10**9))
        p, psi = RNG.normal(size=3) * 0.1, float(RNG.normal() * 100.0)
        got = pe.encode(ns, *p, *convert.pose_true_quaternion(psi))
        _same(got, serialize_message(convert.pose_true_msg(ns, p, psi)), PoseStamped)


@pytest.mark.parametrize('frame', ['', 'w', 'world', 'rpm_base', 'a' * 13])
def test_pose_stamped_read_in_place_equals_the_message(frame: str) -> None:
    for p in ((0.0, 0.0, 0.0), (1e-3, -0.15, -0.12), (math.nan, math.inf, -1e300)):
        raw = serialize_message(convert.pose_stamped_msg(42_000_000_007, p, (0.5, 0.5, 0.5, 0.5),
                                                         frame))
        m = deserialize_message(raw, PoseStamped)
        want = (convert.stamp_to_ns(m.header.stamp),
                (m.pose.position.x, m.pose.position.y, m.pose.position.z))
        for got in (cdr.read_pose_stamped(raw), raw_pose_stamped(raw)):
            assert got is not None and got[0] == want[0]
            np.testing.assert_array_equal(got[1], want[1])
    for bad in (raw[:30], b''):
        assert cdr.read_pose_stamped(bad) is None
        assert str(raw_pose_stamped(bad)).startswith('malformed pose')


def test_float64_array_read_in_place_equals_the_message() -> None:
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    for data in ([], [20.0], [1.0, math.nan, -math.inf], list(RNG.normal(size=7))):
        m = Float64MultiArray()
        m.data = data
        raw = serialize_message(m)
        assert cdr.read_float64_array(raw) is not None
        np.testing.assert_array_equal(raw_float64_array(raw), data)
    m.layout.dim = [MultiArrayDimension(label='x', size=7, stride=7)]   # a layout: via rclpy
    raw = serialize_message(m)
    assert cdr.read_float64_array(raw) is None
    np.testing.assert_array_equal(raw_float64_array(raw), m.data)
    for bad in (raw[:10], b''):
        assert cdr.read_float64_array(bad) is None
        assert str(raw_float64_array(bad)).startswith('malformed Float64MultiArray')
