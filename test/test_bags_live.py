"""Bags with a live graph: record round trip against a subscriber-side tap, replay with /clock
into live nodes using sim time, re-estimation equal to the live run, SIGKILL then --salvage.

One 10 s recording of the real graph (rpm_sim, rpm_observer, umd_localizer) is shared by the
tests of this module. Tolerances (README, *Recording, replaying and re-estimating bags*):

* torque, re-estimated or replayed vs live: 1e-12 N*m (observed: bit-identical);
* pose, re-estimated (``--align``) vs live: 1e-9 m (bit-identical while re-estimation ran the
  numpy filter; it now runs the compiled port, umd_localizer/ekf_kernel.py, which agrees with the
  numpy filter to rounding: 5.6e-14 m max in one run);
* pose, replayed vs live: 1e-9 m when the replayed localizer starts at the live one's first
  sample, else :data:`POSE_REPLAY_TOL` (start-up state of the estimator).
"""
from __future__ import annotations

import functools
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest

from conftest import Procs, ros_env

from msg_defs.errors import BagError

from bags.mcapscan import scan_mcap
from bags.messages import stamp_ns_of
from bags.reader import open_bag
from bags.reestimate import reestimate, settings_from_file

pytestmark = pytest.mark.graph

BIN = Path(sys.executable).parent
TORQUE_TOL = 1e-12
POSE_TOL = 1e-9
#: replayed vs live pose when the two localizers did not start on the same sample (m)
POSE_REPLAY_TOL = 2e-3
#: the DOB forgets its start within 10/g = 0.2 s at g = 50 rad/s; compare after this (ns)
SETTLE_NS = 500_000_000


class Tap:
    """A subscriber on a private rclpy Context, spinning in a thread; keeps decoded values."""

    _n = 0

    def __init__(self, topics: dict[str, Any]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        Tap._n += 1
        self.node = rclpy.create_node(f'bag_test_tap_{Tap._n}', context=self.ctx)
        self.types = dict(topics)
        self.raw: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self._decoded: dict[str, list[tuple[float, Any]]] = {}
        self.lock = threading.Lock()
        # raw (no decoding in the callback) and deep, so the tap itself never drops
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                         reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in topics.items():
            self.node.create_subscription(cls, topic, self._cb(topic), qos, raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _cb(self, topic: str) -> Callable[[Any], None]:
        def cb(data: bytes) -> None:
            with self.lock:
                self.raw[topic].append((time.monotonic(), data))
        return cb

    @property
    def got(self) -> dict[str, list[tuple[float, Any]]]:
        """(receive time, decoded message) per topic, decoded on demand."""
        from rclpy.serialization import deserialize_message

        with self.lock:
            for topic, items in self.raw.items():
                done = self._decoded.setdefault(topic, [])
                done += [(t, deserialize_message(d, self.types[topic]))
                         for t, d in items[len(done):]]
            return {k: list(v) for k, v in self._decoded.items()}

    def _spin(self) -> None:
        while not self._stop:
            self.ex.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.raw[topic])

    def close(self) -> None:
        import rclpy

        self._stop = True
        self.thread.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


def _stop(p: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> int:
    if p.poll() is None:
        p.send_signal(sig)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    return p.returncode


@functools.lru_cache(maxsize=32)
def _bag_values(path: Path, topic: str) -> dict[int, Any]:
    """stamp -> decoded message (cached: a finished bag does not change; do not mutate)."""
    with open_bag(path) as b:
        t = b.topic(topic)
        if t is None:
            return {}
        return {stamp_ns_of(m): m for m in (b.decode(x) for x in b.messages([t.name]))}


def _vals(topic: str, m: Any) -> tuple[Any, ...]:
    """Comparable values of a decoded message (rclpy or rosbags object)."""
    if topic.endswith('joint_states'):
        return (tuple(m.name), tuple(m.position), tuple(m.velocity), tuple(m.effort))
    if topic.endswith('disturbance_torque'):
        return (m.header.frame_id, m.wrench.torque.x, m.wrench.force.x)
    if topic.endswith('pose_estimate'):
        q = m.pose.pose.position
        return (m.header.frame_id, q.x, q.y, q.z, tuple(float(c) for c in m.pose.covariance))
    q = m.pose.position
    o = m.pose.orientation
    return (m.header.frame_id, q.x, q.y, q.z, o.w, o.x)


LIVE_TOPICS = ('rpm/joint_states', 'rpm/disturbance_torque', 'umd/pose_estimate',
               'umd/pose_true')


@pytest.fixture(scope='module')
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """Record the real graph for 10 s; the tap listens to the same topics."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
    from sensor_msgs.msg import JointState

    d = tmp_path_factory.mktemp('live')
    procs = Procs(d)
    bag = d / 'bag'
    tap = Tap({'rpm/joint_states': JointState, 'rpm/disturbance_torque': WrenchStamped,
               'umd/pose_estimate': PoseWithCovarianceStamped, 'umd/pose_true': PoseStamped})
    try:
        rec = procs.start('umd_bag_record', str(bag), name='rec')
        obs = procs.start('rpm_observer', name='obs')
        loc = procs.start('umd_localizer', name='loc')
        # everything subscribed and the recorder matched to the estimators' publishers before
        # the first sample, so the bag can hold their whole output
        wait_until(lambda: tap.node.count_subscribers('/rpm/joint_states') >= 4
                   and tap.node.count_subscribers('/rpm/disturbance_torque') >= 3
                   and tap.node.count_subscribers('/umd/pose_estimate') >= 2, 60,
                   'recorder, observer and localizer')
        time.sleep(2.0)
        # the driver holds its first sample until all four joint-state readers have matched it
        sim = procs.start('rpm_sim', '--ros-args', '-p', 'start_subscribers:=4', name='sim')
        t_sim = time.monotonic()
        wait_until(lambda: tap.count('umd/pose_estimate') > 100, 60, 'pose estimates')
        # at least 10 s of joint states in all, 8 s of them with the estimators running
        wait_until(lambda: tap.count('umd/pose_estimate') >= 4000
                   and time.monotonic() - t_sim >= 10.0, 60, '8 s of estimates')
        _stop(sim)
        time.sleep(1.0)
        _stop(obs)
        _stop(loc)
        time.sleep(0.5)
        rc = _stop(rec, signal.SIGTERM)
        yield {'bag': bag, 'tap': tap, 'rec_rc': rc, 'rec_log': procs.log('rec'), 'dir': d}
    finally:
        procs.stop_all()
        tap.close()


def test_round_trip_every_tapped_message_is_in_the_bag(live: dict[str, Any]) -> None:
    assert live['rec_rc'] == 0, live['rec_log']
    bag: Path = live['bag']
    assert (bag / 'metadata.yaml').exists()
    tap: Tap = live['tap']
    for topic in LIVE_TOPICS:
        tapped = {stamp_ns_of(m): m for _, m in tap.got[topic]}
        stored = _bag_values(bag, topic)
        assert len(stored) > 1000, topic
        lo = max(min(tapped), min(stored))
        hi = min(max(tapped), max(stored))
        t_in = {s for s in tapped if lo <= s <= hi}
        b_in = {s for s in stored if lo <= s <= hi}
        assert t_in == b_in, (f'{topic}: {len(t_in - b_in)} tapped messages missing from the '
                              f'bag, {len(b_in - t_in)} extra')
        assert len(t_in) >= 0.9 * len(tapped), f'{topic}: common window too short'
        for s in t_in:
            assert _vals(topic, tapped[s]) == _vals(topic, stored[s]), (topic, s)
    js = _bag_values(bag, 'rpm/joint_states')
    print(f"\nrecorded {len(js)} joint states; tap {tap.count('rpm/joint_states')}")


def test_bag_readable_by_independent_reader(live: dict[str, Any]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag: Path = live['bag']
    ours = {t: _bag_values(bag, t) for t in LIVE_TOPICS}
    counts = dict.fromkeys(LIVE_TOPICS, 0)
    with next(bag.glob('*.mcap')).open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, channel, _msg, ros in reader.iter_decoded_messages(
                topics=['/' + t for t in LIVE_TOPICS]):
            topic = channel.topic.lstrip('/')
            assert 'offered_qos_profiles' in channel.metadata
            assert _vals(topic, ros) == _vals(topic, ours[topic][stamp_ns_of(ros)])
            counts[topic] += 1
    assert counts == {t: len(v) for t, v in ours.items()}


def test_reestimate_reproduces_the_live_run(live: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / 're'
    r = subprocess.run([str(BIN / 'umd_reestimate'), str(live['bag']), '--out', str(out),
                        '--align', '--json'], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    vs = s['vs_recorded']
    print(f"\nreestimate --align vs live: {json.dumps(vs)}; {s['warnings']}; "
          f"speed {s['timing']['speed_x_total']:.1f}x")
    assert vs['torque']['matched'] == vs['torque']['recorded']
    assert vs['pose']['matched'] == vs['pose']['recorded']
    assert 'error_vs_true' in s and s['error_vs_true']['matched'] > 1000
    live_tq = {k: m.wrench.torque.x for k, m in
               _bag_values(live['bag'], 'rpm/disturbance_torque').items()}
    new_tq = {k: m.wrench.torque.x for k, m in _bag_values(out, 'rpm/disturbance_torque').items()}
    settled = min(live_tq) + SETTLE_NS
    assert max(abs(new_tq[k] - v) for k, v in live_tq.items() if k >= settled) <= TORQUE_TOL
    tol = POSE_TOL if not any('localizer ran before' in w for w in s['warnings']) \
        else POSE_REPLAY_TOL
    assert vs['pose']['max_diff_m'] <= tol
    with open_bag(out) as b:
        assert b.topic('/original/umd/pose_estimate').count == vs['pose']['recorded']
        assert b.topic('/umd/pose_estimate').count == s['estimates']
    # without --align every sample is used from the bag's start: same torques once settled
    s2 = reestimate(live['bag'], None, settings=settings_from_file(None))
    print(f"reestimate (all samples) vs live: {json.dumps(s2['vs_recorded'])}")
    assert s2['accepted'] >= vs['torque']['recorded']


def test_replay_with_clock_into_live_nodes(live: dict[str, Any], tmp_path: Path) -> None:
    from geometry_msgs.msg import WrenchStamped

    bag: Path = live['bag']
    js = _bag_values(bag, 'rpm/joint_states')
    live_tq = {s: m.wrench.torque.x for s, m in _bag_values(bag, 'rpm/disturbance_torque').items()}
    live_p = {s: m.pose.pose.position.y for s, m in _bag_values(bag, 'umd/pose_estimate').items()}
    first = min(live_tq)
    with open_bag(bag) as b:
        log_of = {stamp_ns_of(b.decode(m)): m.log_ns for m in b.messages(['/rpm/joint_states'])}
        offset = (log_of[first] - b.start_ns) * 1e-9 - 1e-7
    procs = Procs(tmp_path)
    out = tmp_path / 'replayed'
    probe = Tap({'rpm/disturbance_torque': WrenchStamped})
    try:
        rec = procs.start('umd_bag_record', str(out), '--topics', 'rpm/disturbance_torque',
                          'umd/pose_estimate', name='rec')
        sim_time = ['--ros-args', '-p', 'use_sim_time:=true']
        procs.start('rpm_observer', *sim_time, name='obs')
        procs.start('umd_localizer', *sim_time, name='loc')
        wait_until(lambda: probe.node.count_subscribers('/rpm/disturbance_torque') >= 3
                   and probe.node.count_publishers('/rpm/disturbance_torque') >= 1
                   and probe.node.count_subscribers('/umd/pose_estimate') >= 1, 60,
                   'observer, localizer and recorder')
        time.sleep(2.0)
        play = subprocess.run(
            [str(BIN / 'umd_bag_play'), str(bag), '--clock', '--topics', 'rpm/joint_states',
             '--min-subscribers', '2', '--wait-timeout', '60', '--start-offset', f'{offset:.9f}'],
            env=ros_env(), capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stderr
        assert 'fewer than' not in play.stderr, play.stderr
        n_played = sum(1 for s in js if s >= first)
        wait_until(lambda: probe.count('rpm/disturbance_torque') >= n_played, 20,
                   'all replayed torques')
        time.sleep(1.0)
        for name in ('obs', 'loc'):
            procs.stop(dict(procs.procs)[name])
        assert _stop(rec) == 0
    finally:
        procs.stop_all()
        probe.close()
    rep_tq = {s: m.wrench.torque.x for s, m in _bag_values(out, 'rpm/disturbance_torque').items()}
    rep_p = {s: m.pose.pose.position.y for s, m in _bag_values(out, 'umd/pose_estimate').items()}
    # every replayed sample produced a torque: nothing lost at the start
    assert sorted(rep_tq) == sorted(s for s in js if s >= first)
    d_tq = max(abs(rep_tq[s] - live_tq[s]) for s in live_tq)
    common = sorted(set(rep_p) & set(live_p))
    d_p = max(abs(rep_p[s] - live_p[s]) for s in common)
    print(f'\nreplay: {len(rep_tq)} torques (max diff {d_tq:.3g} N*m), {len(rep_p)} poses vs '
          f'{len(live_p)} live (max diff {d_p:.3g} m); '
          f'{play.stderr.strip().splitlines()[-1]}')
    settled = first + SETTLE_NS
    assert max(abs(rep_tq[s] - v) for s, v in live_tq.items() if s >= settled) <= TORQUE_TOL
    assert len(common) >= 0.95 * len(live_p)
    assert d_p <= POSE_REPLAY_TOL
    # exact check of the replay path itself: the offline cores fed the replayed localizer's
    # inputs (its estimate stamps, the replayed torques) give the replayed estimates
    from bags.reestimate import read_joint_states, run_cores

    with open_bag(bag) as b:
        log, st, th, w, tau, names = read_joint_states(b, '/rpm/joint_states')
    e = run_cores(st, th, w, tau, names, settings_from_file(None), log,
                  observer_start_ns=first,
                  localizer_inputs={s: rep_tq.get(s, np.nan) for s in rep_p})
    off = {int(a): float(p[1]) for a, p, ok in zip(e.stamps, e.p, e.published) if ok}
    assert max(abs(off[s] - rep_p[s]) for s in rep_p) <= POSE_TOL
    assert max(abs(float(t) - rep_tq[int(a)]) for a, t in zip(e.stamps, e.torque)) <= TORQUE_TOL


def test_sigkill_then_salvage_loses_at_most_one_second(tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState

    procs = Procs(tmp_path)
    bag = tmp_path / 'killed'
    tap = Tap({'rpm/joint_states': JointState})
    try:
        rec = procs.start('umd_bag_record', str(bag), '--topics', 'rpm/joint_states',
                          name='rec')
        wait_until(lambda: tap.node.count_subscribers('/rpm/joint_states') >= 2, 60,
                   'the recorder subscription')
        pub = procs.start(sys.executable, str(Path(__file__).parent / 'fakes' / 'testpub.py'), '--rate', '500',
                          '--count', '3000', '--subscribers', '2', '--wait', '60',
                          '--wait-for-node', 'umd_bag_recorder', name='pub')
        wait_until(lambda: tap.count('rpm/joint_states') >= 1500, 60, '3 s of samples')
        rec.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        rec.wait(10)
        at_kill = max(stamp_ns_of(m) for t, m in tap.got['rpm/joint_states'] if t <= t_kill)
        pub.wait(60)
    finally:
        procs.stop_all()
        tap.close()
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagError) as ei:
        open_bag(bag)
    assert '--salvage' in str(ei.value) and str(bag) in str(ei.value)
    with open_bag(bag, salvage=True) as b:
        assert b.salvage is not None and b.salvage.chunks_ok >= 4
        stamps = [stamp_ns_of(b.decode(m)) for m in b.messages()]
    t0 = 1000 * 10**9
    assert b.salvage.chunks_bad == 0, b.salvage.problems
    assert stamps[0] == t0, (f'first salvaged sample is #{(stamps[0] - t0) // 2_000_000}; '
                             f'{b.salvage.summary()}; {b.salvage.problems}')
    assert stamps == [t0 + k * 2_000_000 for k in range(len(stamps))]   # complete prefix
    lost = (at_kill - stamps[-1]) * 1e-9
    print(f'\nSIGKILL: salvaged {len(stamps)} of the {(at_kill - t0) // 2_000_000 + 1} samples '
          f'published before the kill; lost the last {lost:.3f} s; {b.salvage.summary()}')
    assert 0 <= lost <= 1.0
    assert scan_mcap(next(bag.glob('*.mcap'))).chunks_ok == b.salvage.chunks_ok


def test_player_rate_remap_and_clock_before_every_message(tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from bags.messages import joint_state_cdr
    from bags.writer import BagWriter

    bag = tmp_path / 'small'
    n = 400
    with BagWriter(bag) as w:
        h = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(n):
            st = 5 * 10**9 + k * 2_000_000
            w.write(h, st + 777, joint_state_cdr(w.typestore, st, 0.01 * k, 1.0, 0.0))
    tap = Tap({'/replayed/joint_states': JointState, '/clock': Clock})
    try:
        r = subprocess.run([str(BIN / 'umd_bag_play'), str(bag), '--rate', '2', '--clock',
                            '--remap', 'rpm/joint_states:=/replayed/joint_states',
                            '--wait-timeout', '60'], env=ros_env(), capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        wait_until(lambda: tap.count('/replayed/joint_states') >= n, 20, 'all messages')
        got = tap.got
    finally:
        tap.close()
    stamps = [stamp_ns_of(m) for _, m in got['/replayed/joint_states']]
    assert stamps == [5 * 10**9 + k * 2_000_000 for k in range(n)]
    clocks = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in got['/clock']]
    assert sorted(clocks) == [s + 777 for s in stamps]   # one /clock per message, its log time
