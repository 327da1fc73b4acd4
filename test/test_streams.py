"""The stream cores: each per-sample rule once, and the vectorised paths equal to the
message-by-message ones the nodes use."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from msg_defs.validate import GAP_PERIODS, check_joint_state, missing_time
from msg_defs.liveness import Liveness
from rpm_observer.dob import DobConfig
from rpm_observer.stream import ObserverStream
from umd_localizer.settings import LocalizerSettings
from umd_localizer.stream import PAIR_BUFFER, LocalizerStream, publishable

pytestmark = pytest.mark.unit

T0 = 1_700_000_000_000_000_000
H = 2_000_000  # 500 Hz


def _bad_recording(rng: np.random.Generator, n: int = 400
                   ) -> tuple[list[int], list[float], list[float], list[float],
                              list[list[str]]]:
    st = (T0 + np.cumsum(rng.choice([1, 1, 1, 1, 2, 5], size=n)) * H).tolist()
    th = np.cumsum(rng.normal(0.05, 0.01, size=n)).tolist()
    w = rng.normal(25.0, 1.0, size=n).tolist()
    tau = (1e-3 * rng.normal(size=n)).tolist()
    names = [['rpm_joint'] for _ in range(n)]
    for i in rng.integers(0, n, size=int(rng.integers(0, 25))).tolist():
        what = int(rng.integers(0, 7))
        if what == 0:
            th[i] = math.nan
        elif what == 1:
            w[i] = 2e4
        elif what == 2:
            tau[i] = -500.0
        elif what == 3:
            names[i] = ['other']
        elif what == 4:
            st[i] = st[max(i - 1, 0)]                  # repeated stamp
        elif what == 5:
            st[i] = st[max(i - 30, 0)] - H             # out of order, far back
        else:
            st[i] = T0 - 10 * H                        # before everything
    return st, th, w, tau, names


def _one_by_one(stream: ObserverStream, st: list[int], th: list[float], w: list[float],
                tau: list[float], names: list[list[str]] | None, start: int | None
                ) -> tuple[list[int], list[float], list[int], dict[str, int]]:
    """The node's path: push() per message; a node started at ``start`` skips what came
    before (those samples still count their refusals, as the batch path documents)."""
    acc: list[int] = []
    tq: list[float] = []
    restarts: list[int] = []
    rejected: dict[str, int] = {}
    for i in range(len(st)):
        fields = dict(stamp_ns=st[i], names=['rpm_joint'] if names is None else names[i],
                      position=[th[i]], velocity=[w[i]], effort=[tau[i]])
        if start is not None and st[i] < start:
            r = check_joint_state(**fields, last_stamp_ns=stream.last_stamp)
            if isinstance(r, str):
                rejected[r.split(' ')[0]] = rejected.get(r.split(' ')[0], 0) + 1
            continue
        out = stream.push(**fields)
        if isinstance(out, str):
            rejected[out.split(' ')[0]] = rejected.get(out.split(' ')[0], 0) + 1
            continue
        if out.gap or not acc:
            restarts.append(len(acc))
        acc.append(i)
        tq.append(out.torque)
    return acc, tq, restarts, rejected


def test_observer_run_equals_push_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    cfg = DobConfig.from_params(PhysicalParams())
    kinds = 0
    for trial in range(30):
        st, th, w, tau, names = _bad_recording(rng)
        nm: list[list[str]] | None = None if trial % 5 == 4 else names
        start = [None, T0 + 100 * H, st[len(st) // 2]][trial % 3]
        got = ObserverStream(cfg).run(st, th, w, tau, nm, start_ns=start)
        ref = _one_by_one(ObserverStream(cfg), st, th, w, tau, nm, start)
        assert got.accepted.tolist() == ref[0]
        assert np.array_equal(got.torque, np.array(ref[1]))          # bit for bit
        assert got.restarts == ref[2]
        assert got.rejected == ref[3]
        kinds |= 1 if ref[3] else 0
        kinds |= 2 if len(ref[2]) > 3 else 0
        kinds |= 4 if 'stamp' in ref[3] and len(ref[3]) >= 3 else 0
    assert kinds == 7          # refusals, DOB restarts and several reasons were exercised


def test_gap_rule_is_one_rule() -> None:
    h = 0.002
    assert missing_time(GAP_PERIODS * h, h) == 0.0            # exactly 3 periods: no gap
    assert missing_time(GAP_PERIODS * h * 1.01, h) == pytest.approx(GAP_PERIODS * h * 1.01 - h)
    steps = np.array([h, 2 * h, 3 * h, 3.5 * h, 10 * h])
    assert np.array_equal(missing_time(steps, h),
                          np.array([missing_time(float(x), h) for x in steps]))


def _localizer(name: str = 'ekf', **values: object) -> LocalizerStream:
    s = LocalizerSettings.from_values({'estimator': name, **values})
    return LocalizerStream(s.build(), sample_rate=s.params.sample_rate)


def _clean_recording(n: int = 1500, gap_at: int = 700) -> tuple[np.ndarray, ...]:
    k = np.arange(n)
    st = T0 + k * H
    st[gap_at:] += 20 * H                                         # one data gap
    th = 4 * np.pi * k / 500.0
    w = np.full(n, 4 * np.pi)
    tau = 1e-3 * np.sin(2 * th + 0.3) + 2e-5
    return st, th, w, tau


@pytest.mark.parametrize('name', ['ekf', 'thesis'])
def test_localizer_run_equals_message_by_message(name: str) -> None:
    """Pairing in either arrival order, one data gap, warm-up: the same estimates."""
    st, th, w, tau = _clean_recording()
    batch = _localizer(name)
    out, fed, gap_s, failed = batch.run(st, th, w, tau)
    assert failed == 0 and fed.tolist() == list(range(st.size))
    assert np.count_nonzero(gap_s) == 1 and batch.gaps == 1
    live = _localizer(name)
    got_p, got_pub = [], []
    for i in range(st.size):     # torques first for odd samples, joints first for even ones
        js = dict(stamp_ns=int(st[i]), names=['rpm_joint'], position=[float(th[i])],
                  velocity=[float(w[i])], effort=[0.0])
        if i % 2:
            assert live.push_torque(int(st[i]), float(tau[i])) is None
            r = live.push_joint(**js)
        else:
            assert live.push_joint(**js) is None
            r = live.push_torque(int(st[i]), float(tau[i]))
        assert r is not None and not isinstance(r, str)
        got_pub.append(r.p is not None)
        got_p.append(r.p if r.p is not None else np.full(3, np.nan))
    pub = publishable(out)
    assert got_pub == pub.tolist()
    # run() takes the compiled whole-sequence kernel, a line-by-line port of update(): equal
    # to ~1e-10 m (test_ekf_kernel), not bit for bit
    assert np.max(np.abs(np.array(got_p)[pub] - out.p[pub])) < 1e-8
    assert live.gaps == 1 and live.unmatched == 0


def test_localizer_stream_refuses_and_bounds() -> None:
    live = _localizer('thesis')
    assert 'not finite' in live.push_torque(T0, math.nan)
    assert live.push_torque(T0, 1e-3) is None
    assert 'not newer' in live.push_torque(T0, 1e-3)
    r = live.push_joint(stamp_ns=T0 - H, names=['x'], position=[0.0], velocity=[0.0],
                        effort=[0.0])
    assert isinstance(r, str) and 'joint' in r
    for k in range(1, PAIR_BUFFER + 10):                        # torques that never pair
        live.push_torque(T0 + k * H, 1e-3)
    assert live.unmatched == 10       # T0 and the 509 after it: the 10 oldest were dropped


def test_liveness() -> None:
    lv = Liveness(0.15, 0.0)
    assert not lv.check(0.1) and lv.check(0.2) and lv.stalled and not lv.check(0.3)
    assert lv.mark(0.31) and not lv.stalled and not lv.mark(0.32)
    for k in range(100):
        lv.mark(0.4 + k * 0.01)
    assert lv.update_rate(1.4) == pytest.approx(102 / 1.4, rel=1e-9)


def test_control_stream_stops_on_staleness_stall_and_stepout() -> None:
    from umd_controller.registry import make_controller
    from umd_controller.stream import ControlStream, StreamConfig
    from msg_defs.topics import EstimateState

    def stream() -> ControlStream:
        ctl = make_controller('safe', 1, params=PhysicalParams())
        return ControlStream(ctl, StreamConfig(max_accel=50.0), sample_rate=500.0, now=0.0)

    cov = np.diag([1e-12, 1e-8, 1e-12])
    p = np.array([0.0, 0.0, -0.12])
    for fault in ('stale', 'stall', 'stepout'):
        s = stream()
        assert s.set_goal(np.array([0.0, 0.05, -0.12])) == (True, None)
        assert 'outside the workspace' in s.set_goal(np.array([0.0, 0.5, -0.12]))[1]
        t, u = 0.0, None
        for k in range(1, 400):
            t = k * 0.01
            u, reason, _ = s.on_estimate(1_000_000 * k, p, cov, t)
            assert reason is None
        assert u is not None and u > 1.0
        if fault == 'stall':
            assert s.set_state(int(EstimateState.STALLED), t)
        elif fault == 'stepout':
            assert s.set_state(int(EstimateState.STEPPED_OUT), t)
        cmds = [s.tick(t + 0.3 + 0.02 * i)[0] for i in range(200)]
        assert cmds[-1] == 0.0 and all(c is not None for c in cmds)
        assert all(abs(b) <= abs(a) for a, b in zip(cmds, cmds[1:]))     # a ramp down
        assert s.stale == (fault != 'stepout')
        lvl, msg, vals = s.status()
        assert lvl == 1 and vals['localizer_coupled'] is (fault == 'stale')


def test_repeated_events_are_reported_at_most_once_a_period_and_none_is_lost() -> None:
    """A burst of data gaps or rejections gives one report per period; each report counts the
    events since the previous one, so the reports add up to every event."""
    from msg_defs.liveness import Throttle
    from msg_defs.validate import RejectionCounter
    th = Throttle(1.0)
    times = np.arange(0.0, 3.5, 0.002)           # 1750 events at 500 Hz
    reports = [(t, n) for t in times if (n := th.due(float(t))) is not None]
    assert [t for t, _ in reports] == [0.0, 1.0, 2.0, 3.0]
    assert reports[0][1] == 1 and sum(n for _, n in reports) == np.count_nonzero(times <= 3.0)
    rc = RejectionCounter(period_s=2.0)
    lines = [rc.reject('non-finite effort', float(t)) for t in times]
    said = [s for s in lines if s is not None]
    assert len(said) == 2 and rc.total == times.size
    assert said[1].startswith('rejected 1000 sample(s) since last report (1001 total)')
