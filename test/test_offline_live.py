"""Offline and live agree (issue 3): one scenario and seed through the live graph
(``umd_graph --scenario short``, four nodes over real DDS) and through the offline pipeline.

The live player sends the open-loop commands over DDS on the simulator's time axis, so each
command change reaches the simulator a few samples after its nominal time, and how many depends
on the machine's load. The test therefore reads, from the live joint states, the sample at which
each change took effect (flips: the velocity's sign change; start: the magnet angle's offset;
:func:`_identify`) and gives the offline cores the same command timing. With the same seed,
the offline run then reproduces the live one: over the open-loop phase the true p_y and the
estimate agree within :data:`TRUTH_TOL` and :data:`ESTIMATE_TOL` (bit-identical in practice)
at every sample the probe received.
Messages dropped by this probe do not matter; messages dropped inside the graph would (the
localizer would see different input) and make the test fail, as the issue's
"given no dropped messages" allows. The simulator runs with ``publish_clock`` so that a stamp
is exactly k / sample_rate (no wall-clock backlog skipping), and ``start_subscribers`` so that
it waits for this probe before its first sample (the run is retried, up to :data:`ATTEMPTS`
times, if the probe still missed the start).

Same input -> same estimate (re-estimation of a recording) is tested in ``test_bags_live``.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import BIN, REPO, ros_env, spin_for

from msg_defs import convert
from msg_defs.params import PhysicalParams
from msg_defs.ros_io import SUB_QOS
from msg_defs.topics import JOINT_STATES, POSE_ESTIMATE, POSE_TRUE
from rpm_observer.dob import DisturbanceObserver, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_run.scenarios import get_scenario
from umd_localizer.registry import default_estimator, make_estimator

pytestmark = pytest.mark.graph

TRUTH_TOL = 1e-9      #: m, live vs offline true p_y over the open-loop phase
ESTIMATE_TOL = 1e-9   #: m, live vs offline estimated p_y over the open-loop phase
H = 1.0 / 500.0
ATTEMPTS = 5             #: graph runs until the probe sees the first sample


class _Recorder:
    def __init__(self, node: object) -> None:
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from sensor_msgs.msg import JointState
        self.js: dict[int, tuple[float, float, float]] = {}
        self.est: dict[int, np.ndarray] = {}
        self.true: dict[int, float] = {}
        self.summary: dict = {}
        sub = node.create_subscription  # type: ignore[attr-defined]
        self.subs = [sub(JointState, JOINT_STATES, self._js, SUB_QOS),
                     sub(PoseWithCovarianceStamped, POSE_ESTIMATE, self._est, SUB_QOS),
                     sub(PoseStamped, POSE_TRUE, self._true, SUB_QOS)]

    def _js(self, m: object) -> None:
        self.js[convert.stamp_to_ns(m.header.stamp)] = (  # type: ignore[attr-defined]
            m.position[0], m.velocity[0], m.effort[0])  # type: ignore[attr-defined]

    def _est(self, m: object) -> None:
        stamp, p, _ = convert.pose_estimate_of(m)
        self.est[stamp] = p

    def _true(self, m: object) -> None:
        self.true[convert.stamp_to_ns(m.header.stamp)] = m.pose.position.y  # type: ignore


def _exe(name: str) -> str:
    p = BIN / name
    return str(p) if p.exists() else name


def _first_new_sign(t: np.ndarray, omega: np.ndarray, after: float, sign: float
                    ) -> tuple[float, bool]:
    """First sample after ``after`` whose velocity has ``sign``; and whether the sample before
    it was received too (so the change is seen to the sample)."""
    idx = np.nonzero((t > after) & (omega * sign > 0.0))[0]
    i = int(idx[0])
    return float(t[i]), i > 0 and abs(t[i] - t[i - 1] - H) < 0.5 * H


def _identify(prm: PhysicalParams, estimator: str, w: float, flips: tuple[float, float],
              duration: float, t_live: np.ndarray, th_live: np.ndarray,
              om_live: np.ndarray) -> list[float]:
    """When each open-loop change (start, flip, flip) took effect in the live run.

    Flips: the first sample with the new sign of the measured velocity, minus the response
    delay measured offline (deterministic), when the probe received the sample before it.
    Start: a start dt late shifts the magnet angle by -w dt in every later segment; a flip
    dt late by +2 s w dt (from s w to -s w). The start is solved from the median angle offset
    in the first segment the probe received, given the flips. Rounded to whole samples.
    """
    nominal = [H, *flips]
    off = _offline(prm, estimator, nominal, w, duration, prm.umd_initial_position, prm.gap)
    times = list(nominal)
    for i, f in enumerate(flips):
        sign = -1.0 if i == 0 else 1.0
        t_off, _ = _first_new_sign(off['t'], off['omega'], f - 0.5, sign)
        t_on, seen = _first_new_sign(t_live, om_live, f - 0.5, sign)
        assert seen, f'the probe missed the samples around the flip at {f} s'
        times[1 + i] = t_on - (t_off - f)
    off = _offline(prm, estimator, [H, *times[1:]], w, duration, prm.umd_initial_position,
                   prm.gap)
    bounds = [(0.3, times[1] - 0.05), (times[1] + 0.3, times[2] - 0.05),
              (times[2] + 0.3, duration - 0.05)]
    for lo, hi in bounds:
        win = (t_live > lo) & (t_live < hi)
        if win.sum() > 50:
            d = float(np.median(th_live[win] - np.interp(t_live[win], off['t'], off['theta'])))
            times[0] = H - d / w
            break
    else:
        raise AssertionError('the probe received too few samples to place the start')
    return [max(float(np.rint(x / H) * H), 0.0) for x in times]


def _command(times: list[float], w: float, t: float) -> float:
    """Open-loop Omega_des over the interval after the sample at t: 0 before times[0], then
    +w, flipped at each of times[1:] (sample units, half a sample of margin)."""
    c = 0.0
    if t >= times[0] - 0.5 * H:
        c = w
        for tf in times[1:]:
            if t >= tf - 0.5 * H:
                c = -c
    return c


def _offline(prm: PhysicalParams, estimator: str, times: list[float], w: float,
             duration: float, prior_centre: float, belief_gap: float
             ) -> dict[str, np.ndarray]:
    """The offline cores, sample-synchronous as in umd_run.pipeline.run_pipeline, but with the
    command of the FIRST interval free too (the live player may have spoken before the
    simulator's first step; run_pipeline always starts at 0)."""
    sim = Simulator(prm, SimOptions())
    dob = DisturbanceObserver(DobConfig.from_params(prm), 1)
    est = make_estimator(estimator, prm.replace(umd_initial_position=prior_centre,
                                                gap=belief_gap), 1, mode='1d')
    k = int(round(duration / H))
    out = {key: np.zeros(k) for key in ('t', 'theta', 'omega', 'p_true', 'p_est')}
    cmd = _command(times, w, 0.0)
    for i in range(k):
        s = sim.step(cmd)
        o = est.update(s.theta, s.omega, dob.update(s.effort, s.omega))
        out['t'][i], out['theta'][i], out['omega'][i] = s.t, s.theta[0], s.omega[0]
        out['p_true'][i], out['p_est'][i] = s.p[0, 1], o.p[0, 1]
        cmd = _command(times, w, s.t)
    return out


def _run_graph(node: object, tmp_path: Path, attempt: int) -> tuple[_Recorder, bool]:
    """Run ``umd_graph --scenario short``; stop it early if the probe's first joint state is
    not the simulator's first sample (the probe matched the publisher too late)."""
    rec = _Recorder(node)
    out_path, err_path = tmp_path / f'out{attempt}.json', tmp_path / f'err{attempt}.log'
    # in one process, rpm/joint_states has 3 subscribers (observer, localizer, monitor); the
    # simulator holds its first sample until this probe is matched too
    cmd = [_exe('umd_graph'), '--scenario', 'short', '--json', '--ros-args', '-p',
           'publish_clock:=true', '-p', 'start_subscribers:=4']
    complete = True
    with open(out_path, 'wb') as out, open(err_path, 'wb') as err:
        p = subprocess.Popen(cmd, stdout=out, stderr=err, env=ros_env(), cwd=str(REPO))
        try:
            spin_for(node, 60.0, lambda: p.poll() is not None or bool(rec.js))
            if rec.js and min(rec.js) > 1.5e9 * H:
                complete = False
                p.send_signal(signal.SIGINT)
                p.wait(20)
            else:
                spin_for(node, 150.0, lambda: p.poll() is not None)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(10)
            for sub in rec.subs:
                node.destroy_subscription(sub)  # type: ignore[attr-defined]
    if complete:
        assert p.returncode == 0, err_path.read_text(errors='replace')[-3000:]
        rec.summary = json.loads(out_path.read_text())
    return rec, complete


def test_offline_and_live_agree(rclpy_node: object, tmp_path: Path) -> None:
    scen = get_scenario('short')
    for attempt in range(ATTEMPTS):
        rec, complete = _run_graph(rclpy_node, tmp_path, attempt)
        if complete:
            break
    else:
        pytest.fail(f'in {ATTEMPTS} attempts the probe never matched the simulator before its '
                    'first sample (DDS discovery slower than start-up); the comparison needs '
                    'every sample from the start')
    summary = rec.summary
    estimator = summary.get('estimator') or default_estimator()
    prm = PhysicalParams(gap=scen.gap, umd_initial_position=scen.start, **scen.params)
    w = 2.0 * math.pi * scen.omega_hz

    stamps = np.array(sorted(rec.js))
    print('probe: first stamp', stamps[:3] * 1e-9, 'received', stamps.size,
          'gaps > 1 sample:', int(np.sum(np.diff(stamps) > 1.5e9 * H)))
    k_live = np.rint(stamps * 1e-9 / H).astype(int)           # sample number, t = k h
    assert stamps.size > 1000 and k_live[0] >= 1
    om_live = np.array([rec.js[s][1] for s in stamps])
    t_live = k_live * H
    sel = t_live < scen.open_loop - 0.1
    assert sel.sum() > 0.5 * (scen.open_loop / H), 'the probe received too few samples'

    th_live = np.array([rec.js[s][0] for s in stamps])
    live_sw = _identify(prm, estimator, w, scen.flips, scen.open_loop, t_live[sel],
                        th_live[sel], om_live[sel])
    print(f'live command changes took effect at {live_sw} s (nominal {[H, *scen.flips]})')

    tr = _offline(prm, estimator, list(live_sw), w, scen.open_loop, scen.prior_centre,
                  scen.gap + scen.belief_gap_error)
    j = k_live[sel] - 1                                         # offline index of t = k h
    assert np.all(np.abs(tr['t'][j] - t_live[sel]) < 1e-9)
    assert np.array_equal(tr['omega'][j], om_live[sel]), 'the measured velocities differ'
    live_true = np.array([rec.true.get(s, np.nan) for s in stamps[sel]])
    live_est = np.array([rec.est[s][1] if s in rec.est else np.nan for s in stamps[sel]])
    have_t, have_e = np.isfinite(live_true), np.isfinite(live_est)
    assert have_e.sum() > 0.5 * sel.sum()
    d_true = np.max(np.abs(tr['p_true'][j] - live_true)[have_t])
    d_est = np.max(np.abs(tr['p_est'][j] - live_est)[have_e])
    de = np.abs(tr['p_est'][j] - live_est)
    bad = np.nonzero(de > ESTIMATE_TOL)[0]
    if bad.size:
        print(f'first estimate difference at t = {t_live[sel][bad[0]]:.3f} s: {de[bad[0]]:.3g} m'
              f' (first estimate received at t = {min(rec.est) * 1e-9:.3f} s)')
        np.savez(tmp_path / 'offline_live_debug.npz', t=t_live[sel], live=live_est,
                 off=tr['p_est'][j], true=live_true)
    print(f'offline vs live over {sel.sum()} samples: max |dp_true| {d_true:.3g} m, '
          f'max |dp_est| {d_est:.3g} m')
    assert d_true <= TRUTH_TOL
    assert d_est <= ESTIMATE_TOL
