"""The driver-side command timeout rule (:mod:`msg_defs.command`), pure."""
from __future__ import annotations

import math
import time
from typing import Any

import pytest

from conftest import resolved_speed, spin_for

from msg_defs.command import (COMMAND_SPECS, DEFAULT_COMMAND_TIMEOUT, CommandTimeout,
                              CommandTimeoutConfig)
from msg_defs.errors import ParameterError


@pytest.mark.unit
def test_holds_then_ramps_to_zero_then_resumes() -> None:
    rule = CommandTimeout(CommandTimeoutConfig(timeout=0.5, ramp_rate=100.0))
    assert rule.value(0.0) == 0.0                 # at rest before the first command
    assert not rule.timed_out(10.0)
    rule.feed(20.0, 1.0)
    assert rule.value(1.0) == 20.0
    assert rule.value(1.5) == 20.0                # exactly timeout old: still held
    assert not rule.timed_out(1.5)
    assert rule.timed_out(1.5001)
    assert rule.value(1.6) == pytest.approx(20.0 - 100.0 * 0.1)
    assert rule.value(1.7) == pytest.approx(0.0, abs=1e-12)
    assert rule.value(5.0) == 0.0
    assert rule.stop_time() == pytest.approx(0.5 + 20.0 / 100.0)
    rule.feed(-7.0, 6.0)                          # a new command applies at once
    assert rule.value(6.0) == -7.0
    assert rule.value(6.55) == pytest.approx(-7.0 + 100.0 * 0.05)   # the ramp keeps the sign
    assert rule.value(6.6) == 0.0
    assert math.copysign(1.0, rule.value(6.6)) == 1.0  # a clean 0.0, not -0.0


@pytest.mark.unit
def test_ramp_is_monotone_and_bounded() -> None:
    rule = CommandTimeout(CommandTimeoutConfig(timeout=0.2, ramp_rate=50.0))
    rule.feed(12.0, 0.0)
    ts = [0.001 * k for k in range(1000)]
    vals = [rule.value(t) for t in ts]
    assert all(b <= a for a, b in zip(vals, vals[1:]))
    assert all(0.0 <= v <= 12.0 for v in vals)
    steps = [a - b for a, b in zip(vals, vals[1:])]
    assert max(steps) <= 50.0 * 0.001 + 1e-12        # never faster than ramp_rate
    zero = next(t for t, v in zip(ts, vals) if v == 0.0)
    assert zero == pytest.approx(rule.stop_time(), abs=0.0011)


@pytest.mark.unit
def test_zero_disables() -> None:
    rule = CommandTimeout(CommandTimeoutConfig(timeout=0.0))
    rule.feed(3.0, 0.0)
    assert rule.value(1e6) == 3.0
    assert not rule.timed_out(1e6)
    assert rule.stop_time() == math.inf


@pytest.mark.unit
def test_config_defaults_and_errors() -> None:
    cfg = CommandTimeoutConfig.from_mapping({})
    assert cfg.timeout == DEFAULT_COMMAND_TIMEOUT == 0.5
    assert {s.name for s in COMMAND_SPECS} == {'command_timeout', 'command_ramp_rate'}
    with pytest.raises(ParameterError, match='command_timeout'):
        CommandTimeoutConfig(timeout=-1.0)
    with pytest.raises(ParameterError, match='command_ramp_rate'):
        CommandTimeoutConfig(ramp_rate=0.0)
    with pytest.raises(ParameterError, match='command_timeout'):
        CommandTimeoutConfig(timeout=math.nan)
    with pytest.raises(ParameterError, match='not finite'):
        CommandTimeout().feed(math.inf, 0.0)


# ------------------------------------------------------------------------------ graph
@pytest.mark.graph
def test_sim_and_adapter_stop_when_commands_stop(procs: Any, rclpy_node: Any) -> None:
    """rpm_sim and rpm_driver_adapter (default command_timeout 0.5 s): commanded at 20 rad/s,
    then silent. The applied command is zero within command_timeout + 0.2 s of the last
    command, the magnet's measured speed falls to zero, and the adapter sends the driver the
    ramp and a final 0. With command_timeout 0 the sim holds the command (the old behaviour)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import velocity_command_msg
    from msg_defs.ros_io import PUB_QOS, SUB_QOS

    node = rclpy_node
    procs.start('rpm_sim')
    procs.start('rpm_sim', '--ros-args', '-r', '__ns:=/hold', '-p', 'command_timeout:=0.0',
                name='rpm_sim_hold')
    procs.start('rpm_driver_adapter', '--ros-args', '-r', '__ns:=/adapt')
    omega: dict[str, list[tuple[float, float]]] = {'': [], '/hold': []}
    theta: dict[str, list[tuple[float, float, float]]] = {'': [], '/hold': []}
    driver_cmd: list[tuple[float, float]] = []
    diag: list[tuple[float, dict[str, str]]] = []

    def on_js(m: Any, ns: str) -> None:
        now, stamp = time.monotonic(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        omega[ns].append((now, float(m.velocity[0])))
        theta[ns].append((stamp, now, float(m.position[0])))
    for ns in omega:
        node.create_subscription(JointState, f'{ns}/rpm/joint_states',
                                 lambda m, ns=ns: on_js(m, ns), SUB_QOS)
    node.create_subscription(Float64MultiArray, '/adapt/driver/velocity_command',
                             lambda m: driver_cmd.append((time.monotonic(), float(m.data[0]))),
                             SUB_QOS)

    def on_diag(m: Any) -> None:
        for st in m.status:
            if st.name.strip('/') == 'rpm_sim':
                diag.append((time.monotonic(), {kv.key: kv.value for kv in st.values}))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, SUB_QOS)
    pubs = [node.create_publisher(Float64MultiArray, f'{ns}/rpm/velocity_command', PUB_QOS)
            for ns in ('', '/hold', '/adapt')]
    assert spin_for(node, 40.0, until=lambda: all(p.get_subscription_count() >= 1
                                                  for p in pubs) and all(omega.values()))
    end = time.monotonic() + 2.0
    while time.monotonic() < end:               # 20 Hz, well inside the timeout
        for p in pubs:
            p.publish(velocity_command_msg(20.0))
        # the timeout runs from the last command, not from after the spin that follows it
        # (that spin took 0.05 s and more under load, which left the bound below no margin)
        t_last = time.monotonic()
        spin_for(node, 0.05)
    assert max(w for _, w in omega[''][-50:]) > 15.0, 'the magnet did not spin up'
    spin_for(node, 2.0)
    # simulator: the event report of the stop ramp's end carries omega_des = 0
    stop = next((t for t, v in diag if t > t_last and v.get('command_timed_out') == 'True'
                 and float(v['omega_des']) == 0.0), None)
    assert stop is not None, diag[-3:]
    assert stop - t_last < 0.5 + 0.2, stop - t_last
    # at rest: read from the position over 50 ms (a count of dither is 1.57 rad/s on one sample)
    held = [(s, th) for s, t, th in theta[''] if t > t_last + 1.5]
    assert len(held) > 50 and resolved_speed(*zip(*held)) < 0.5, held[-5:]
    assert min(w for t, w in omega['/hold'] if t > t_last + 1.5) > 15.0   # 0 disables
    # adapter: silent for command_timeout, then a ramp, ending with exactly one 0
    after = [(t - t_last, v) for t, v in driver_cmd if t > t_last + 0.01]
    assert after and after[-1][1] == 0.0 and after[0][0] > 0.5 - 0.05, after[:3]
    assert after[-1][0] < 0.5 + 0.2, after[-1]
    vals = [v for _, v in after]
    assert all(b < a for a, b in zip(vals, vals[1:]))
