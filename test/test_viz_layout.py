"""``docs/foxglove_layout.json`` shows what the docs say, from topics the graph publishes, and
``python -m umd_viz.render`` draws its panels from a bag."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Iterator

import pytest

from conftest import REPO

LAYOUT = REPO / 'docs' / 'foxglove_layout.json'


def _leaves(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
    else:
        yield from _leaves(node['first'])
        yield from _leaves(node['second'])


@pytest.mark.unit
def test_layout_panels_and_topics() -> None:
    from umd_viz.foxglove_node import FORWARDED

    lay = json.loads(LAYOUT.read_text())
    panels = set(_leaves(lay['layout']))
    assert panels == set(lay['configById'])                 # every panel placed, none missing
    kinds = {p.split('!')[0] for p in panels}
    assert kinds == {'Plot', '3D', 'StateTransitions'}
    forwarded = {'/' + t.lstrip('/') for t in FORWARDED}
    outputs = set()
    for node in lay['userNodes'].values():
        src = node['sourceCode']
        outputs |= set(re.findall(r'output = "([^"]+)"', src))
        assert set(re.findall(r'inputs = \["([^"]+)"\]', src)) <= forwarded
    used = set()
    for cfg in lay['configById'].values():
        for p in cfg.get('paths', []):
            used.add(re.match(r'(/[\w/]+)', p['value']).group(1))   # type: ignore[union-attr]
    assert used <= forwarded | outputs, used - forwarded - outputs
    for want in ('/umd/pose_true', '/rpm/disturbance_torque', '/rpm/joint_states',
                 '/rpm/velocity_command', '/diagnostics'):
        assert want in used
    scene = lay['configById']['3D!scene']
    assert scene['topics']['/umd/markers']['visible'] is True
    assert scene['followTf'] == 'rpm_base'


@pytest.mark.unit
def test_render_draws_the_panels_from_a_bag(tmp_path: Path) -> None:
    from bags.messages import joint_state_cdr, pose_estimate_cdr, torque_cdr
    from bags.writer import BagWriter, make_qos
    from umd_viz.render import read_series, render

    t0, h = 1_700_000_000_000_000_000, 2_000_000
    with BagWriter(tmp_path / 'bag') as w:
        ts = w.typestore
        hj = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState', qos=[make_qos()])
        ht = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped',
                         qos=[make_qos()])
        he = w.add_topic('/umd/pose_estimate', 'geometry_msgs/msg/PoseWithCovarianceStamped',
                         qos=[make_qos()])
        for k in range(200):
            st = t0 + k * h
            w.write(hj, st, joint_state_cdr(ts, st, 0.01 * k, 5.0, 0.0))
            w.write(ht, st, torque_cdr(ts, st, 1e-4 * math.sin(k / 10)))
            cov = [[1e-10, 0, 0], [0, (1e-3) ** 2, 0], [0, 0, 1e-12]]
            w.write(he, st, pose_estimate_cdr(ts, st, (0.0, 1e-4 * k, -0.12), cov))
    d = read_series(tmp_path / 'bag')
    assert d['est'].shape == (200, 3) and d['est'][-1, 1] == pytest.approx(0.0199)
    assert d['est'][0, 2] == pytest.approx(1e-3)               # sigma from covariance[7]
    assert d['omega'].shape == (200, 2) and d['markers'] is None
    out = render(tmp_path / 'bag', tmp_path / 'fig.png')
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
