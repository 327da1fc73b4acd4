"""``umd_bag_play --min-subscribers`` counts the contract topics played, not ``/rosout``."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ros_env, spin_for

T0 = 1_700_000_000_000_000_000
H = 2_000_000
BIN = Path(sys.executable).parent


def _bag(path: Path) -> None:
    from bags.messages import joint_state_cdr
    from bags.writer import BagWriter, make_qos

    with BagWriter(path) as w:
        ts = w.typestore
        hj = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState', qos=[make_qos()])
        hl = w.add_topic('/rosout', 'rcl_interfaces/msg/Log', qos=[make_qos()])
        hd = w.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', qos=[make_qos()])
        log = ts.types['rcl_interfaces/msg/Log'](
            stamp=ts.types['builtin_interfaces/msg/Time'](sec=1, nanosec=0), level=20,
            name='x', msg='hello', file='f', function='g', line=1)
        diag = ts.types['diagnostic_msgs/msg/DiagnosticArray'](
            header=ts.types['std_msgs/msg/Header'](
                stamp=ts.types['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id=''),
            status=[])
        for k in range(50):
            w.write(hj, T0 + k * H, joint_state_cdr(ts, T0 + k * H, 0.1 * k, 1.0, 0.0))
        w.write(hl, T0, bytes(ts.serialize_cdr(log, 'rcl_interfaces/msg/Log')))
        w.write(hd, T0, bytes(ts.serialize_cdr(diag, 'diagnostic_msgs/msg/DiagnosticArray')))


@pytest.mark.unit
def test_wait_set_is_the_contract_data_topics(tmp_path: Path) -> None:
    from bags.player import wait_set
    from bags.reader import check_contract, open_bag

    _bag(tmp_path / 'b')
    with open_bag(tmp_path / 'b') as bag:
        found = check_contract(bag)
        assert wait_set(found, None) == {'/rpm/joint_states'}
        assert wait_set(found, ['/rosout']) is None        # --topics: every topic named


@pytest.mark.graph
def test_player_starts_once_the_joint_state_subscriber_matched(
        tmp_path: Path, rclpy_node: object) -> None:
    from sensor_msgs.msg import JointState

    _bag(tmp_path / 'b')
    got: list[object] = []
    rclpy_node.create_subscription(JointState, '/rpm/joint_states',  # type: ignore[attr-defined]
                                   got.append, 100)
    p = subprocess.Popen([str(BIN / 'umd_bag_play'), str(tmp_path / 'b'), '--min-subscribers',
                          '1', '--wait-timeout', '30'], stderr=subprocess.PIPE, env=ros_env())
    spin_for(rclpy_node, 40.0, lambda: p.poll() is not None and len(got) >= 50)
    _, err = p.communicate(timeout=30)
    text = err.decode(errors='replace')
    assert p.returncode == 0, text
    assert 'warning: starting although' not in text, text
    assert len(got) == 50
