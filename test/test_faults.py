"""Fault tolerance of the live graph (real processes): a killed node, a stalled driver, garbage
input and bad parameter changes.

Timing figures (recovery and detection latencies) are printed, not asserted against the wall
clock; the assertions are on what the nodes report and publish. Recovery of the estimate is
judged on the samples' own stamps (simulated time), which load does not stretch.
"""
from __future__ import annotations

import math
import signal
import time
from typing import Any

import numpy as np
import pytest

from conftest import Procs, call_service, spin_for

pytestmark = pytest.mark.graph

OMEGA = 4.0 * math.pi      # rad/s, 2 Hz: the thesis's drive speed, the roller moves ~2.2 mm/s


class Probe:
    """Records what the tests need from the probe node: diagnostics per node, and (when asked)
    truth, estimates, torques and commands by stamp."""

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Float64MultiArray

        from msg_defs.ros_io import PUB_QOS, SUB_QOS

        self.node = node
        self.diag: dict[str, list[tuple[float, int, str, dict[str, str]]]] = {}
        #: node -> [(header stamp, s since the epoch; level; message)]
        self.diag_stamped: dict[str, list[tuple[float, int, str]]] = {}
        self.truth: dict[int, float] = {}
        self.est: dict[int, tuple[float, ...]] = {}
        self.torque: dict[int, float] = {}
        self.cmds: list[tuple[float, float]] = []
        self._subs: dict[str, Any] = {}
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, SUB_QOS)
        self.cmd_pub = node.create_publisher(Float64MultiArray, 'rpm/velocity_command', PUB_QOS)

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        for st in msg.status:
            lvl = st.level if isinstance(st.level, int) else int.from_bytes(st.level, 'little')
            self.diag.setdefault(st.name.lstrip('/'), []).append(
                (now, lvl, st.message, {kv.key: kv.value for kv in st.values}))
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self.diag_stamped.setdefault(st.name.lstrip('/'), []).append((stamp, lvl,
                                                                         st.message))

    def last_diag(self, node: str) -> tuple[float, int, str, dict[str, str]] | None:
        d = self.diag.get(node)
        return d[-1] if d else None

    def listen(self, what: str) -> None:
        """Start recording one of: truth, est, torque, cmd."""
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
        from std_msgs.msg import Float64MultiArray

        from msg_defs.convert import stamp_to_ns
        from msg_defs.ros_io import SUB_QOS

        if what in self._subs:
            return
        n = self.node
        if what == 'truth':
            cb = (lambda m: self.truth.__setitem__(stamp_to_ns(m.header.stamp),
                                                   m.pose.position.y))
            self._subs[what] = n.create_subscription(PoseStamped, 'umd/pose_true', cb, SUB_QOS)
        elif what == 'est':
            def cb(m: Any) -> None:
                p = m.pose.pose.position
                self.est[stamp_to_ns(m.header.stamp)] = (p.x, p.y, p.z, *m.pose.covariance)
            self._subs[what] = n.create_subscription(PoseWithCovarianceStamped,
                                                     'umd/pose_estimate', cb, SUB_QOS)
        elif what == 'torque':
            cb = (lambda m: self.torque.__setitem__(stamp_to_ns(m.header.stamp),
                                                    m.wrench.torque.x))
            self._subs[what] = n.create_subscription(WrenchStamped, 'rpm/disturbance_torque',
                                                     cb, SUB_QOS)
        elif what == 'cmd':
            cb = (lambda m: self.cmds.append((time.monotonic(), *[float(v) for v in m.data])))
            self._subs[what] = n.create_subscription(Float64MultiArray, 'rpm/velocity_command',
                                                     cb, SUB_QOS)

    def unlisten(self, what: str) -> None:
        sub = self._subs.pop(what, None)
        if sub is not None:
            self.node.destroy_subscription(sub)

    def drive(self, omega: float, seconds: float) -> None:
        """Publish a constant velocity command at 20 Hz for ``seconds``, spinning meanwhile."""
        from msg_defs.convert import velocity_command_msg

        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.cmd_pub.publish(velocity_command_msg(omega))
            spin_for(self.node, 0.05)

    def errors(self, lo_ns: int = 0, hi_ns: int = 2**63) -> np.ndarray:
        """(stamp_ns, |p_y est - p_y true|) for the stamps both have, in [lo, hi)."""
        ks = sorted(k for k in set(self.truth) & set(self.est) if lo_ns <= k < hi_ns)
        return np.array([(k, abs(self.est[k][1] - self.truth[k])) for k in ks]).reshape(-1, 2)


def wait_nodes(node: Any, names: tuple[str, ...], timeout: float = 60.0) -> None:
    assert spin_for(node, timeout, until=lambda: set(names) <= set(node.get_node_names())), \
        f'nodes missing: {set(names) - set(node.get_node_names())}'


def _start_graph(procs: Procs, *nodes: str) -> dict[str, Any]:
    return {n: procs.start(n) for n in nodes}


# ---------------------------------------------------------------------------------- SIGKILL
def test_observer_killed_and_restarted_localizer_recovers(procs: Procs, rclpy_node: Any) -> None:
    """The localizer is not told the start (the roller is 15 mm off its prior's centre) nor the
    true gap."""
    node = rclpy_node
    pr = {'rpm_sim': procs.start('rpm_sim', '--ros-args', '-p', 'umd_initial_position:=0.015'),
          'rpm_observer': procs.start('rpm_observer'),
          'umd_localizer': procs.start('umd_localizer', '--ros-args', '-p',
                                       'acquire.initial_position_sigma:=0.02',
                                       '-p', 'gap:=0.1215')}   # the gap measured 1.5 mm off
    probe = Probe(node)
    wait_nodes(node, ('rpm_sim', 'rpm_observer', 'umd_localizer'))
    probe.listen('truth')
    probe.listen('est')
    # find the roller: one reversal separates the lag from the bearing
    probe.drive(OMEGA, 4.0)
    probe.drive(-OMEGA, 4.0)
    probe.drive(OMEGA, 2.0)
    assert probe.est, 'no estimates before the fault'
    d = probe.last_diag('umd_localizer')
    assert d is not None and d[3]['acquired'] == 'True', d
    base = probe.errors(lo_ns=max(probe.est) - 2_000_000_000)
    assert len(base) > 100, f'only {len(base)} paired estimates before the fault'
    # 'normal error': twice the worst error of the last 2 s, but at least 3 mm (about the
    # thesis's simulated MAE, 3.4 mm), so a lucky quiet window does not make the bound absurd
    normal = max(2.0 * float(np.max(base[:, 1])), 3e-3)
    last_before = max(probe.est)
    # the fault
    pr['rpm_observer'].send_signal(signal.SIGKILL)
    pr['rpm_observer'].wait(10)
    procs.start('rpm_observer', name='rpm_observer_restarted')
    probe.listen('torque')
    t_restart = time.monotonic()
    while time.monotonic() - t_restart < 60.0 and not any(k > last_before for k in probe.torque):
        probe.drive(OMEGA, 0.2)
    first_torque = min((k for k in probe.torque if k > last_before), default=None)
    assert first_torque is not None, 'the restarted observer publishes nothing'
    probe.unlisten('torque')
    probe.drive(OMEGA, 4.0)
    # on a loaded machine the estimates can run behind the truth: drive on until 2 s of them
    # after the restart have arrived (up to 30 s more)
    end = time.monotonic() + 30.0
    while (time.monotonic() < end
           and len(probe.errors(lo_ns=first_torque + 2_000_000_000)) <= 100):
        probe.drive(OMEGA, 0.5)
    after = probe.errors(lo_ns=first_torque)
    assert len(after) > 100, 'the localizer publishes no estimates after the restart'
    late = after[after[:, 0] >= first_torque + 2_000_000_000]
    assert len(late) > 100, 'fewer than 100 estimates 2 s after the restart'
    bad = after[after[:, 1] > normal]
    recovered_s = 0.0 if len(bad) == 0 else (bad[-1, 0] - first_torque) * 1e-9
    print(f'observer SIGKILL: error before {float(np.median(base[:, 1])) * 1e3:.2f} mm median, '
          f'{float(np.max(base[:, 1])) * 1e3:.2f} mm max; normal |error| <= '
          f'{normal * 1e3:.2f} mm; gap in stamps '
          f'{(first_torque - last_before) * 1e-9:.2f} s; back within it {recovered_s:.3f} s '
          f'(stamp time) after the first new torque; max error after 2 s '
          f'{float(np.max(late[:, 1])) * 1e3:.2f} mm')
    assert float(np.max(late[:, 1])) <= normal
    # and the localizer reported the gap on /diagnostics
    spin_for(node, 10.0, until=lambda: (d := probe.last_diag('umd_localizer')) is not None
             and int(d[3]['gaps']) >= 1 and 'gap' in d[2])
    d = probe.last_diag('umd_localizer')
    assert d is not None
    assert int(d[3]['gaps']) >= 1 and 'gap' in d[2], d
    est = np.array([probe.est[k] for k in sorted(probe.est)])
    assert np.isfinite(est).all()


# ---------------------------------------------------------------------------------- stall
def _stall_report(probe: Probe, name: str, since: float, word: str = 'stall'
                  ) -> float | None:
    """Seconds from ``since`` (time.time()) to the first diagnostics *published* (header stamp)
    at WARN or worse with ``word`` in the message."""
    for t, lvl, msg in probe.diag_stamped.get(name, []):
        if t >= since and lvl >= 1 and word in msg:
            return t - since
    return None


def test_driver_stall_reported_controller_stops_and_graph_recovers(procs: Procs,
                                                                   rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped

    from msg_defs.convert import goal_msg
    from msg_defs.ros_io import PUB_QOS

    node = rclpy_node
    names = ('rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller')
    # 250 Hz: at 500 Hz on a slow machine the controller once ran 2 s behind its estimates and
    # still drove through the whole 2 s stall (docs/testing.md, the graph tests' rate)
    pr = {n: procs.start(n, '--ros-args', '-p', 'sample_rate:=250.0') for n in names}
    probe = Probe(node)
    goal = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    wait_nodes(node, names)
    probe.listen('cmd')

    def send_goal() -> None:
        goal.publish(goal_msg(node.get_clock().now().nanoseconds, [0.0, 0.03, -0.12]))

    end = time.monotonic() + 60.0
    while time.monotonic() < end and not [c for c in probe.cmds if c[1] != 0.0]:
        send_goal()
        spin_for(node, 0.2)
    assert [c for c in probe.cmds if c[1] != 0.0], 'the controller never commanded motion'
    spin_for(node, 2.0)
    # the fault: the driver freezes
    t_stop = time.monotonic()
    t_stop_epoch = time.time()
    pr['rpm_sim'].send_signal(signal.SIGSTOP)
    try:
        spin_for(node, 2.0)
    finally:
        pr['rpm_sim'].send_signal(signal.SIGCONT)
    t_cont = time.monotonic()

    def reports() -> dict[str, float | None]:
        r = {n: _stall_report(probe, n, t_stop_epoch) for n in ('rpm_observer', 'umd_localizer')}
        r['umd_controller'] = _stall_report(probe, 'umd_controller', t_stop_epoch, 'stale')
        return r
    # a report published during the stall can reach the probe after it (a loaded machine):
    # wait for it; the latency is read from the report's own stamp
    spin_for(node, 10.0, until=lambda: None not in reports().values())
    lat = reports()
    during = [c for c in probe.cmds if t_stop <= c[0] < t_cont]
    zero_at = next((c[0] - t_stop for c in during if c[1] == 0.0), None)
    print('stall reported (diagnostics stamp) after SIGSTOP: ' + ', '.join(
        f'{k} {"not reported" if v is None else f"{v * 1e3:.0f} ms"}' for k, v in lat.items())
        + f'; controller at zero after {zero_at if zero_at is None else f"{zero_at:.3f} s"}')
    for k, v in lat.items():
        assert v is not None, f'{k} did not report the stall on /diagnostics'
    assert during, 'the controller published nothing while the estimates were stale'
    assert during[-1][1] == 0.0, f'the controller still commands {during[-1][1]} rad/s'
    # recovery without a restart
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        send_goal()
        spin_for(node, 0.2)
        ok = all((d := probe.last_diag(n)) is not None and d[0] > t_cont and 'stall' not in d[2]
                 for n in ('rpm_observer', 'umd_localizer'))
        moving = [c for c in probe.cmds if c[0] > t_cont and c[1] != 0.0]
        if ok and moving and probe.last_diag('umd_controller')[3].get('stale') == 'False':
            break
    for n in names:
        assert pr[n].poll() is None, f'{n} exited'
    for n in ('rpm_observer', 'umd_localizer'):
        d = probe.last_diag(n)
        assert d is not None and 'stall' not in d[2], (n, d)
    assert [c for c in probe.cmds if c[0] > t_cont and c[1] != 0.0], \
        'the controller did not resume'
    assert probe.last_diag('umd_controller')[3].get('stale') == 'False'
    assert all(math.isfinite(c[1]) for c in probe.cmds)


# ---------------------------------------------------------------------------------- garbage
def test_bad_messages_counted_rejected_and_no_nan_out(procs: Procs, rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from msg_defs.convert import goal_msg, ns_to_stamp, stamp_to_ns
    from msg_defs.ros_io import PUB_QOS, SUB_QOS

    node = rclpy_node
    names = ('rpm_sim', 'rpm_observer', 'umd_localizer', 'umd_controller')
    # 250 Hz: at 500 Hz on a slow machine the localizer ran behind (437 Hz of estimates) and
    # counted 38 of the 40 bad samples (docs/testing.md, the graph tests' rate)
    for n in names:
        procs.start(n, '--ros-args', '-p', 'sample_rate:=250.0')
    probe = Probe(node)
    wait_nodes(node, names)
    js_pub = node.create_publisher(JointState, 'rpm/joint_states', PUB_QOS)
    goal = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    raw_cmd = node.create_publisher(Float64MultiArray, 'rpm/velocity_command', PUB_QOS)
    last: list[Any] = []

    def keep(m: Any) -> None:
        # the probe hears its own injections too: keep only well-formed samples as templates
        ok = (list(m.name) == ['rpm_joint'] and len(m.position) == len(m.velocity) ==
              len(m.effort) == 1 and all(math.isfinite(v) and abs(v) < 1e4 for v in
                                          (*m.position, *m.velocity, *m.effort)))
        if ok:
            last.append(m)

    js_sub = node.create_subscription(JointState, 'rpm/joint_states', keep, SUB_QOS)
    assert spin_for(node, 30.0, until=lambda: js_pub.get_subscription_count() >= 3 and
                    bool(last))
    for _ in range(10):
        goal.publish(goal_msg(node.get_clock().now().nanoseconds, [0.0, 0.02, -0.12]))
        spin_for(node, 0.2)
    for w in ('est', 'torque', 'cmd'):
        probe.listen(w)
    spin_for(node, 1.0)
    four = ('rpm_observer', 'umd_localizer', 'rpm_sim', 'umd_controller')
    assert spin_for(node, 30.0, until=lambda: all(probe.last_diag(n) for n in four)), \
        [n for n in four if not probe.last_diag(n)]
    base = {n: int(probe.last_diag(n)[3].get('rejected_total', 0)) for n in four}

    def bad(kind: str) -> JointState:
        src = last[-1]
        m = JointState()
        m.header = src.header
        m.name, m.position, m.velocity, m.effort = (list(src.name), list(src.position),
                                                    list(src.velocity), list(src.effort))
        ns = stamp_to_ns(src.header.stamp)
        newer = ns_to_stamp(ns + 1_000_000)
        if kind == 'nan':
            m.header.stamp, m.position = newer, [math.nan]
        elif kind == 'inf':
            m.header.stamp, m.effort = newer, [math.inf]
        elif kind == 'neg_inf':
            m.header.stamp, m.velocity = newer, [-math.inf]
        elif kind == 'empty':
            m.header.stamp, m.position, m.velocity, m.effort = newer, [], [], []
        elif kind == 'names':
            m.header.stamp, m.name = newer, ['motor0']
        elif kind == 'duplicate':
            pass
        elif kind == 'backwards':
            m.header.stamp = ns_to_stamp(ns - 50_000_000)
        elif kind == 'huge_velocity':
            m.header.stamp, m.velocity = newer, [1e12]
        return m

    kinds = ('nan', 'inf', 'neg_inf', 'empty', 'names', 'duplicate', 'backwards',
             'huge_velocity')
    per = 5
    for _ in range(per):
        for k in kinds:
            js_pub.publish(bad(k))
            spin_for(node, 0.01)
    # garbage for the simulator and the controller too (not recorded as the graph's output)
    probe.unlisten('cmd')
    for _ in range(3):
        m = Float64MultiArray()
        m.data = [math.nan]
        raw_cmd.publish(m)
        g = goal_msg(node.get_clock().now().nanoseconds, [0.0, math.inf, -0.12])
        goal.publish(g)
        spin_for(node, 0.05)
    node.destroy_subscription(js_sub)
    probe.listen('cmd')
    spin_for(node, 3.0)
    t_inj = time.monotonic()

    def counted() -> bool:      # diagnostics come at 1 Hz and may lag on a loaded machine
        return all(probe.last_diag(n)[0] > t_inj for n in base) and all(
            int(probe.last_diag(n)[3].get('rejected_total', 0)) - base[n] >= per * len(kinds)
            for n in ('rpm_observer', 'umd_localizer'))
    spin_for(node, 20.0, until=counted)
    got = {n: int(probe.last_diag(n)[3].get('rejected_total', 0)) - base[n] for n in base}
    print(f'injected {per * len(kinds)} bad joint states, 3 NaN commands, 3 Inf goals; '
          f'rejections counted: {got}')
    for n in ('rpm_observer', 'umd_localizer'):
        d = probe.last_diag(n)[3]
        assert got[n] >= per * len(kinds), (n, got[n], d)
        for key, at_least in (('rejected_joint', per), ('rejected_array', per),
                              ('rejected_non-finite', 3 * per), ('rejected_velocity', per),
                              ('rejected_stamp', 2 * per)):
            assert int(d.get(key, 0)) >= at_least, (n, key, d)
    assert got['rpm_sim'] >= 3
    assert got['umd_controller'] >= 3
    assert probe.est and probe.torque and probe.cmds
    assert np.isfinite(np.array(list(probe.est.values()))).all()
    assert np.isfinite(np.array(list(probe.torque.values()))).all()
    assert np.isfinite(np.array([c[1:] for c in probe.cmds])).all()


# ---------------------------------------------------------------------------------- params
def _set(node: Any, target: str, values: dict[str, Any]) -> list[tuple[bool, str]]:
    from test_driver_graph import _set_params
    return _set_params(node, target, values)


def _get(node: Any, target: str, names: list[str]) -> list[Any]:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    res = call_service(node, GetParameters, f'/{target}/get_parameters',
                       GetParameters.Request(names=names), timeout=20.0)
    return [parameter_value_to_python(v) for v in res.values]  # type: ignore[attr-defined]


@pytest.mark.parametrize('target, bad, words, good', [
    ('rpm_observer', {'observer_cutoff': -5.0}, 'observer_cutoff', {'observer_cutoff': 80.0}),
    ('rpm_observer', {'stall_timeout': 0.0}, 'stall_timeout', {'stall_timeout': 0.3}),
    ('umd_localizer', {'mode': '3d'}, 'mode', {'stall_timeout': 0.3}),
    ('umd_localizer', {'gap': math.nan}, 'gap', {'observer_cutoff': 60.0}),
    ('umd_controller', {'kp': math.inf}, 'kp', {'kp': 0.8}),
    ('umd_controller', {'kp': 'fast'}, 'kp', {'omega_max': 10.0}),
    ('umd_controller', {'omega_max': 0.0}, 'omega_max', {'workspace_half_length': 0.05}),
    ('rpm_sim', {'sample_rate': 1000.0}, 'sample_rate', {'current_noise': 0.002}),
    ('rpm_sim', {'gap': -1.0}, 'gap', {'cogging_torque': 0.001}),
])
def test_parameter_changes_invalid_refused_valid_applied(
        procs: Procs, rclpy_node: Any, target: str, bad: dict[str, Any], words: str,
        good: dict[str, Any]) -> None:
    node = rclpy_node
    procs.start(target)
    wait_nodes(node, (target,))
    before = _get(node, target, list(bad))
    res = _set(node, target, bad)
    assert res[0][0] is False, res
    assert words in res[0][1], res
    assert _get(node, target, list(bad)) == before
    res = _set(node, target, good)
    assert res[0][0] is True, res
    assert _get(node, target, list(good)) == list(good.values())


def test_valid_parameter_changes_take_effect(procs: Procs, rclpy_node: Any) -> None:
    from geometry_msgs.msg import PointStamped

    from msg_defs.convert import goal_msg
    from msg_defs.ros_io import PUB_QOS

    node = rclpy_node
    procs.start('rpm_observer')
    procs.start('umd_controller')
    wait_nodes(node, ('rpm_observer', 'umd_controller'))
    probe = Probe(node)
    goal = node.create_publisher(PointStamped, 'umd/goal', PUB_QOS)
    assert _set(node, 'rpm_observer', {'observer_cutoff': 80.0})[0][0]
    assert spin_for(node, 10.0, until=lambda: (d := probe.last_diag('rpm_observer')) is not None
                    and float(d[3]['observer_cutoff']) == 80.0), probe.last_diag('rpm_observer')
    assert spin_for(node, 20.0, until=lambda: goal.get_subscription_count() >= 1)
    # a goal 100 mm out is accepted with the default workspace (150 mm) ...
    goal.publish(goal_msg(0, [0.0, 0.1, -0.12]))
    assert spin_for(node, 10.0, until=lambda: (d := probe.last_diag('umd_controller'))
                    is not None and d[3]['goals'] == '1'), probe.last_diag('umd_controller')
    # ... and refused once the workspace shrinks to 50 mm
    assert _set(node, 'umd_controller', {'workspace_half_length': 0.05})[0][0]
    goal.publish(goal_msg(0, [0.0, 0.09, -0.12]))
    assert spin_for(node, 10.0, until=lambda: (d := probe.last_diag('umd_controller'))
                    is not None and d[3]['refused_goals'] == '1'), probe.last_diag(
                        'umd_controller')
    assert probe.last_diag('umd_controller')[3]['goals'] == '1'
