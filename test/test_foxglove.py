"""``umd_foxglove`` seen by a plain WebSocket client speaking ``foxglove.sdk.v1``, and the scene
it publishes on ``umd/markers``.

The client is the ``websockets`` package, not foxglove-sdk: it checks the protocol as a viewer
sees it (serverInfo, one advertisement per contract topic, subscribe, binary message data) and
decodes the forwarded CDR with rclpy, comparing it with what a plain rclpy subscriber got.
"""
from __future__ import annotations

import json
import math
import socket
import struct
import time
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import Procs, spin_for

SUBPROTOCOL = 'foxglove.sdk.v1'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _connect(port: int, timeout: float = 30.0) -> Any:
    from websockets.sync.client import connect

    end = time.monotonic() + timeout
    while True:
        try:
            return connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL],
                           open_timeout=2.0, max_size=None)
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


def _handshake(ws: Any, want: set[str], timeout: float = 20.0
               ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """serverInfo and the advertised channels (by topic), once ``want`` are all advertised."""
    info: dict[str, Any] = {}
    chans: dict[str, dict[str, Any]] = {}
    end = time.monotonic() + timeout
    while time.monotonic() < end and not (info and want <= set(chans)):
        try:
            m = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        if isinstance(m, str):
            d = json.loads(m)
            if d['op'] == 'serverInfo':
                info = d
            elif d['op'] == 'advertise':
                chans.update({c['topic']: c for c in d['channels']})
    return info, chans


# ---------------------------------------------------------------------------------- the scene
@pytest.mark.unit
def test_scene_ids_are_stable_and_the_ellipsoid_comes_from_the_covariance() -> None:
    from visualization_msgs.msg import Marker

    from umd_viz import scene
    from umd_viz.markers import marker_array

    assert (scene.ARROW, scene.SPHERE, scene.CYLINDER) == (
        Marker.ARROW, Marker.SPHERE, Marker.CYLINDER)
    cfg = scene.SceneConfig(gap=0.15)
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    r, _ = np.linalg.qr(a)
    if np.linalg.det(r) < 0:
        r[:, 0] = -r[:, 0]
    sig = np.array([1e-3, 4e-3, 2e-3])
    cov = r @ np.diag(sig**2) @ r.T
    ids: list[dict[str, int]] = []
    for k in range(3):
        specs = scene.build_scene(cfg, theta=0.3 * k, p_est=(0.0, 0.01 * k, -0.15),
                                  cov_est=cov * (1 + k), p_true=(0.0, 0.011 * k, -0.15),
                                  goal=(0.0, 0.02, -0.15))
        ids.append({s.name: s.id for s in specs})
        msg = marker_array(specs, 1_000_000_000 + k)
        assert {m.header.frame_id for m in msg.markers} == {'rpm_base'}
        assert len({m.id for m in msg.markers}) == len(msg.markers) == 7
        assert all(m.ns == 'umd' and m.action == Marker.ADD for m in msg.markers)
        for m in msg.markers:
            q = (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                 m.pose.orientation.w)
            assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-9)
            assert min(m.scale.x, m.scale.y, m.scale.z) > 0
        by = {s.name: s for s in specs}
        tube = by['tube']
        assert tube.position == (0.0, 0.0, -0.15)
        dip = np.subtract(by['magnet_dipole'].points[1], by['magnet_dipole'].points[0])
        assert_allclose(dip / np.linalg.norm(dip), [0.0, math.cos(0.3 * k), math.sin(0.3 * k)],
                        atol=1e-12)
        # the ellipsoid: rotate the marker's axes by its quaternion, scale by its axes:
        # that matrix's (axes/2/n_sigma)^2 form must give back the covariance
        e = by['estimate_2sigma']
        x, y, z, w = e.orientation
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        half = np.asarray(e.scale) / 2.0 / cfg.n_sigma
        assert_allclose(rot @ np.diag(half**2) @ rot.T, cov * (1 + k), atol=1e-12)
        assert e.position == by['estimate'].position
    assert ids[0] == ids[1] == ids[2]
    # unknown values are left out; the others keep their ids
    part = {s.name: s.id for s in scene.build_scene(cfg, theta=None)}
    assert part == {'magnet': ids[0]['magnet'], 'tube': ids[0]['tube']}
    q, sc = scene.ellipsoid(np.diag([0.0, 1e-6, 0.0]), n_sigma=2.0, min_axis=1e-4)
    assert sorted(sc) == pytest.approx([1e-4, 1e-4, 4e-3])


# ---------------------------------------------------------------------------------- the node
def _contract_messages(k: int) -> dict[str, Any]:
    from std_msgs.msg import UInt8

    from msg_defs import convert

    st = 1_000_000_000 + k * 2_000_000
    js = convert.joint_state(st, 0.1 * k, 2.0 + k, 1e-3 * k)
    js.name = ['arm', 'rpm_joint']                 # as joint_state_broadcaster publishes
    js.position = [9.0, 0.1 * k]
    js.velocity = [math.nan, 2.0 + k]
    js.effort = [0.0, 1e-3 * k]
    cov = np.diag([1e-8, (1e-3 * (k + 1))**2, 1e-12])
    return {
        'rpm/joint_states': js,
        'rpm/velocity_command': convert.velocity_command_msg(0.5 * k),
        'rpm/disturbance_torque': convert.torque_msg(st, 1e-4 * k),
        'umd/pose_estimate': convert.pose_estimate_msg(st, (0.0, 0.001 * k, -0.12), cov),
        'umd/pose_true': convert.pose_true_msg(st, (0.0, 0.0011 * k, -0.12), 0.2 * k),
        'umd/goal': convert.goal_msg(st, (0.0, 0.02, -0.12)),
        '/clock': convert.clock_msg(st),
        '/diagnostics': convert.diagnostic_array(st, 'probe', 'probe', 0, 'ok', {'k': k}),
        'umd/estimate_state': UInt8(data=k % 4),
        'rpm/pose': convert.magnet_pose_msg(st, (0.0, 0.002 * k - 0.1, 0.001)),
        'rpm/stage_command': convert.stage_command_msg(st, (0.0, 0.001 * k, 0.0)),
        'umd/pose_estimate_world': convert.pose_estimate_msg(st, (0.0, 0.003 * k, -0.12), cov,
                                                             'world'),
    }


def _values(msg: Any) -> Any:
    """Every field of a message, recursively, as a string (repr: NaN equals NaN)."""
    def walk(m: Any) -> Any:
        if hasattr(m, 'get_fields_and_field_types'):
            return tuple((f, walk(getattr(m, f))) for f in m.get_fields_and_field_types())
        if isinstance(m, (list, tuple)) or type(m).__name__ in ('ndarray', 'array'):
            return tuple(walk(v) for v in m)
        return m
    return repr(walk(msg))


@pytest.mark.graph
def test_viewer_receives_every_contract_topic_as_rclpy_does_and_cannot_publish(
        procs: Procs, rclpy_node: Any) -> None:
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    from msg_defs.ros_io import PUB_QOS, SUB_QOS
    from msg_defs.topics import TOPIC_TYPES
    from msg_defs.typedesc import msg_definition, type_hash
    from umd_viz.foxglove_node import _msg_class

    port = _free_port()
    fox = procs.start('umd_foxglove', '--ros-args', '-p', f'port:={port}', name='fox')
    node = rclpy_node
    pubs: dict[str, Any] = {}
    plain: dict[str, list[Any]] = {}
    for topic, msgtype in TOPIC_TYPES.items():
        cls = _msg_class(msgtype)
        pubs[topic] = node.create_publisher(cls, topic, PUB_QOS)
        plain[topic] = []
        node.create_subscription(cls, topic, plain[topic].append, SUB_QOS)
    markers: list[Any] = []
    node.create_subscription(MarkerArray, 'umd/markers', markers.append, SUB_QOS)
    ws = _connect(port)
    try:
        want = {'/' + t.lstrip('/') for t in TOPIC_TYPES} | {'/umd/markers'}
        assert ws.subprotocol == SUBPROTOCOL
        info, chans = _handshake(ws, want)
        assert info, 'no serverInfo'
        assert want <= set(chans), f'advertised {sorted(chans)}'
        caps = set(info.get('capabilities', []))
        assert not caps & {'clientPublish', 'services', 'parameters', 'parametersSubscribe'}
        for topic, c in chans.items():
            if topic not in want:
                continue
            assert c['encoding'] == 'cdr'
            assert c['schemaEncoding'] == 'ros2msg'
            assert c['schema'] == msg_definition(c['schemaName'])
            assert c['metadata']['topic_type_hash'] == type_hash(c['schemaName'])
            assert 'reliability: reliable' in c['metadata']['offered_qos_profiles']
        sub_of = {i + 1: topic for i, topic in enumerate(sorted(want))}
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': sid, 'channelId': chans[t]['id']} for sid, t in sub_of.items()]}))
        # wait until the node's subscriptions matched our publishers, then publish
        assert spin_for(node, 20.0, lambda: all(
            p.get_subscription_count() >= 2 for p in pubs.values()))
        time.sleep(0.5)
        n = 20
        for k in range(n):
            for topic, msg in _contract_messages(k).items():
                pubs[topic].publish(msg)
            spin_for(node, 0.01)
        got: dict[str, list[bytes]] = {t: [] for t in want}
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not (
                all(len(got['/' + t.lstrip('/')]) >= n for t in TOPIC_TYPES
                    if t != '/diagnostics') and len(got['/umd/markers']) >= 3
                and sum(b'probe' in b for b in got['/diagnostics']) >= n):
            spin_for(node, 0.01)
            try:
                m = ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if isinstance(m, bytes) and m[0] == 0x01:
                sid, _ = struct.unpack_from('<IQ', m, 1)
                got[sub_of[sid]].append(m[13:])
        for topic, msgtype in TOPIC_TYPES.items():
            name = '/' + topic.lstrip('/')
            cls = _msg_class(msgtype)
            decoded = [_values(deserialize_message(b, cls)) for b in got[name]]
            ref = [_values(m) for m in plain[topic]]
            if topic == '/diagnostics':       # the node's own diagnostics are there too
                ref_set = set(ref)
                assert {d for d in decoded if "'probe'" in d} == {
                    r for r in ref_set if "'probe'" in r}
                continue
            assert len(plain[topic]) == n, topic
            assert decoded == ref, topic
        # the scene arrives too, decodes, and is not published per sample
        ma = [deserialize_message(b, MarkerArray) for b in got['/umd/markers']]
        assert all({m.header.frame_id for m in x.markers} == {'rpm_base'} for x in ma)
        assert len(markers) >= 1
        # no publishing: a client advertisement and message data reach nothing
        goals_before = len(plain['umd/goal'])
        ws.send(json.dumps({'op': 'advertise', 'channels': [{
            'id': 7, 'topic': '/umd/goal', 'encoding': 'cdr',
            'schemaName': 'geometry_msgs/msg/PointStamped'}]}))
        from rclpy.serialization import serialize_message
        payload = serialize_message(_contract_messages(1)['umd/goal'])
        for _ in range(5):
            ws.send(struct.pack('<BI', 0x01, 7) + payload)
            ws.send(struct.pack('<BIII', 0x02, 1, 1, 3) + b'cdr' + payload)   # callService
        spin_for(node, 2.0)
        assert len(plain['umd/goal']) == goals_before
        assert fox.poll() is None, 'umd_foxglove died'
    finally:
        ws.close()


@pytest.mark.graph
def test_client_publish_only_when_enabled_and_only_on_allowed_topics(
        procs: Procs, rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from msg_defs import convert
    from msg_defs.ros_io import SUB_QOS

    port = _free_port()
    procs.start('umd_foxglove', '--ros-args', '-p', f'port:={port}',
                '-p', 'allow_client_publish:=true', name='fox')
    node = rclpy_node
    goals: list[Any] = []
    js: list[Any] = []
    node.create_subscription(PointStamped, 'umd/goal', goals.append, SUB_QOS)
    node.create_subscription(JointState, 'rpm/joint_states', js.append, SUB_QOS)
    ws = _connect(port)
    try:
        info, _ = _handshake(ws, {'/umd/goal', '/rpm/disturbance_torque'})
        assert 'clientPublish' in info['capabilities']
        # advertised but not looked at: not subscribed to, so it costs the graph nothing
        spin_for(node, 1.0)
        assert node.count_subscribers('rpm/disturbance_torque') == 0
        assert node.count_subscribers('umd/pose_estimate') == 0
        assert 'services' not in info['capabilities']
        ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': 1, 'topic': '/umd/goal', 'encoding': 'cdr',
             'schemaName': 'geometry_msgs/msg/PointStamped'},
            {'id': 2, 'topic': '/rpm/joint_states', 'encoding': 'cdr',
             'schemaName': 'sensor_msgs/msg/JointState'}]}))
        goal = serialize_message(convert.goal_msg(5, (0.0, 0.03, -0.12)))
        fake = serialize_message(convert.joint_state(5, 1.0, 2.0, 0.0))
        spin_for(node, 20.0, lambda: node.count_publishers('/umd/goal') >= 1)
        spin_for(node, 0.5)

        def send() -> bool:
            ws.send(struct.pack('<BI', 0x01, 1) + goal)
            ws.send(struct.pack('<BI', 0x01, 2) + fake)
            spin_for(node, 0.2)
            return bool(goals)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not send():
            pass
        assert goals and convert.goal_of(goals[0])[1] == pytest.approx(0.03)
        spin_for(node, 0.5)
        assert js == []                  # the driver's topic stays the driver's
    finally:
        ws.close()


@pytest.mark.graph
def test_graph_holds_its_rate_with_foxglove_and_a_viewer() -> None:
    """``umd_graph --foxglove`` with a viewer subscribed to every channel: the graph's monitor
    still gets >= 99 % of the joint states the driver published, the run reaches its goal, and the
    viewer gets every contract data topic and the scene.

    The rate against the wall clock (the driver's own backlog drops when the machine is loaded)
    is printed, not asserted: ``bench/bench_foxglove.py`` measures it against the graph without
    the bridge in the same run."""
    import os
    import subprocess
    import sys
    import threading
    from pathlib import Path

    from websockets.exceptions import ConnectionClosed

    from conftest import ros_env

    port = _free_port()
    stop = threading.Event()
    counts: dict[str, int] = {}

    def viewer() -> None:
        ws = _connect(port, timeout=60.0)
        topic_of: dict[int, str] = {}
        try:
            while not stop.is_set():
                try:
                    m = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    return
                if isinstance(m, str):
                    d = json.loads(m)
                    if d['op'] == 'advertise':
                        subs = [{'id': c['id'], 'channelId': c['id']} for c in d['channels']]
                        topic_of.update({c['id']: c['topic'] for c in d['channels']})
                        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                elif m[0] == 0x01:
                    t = topic_of[struct.unpack_from('<I', m, 1)[0]]
                    counts[t] = counts.get(t, 0) + 1
        finally:
            ws.close()

    th = threading.Thread(target=viewer, daemon=True)
    th.start()
    exe = Path(sys.executable).parent / 'umd_graph'
    # 250 Hz: the in-process graph alone needs more than one slow core at 500 Hz (docs/testing.md,
    # the graph tests' rate); the bridge's cost is measured by bench/bench_foxglove.py
    r = subprocess.run([str(exe), '--scenario', 'short', '--foxglove', '--json', '--ros-args',
                        '-p', f'port:={port}', '-p', 'sample_rate:=250.0'],
                       capture_output=True, text=True,
                       env=ros_env(), timeout=300, cwd=os.getcwd())
    stop.set()
    th.join(5)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout[r.stdout.index('{'):])
    assert s['exit_codes'] == {'umd_foxglove': 0}
    print(f"with umd_foxglove and a viewer: rate {s['rate_ratio']:.3f} of "
          f"{s['sample_rate']:g} Hz, delivered {s['joint_state_delivered']:.4f}, the driver "
          f"dropped {s['sim_backlog_missing']} samples in {s['sim_backlog_drops']} backlog(s)")
    assert s['joint_state_delivered'] >= 0.99, s['joint_state_delivered']
    assert s['nan_published'] == 0
    assert s['final_error'] is not None and abs(s['final_error']) < 5e-3, s['final_error']
    for t in ('/rpm/joint_states', '/rpm/disturbance_torque', '/umd/pose_estimate',
              '/umd/pose_true', '/rpm/velocity_command', '/umd/markers', '/diagnostics'):
        assert counts.get(t, 0) > 0, (t, counts)
