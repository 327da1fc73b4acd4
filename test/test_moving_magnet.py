"""A moving magnet (issue: the magnet rides a stage): the localizers take its motion as a known
input, and the roller stays found while the magnet moves under it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions
from umd_localizer.registry import make_estimator
from umd_run.pipeline import run_pipeline

pytestmark = pytest.mark.physics

PRM = PhysicalParams(gap=0.12)
OMEGA = 4.0 * math.pi


def _path(t: float) -> np.ndarray:
    """The magnet sweeps +-30 mm along y (period 20 s) and 5 mm up and down in z."""
    return np.array([0.0, 0.03 * math.sin(2 * math.pi * t / 20.0),
                     0.005 * (1.0 - math.cos(2 * math.pi * t / 20.0))])


def _run(name: str, known: bool, belief: PhysicalParams = PRM, **opts: object
         ) -> tuple[np.ndarray, np.ndarray]:
    tr = run_pipeline(truth=[PRM], belief=[belief], sim_options=SimOptions(seed=3),
                      estimator=name,
                      estimator_options=opts,
                      schedule=lambda t: (np.array([OMEGA if t % 20.0 < 10.0 else -OMEGA]),
                                          np.array([np.nan])),
                      duration=20.0, magnet_path=_path, magnet_known=known, record_every=5)
    return tr.p_est[0], tr.p_true[0]


def test_ekf_follows_the_roller_relative_to_a_moving_magnet_known_start() -> None:
    """EKF from the true start (the name says so): told the magnet's motion it stays within
    1.5 mm of the truth over the sweep; not told, it is off by the magnet's excursion."""
    est, true = _run('ekf', True)
    late = slice(len(true) // 10, None)
    err = np.abs(est[late, 1] - true[late, 1])
    assert err.max() < 1.5e-3 and err.mean() < 0.6e-3
    assert np.abs(est[late, 2] - true[late, 2]).max() < 1e-9 + 2e-4   # the gap follows z
    blind, true_b = _run('ekf', False)
    assert np.abs(blind[late, 1] - true_b[late, 1]).max() > 0.015


def test_deadreckoning_known_start_and_the_bank_unknown_take_the_magnet_motion() -> None:
    dr, true = _run('deadreckoning', True)
    assert np.abs(dr[:, 1] - true[:, 1]).max() < 1e-3
    # the bank from an unknown start: the prior's centre 25 mm off the truth (between two of
    # its hypotheses, which sit 10 mm apart about the centre)
    bank, true = _run('acquire', True, PRM.replace(umd_initial_position=0.025))
    assert abs(bank[0, 1] - true[0, 1]) > 0.01                 # it did not start at the truth
    tail = slice(len(true) // 2, None)
    assert np.abs(bank[tail, 1] - true[tail, 1]).mean() < 1.5e-3


def test_shift_before_the_first_sample_moves_the_prior_into_the_magnets_frame() -> None:
    ekf = make_estimator('ekf', [PRM.replace(umd_initial_position=0.05)], 1)
    ekf.shift_magnet([0.0, 0.02, 0.01])          # the magnet sits 20 mm along, 10 mm up
    out = ekf.update(0.0, 0.0, 0.0)
    assert out.p[0, 1] == pytest.approx(0.03) and out.p[0, 2] == pytest.approx(-0.13)
    lo, hi = ekf.tube_bounds()
    assert hi[0] - lo[0] == pytest.approx(2 * ekf._tube)
    assert lo[0] == pytest.approx(-ekf._tube - 0.02)


def test_magnet_track_interpolates_extrapolates_and_goes_stale() -> None:
    from umd_physics.magnet_track import MagnetTrack
    tr = MagnetTrack(timeout=0.1)
    assert not tr.active and (tr.at(123) == 0.0).all()           # no pose: at the origin
    for k in range(5):                                            # 100 Hz, 1 mm per pose
        assert tr.push(k * 10_000_000, [0.0, 1e-3 * k, 0.0]) is None
    assert tr.at(25_000_000)[1] == pytest.approx(2.5e-3)          # between poses
    assert tr.at(60_000_000)[1] == pytest.approx(6e-3) and not tr.stale   # extrapolated
    held = tr.at(200_000_000)                                     # 160 ms after the newest
    assert tr.stale and held[1] == pytest.approx(4e-3)
    assert tr.push(30_000_000, [0.0, 0.0, 0.0]) is not None       # older stamp: refused
    assert tr.push(300_000_000, [0.0, math.nan, 0.0]) is not None
    assert tr.rejected == 2


def test_stream_pairs_samples_with_the_magnet_and_reports_a_stale_pose() -> None:
    from msg_defs.topics import JOINT_NAME, EstimateState
    from umd_localizer.stream import LocalizerStream
    est = make_estimator('deadreckoning', [PRM], 1)
    st = LocalizerStream(est, sample_rate=500.0, pose_timeout=0.1)
    outs = []
    for k in range(200):
        t = k * 2_000_000
        if k % 5 == 0:
            st.push_pose(t, [0.0, 1e-4 * k, 0.0])                  # the magnet moves 50 mm/s
        st.push_joint(stamp_ns=t, names=[JOINT_NAME], position=[0.0], velocity=[0.0],
                      effort=[0.0])
        outs.append(st.push_torque(t, 0.0))
    last = outs[-1]
    assert last.p_world[1] == pytest.approx(0.0, abs=1e-12)       # the roller did not move
    assert last.p[1] == pytest.approx(-1e-4 * 199, abs=1e-9)      # relative: -magnet
    assert st.state(stalled=False) == EstimateState.COUPLED
    t = 600_000_000                                               # 205 ms after the last pose
    st.push_joint(stamp_ns=t, names=[JOINT_NAME], position=[0.0], velocity=[0.0], effort=[0.0])
    st.push_torque(t, 0.0)
    assert st.state(stalled=False) == EstimateState.STALLED
    level, msg, vals = st.status(stalled=False, rate_hz=500.0, p0=np.zeros(3))
    assert level == 1 and 'rpm/pose is stale' in msg and vals['magnet_pose_stale'] is True
    # an estimator that cannot take a moving magnet refuses the pair, counted
    thesis = LocalizerStream(make_estimator('thesis', [PRM], 1), sample_rate=500.0)
    thesis.push_pose(0, [0.0, 0.0, 0.0])
    thesis.push_pose(2_000_000, [0.0, 1e-3, 0.0])
    thesis.push_joint(stamp_ns=2_000_000, names=[JOINT_NAME], position=[0.0], velocity=[0.0],
                      effort=[0.0])
    assert 'cannot take a moving magnet' in thesis.push_torque(2_000_000, 0.0)
    assert thesis.magnet_unsupported == 1


def test_bag_reestimation_takes_the_recorded_magnet_pose_known_start() -> None:
    """run_cores (umd_reestimate's core) with the recorded rpm/pose of a carried magnet: the
    offline localizer and dead reckoning move the roller relative to the magnet as the node
    does; without the poses they are off by the magnet's excursion. The EKF starts at the true
    start (the name says so): the test is about the poses, not acquisition."""
    from bags.reestimate import Settings, run_cores
    from rpm_sim.model import Simulator
    from umd_localizer.settings import LocalizerSettings
    sim = Simulator(PRM, SimOptions(seed=5), magnet_path=lambda t: _path(t)[None, :])
    st, th, om, ef, p_true, mag_t, mag_p = [], [], [], [], [], [], []
    for k in range(5000):                                # 10 s
        s = sim.step(OMEGA if k < 2500 else -OMEGA)
        stamp = int(round(s.t * 1e9))
        st.append(stamp)
        th.append(float(s.theta[0]))
        om.append(float(s.omega[0]))
        ef.append(float(s.effort[0]))
        p_true.append(float(s.p[0, 1]))
        if k % 5 == 0:                                   # rpm/pose at 100 Hz
            mag_t.append(stamp)
            mag_p.append(_path(s.t))
    loc = LocalizerSettings.from_values({'estimator': 'ekf', 'gap': PRM.gap})
    settings = Settings(observer=PRM, localizer_settings=loc)
    told = run_cores(st, th, om, ef, None, settings,
                     magnet=(np.array(mag_t), np.array(mag_p)))
    blind = run_cores(st, th, om, ef, None, settings)
    truth = np.array(p_true)[-told.p.shape[0]:]
    late = slice(told.p.shape[0] // 5, None)
    assert np.abs(told.p[late, 1] - truth[late]).max() < 2e-3
    assert np.abs(told.p_deadreckoning[late] - truth[late]).max() < 1e-3
    assert np.abs(blind.p[late, 1] - truth[late]).max() > 0.01
