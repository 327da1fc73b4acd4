"""The simulated stage that carries the magnet (rpm_sim.stage) and the driver's use of it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from rpm_sim.driver import SimDriver
from rpm_sim.model import SimOptions
from rpm_sim.stage import Stage, StageOptions
from umd_physics.dipole import dipole_field, field_angle, rpm_dipole

pytestmark = pytest.mark.unit

H = 0.002


def _run(stage: Stage, seconds: float) -> None:
    for _ in range(int(round(seconds / H))):
        stage.step(H)


def test_speed_and_acceleration_limits_and_the_velocity_loop() -> None:
    st = Stage(StageOptions(stage='y', stage_max_speed=0.05, stage_max_accel=0.5))
    st.command([0.0, 1.0, 1.0])                 # too fast, and z is not an axis of a 'y' stage
    v = []
    for _ in range(500):
        p_old = st.vel.copy()
        st.step(H)
        assert abs(st.vel[0, 1] - p_old[0, 1]) <= 0.5 * H + 1e-12
        v.append(st.vel[0, 1])
    assert max(v) == pytest.approx(0.05, rel=1e-6) and st.pos[0, 2] == 0.0
    # acceleration-limited to 0.05 - A tau = 0.04 m/s (0.08 s: 0.05 t - A t^2 / 2 = 2.4 mm
    # behind), then the loop's exponential (tau x 0.01 m/s = 0.2 mm behind)
    assert st.pos[0, 1] == pytest.approx(0.05 * 1.0 - 0.0024 - 0.0002, abs=1e-4)


def test_soft_travel_limit_stops_at_the_limit_and_reports_pushing() -> None:
    o = StageOptions(stage='yz', stage_travel=0.1, stage_travel_z=0.01, stage_max_speed=0.2,
                     stage_max_accel=0.5)
    st = Stage(o, home=[0.0, 0.05, 0.0])
    st.command([0.0, 0.2, -0.2])
    _run(st, 3.0)
    assert st.pos[0, 1] == pytest.approx(0.15, abs=1e-6)          # home + travel
    assert st.pos[0, 2] == pytest.approx(-0.01, abs=1e-6)
    assert (np.abs(st.vel) < 1e-9).all() and st.at_limit[0, 1] and st.at_limit[0, 2]
    assert st.limit_hits == 2                                     # y and z, once each
    # backing off clears it; never past the limit on the way there
    st.command([0.0, -0.05, 0.0])
    st.step(H)
    assert not st.at_limit.any()


def test_path_interpolates_within_the_step_and_bad_commands_raise() -> None:
    st = Stage(StageOptions(stage='y'))
    st.command([0.0, 0.05, 0.0])
    _run(st, 0.5)
    p0 = st.pos.copy()
    st.step(H)
    mid = st.path(st.t - H / 2)
    assert mid == pytest.approx(0.5 * (p0 + st.pos))
    with pytest.raises(ParameterError, match='not finite'):
        st.command([0.0, math.nan, 0.0])
    with pytest.raises(ParameterError, match='stage'):
        StageOptions(stage='xyz')


def test_driver_moves_the_magnet_the_roller_stays_in_the_world() -> None:
    """The magnet travels 59 mm while the motor is at rest. The roller, on the tube, stays put
    but for the turn of the field's direction at it: it follows the field, so it rolls by
    -a * delta beta (0.2 mm here), with delta beta from the dipole field at both ends."""
    prm = PhysicalParams(gap=0.12)
    drv = SimDriver(prm, SimOptions(current_noise=0.0), t0_ns=0, drop_backlog=False, now=0.0,
                    stage=StageOptions(stage='y', stage_command_timeout=0.0))
    assert drv.options.tube_half_length == 0.5       # the tube is as long as the travel
    drv.stage_command([0.0, 0.03, 0.0], 0.0)
    poses = 0
    for _ in range(1000):                             # 2 s at 500 Hz
        s = drv.step()
        poses += s.pose_due
    assert poses == 200                               # rpm/pose at 100 Hz
    magnet = s.magnet
    # acceleration-limited until 0.03 - A tau = 0.02 m/s (0.04 s, 0.8 mm behind), then the
    # loop's exponential (tau x 0.01 m/s = 0.2 mm behind)
    assert magnet[1] == pytest.approx(0.03 * 2.0 - 0.0008 - 0.0002, abs=1e-4)
    moment = rpm_dipole(np.zeros(1), 1.0)
    beta = [float(field_angle(dipole_field(np.array([[0.0, -y, -0.12]]), moment))[0])
            for y in (0.0, magnet[1])]
    turn = (beta[1] - beta[0] + math.pi) % (2 * math.pi) - math.pi
    world_y = s.p[1] + magnet[1]
    assert world_y == pytest.approx(-prm.slip_factor * turn, rel=0.02)
    assert abs(world_y) < 3e-4
    assert s.p[2] == pytest.approx(-0.12, abs=1e-12)
    st = drv.stage_status()
    assert st['stage'] == 'y' and st['stage_commands'] == 1


def test_driver_stage_command_timeout_stops_the_stage() -> None:
    drv = SimDriver(PhysicalParams(), SimOptions(), t0_ns=0, drop_backlog=False, now=0.0,
                    stage=StageOptions(stage='y', stage_command_timeout=0.5))
    drv.stage_command([0.0, 0.02, 0.0], 0.0)
    assert not drv.apply_stage_timeout(0.4)
    assert drv.apply_stage_timeout(0.6) and drv.stage_timed_out
    assert not drv.apply_stage_timeout(0.7) and drv.stage_timeouts == 1
    assert (drv.stage.cmd == 0.0).all()
    level, msg, vals = drv.status(500.0, 0.7)
    assert level == 1 and 'stage command timed out' in msg
    assert vals['stage_command_timed_out'] is True
    drv.stage_command([0.0, 0.0, 0.0], 0.8)
    assert not drv.apply_stage_timeout(5.0) and not drv.stage_timed_out   # zero: nothing to stop
    # no stage: a stage command is an error, not a silent no-op
    plain = SimDriver(PhysicalParams(), SimOptions(), t0_ns=0, drop_backlog=False, now=0.0)
    with pytest.raises(ParameterError, match='stage'):
        plain.stage_command([0.0, 0.01, 0.0], 0.0)
    assert plain.stage_status() == {} and plain.step().magnet is None


def test_external_magnet_is_where_the_stage_said_at_each_samples_stamp() -> None:
    """stage:=external: the simulated magnet follows rpm/pose by the poses' stamps, not by
    when they arrive. Poses of a stage at 20 mm/s come in bursts, late (a loaded graph); the
    magnet at each sample is the pose interpolated to the sample's stamp, so the truth the
    simulator publishes and the pairing the localizer makes agree."""
    prm = PhysicalParams(gap=0.15)
    t0 = 10**18
    drv = SimDriver(prm, SimOptions(current_noise=0.0), t0_ns=t0, drop_backlog=False, now=0.0,
                    stage=StageOptions(stage='external'))
    ext = drv.external
    assert ext is not None and ext.path(0.0).tolist() == [[0.0, 0.0, 0.0]]   # before any pose

    def y_at(stamp_ns: int) -> float:
        return 0.02 * (stamp_ns - t0) * 1e-9                  # the stage's truth (m)
    pose_ns = [t0 + 10_000_000 * k for k in range(200)]         # 100 Hz stamps, 2 s
    fed = 0
    for k in range(1, 1000):
        stamp = drv.pacer.peek_stamp_ns(t0)
        if k % 50 == 0:   # every 0.1 s, the poses up to 0.15 s past this sample arrive
            while fed < len(pose_ns) and pose_ns[fed] <= stamp + 150_000_000:
                assert ext.pose(pose_ns[fed], [0.0, y_at(pose_ns[fed]), 0.0]) is None
                fed += 1
        s = drv.step()
        assert s.stamp_ns == stamp
        if fed:
            # the magnet at the end of the sample, from the simulator's own geometry
            assert float(ext.path(drv.sim.state.t)[0, 1]) == pytest.approx(
                y_at(stamp), abs=1e-12 if pose_ns[fed - 1] >= stamp else 0.02 * 0.35)
    assert 'not newer' in ext.pose(pose_ns[0], [0.0, 0.0, 0.0])
    assert ext.poses == fed and ext.pos[0, 1] == pytest.approx(y_at(pose_ns[fed - 1]))


@pytest.mark.unit
def test_the_stamps_restart_with_the_clock_while_the_driver_waits_for_subscribers() -> None:
    """Waiting for the first subscribers must not leave every stamp behind the wall clock by
    the whole wait (a two-host test saw 0.94 s)."""
    drv = SimDriver(PhysicalParams(), SimOptions(), t0_ns=1_000_000_000, drop_backlog=True,
                    now=0.0)
    h = drv.sim.h
    assert not drv.start_when(0, 1, now=0.9, stamp_origin_ns=1_900_000_000)
    assert drv.start_when(1, 1, now=0.9 + h)
    steps, dropped = drv.due(0.9 + h)
    assert (steps, dropped) == (1, 0)
    assert drv.step().stamp_ns == 1_900_000_000 + round(1e9 * h)
    # in sim-time mode (no origin) the stamps keep theirs
    sim = SimDriver(PhysicalParams(), SimOptions(), t0_ns=0, drop_backlog=False, now=0.0)
    assert not sim.start_when(0, 1, now=0.9)
    assert sim.start_when(1, 1, now=1.0)
    sim.due(1.0 + h)
    assert sim.step().stamp_ns == round(1e9 * h)
