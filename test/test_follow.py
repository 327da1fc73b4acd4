"""The follow controller (umd_controller.follow): the magnet rides a stage, following the roller."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.stage import Stage, StageOptions
from umd_controller.follow import FollowConfig, FollowController
from umd_controller.profile import time_optimal
from umd_controller.registry import make_controller
from umd_controller.safe import SafeConfig
from umd_controller.stream import ControlStream, StreamConfig
from umd_physics.stepout import StepoutModel

pytestmark = pytest.mark.unit

H = 0.002
GAP = 0.15
PRM = PhysicalParams(gap=GAP)


def _cov() -> np.ndarray:
    return np.diag([1e-12, 1e-8, 1e-12])[None]


@pytest.mark.parametrize('goal', [0.3, -0.45])
def test_follow_reaches_a_far_goal_in_near_minimum_time_below_step_out(goal: float) -> None:
    """Ideal plant (dy/dt = a Omega in world), the exact estimate, a real stage (speed,
    acceleration, travel): the roller reaches a goal far beyond a fixed magnet's reach within
    1.3 t_min, where t_min is the trapezoid at the step-out limit at the gap (the magnet above
    the roller); the command stays below margin Omega_c at the true relative distance."""
    ctl = FollowController(SafeConfig(), FollowConfig(), PRM, 1)
    st = Stage(StageOptions(stage='y'))
    model = StepoutModel.from_params(PRM)
    y, t, settle, worst = 0.0, 0.0, None, 0.0
    h = 0.01                                                   # a 100 Hz loop, to be quick
    for _ in range(int(110.0 / h)):
        s = st.pos.copy()
        rel = np.array([[0.0, y - s[0, 1], -GAP]])
        u = float(ctl.update(dt=h, p_est=rel, cov=_cov(), coupled=[True],
                             goal=np.array([[0.0, goal, 0.0]]), magnet=s)[0])
        st.command(ctl.last_stage)
        st.step(h)
        worst = max(worst, abs(u) / float(model.omega_c(np.linalg.norm(rel))))
        y += PRM.slip_factor * u * h
        t += h
        settle = (None if abs(y - goal) > 1e-3 else settle if settle is not None else t)
    c = SafeConfig()
    t_min = time_optimal(0.0, goal, gap=GAP, coefficient=model.coefficient * 1e6,
                         margin=c.margin, omega_max=c.margin * float(model.omega_c(GAP)),
                         slip_factor=PRM.slip_factor, accel_limit=c.accel_limit).t_min
    assert settle is not None and abs(y - goal) < 3e-4
    assert settle <= 1.3 * t_min, (settle, t_min)
    assert worst < c.margin * 1.02
    assert abs(st.pos[0, 1] - goal) < 0.025 and st.limit_hits == 0     # the +-20 mm swing


def test_follow_never_commands_the_stage_past_its_travel_and_stops_when_stepped_out() -> None:
    ctl = FollowController(SafeConfig(), FollowConfig(stage_travel=0.2), PRM, 1)
    rel = np.array([[0.0, 0.05, -GAP]])          # the roller 50 mm past the travel's end
    ctl.update(dt=H, p_est=rel, cov=_cov(), coupled=[True], goal=np.array([[0.0, 0.3, 0.0]]),
               magnet=np.array([[0.0, 0.2, 0.0]]))           # the magnet at its travel end
    assert ctl.spin.last_command[0] > 0.0                     # the spin still drives on
    assert ctl.last_stage[0, 1] == 0.0 and ctl.last_at_travel[0]   # the stage does not push
    ctl.update(dt=H, p_est=rel, cov=_cov(), coupled=[False], goal=np.array([[0.0, 0.2, 0.0]]),
               magnet=np.array([[0.0, 0.1, 0.0]]))
    assert ctl.last_stage[0, 1] == 0.0                        # stepped out: the stage stops
    assert ctl.workspace() == 0.2
    d = ctl.diagnostics()
    assert d['state'] == 'stepped_out' and 'stage_command_m_s' in d


def test_stream_with_follow_refuses_far_goals_and_stops_the_stage_on_a_stale_pose() -> None:
    ctl = make_controller('follow', 1, params=PRM)
    s = ControlStream(ctl, StreamConfig(max_accel=50.0, pose_timeout=0.1), sample_rate=500.0,
                      now=0.0)
    assert s.carries
    assert 'outside the workspace' in s.set_goal(np.array([0.0, 0.6, 0.0]))[1]
    assert s.set_goal(np.array([0.0, 0.3, 0.0])) == (True, None)   # beyond a fixed magnet's
    assert s.on_pose('rpm/pose frame_id is wrong', 0.0) is not None
    u = None
    for k in range(1, 300):
        t = k * 0.002
        assert s.on_pose((2_000_000 * k, np.array([0.0, 1e-5 * k, 0.0])), t) is None
        u, reason, _ = s.on_estimate(2_000_000 * k, np.array([0.0, 0.0, -GAP]), _cov()[0], t)
        assert reason is None
        assert s.stage is not None and s.stage[1] > 0.0       # the stage moves toward the goal
        assert s.tick(t) == (None, None)
    assert u is not None and u > 1.0
    # the poses stop: after pose_timeout the stage is commanded to zero and the spin ramps
    t0 = 300 * 0.002
    u1, why = s.tick(t0 + 0.15)
    assert why is not None and 'stale rpm/pose' in why
    assert s.stage is not None and (s.stage == 0.0).all() and u1 < u
    level, msg, vals = s.status()
    assert level == 1 and 'stale rpm/pose' in msg and vals['pose_stale'] is True
    u2, _, resumed = s.on_estimate(2_000_000 * 400, np.array([0.0, 0.0, -GAP]), _cov()[0],
                                   t0 + 0.16)
    assert u2 is None and not resumed                 # no driving, and no "resumed", on a stale
    assert s.tick(t0 + 0.17)[1] is None               # pose: one warning, not one per estimate
    us = [s.tick(t0 + 0.16 + 0.02 * i)[0] for i in range(1, 200)]
    assert us[-1] == 0.0 and all(b <= a for a, b in zip(us, us[1:]))
    # poses return: driving resumes
    s.on_pose((2_000_000 * 4999, np.array([0.0, 0.003, 0.0])), t0 + 5.0)
    s.tick(t0 + 5.0)
    u3, _, resumed = s.on_estimate(2_000_000 * 5000, np.array([0.0, 0.0, -GAP]), _cov()[0],
                                   t0 + 5.001)
    assert resumed and u3 is not None and math.isfinite(u3)


def test_follow_places_a_late_estimate_with_the_magnet_where_it_was_at_the_stamp() -> None:
    """Live, an estimate arrives hundreds of ms after its sample, while the stage moves on. The
    roller's world position is the estimate plus the magnet at the estimate's stamp; only the
    stage's pull toward the hold point uses where the magnet is now."""
    cfg = FollowConfig(follow_dither=0.0)
    rel = np.array([[0.0, 0.004, -GAP]])
    then, now = np.array([[0.0, 0.10, 0.0]]), np.array([[0.0, 0.103, 0.0]])
    goal = np.array([[0.0, 0.1055, 0.0]])           # 1.5 mm ahead of the roller
    kw = dict(dt=H, p_est=rel, cov=_cov(), coupled=[True], goal=goal)
    a, b, c = (FollowController(SafeConfig(), cfg, PRM, 1) for _ in range(3))
    u_sync = a.update(**kw, magnet=then)                         # no latency
    u_late = b.update(**kw, magnet=then, magnet_now=now)         # the stage moved 3 mm since
    u_naive = c.update(**kw, magnet=now)                         # the newest pose, wrongly
    assert u_late[0] == u_sync[0] and b.last_world[0] == pytest.approx(0.104)
    assert c.last_world[0] == pytest.approx(0.107)    # 1.5 mm past the goal, it believes
    assert u_sync[0] > 0.0 > u_naive[0]
    # the pull toward the hold point (the roller) from where the magnet is now
    assert b.last_stage[0, 1] - a.last_stage[0, 1] == pytest.approx(-cfg.stage_gain * 0.003)


def test_stream_interpolates_the_magnet_to_the_estimates_stamp() -> None:
    ctl = make_controller('follow', 1, params=PRM)
    s = ControlStream(ctl, StreamConfig(max_accel=50.0), sample_rate=500.0, now=0.0)
    s.set_goal(np.array([0.0, 0.3, 0.0]))
    for k in range(100):                           # 100 Hz poses, the stage at 10 mm/s
        assert s.on_pose((10_000_000 * k, np.array([0.0, 1e-4 * k, 0.0])), 0.01 * k) is None
    assert 'not newer' in s.on_pose((10_000_000 * 50, np.array([0.0, 1.0, 0.0])), 1.0)
    # an estimate of a sample 0.345 s older than the newest pose
    _, reason, _ = s.on_estimate(645_000_000, np.array([0.0, 0.002, -GAP]), _cov()[0], 1.0)
    assert reason is None
    assert ctl.last_world[0] == pytest.approx(0.002 + 0.00645)    # not + 0.0099 (newest)
    np.testing.assert_array_equal(s.magnet, [0.0, 0.0099, 0.0])


def test_stream_takes_the_estimates_stamp_as_the_stages_present_when_poses_are_late() -> None:
    """Poses late (the stage's process starved): the newest pose is older than the estimate,
    so the magnet at the estimate's stamp (extrapolated) is also the stage's present. Taking
    the older newest pose as the present would feed the stage's own speed back into its
    command."""
    ctl = make_controller('follow', 1, params=PRM)
    ref = make_controller('follow', 1, params=PRM)
    s = ControlStream(ctl, StreamConfig(max_accel=50.0), sample_rate=500.0, now=0.0)
    s.set_goal(np.array([0.0, 0.3, 0.0]))
    for k in range(51):                            # poses up to 0.5 s, the stage at 10 mm/s
        s.on_pose((10_000_000 * k, np.array([0.0, 1e-4 * k, 0.0])), 0.01 * k)
    p = np.array([0.0, 0.002, -GAP])
    s.on_estimate(600_000_000, p, _cov()[0], 0.6)   # 0.1 s past the newest pose
    then = np.array([[0.0, 0.006, 0.0]])           # extrapolated along the stage's motion
    ref.update(dt=0.002, p_est=p[None], cov=_cov(), coupled=[True],
               goal=np.array([[0.0, 0.3, 0.0]]), magnet=then)
    assert ctl.last_world[0] == pytest.approx(0.008)
    np.testing.assert_allclose(ctl.last_stage, ref.last_stage, rtol=0, atol=1e-12)
