"""Pure tests of rpm_driver.conformance: a good driver passes, each kind of broken driver fails
with the right reason.

The synthetic driver mimics a plain motor driver: a quantised 2000-count encoder, the velocity
as the backward difference of consecutive quantised angles, a current with noise, 500 Hz.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np
import pytest

from rpm_driver.conformance import (CheckConfig, CommandSample, EndpointQos, RawSample, analyse,
                                  check_qos, diagnose_ratio, qos_compatible)

pytestmark = pytest.mark.unit

RATE = 500.0
T0 = 1_700_000_000 * 10**9
GOOD_PUB = EndpointQos('rpm_sim', 'sensor_msgs/msg/JointState', 'reliable', 'volatile',
                       'keep_last', 100)


def make_driver(*, seconds: float = 4.0, rate: float = RATE, omega: float | None = None,
                kt: float = 30.2e-3, seed: int = 0) -> tuple[list[RawSample], list[CommandSample]]:
    """A conforming driver following a command profile (rad/s): 0, then 12, then -8."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    h = 1.0 / rate
    t = np.arange(1, n + 1) * h
    if omega is None:
        w_true = np.where(t < 0.5, 0.0, np.where(t < 2.5, 12.0, -8.0))
    else:
        w_true = np.full(n, omega)
    theta = np.cumsum(w_true) * h
    q = 2 * math.pi / 2000
    counts = np.floor(theta / q)
    th_m = counts * q
    w_m = np.diff(np.concatenate([[0.0], counts])) * q / h
    cur = 0.05 * np.sign(w_true) + 3e-3 * rng.standard_normal(n)
    samples = [RawSample(recv_ns=T0 + int(ti * 1e9) + 300_000, stamp_ns=T0 + int(round(ti * 1e9)),
                         names=('rpm_joint',), position=(float(a),), velocity=(float(b),),
                         effort=(float(kt * c),)) for ti, a, b, c in zip(t, th_m, w_m, cur)]
    cmds = [CommandSample(T0, 0.0), CommandSample(T0 + int(0.5e9), 12.0),
            CommandSample(T0 + int(2.5e9), -8.0)]
    return samples, cmds


def run(samples: list[RawSample], cmds: list[CommandSample] | None = None,
        pubs: list[EndpointQos] | None = None, **cfg: object):
    return analyse(samples, commands=cmds or [], publishers=pubs if pubs is not None
                   else [GOOD_PUB], config=CheckConfig(**cfg), duration=4.0)  # type: ignore


def test_good_driver_passes_every_check() -> None:
    s, c = make_driver()
    rep = run(s, c)
    assert rep.passed(strict=True), rep.format()
    assert rep.by_name('rate').figures['rate_hz'] == pytest.approx(RATE, rel=1e-3)
    assert rep.by_name('velocity').figures['velocity_over_dangle_dt'] == pytest.approx(1, abs=0.02)
    assert rep.by_name('command_units').figures['velocity_over_command'] == \
        pytest.approx(1, abs=0.05)
    text = rep.format()
    assert 'PASS' in text and 'rate_hz=500' in text


def test_a_resting_motor_passes_but_says_motion_is_needed() -> None:
    s, _ = make_driver(omega=0.0)
    rep = run(s)
    assert rep.passed()
    assert rep.by_name('velocity').status == 'skip'
    assert 'command-velocity' in rep.by_name('velocity').detail


def _map(samples: list[RawSample], fn: Callable[[int, RawSample], RawSample | None]
         ) -> list[RawSample]:
    out = [fn(i, s) for i, s in enumerate(samples)]
    return [s for s in out if s is not None]


TURNS = 1 / (2 * math.pi)
RPM = 60 / (2 * math.pi)

# (broken driver, check that must fail, words its reason must contain)
BROKEN: dict[str, tuple[Callable[[int, RawSample], RawSample | None], str, str]] = {
    'wrong_name': (lambda i, s: replace(s, names=('motor_0',)), 'joint_names', 'motor_0'),
    'two_joints': (lambda i, s: replace(s, names=('rpm_joint', 'b'), position=s.position * 2,
                                        velocity=s.velocity * 2, effort=s.effort * 2),
                   'array_lengths', 'expected 1'),
    'empty_effort': (lambda i, s: replace(s, effort=()), 'array_lengths', 'effort is empty'),
    'empty_arrays': (lambda i, s: replace(s, position=(), velocity=(), effort=()) if i % 10 == 0
                     else s, 'array_lengths', 'position'),
    'nan': (lambda i, s: replace(s, position=(math.nan,)) if i == 300 else s, 'finite',
            'non-finite'),
    'inf': (lambda i, s: replace(s, effort=(math.inf,)) if i == 300 else s, 'finite',
            'non-finite'),
    'duplicate_stamps': (lambda i, s: replace(s, stamp_ns=s.stamp_ns - 2_000_000) if i % 100 == 1
                         else s, 'stamps', 'duplicate'),
    'backwards_stamps': (lambda i, s: replace(s, stamp_ns=s.stamp_ns - 10_000_000)
                         if i % 100 == 1 else s, 'stamps', 'backwards'),
    'unset_stamps': (lambda i, s: replace(s, stamp_ns=0), 'stamps', 'never set'),
    'slow_rate': (lambda i, s: s if i % 2 == 0 else None, 'rate', 'expected 500'),
    'dropping': (lambda i, s: None if i % 20 == 7 else s, 'rate', 'missing'),
    'jitter': (lambda i, s: replace(s, stamp_ns=s.stamp_ns + (1_500_000 if i % 2 else 0)),
               'jitter', 'std'),
    'angle_in_turns': (lambda i, s: replace(s, position=(s.position[0] * TURNS,)), 'velocity',
                       'turns'),
    'velocity_in_rpm': (lambda i, s: replace(s, velocity=(s.velocity[0] * RPM,)), 'velocity',
                        'rpm'),
    'velocity_in_turns_per_s': (lambda i, s: replace(s, velocity=(s.velocity[0] * TURNS,)),
                                'velocity', 'turns/s'),
    'velocity_sign': (lambda i, s: replace(s, velocity=(-s.velocity[0],)), 'velocity',
                      'opposite sign'),
    'velocity_zero': (lambda i, s: replace(s, velocity=(0.0,)), 'velocity', '~0'),
    'wrapped_angle': (lambda i, s: replace(s, position=(math.remainder(s.position[0],
                                                                       2 * math.pi),)),
                      'angle_continuity', 'wrapped at 2 pi'),
    'wrapped_turns': (lambda i, s: replace(s, position=((s.position[0] * TURNS) % 1.0,),
                                           velocity=(s.velocity[0] * TURNS,)),
                      'angle_continuity', 'turns wrapped'),
    'effort_in_mA': (lambda i, s: replace(s, effort=(s.effort[0] / 30.2e-3 * 1e3,)),
                     'magnitudes', 'mA'),
    'velocity_1e12': (lambda i, s: replace(s, velocity=(1e12,)) if i == 500 else s,
                      'magnitudes', 'velocity up to 1e+12'),
}


@pytest.mark.parametrize('kind', sorted(BROKEN))
def test_each_broken_driver_fails_with_its_reason(kind: str) -> None:
    fn, check, words = BROKEN[kind]
    s, c = make_driver()
    rep = run(_map(s, fn), c)
    assert not rep.passed(), rep.format()
    chk = rep.by_name(check)
    assert chk.status == 'fail', rep.format()
    assert words in chk.detail, chk.detail
    assert 'FAIL' in rep.format()


def test_consistent_turns_driver_is_caught_by_the_command() -> None:
    # An ODrive-like driver: angle in turns AND velocity in turns/s -- consistent with each other,
    # so only the command comparison reveals it.
    s, c = make_driver()
    s = [replace(x, position=(x.position[0] * TURNS,), velocity=(x.velocity[0] * TURNS,))
         for x in s]
    rep = run(s, c)
    assert rep.by_name('velocity').status == 'pass'
    chk = rep.by_name('command_units')
    assert chk.status == 'fail' and 'turns/s' in chk.detail
    rep_nocmd = run(s, [])
    assert rep_nocmd.by_name('command_units').status == 'skip'


def test_rpm_driver_is_caught_by_the_command_too() -> None:
    s, c = make_driver()
    s = [replace(x, velocity=(x.velocity[0] * RPM,)) for x in s]
    assert 'rpm' in run(s, c).by_name('command_units').detail


def test_no_samples_fails() -> None:
    rep = run([], pubs=[])
    assert not rep.passed()
    assert rep.by_name('received').status == 'fail'
    assert rep.by_name('qos').detail == 'no publisher on the topic'


def test_rate_follows_the_configured_sample_rate() -> None:
    s, c = make_driver(rate=250.0)
    assert not run(s, c).passed()
    assert run(s, c, expected_rate=250.0).passed()


# ---------------------------------------------------------------------------------- QoS
def test_qos_contract_publisher_passes() -> None:
    subs = [EndpointQos('observer', 'sensor_msgs/msg/JointState', 'reliable', 'volatile'),
            EndpointQos('plotter', 'sensor_msgs/msg/JointState', 'best_effort', 'volatile')]
    assert check_qos([GOOD_PUB], subs).status == 'pass'


@pytest.mark.parametrize('pub, status, words', [
    (replace(GOOD_PUB, reliability='best_effort'), 'fail', 'best effort'),
    (replace(GOOD_PUB, topic_type='std_msgs/msg/Float64'), 'fail', 'expected sensor_msgs'),
    (replace(GOOD_PUB, durability='transient_local'), 'warn', 'transient local'),
    (replace(GOOD_PUB, depth=10), 'warn', 'depth 10 < 100'),
])
def test_qos_problems(pub: EndpointQos, status: str, words: str) -> None:
    chk = check_qos([pub], [])
    assert chk.status == status and words in chk.detail


def test_qos_incompatible_subscriber_named() -> None:
    sub = EndpointQos('late_joiner', 'sensor_msgs/msg/JointState', 'reliable', 'transient_local')
    chk = check_qos([GOOD_PUB], [sub])
    assert chk.status == 'fail' and 'late_joiner' in chk.detail
    assert not qos_compatible(replace(GOOD_PUB, reliability='best_effort'),
                              replace(sub, durability='volatile'))[0]


def test_two_publishers_warn() -> None:
    assert check_qos([GOOD_PUB, replace(GOOD_PUB, node='other')], []).status == 'warn'


def test_qos_fail_fails_the_report() -> None:
    s, c = make_driver()
    rep = run(s, c, pubs=[replace(GOOD_PUB, reliability='best_effort')])
    assert rep.failed() == ['qos']


@pytest.mark.parametrize('ratio, words', [
    (2 * math.pi, 'turns'), (1 / (2 * math.pi), 'turns/s'), (60 / (2 * math.pi), 'rpm'),
    (-1.0, 'opposite'), (0.01, '~0'), (3.3, 'no known'), (math.nan, 'not finite')])
def test_diagnose_ratio(ratio: float, words: str) -> None:
    ok, why = diagnose_ratio(ratio, tolerance=0.1)
    assert not ok and words in why
    assert diagnose_ratio(1.05, tolerance=0.1) == (True, 'consistent')


def test_endpoint_facts_from_rclpy_qos() -> None:
    from types import SimpleNamespace

    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from rpm_driver.check import endpoint_facts, parse_args

    q = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
    infos = [SimpleNamespace(node_name='drv', node_namespace='/', topic_type='t', qos_profile=q),
             SimpleNamespace(node_name='umd_driver_check', node_namespace='/', topic_type='t',
                             qos_profile=q)]
    facts = endpoint_facts(infos, exclude='/umd_driver_check')
    assert facts == [EndpointQos('/drv', 't', 'best_effort', 'transient_local', 'keep_last', 7)]
    a = parse_args(['--duration', '2', '--rate', '1000', '--command-velocity', '3'])
    assert (a.duration, a.rate, a.command_velocity, a.topic) == (2.0, 1000.0, 3.0,
                                                                'rpm/joint_states')
    with pytest.raises(SystemExit):
        parse_args(['--duration', '0'])
