"""A JointState with several joints, as ``joint_state_broadcaster`` publishes it.

The rule lives in :func:`msg_defs.validate.check_joint_state`; the bulk decoder of the offline
tools (:func:`bags.messages.decode_joint_states` with ``joint_name``) and the vectorised
validation of ``umd_reestimate`` must give what that rule gives message by message.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from msg_defs.validate import JointSample, check_joint_state

T0 = 1_700_000_000_000_000_000
H = 2_000_000  # 500 Hz


def _check(names: list[str], pos: list[float], vel: list[float], eff: list[float],
           last: int | None = None, stamp: int = T0) -> JointSample | str:
    return check_joint_state(stamp_ns=stamp, names=names, position=pos, velocity=vel,
                             effort=eff, last_stamp_ns=last, joint_name='rpm_joint')


@pytest.mark.unit
def test_selects_our_joint_in_any_order_and_ignores_other_joints_nan() -> None:
    one = _check(['rpm_joint'], [1.0], [2.0], [3e-3])
    assert isinstance(one, JointSample) and (one.theta, one.omega, one.effort) == (1.0, 2.0, 3e-3)
    for names, pos in ((['arm', 'rpm_joint', 'stage'], [9.0, 1.0, 7.0]),
                       (['stage', 'arm', 'rpm_joint'], [7.0, 9.0, 1.0])):
        j = names.index('rpm_joint')
        vel = [math.nan] * 3
        eff = [math.inf] * 3
        vel[j], eff[j] = 2.0, 3e-3
        s = _check(names, pos, vel, eff)
        assert isinstance(s, JointSample), s
        assert (s.theta, s.omega, s.effort) == (1.0, 2.0, 3e-3)


@pytest.mark.unit
@pytest.mark.parametrize(('names', 'pos', 'vel', 'eff', 'key'), [
    (['arm', 'stage'], [1.0, 2.0], [0.0, 0.0], [0.0, 0.0], 'joint'),              # missing
    (['rpm_joint', 'rpm_joint'], [1.0, 2.0], [0.0, 0.0], [0.0, 0.0], 'joint'),    # twice
    (['arm', 'rpm_joint'], [1.0, 2.0], [0.0], [0.0, 0.0], 'array'),               # lengths
    (['arm', 'rpm_joint'], [1.0, 2.0], [0.0, 0.0], [], 'array'),                  # no effort
    (['arm', 'rpm_joint'], [1.0, math.nan], [0.0, 0.0], [0.0, 0.0], 'non-finite'),  # our NaN
    (['rpm_joint'], [1.0], [2e4], [0.0], 'velocity'),
])
def test_rejections_have_a_reason(names: list[str], pos: list[float], vel: list[float],
                                  eff: list[float], key: str) -> None:
    r = _check(names, pos, vel, eff)
    assert isinstance(r, str) and r.split(' ')[0] == key, r


def _msgs(rng: np.random.Generator, n: int) -> list[dict[str, Any]]:
    """n joint states of a 3-joint robot (order shuffled now and then), with bad ones among
    them: our joint missing, our NaN, other joints' NaN, a length mismatch, an old stamp."""
    out = []
    for k in range(n):
        names = ['arm', 'rpm_joint', 'stage']
        if k % 13 == 5:
            names = ['stage', 'rpm_joint', 'arm']
        vals = {nm: (rng.normal(), rng.normal(), 1e-3 * rng.normal()) for nm in names}
        vals['rpm_joint'] = (0.01 * k, 4.0 + 0.1 * math.sin(k / 20), 1e-3 * math.cos(k / 30))
        m = {'stamp': T0 + k * H, 'names': names,
             'position': [vals[x][0] for x in names], 'velocity': [vals[x][1] for x in names],
             'effort': [vals[x][2] for x in names]}
        if k % 17 == 3:
            m['velocity'][names.index('arm')] = math.nan       # not our problem
        if k % 29 == 7:
            m['names'] = ['arm', 'stage', 'other']              # ours missing
        if k % 31 == 11:
            m['effort'][names.index('rpm_joint')] = math.nan    # ours NaN
        if k % 37 == 13:
            m['effort'] = m['effort'][:2]                       # length mismatch
        if k % 41 == 17:
            m['stamp'] = T0 + (k - 3) * H                       # not newer
        if k == 150:
            m['stamp'] = T0 + (k + 20) * H                      # a gap (and the next are old)
        out.append(m)
    return out


def _cdr(ts: Any, m: dict[str, Any]) -> bytes:
    t = ts.types
    ns = m['stamp']
    msg = t['sensor_msgs/msg/JointState'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=''),
        name=list(m['names']), position=np.array(m['position'], dtype=float),
        velocity=np.array(m['velocity'], dtype=float), effort=np.array(m['effort'], dtype=float))
    return bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def _reference(msgs: list[dict[str, Any]]) -> tuple[list[int], dict[str, int]]:
    """check_joint_state message by message (the live nodes' rule)."""
    acc: list[int] = []
    rej: dict[str, int] = {}
    last: int | None = None
    for i, m in enumerate(msgs):
        s = check_joint_state(stamp_ns=m['stamp'], names=m['names'], position=m['position'],
                              velocity=m['velocity'], effort=m['effort'], last_stamp_ns=last,
                              joint_name='rpm_joint')
        if isinstance(s, str):
            rej[s.split(' ')[0]] = rej.get(s.split(' ')[0], 0) + 1
            continue
        last = s.stamp_ns
        acc.append(i)
    return acc, rej


@pytest.mark.unit
def test_bulk_decoding_and_validation_follow_the_per_sample_rule() -> None:
    from bags.messages import decode_joint_state, decode_joint_states
    from bags.reader import jazzy_typestore
    from msg_defs.params import PhysicalParams
    from rpm_observer.dob import DobConfig
    from rpm_observer.stream import ObserverStream

    ts = jazzy_typestore(fresh=False)
    msgs = _msgs(np.random.default_rng(11), 400)
    bufs = [_cdr(ts, m) for m in msgs]
    st, names, th, w, tau = decode_joint_states(bufs, 'rpm_joint')
    for i, b in enumerate(bufs):                  # the bulk decoder equals the one-message one
        one = decode_joint_state(b, 'rpm_joint')
        assert one is not None and names[i] is not None
        assert (st[i], names[i]) == (one[0], one[1])
        assert_array_equal([th[i], w[i], tau[i]], one[2:])
    ref_acc, ref_rej = _reference(msgs)
    assert set(ref_rej) == {'joint', 'non-finite', 'array', 'stamp'}   # all were exercised
    got = ObserverStream(DobConfig.from_params(PhysicalParams())).run(
        st.tolist(), th.tolist(), w.tolist(), tau.tolist(), names)
    assert got.accepted.tolist() == ref_acc and got.rejected == ref_rej
    ok = ref_acc
    assert_array_equal(th[ok], [msgs[i]['position'][msgs[i]['names'].index('rpm_joint')]
                                for i in ok])


@pytest.mark.unit
def test_multi_joint_bag_reestimates_as_the_single_joint_bag(tmp_path: Path) -> None:
    from bags.reestimate import read_joint_states, reestimate, settings_from_file
    from bags.reader import open_bag
    from bags.writer import BagWriter, make_qos

    msgs = [m for m in _msgs(np.random.default_rng(3), 600)
            if m['names'].count('rpm_joint') == 1 and len(m['effort']) == 3]
    single = []
    for m in msgs:
        j = m['names'].index('rpm_joint')
        single.append({'stamp': m['stamp'], 'names': ['rpm_joint'],
                       'position': [m['position'][j]], 'velocity': [m['velocity'][j]],
                       'effort': [m['effort'][j]]})
    out = {}
    for label, seq in (('multi', msgs), ('single', single)):
        bag = tmp_path / label
        with BagWriter(bag) as wr:
            h = wr.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState', qos=[make_qos()])
            for m in seq:
                wr.write(h, m['stamp'], _cdr(wr.typestore, m))
        out[label] = reestimate(bag, tmp_path / f'{label}_out',
                                settings=settings_from_file(None, 'ekf'))
        with open_bag(tmp_path / f'{label}_out') as b:
            out[label + '_est'] = [b.decode(x).pose.pose.position.y
                                   for x in b.messages(['/umd/pose_estimate'])]
    assert out['multi']['rejected'] == out['single']['rejected']
    assert out['multi']['rejected'].get('non-finite', 0) > 0
    assert len(out['multi_est']) > 400
    assert out['multi_est'] == out['single_est']
    with open_bag(tmp_path / 'multi') as b:       # without joint_name: the old first-element read
        assert read_joint_states(b, '/rpm/joint_states')[5][0] == msgs[0]['names']
