"""Bags as rosbag2 Jazzy writes them: ``topic_type_hash`` in every MCAP channel's metadata,
``ros_distro: jazzy``; the hash checked against what the installed Jazzy wheels report."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from msg_defs.topics import TOPIC_TYPES
from msg_defs.typedesc import msg_definition, type_hash

T0 = 1_700_000_000_000_000_000
H = 2_000_000


def _write(path: Path) -> None:
    from bags.messages import joint_state_cdr, torque_cdr
    from bags.writer import BagWriter, make_qos

    with BagWriter(path) as w:
        hj = w.add_topic('/rpm/joint_states', TOPIC_TYPES['rpm/joint_states'], qos=[make_qos()])
        ht = w.add_topic('/rpm/disturbance_torque', TOPIC_TYPES['rpm/disturbance_torque'],
                         qos=[make_qos()])
        w.add_topic('/umd/goal', TOPIC_TYPES['umd/goal'], qos=[make_qos()])
        for k in range(20):
            w.write(hj, T0 + k * H, joint_state_cdr(w.typestore, T0 + k * H, 0.1 * k, 1.0, 0.0))
            w.write(ht, T0 + k * H, torque_cdr(w.typestore, T0 + k * H, 1e-4 * k))


@pytest.mark.unit
def test_channels_carry_topic_type_hash_and_the_bag_says_jazzy(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    _write(tmp_path / 'bag')
    mcap_file = next((tmp_path / 'bag').glob('*.mcap'))
    with mcap_file.open('rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = list(summary.channels.values())
        assert {c.topic for c in channels} == {
            '/rpm/joint_states', '/rpm/disturbance_torque', '/umd/goal'}
        for c in channels:
            schema = summary.schemas[c.schema_id]
            assert set(c.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert c.metadata['topic_type_hash'] == type_hash(schema.name)
            assert c.metadata['topic_type_hash'].startswith('RIHS01_')
            assert len(c.metadata['topic_type_hash']) == 7 + 64
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == msg_definition(schema.name)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert 'ros_distro: jazzy' in meta['rosbag2']['serialized_metadata']
    assert 'ros_distro: rosbags' not in meta['rosbag2']['serialized_metadata']
    text = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    assert 'ros_distro: jazzy' in text and 'rosbags' not in text
    from bags.reader import open_bag
    with open_bag(tmp_path / 'bag') as b:               # still readable by our reader
        assert sum(1 for _ in b.messages()) == 40


@pytest.mark.graph
def test_type_hash_equals_what_the_jazzy_wheels_report() -> None:
    """rclpy reports each endpoint's type hash (from the generated type support); ours is
    computed from the type description and must be the same."""
    import importlib

    import rclpy

    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('typehash_probe', context=ctx, start_parameter_services=False)
    try:
        checked = 0
        for topic, msgtype in TOPIC_TYPES.items():
            pkg, _, name = msgtype.split('/')
            cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
            t = f'/typehash_probe/{topic.strip("/")}'
            node.create_publisher(cls, t, 10)
            infos = node.get_publishers_info_by_topic(t)
            assert len(infos) == 1
            assert str(infos[0].topic_type_hash) == type_hash(msgtype), msgtype
            checked += 1
        assert checked == len(TOPIC_TYPES)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
