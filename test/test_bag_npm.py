"""An independent reader decodes every message of a recorded bag: ``@mcap/core`` and
``@foxglove/rosmsg2-serialization`` from npm (``test/npm/``, pinned with its lock file), with
nothing but what the MCAP file carries (schemas, channels, their ``topic_type_hash``).

``umd_bag_record`` records what a probe publishes on every contract topic; the decoded values
must be the published ones. Skipped, with the reason, where ``node`` (Debian: nodejs) or the
npm packages cannot be had.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO, Procs, spin_for, require_tool

NPM_DIR = REPO / 'test' / 'npm'


def _node_reader() -> str:
    node = shutil.which('node')
    if node is None:
        require_tool('node is not installed (apt-get install nodejs npm): the npm reader test '
                       'cannot run')
    if not (NPM_DIR / 'node_modules' / '@mcap' / 'core').exists():
        npm = shutil.which('npm')
        r = subprocess.run([npm or 'npm', 'ci', '--no-audit', '--no-fund'], cwd=NPM_DIR,
                           capture_output=True, text=True, timeout=300) if npm else None
        if r is None or r.returncode != 0:
            require_tool('the npm packages of test/npm could not be installed (npm ci): '
                           + ('npm missing' if r is None else r.stderr[-500:]))
    return node


def _plain(v: Any) -> Any:
    """A published rclpy message as the JS reader prints it (NaN and Inf as strings)."""
    if hasattr(v, 'get_fields_and_field_types'):
        return {f: _plain(getattr(v, f)) for f in v.get_fields_and_field_types()}
    if isinstance(v, bytes) and len(v) == 1:
        return v[0]
    if isinstance(v, (list, tuple)) or type(v).__name__ in ('ndarray', 'array'):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return 'NaN' if math.isnan(v) else ('Infinity' if v > 0 else '-Infinity')
    if isinstance(v, (np.floating, float)):
        return float(v)
    return v


def _messages(k: int) -> dict[str, Any]:
    from std_msgs.msg import UInt8

    from msg_defs import convert

    st = 1_000_000_000 + k * 2_000_000
    js = convert.joint_state(st, 0.1 * k, 2.0 + k, 1e-3 * k)
    js.name = ['arm', 'rpm_joint']
    js.position = [9.0, 0.1 * k]
    js.velocity = [math.nan, 2.0 + k]
    js.effort = [0.0, 1e-3 * k]
    cov = np.diag([1e-8, (1e-3 * (k + 1)) ** 2, 1e-12])
    return {
        'rpm/joint_states': js,
        'rpm/velocity_command': convert.velocity_command_msg(0.5 * k - 3.0),
        'rpm/disturbance_torque': convert.torque_msg(st, 1e-4 * k),
        'umd/pose_estimate': convert.pose_estimate_msg(st, (0.0, 0.001 * k, -0.12), cov),
        'umd/pose_true': convert.pose_true_msg(st, (0.0, 0.0011 * k, -0.12), 0.2 * k),
        'umd/goal': convert.goal_msg(st, (0.0, 0.02, -0.12)),
        '/clock': convert.clock_msg(st),
        '/diagnostics': convert.diagnostic_array(st, 'probe', 'probe', k % 3, 'ok', {'k': k}),
        'umd/estimate_state': UInt8(data=k % 4),
        'rpm/pose': convert.magnet_pose_msg(st, (0.0, 0.002 * k - 0.1, 0.001)),
        'rpm/stage_command': convert.stage_command_msg(st, (0.0, 0.001 * k, 0.0)),
        'umd/pose_estimate_world': convert.pose_estimate_msg(st, (0.0, 0.003 * k, -0.12), cov,
                                                             'world'),
    }


@pytest.mark.graph
def test_every_recorded_message_decodes_in_the_npm_reader(procs: Procs, rclpy_node: Any,
                                                          tmp_path: Path) -> None:
    from msg_defs.ros_io import PUB_QOS
    from msg_defs.topics import TOPIC_TYPES
    from msg_defs.typedesc import type_hash
    from umd_viz.foxglove_node import _msg_class

    node_exe = _node_reader()
    node = rclpy_node
    pubs = {t: node.create_publisher(_msg_class(ty), t, PUB_QOS) for t, ty in TOPIC_TYPES.items()}
    bag = tmp_path / 'bag'
    rec = procs.start('umd_bag_record', str(bag), '--topics', *TOPIC_TYPES, name='rec')
    assert spin_for(node, 60.0, lambda: all(p.get_subscription_count() >= 1
                                            for p in pubs.values())), procs.log('rec')
    spin_for(node, 0.5)
    n = 25
    sent: dict[str, list[Any]] = {t: [] for t in TOPIC_TYPES}
    for k in range(n):
        for t, m in _messages(k).items():
            pubs[t].publish(m)
            sent[t].append(_plain(m))
        spin_for(node, 0.01)
    spin_for(node, 2.0)
    assert procs.stop(rec) == 0, procs.log('rec')
    mcap = next(bag.glob('*.mcap'))
    r = subprocess.run([node_exe, str(NPM_DIR / 'decode_bag.mjs'), str(mcap)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert f'decoded {len(rows)} messages' in r.stderr
    got: dict[str, list[Any]] = {}
    for row in rows:
        assert row['typeHash'] == type_hash(row['schema'])
        got.setdefault(row['topic'].lstrip('/'), []).append(row['message'])
    for t in TOPIC_TYPES:
        decoded = got.get(t.lstrip('/'), [])
        if t == '/diagnostics':       # other nodes' diagnostics may be in the bag too
            decoded = [d for d in decoded if d['status'] and d['status'][0]['name'] == 'probe']
        assert decoded == sent[t], t
    assert sum(len(v) for v in sent.values()) == n * len(TOPIC_TYPES)
