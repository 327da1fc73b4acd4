"""Graph tests of the driver swap, with real processes.

* The simulator passes ``umd_driver_check``; synthetic broken drivers fail it with the reason.
* ``rpm_driver_adapter`` refuses bad parameters at start and at run time.
* Hardware-in-the-loop style: the simulator remapped to private topics, wrapped by a test-only
  vendor driver that speaks turns, turns/s and mA under another joint name, then the adapter, then
  the unchanged observer, localizer and controller; the closed loop reaches its goal.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO, Procs, call_service, spin_for

pytestmark = pytest.mark.graph

PY = sys.executable
BROKEN = str(REPO / 'test' / 'fakes' / 'broken_driver.py')
VENDOR = str(REPO / 'test' / 'fakes' / 'fake_vendor_driver.py')
CHECK_TIMEOUT = 90.0


def run_checker(procs: Procs, tmp_path: Path, name: str, *args: str) -> tuple[int, dict[str, Any],
                                                                             str]:
    """Run umd_driver_check to completion; (exit code, JSON report, printed report)."""
    out = tmp_path / f'{name}.json'
    p = procs.start('umd_driver_check', '--wait', '20', '--json', str(out), *args, name=name)
    rc = p.wait(CHECK_TIMEOUT)
    text = procs.log(name)
    rep = json.loads(out.read_text()) if out.exists() else {}
    return rc, rep, text


def status(rep: dict[str, Any], check: str) -> tuple[str, str]:
    for c in rep['checks']:
        if c['name'] == check:
            return c['status'], c['detail']
    raise KeyError(check)


def test_simulator_passes_the_checker(procs: Procs, tmp_path: Path) -> None:
    procs.start('rpm_sim')
    rc, rep, text = run_checker(procs, tmp_path, 'check_sim', '--duration', '3',
                                '--command-velocity', '6.0', '--settle', '0.5')
    assert rc == 0, text
    assert rep['passed'], text
    # motion made every check conclusive: nothing skipped
    assert {c['status'] for c in rep['checks']} == {'pass'}, text
    figs = {c['name']: c['figures'] for c in rep['checks']}
    assert figs['rate']['rate_hz'] == pytest.approx(500.0, rel=0.02)
    assert figs['velocity']['velocity_over_dangle_dt'] == pytest.approx(1.0, abs=0.05)
    assert figs['command_units']['velocity_over_command'] == pytest.approx(1.0, abs=0.1)
    assert 'umd_driver_check' in text and ': PASS' in text


@pytest.mark.parametrize('fault, check, words', [
    ('wrong_name', 'joint_names', 'motor0'),
    ('turns', 'velocity', 'turns'),
    ('best_effort', 'qos', 'best effort'),
    ('mA', 'magnitudes', 'mA'),
    ('backwards', 'stamps', 'backwards'),
    ('wrapped', 'angle_continuity', 'wrapped'),
])
def test_broken_driver_fails_with_the_reason(procs: Procs, tmp_path: Path, fault: str,
                                             check: str, words: str) -> None:
    procs.start(PY, BROKEN, '--fault', fault, name=f'driver_{fault}')
    rc, rep, text = run_checker(procs, tmp_path, f'check_{fault}', '--duration', '2')
    assert rc == 1, text
    st, detail = status(rep, check)
    assert st == 'fail', text
    assert words in detail, text
    assert 'FAIL' in text


def test_wrong_rate_fails(procs: Procs, tmp_path: Path) -> None:
    procs.start(PY, BROKEN, '--rate', '250', name='driver_250')
    rc, rep, text = run_checker(procs, tmp_path, 'check_rate', '--duration', '2')
    assert rc == 1 and status(rep, 'rate')[0] == 'fail', text
    rc, rep, text = run_checker(procs, tmp_path, 'check_rate_ok', '--duration', '2', '--rate',
                                '250')
    assert rc == 0, text


def test_no_driver_fails(procs: Procs, tmp_path: Path) -> None:
    out = tmp_path / 'none.json'
    p = procs.start('umd_driver_check', '--wait', '0.5', '--duration', '0.5', '--json', str(out),
                    name='check_none')
    assert p.wait(CHECK_TIMEOUT) == 1
    rep = json.loads(out.read_text())
    assert status(rep, 'received')[0] == 'fail'
    assert status(rep, 'qos') == ('fail', 'no publisher on the topic')


# ---------------------------------------------------------------------------------- adapter
def test_adapter_refuses_invalid_parameters_at_start(procs: Procs) -> None:
    for arg, name in (('angle_unit:=furlongs', 'angle_unit'), ('torque_constant:=-1.0',
                                                               'torque_constant'),
                      ('effort_kind:=voltage', 'effort_kind'), ('input_qos:=fast', 'input_qos')):
        p = procs.start('rpm_driver_adapter', '--ros-args', '-p', arg, name=f'bad_{name}')
        assert p.wait(60) == 2
        assert name in procs.log(f'bad_{name}')


#: Hz of the HIL chain: six nodes and the probe at 500 Hz starved each other on a slow 2-core
#: machine (the observer saw 524 data gaps and the test failed, on a quiet machine); the relays
#: do not depend on the rate (docs/testing.md, the graph tests' rate)
HIL_RATE = 250.0
HIL_RATE_ARGS = ('-p', f'sample_rate:={HIL_RATE:g}')


def _vendor_chain(procs: Procs, *, extra_adapter: tuple[str, ...] = (),
                  start: float = 0.0, rate_args: tuple[str, ...] = ()) -> None:
    procs.start('rpm_sim', '--ros-args', '-p', f'umd_initial_position:={start}', *rate_args,
                '-r', 'rpm/joint_states:=sim/joint_states',
                '-r', 'rpm/velocity_command:=sim/velocity_command')
    procs.start(PY, VENDOR, name='vendor')
    procs.start('rpm_driver_adapter', '--ros-args',
                '-p', 'input_topic:=vendor/joint_states',
                '-p', 'output_command_topic:=vendor/velocity_command',
                '-p', 'input_joint_name:=motor0', '-p', 'angle_unit:=turns',
                '-p', 'velocity_unit:=turns/s', '-p', 'effort_kind:=current_mA',
                *extra_adapter)


def _set_params(node: Any, target: str, values: dict[str, Any], timeout: float = 20.0
                ) -> list[tuple[bool, str]]:
    """Call ``/<target>/set_parameters`` from the probe node; [(successful, reason)].

    The first request after discovery can be lost (the server's response writer may not have
    matched the client's reader yet), so an unanswered request is sent again; setting the same
    values twice is idempotent.
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request()
    req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    res = call_service(node, SetParameters, f'/{target}/set_parameters', req, timeout=timeout)
    return [(r.successful, r.reason) for r in res.results]  # type: ignore[attr-defined]


def _collect(node: Any, seconds: float) -> tuple[dict[int, tuple[float, float, float]],
                                                 dict[int, tuple[float, float, float]]]:
    """Joint states of the simulator (sim/..) and of the adapter (rpm/..), by stamp, for a while.

    The probe subscribes only for this window: two 500 Hz streams are about what one Python
    executor keeps up with, so nothing else should queue behind them.
    """
    from sensor_msgs.msg import JointState

    from msg_defs.convert import stamp_to_ns
    from msg_defs.ros_io import SUB_QOS

    sim: dict[int, tuple[float, float, float]] = {}
    out: dict[int, tuple[float, float, float]] = {}

    def rec(store: dict[int, tuple[float, float, float]]) -> Any:
        return lambda m: store.__setitem__(stamp_to_ns(m.header.stamp), (
            m.position[0], m.velocity[0], m.effort[0]))

    subs = [node.create_subscription(JointState, 'sim/joint_states', rec(sim), SUB_QOS),
            node.create_subscription(JointState, 'rpm/joint_states', rec(out), SUB_QOS)]
    spin_for(node, 30.0, until=lambda: len(out) > 10 and len(sim) > 10)
    spin_for(node, seconds)
    for sub in subs:
        node.destroy_subscription(sub)
    return sim, out


def test_adapter_converts_both_ways_and_validates_at_run_time(procs: Procs, rclpy_node: Any
                                                              ) -> None:
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import velocity_command_msg
    from msg_defs.ros_io import PUB_QOS, SUB_QOS

    _vendor_chain(procs)
    node = rclpy_node
    sim_cmd: list[float] = []
    node.create_subscription(Float64MultiArray, 'sim/velocity_command',
                             lambda m: sim_cmd.append(float(m.data[0])), SUB_QOS)
    cmd = node.create_publisher(Float64MultiArray, 'rpm/velocity_command', PUB_QOS)
    assert spin_for(node, 40.0, until=lambda: cmd.get_subscription_count() >= 1)
    # command side: rad/s -> turns/s (vendor) -> rad/s (sim)
    end = time.monotonic() + 30.0        # repeat until every hop's discovery is done
    while not sim_cmd and time.monotonic() < end:
        cmd.publish(velocity_command_msg(6.0))
        spin_for(node, 0.1)
    assert sim_cmd, 'command did not reach the sim'
    assert sim_cmd[-1] == pytest.approx(6.0, rel=1e-12)
    # keep commanding: the probe hearing the vendor's command does not prove the simulator has
    # matched the vendor's publisher yet
    node.create_timer(0.1, lambda: cmd.publish(velocity_command_msg(6.0)))
    spin_for(node, 1.0)
    # sample side: the adapter's output equals the simulator's contract output, sample by sample
    sim, out = _collect(node, 1.0)
    common = sorted(set(sim) & set(out))
    assert len(common) > 200, (len(sim), len(out))
    a, b = np.array([sim[k] for k in common]), np.array([out[k] for k in common])
    assert np.ptp(a[:, 0]) > 1.0, 'the motor did not turn'
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    # run-time parameter changes: invalid refused with the reason, valid applied
    res = _set_params(node, 'rpm_driver_adapter', {'angle_unit': 'furlongs'})
    assert res[0][0] is False and 'angle_unit' in res[0][1]
    res = _set_params(node, 'rpm_driver_adapter', {'input_topic': 'other'})
    assert res[0][0] is False and 'run time' in res[0][1]
    res = _set_params(node, 'rpm_driver_adapter', {'torque_constant': 0.0})
    assert res[0][0] is False and 'torque_constant' in res[0][1]
    res = _set_params(node, 'rpm_driver_adapter', {'torque_constant': 2 * 30.2e-3})
    assert res[0][0] is True
    sim, out = _collect(node, 1.0)
    later = sorted(set(sim) & set(out))
    assert len(later) > 200
    ratio = np.array([out[k][2] / sim[k][2] for k in later if abs(sim[k][2]) > 1e-6])
    np.testing.assert_allclose(ratio, 2.0, rtol=1e-9)


# ---------------------------------------------------------------------------------- HIL
def test_hil_vendor_driver_through_adapter_reaches_goal(procs: Procs, rclpy_node: Any) -> None:
    """Open-loop triangle, then closed loop 20 mm further (the 'short' scenario: the roller 25 mm
    off the localizer's prior centre), all through the vendor driver and the adapter; the
    observer/localizer/controller are unchanged."""
    from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import goal_msg, stamp_to_ns, velocity_command_msg
    from msg_defs.ros_io import PUB_QOS, SUB_QOS
    from umd_run.scenarios import get_scenario

    sc = get_scenario('short')
    # the roller 25 mm off the localizer's prior centre
    _vendor_chain(procs, start=sc.start, rate_args=HIL_RATE_ARGS)
    procs.start('rpm_observer', '--ros-args', *HIL_RATE_ARGS)
    believed = ('--ros-args', '-p', f'gap:={sc.gap + sc.belief_gap_error}',   # a measured gap
                *HIL_RATE_ARGS)
    procs.start('umd_localizer', *believed)
    procs.start('umd_controller', *believed)
    node = rclpy_node
    truth: dict[int, float] = {}
    est: dict[int, float] = {}
    cmds: list[float] = []
    cmd = node.create_publisher(Float64MultiArray, 'rpm/velocity_command', PUB_QOS)
    goal = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    # the whole chain must be up before the scenario starts
    assert spin_for(node, 60.0, until=lambda: cmd.get_subscription_count() >= 1 and
                    goal.get_subscription_count() >= 1), 'adapter or controller missing'
    assert spin_for(node, 60.0, until=lambda: node.count_publishers('umd/pose_estimate') >= 1
                    and node.count_publishers('rpm/disturbance_torque') >= 1
                    and node.count_publishers('sim/joint_states') >= 1)
    spin_for(node, 2.0)
    t0 = time.monotonic()
    goal_y = float(sc.goal)  # type: ignore[arg-type]
    listening = False
    while (t := time.monotonic() - t0) < sc.duration:
        c = sc.command(t)
        if c is not None:
            cmd.publish(velocity_command_msg(c))
        else:
            goal.publish(goal_msg(node.get_clock().now().nanoseconds, [0.0, goal_y, -sc.gap]))
        if not listening and t > sc.duration - 3.0:
            # listen only at the end: a probe behind on 500 Hz streams delays its own publishing
            listening = True
            node.create_subscription(PoseStamped, 'umd/pose_true', lambda m: truth.__setitem__(
                stamp_to_ns(m.header.stamp), m.pose.position.y), SUB_QOS)
            node.create_subscription(
                PoseWithCovarianceStamped, 'umd/pose_estimate', lambda m: est.__setitem__(
                    stamp_to_ns(m.header.stamp), m.pose.pose.position.y), SUB_QOS)
            node.create_subscription(Float64MultiArray, 'vendor/velocity_command',
                                     lambda m: cmds.append(float(m.data[0])), SUB_QOS)
        spin_for(node, 0.05)
    # on a loaded machine the chain (vendor, adapter, observer, localizer: four hops, each with
    # a deep reliable queue) can run seconds behind the truth; accuracy is judged on the same
    # stamps, so wait until the estimates reach the last true stamp heard (latency is measured
    # elsewhere: test_two_hosts, make run)
    t_end = max(truth, default=0)
    lag_end = time.monotonic() + 30.0
    while est and max(est) < t_end and time.monotonic() < lag_end:
        goal.publish(goal_msg(node.get_clock().now().nanoseconds, [0.0, goal_y, -sc.gap]))
        spin_for(node, 0.05)
    print(f'HIL: the estimates reached the last true stamp heard '
          f'{(time.monotonic() - lag_end + 30.0):.2f} s after the scenario ended')
    assert est, 'no estimates came out of the localizer'
    # the vendor saw the controller's commands in turns/s, never above what the default `safe`
    # controller allows: margin x the believed step-out frequency at the gap (the nearest the
    # roller can be), or the search's 2 Hz
    from msg_defs.params import PhysicalParams
    from umd_controller.safe import SafeConfig
    from umd_controller.stream import StreamConfig
    from umd_physics.stepout import StepoutModel
    belief = PhysicalParams(gap=sc.gap + sc.belief_gap_error)
    bound = max(SafeConfig().margin * float(StepoutModel.from_params(belief).omega_c(belief.gap)),
                StreamConfig().search_speed_max) / (2.0 * math.pi)
    assert cmds and max(abs(c) for c in cmds) <= bound + 1e-9, (max(map(abs, cmds)), bound)
    common = sorted(set(truth) & set(est))
    assert common, (f'no estimate shares a stamp with the truth: {len(truth)} true, {len(est)} '
                    'estimated')
    last = common[-1]
    final = [k for k in common if k > last - 1_500_000_000]
    p_true = np.array([truth[k] for k in final])
    p_est = np.array([est[k] for k in final])
    err_goal = float(np.max(np.abs(p_true - goal_y)))
    err_est = float(np.max(np.abs(p_est - p_true)))
    print(f'HIL: final true p_y {p_true[-1] * 1e3:.2f} mm (goal {goal_y * 1e3:.1f} mm), max '
          f'|true-goal| over the last 1.5 s {err_goal * 1e3:.2f} mm, max |est-true| '
          f'{err_est * 1e3:.2f} mm')
    assert err_goal < 5e-3
    assert math.isfinite(err_est) and err_est < 8e-3
