"""The magnet rides the simulated stage: the follow controller moves the roller 0.3 m in real DDS.

Five processes started through their entry points: the stage in its own process (``rpm_stage``:
``rpm/pose`` out, ``rpm/stage_command`` in), ``rpm_sim`` with ``stage:=external`` (its magnet
follows ``rpm/pose``), ``rpm_observer``, ``umd_localizer`` (the default ``acquire`` estimator, told only a prior centre
10 mm off the truth, in world) and ``umd_controller`` with ``controller:=follow``. The roller
starts at y = -0.15 m in world with the magnet above it; the goal is +0.15 m, twice a fixed
magnet's reach. It must arrive within 3 mm: the final error is the live localizer's on arrival.
The test listens to the truth (``umd/pose_true`` relative to the magnet, plus ``rpm/pose``).

Then the stage fault, live: on the way to a second goal the stage process is killed, so
``rpm/pose`` goes stale. The controller must stop the stage and ramp the spin to zero within its
``pose_timeout`` plus the ramp, and report both on ``/diagnostics``; the localizer reports the
stall. (The same rules at the stream level: test_follow.py.)
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict

import pytest

from conftest import spin_for

from msg_defs import convert
from msg_defs.ros_io import PUB_QOS, SUB_QOS
from msg_defs.topics import (DIAGNOSTICS, GOAL, MAGNET_POSE, POSE_ESTIMATE_WORLD,
                             POSE_TRUE, STAGE_COMMAND, VELOCITY_COMMAND)
from umd_physics.magnet_track import MagnetTrack

pytestmark = pytest.mark.graph

GAP, START, GOAL_Y = 0.15, -0.15, 0.15
#: Hz. Five nodes and this probe (two 500 Hz subscriptions) at 500 Hz starved each other on a
#: slow 2-core machine (the in-process graph at 2.2 ms of CPU per sample, against 1.4 ms on a
#: fast one): the estimates ran 1-3 s behind the truth, the localizer stalled and the roller
#: never left. At 250 Hz there is room; the follow rules do not depend on the rate.
RATE = 250.0


class Listener:
    def __init__(self, node: object) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
        self.magnet: tuple[float, float] | None = None    # (stamp s, y)
        self.pose_times: list[float] = []
        self.rel: float | None = None
        self.true_ns = self.est_ns = 0
        self.true_world = self.est_err = math.nan
        self._truths: OrderedDict[int, float] = OrderedDict()
        self.track = MagnetTrack()
        self.world_est: float | None = None
        self.stage_cmds: list[tuple[float, float]] = []    # (received, v_y)
        self.cmds: list[tuple[float, float]] = []
        self.worst_ratio = 0.0
        self.diag: dict[str, dict[str, str]] = {}
        sub = node.create_subscription  # type: ignore[attr-defined]
        sub(PoseStamped, MAGNET_POSE, self._pose, SUB_QOS)
        sub(PoseStamped, POSE_TRUE, self._true, SUB_QOS)
        sub(PoseWithCovarianceStamped, POSE_ESTIMATE_WORLD, self._est, SUB_QOS)
        sub(TwistStamped, STAGE_COMMAND, lambda m: self.stage_cmds.append(
            (time.monotonic(), m.twist.linear.y)), SUB_QOS)
        sub(DiagnosticArray, DIAGNOSTICS, self._diag, SUB_QOS)
        self._node = node

    def listen_to_commands(self) -> None:
        """Subscribe to the 500 Hz velocity command only when needed (the probe's own CPU
        counts on 2 cores)."""
        from std_msgs.msg import Float64MultiArray
        self._node.create_subscription(  # type: ignore[attr-defined]
            Float64MultiArray, VELOCITY_COMMAND,
            lambda m: self.cmds.append((time.monotonic(), m.data[0])), SUB_QOS)

    def _pose(self, msg: object) -> None:
        r = convert.magnet_pose_of(msg)
        assert not isinstance(r, str), r
        self.magnet = (r[0] * 1e-9, float(r[1][1]))
        self.track.push(*r)
        self.pose_times.append(time.monotonic())

    def _true(self, msg: object) -> None:
        # the truth is relative to the simulator's magnet, which is where the stage said it
        # was at the sample's stamp (rpm_sim.stage.ExternalMagnet)
        self.true_ns = convert.stamp_to_ns(msg.header.stamp)  # type: ignore[attr-defined]
        self.rel = float(msg.pose.position.y)  # type: ignore[attr-defined]
        self.true_world = self.rel + float(self.track.at(self.true_ns)[1])
        self._truths[self.true_ns] = self.true_world
        while len(self._truths) > 5000:
            self._truths.popitem(last=False)

    def _est(self, msg: object) -> None:
        self.est_ns, p, _ = convert.pose_estimate_of(msg)
        self.world_est = float(p[1])
        if (truth := self._truths.get(self.est_ns)) is not None:
            self.est_err = self.world_est - truth     # the same sample's truth

    @property
    def behind_ms(self) -> float:
        """How far the newest estimate's stamp is behind the newest truth's (ms)."""
        return (self.true_ns - self.est_ns) * 1e-6

    def _diag(self, msg: object) -> None:
        for st in msg.status:  # type: ignore[attr-defined]
            self.diag[st.name.lstrip('/')] = {kv.key: kv.value for kv in st.values}

    @property
    def world(self) -> float | None:
        """The roller's true y in world, at the newest truth's stamp."""
        return None if self.rel is None or self.magnet is None else self.true_world


def test_follow_moves_the_roller_0p3_m_with_the_stage(procs: object, rclpy_node: object) -> None:
    import signal
    from geometry_msgs.msg import PointStamped
    lis = Listener(rclpy_node)
    common = ['-p', f'gap:={GAP}', '-p', f'sample_rate:={RATE:g}']
    procs.start('rpm_observer', '--ros-args', *common)  # type: ignore[attr-defined]
    procs.start('umd_localizer', '--ros-args', *common,  # type: ignore[attr-defined]
                '-p', f'umd_initial_position:={START + 0.01}', '-p', 'ekf.tube_half_length:=0.5',
                '-p', 'acquire.initial_position_sigma:=0.02')
    procs.start('umd_controller', '--ros-args', *common,  # type: ignore[attr-defined]
                '-p', 'controller:=follow')
    stage_proc = procs.start('rpm_stage', '--ros-args',  # type: ignore[attr-defined]
                             '-p', f'stage_start:={START}')
    procs.start('rpm_sim', '--ros-args', *common,  # type: ignore[attr-defined]
                '-p', f'umd_initial_position:={START}', '-p', 'stage:=external',
                '-p', 'start_subscribers:=2')
    goal_pub = rclpy_node.create_publisher(PointStamped, GOAL, PUB_QOS)  # type: ignore
    assert spin_for(rclpy_node, 60.0, lambda: goal_pub.get_subscription_count() >= 1
                    and lis.world is not None), procs.log('rpm_sim')  # type: ignore
    assert abs(lis.magnet[1] - START) < 1e-9            # the stage starts above the roller
    t0 = time.monotonic()
    goal_pub.publish(convert.goal_msg(0, (0.0, GOAL_Y, 0.0)))
    spin_for(rclpy_node, 8.0)                            # acquired after 3-4 s
    early = lis.est_err * 1e3
    # 0.3 m at the step-out limit at 150 mm (about 5.8 mm/s): t_min 58 s, plus acquisition
    track: list[tuple[float, ...]] = []       # (t s, world mm, estimate error mm, behind ms, ...)
    arrived = False
    while not arrived and time.monotonic() - t0 < 150.0:
        arrived = spin_for(rclpy_node, 2.0, lambda: lis.world is not None
                           and abs(lis.world - GOAL_Y) < 5e-3)
        track.append((round(time.monotonic() - t0, 1), round(lis.world * 1e3, 1),
                       round(lis.est_err * 1e3, 2), round(lis.behind_ms),
                       round(lis.magnet[1] * 1e3, 1)))
    took = time.monotonic() - t0
    hist = []
    for _ in range(20):                                  # then it settles where it believes
        spin_for(rclpy_node, 0.5)
        hist.append((round(lis.world * 1e3, 2), round(lis.world_est * 1e3, 2),
                     round(lis.magnet[1] * 1e3, 2)))
    sim = lis.diag.get('rpm_sim', {})
    loc = lis.diag.get('umd_localizer', {})
    stage = lis.diag.get('rpm_stage', {})
    print(f'follow 0.3 m: within 5 mm {arrived} after {took:.1f} s; 10 s later: world error '
          f'{(lis.world - GOAL_Y) * 1e3:+.2f} mm, estimate {lis.est_err * 1e3:+.2f}'
          f' mm off, magnet at {lis.magnet[1]:.4f} m, slips {sim.get("slips")}, newest pose '
          f'at most {loc.get("magnet_pose_lead_max_ms")} ms behind a sample; estimate error 8 s '
          f'after the goal {early:+.2f} mm')
    print('during the move (t s, world mm, estimate error mm, estimate behind the truth ms, '
          'magnet mm):',
          track)
    assert arrived, (lis.world, lis.world_est, lis.magnet, procs.log('umd_controller'))
    # the final error is the live localizer's on arrival (offline, 0.9-1.2 mm; control.md)
    assert abs(lis.world - GOAL_Y) < 3e-3, hist     # (world, estimate, magnet) mm every 0.5 s
    assert abs(lis.magnet[1] - GOAL_Y) < 0.03            # the magnet came along
    assert sim.get('slips') == '0' and sim.get('stage') == 'external'
    assert stage.get('stage_at_limit') == 'False' and stage.get('stage_command_timeouts') == '0'
    assert loc.get('magnet_poses') not in (None, '0')
    assert max(v for _, v in lis.stage_cmds) > 1e-3
    assert all(math.isfinite(v) for _, v in lis.stage_cmds)
    # rpm/pose at its 100 Hz (>= 50 Hz is the contract)
    span = lis.pose_times[-1] - lis.pose_times[0]
    assert (len(lis.pose_times) - 1) / span > 50.0

    # the stage fault: on the way back, the stage process dies and rpm/pose goes stale
    lis.listen_to_commands()
    goal_pub.publish(convert.goal_msg(1, (0.0, GOAL_Y - 0.1, 0.0)))
    moving = spin_for(rclpy_node, 60.0, lambda: bool(lis.cmds) and abs(lis.cmds[-1][1]) > 5.0
                      and abs(lis.stage_cmds[-1][1]) > 1e-3)
    assert moving, (lis.cmds[-5:], lis.stage_cmds[-5:])
    procs.stop(stage_proc, signal.SIGKILL)  # type: ignore[attr-defined]
    t_kill, speed = time.monotonic(), abs(lis.cmds[-1][1])
    n_cmd, n_stage = len(lis.cmds), len(lis.stage_cmds)
    # 0.25 s pose_timeout, then the 50 rad/s^2 ramp, plus DDS and the 2 Hz diagnostics
    stopped = spin_for(rclpy_node, 0.25 + speed / 50.0 + 3.0, lambda: (
        len(lis.cmds) > n_cmd and lis.cmds[-1][1] == 0.0 and len(lis.stage_cmds) > n_stage
        and lis.stage_cmds[-1][1] == 0.0
        and lis.diag.get('umd_controller', {}).get('pose_stale') == 'True'))
    ctl = lis.diag.get('umd_controller', {})
    print(f'stage killed at {speed:.1f} rad/s: stopped {stopped} after '
          f'{time.monotonic() - t_kill:.2f} s; controller {ctl.get("pose_stale")=}')
    assert stopped, (lis.cmds[-5:], lis.stage_cmds[-5:], ctl)
    spin_for(rclpy_node, 0.5)                            # and it stays stopped
    # once the pose is stale the spin only ramps down, and the stage is held stopped. The stop
    # begins where the commands stop rising: within 1 s of the kill (pose_timeout 0.25 s, plus
    # the controller's queue and the delivery to this probe, measured by receipt here; on a slow
    # machine that lag alone was 0.2-0.3 s)
    after = [(t, abs(u)) for t, u in lis.cmds[n_cmd:]]
    k = len(after) - 1
    while k > 0 and after[k - 1][1] >= after[k][1] - 1e-9:
        k -= 1
    t_stop = after[k][0] - t_kill
    # and in the controller's own time: it answers each estimate (RATE Hz) with one command, so
    # the k commands it sent after the kill until the peak took k / RATE s. A probe starved on
    # a loaded 2-core machine once received them as one burst 3 s late (0.3 ms apart), so
    # either clock may show the stop, and a controller that kept rising fails both
    t_count = k / RATE
    print(f'the spin stops rising {t_stop:.2f} s after the kill by receipt ({k} commands: '
          f'{t_count:.2f} s at {RATE:g} Hz), at {after[k][1]:.2f} rad/s')
    assert min(t_stop, t_count) < 1.0, after[max(0, k - 5):k + 5]
    # the stage: its first zero command within 1 s of the kill, and zero from then on (the two
    # topics are delivered independently, so its zero is not ordered with the spin's peak)
    stage_after = [(t, v) for t, v in lis.stage_cmds[n_stage:]]
    j = next((i for i, (_, v) in enumerate(stage_after) if v == 0.0), None)
    assert j is not None and stage_after[j][0] - t_kill < 1.0, stage_after[:10]
    late = [v for _, v in stage_after[j:]]
    assert all(v == 0.0 for v in late), late      # the stage is held stopped
    # the localizer reports the stale pose too (STALLED on umd/estimate_state)
    assert spin_for(rclpy_node, 3.0, lambda: lis.diag.get('umd_localizer', {}).get(
        'magnet_pose_stale') == 'True'), lis.diag.get('umd_localizer')
