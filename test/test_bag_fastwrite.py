"""The bag writer's fast path and the vectorised encoders against rosbags and the typestore.

``BagWriter`` appends MCAP message records and closes chunks itself instead of through rosbags'
per-record ``McapWriter.write``; these tests require byte-identical files (rosbags' path is
forced with ``fast_path=False``), and that ``FastEncoders.*_many`` equal the typestore's CDR.
(No rclpy in the code under test.)
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from numpy.testing import assert_array_equal

from bags.mcapscan import scan_mcap
from bags.messages import (UNKNOWN_ORIENTATION_VARIANCE, FastEncoders, joint_state_cdr,
                           pose_estimate_cdr, torque_cdr)
from bags.reader import jazzy_typestore, open_bag
from bags.writer import BagWriter, make_qos

pytestmark = pytest.mark.unit

T0 = 1_700_000_000_000_000_000
H = 2_000_000  # 500 Hz


def _records(ts: Any) -> list[tuple[int, int, Any]]:
    """(topic index, log time ns, data) of ~3.7 MB over three topics of different sizes, with
    log times that are not monotonic (chunk and bag start/end must be true minima/maxima),
    one bytearray and one memoryview (the latter goes through rosbags even on the fast path)."""
    out: list[tuple[int, int, Any]] = []
    for k in range(12000):
        t = T0 + k * H - (k % 5) * 3 * H           # steps back now and then
        out.append((0, t, joint_state_cdr(ts, t, 0.01 * k, 4.0, 1e-3 * math.sin(k))))
        if k % 2 == 0:
            out.append((1, t + 7, torque_cdr(ts, t, 1e-4 * k)))
        if k % 3 == 0:
            out.append((2, t + 11, pose_estimate_cdr(ts, t, [k, 0.5, -1.0],
                                                     np.full((3, 3), 1e-6 * k))))
    out[100] = (out[100][0], out[100][1], bytearray(out[100][2]))
    out[200] = (out[200][0], out[200][1], memoryview(out[200][2]))
    return out


def _write_bag(path: Path, *, fast: bool, many: bool, compress: bool) -> BagWriter:
    with BagWriter(path, chunk_seconds=0.0, compress=compress, fast_path=fast) as w:
        assert (w._fast is not None) == fast         # the path under test is really taken
        hs = [w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState', qos=[make_qos()]),
              w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped',
                          qos=[make_qos()]),
              w.add_topic('/umd/pose_estimate', 'geometry_msgs/msg/PoseWithCovarianceStamped',
                          qos=[make_qos(reliable=False)])]
        w._w.set_custom_data('test', 'fastwrite')
        recs = _records(w.typestore)
        i = 0
        # uneven batches, a time-bounded flush in between (a chunk closed by flush(), not by
        # size) and a single-handle batch
        for size in (1, 2, 997, 5000, 1):
            part = recs[i:i + size]
            if many:
                w.write_many([hs[c] for c, _, _ in part], [t for _, t, _ in part],
                             [d for _, _, d in part])
            else:
                for c, t, d in part:
                    w.write(hs[c], t, d)
            i += size
        w.flush()
        single = [r for r in recs[i:i + 3000] if r[0] == 0]
        rest = [r for r in recs[i:i + 3000] if r[0] != 0] + recs[i + 3000:]
        if many:
            w.write_many(hs[0], [t for _, t, _ in single], [d for _, _, d in single])
        else:
            for _, t, d in single:
                w.write(hs[0], t, d)
        for c, t, d in rest:
            w.write(hs[c], t, d)
    return w


@pytest.mark.parametrize('compress', [False, True])
@pytest.mark.parametrize('many', [False, True])
def test_fast_path_writes_the_bytes_rosbags_writes(tmp_path: Path, compress: bool,
                                                   many: bool) -> None:
    ref = tmp_path / 'rosbags' / 'bag'           # the same bag name: the files can be equal
    new = tmp_path / 'fast' / 'bag'
    ref.parent.mkdir()
    new.parent.mkdir()
    w_ref = _write_bag(ref, fast=False, many=False, compress=compress)
    w_new = _write_bag(new, fast=True, many=many, compress=compress)
    assert w_new.counts == w_ref.counts and w_new.message_count == len(_records(w_ref.typestore))
    scan = scan_mcap(ref / 'bag.mcap')
    assert scan.chunks_ok >= 4 and not scan.problems      # several chunks
    a, b = (ref / 'bag.mcap').read_bytes(), (new / 'bag.mcap').read_bytes()
    if a != b:
        at = next(i for i in range(min(len(a), len(b))) if a[i] != b[i])
        pytest.fail(f'the .mcap files differ from byte {at} on (sizes {len(a)}, {len(b)})')
    # metadata.yaml holds nothing wall-clock dependent (times come from the messages), so
    # it must be equal as a whole
    assert yaml.safe_load((new / 'metadata.yaml').read_text()) == yaml.safe_load(
        (ref / 'metadata.yaml').read_text())
    with open_bag(new) as bag:
        got = [(m.topic, m.log_ns, m.data) for m in bag.messages()]
    assert len(got) == w_ref.message_count
    assert sorted(t for _, t, _ in got) == [t for _, t, _ in got]


def test_fast_path_keeps_rosbags_errors(tmp_path: Path) -> None:
    from rosbags.rosbag2 import WriterError

    with BagWriter(tmp_path / 'other') as other:
        foreign = other.add_topic('/x', 'geometry_msgs/msg/WrenchStamped')
    with BagWriter(tmp_path / 'bag') as w:
        assert w._fast is not None
        h = w.add_topic('/x', 'geometry_msgs/msg/WrenchStamped')
        data = torque_cdr(w.typestore, T0, 1.0)
        with pytest.raises(WriterError):
            w.write(foreign, T0, data)               # a handle of another writer
        with pytest.raises(WriterError):
            w.write_many([h, foreign], [T0, T0], [data, data])
        assert w.counts == {'/x': 1}                 # the good record before the foreign one
        with pytest.raises(ValueError, match='equal numbers'):
            w.write_many(h, [T0], [data, data])
    with pytest.raises(WriterError):
        w.write(h, T0, data)                         # closed
    w = BagWriter(tmp_path / 'negative')
    h = w.add_topic('/x', 'geometry_msgs/msg/WrenchStamped')
    with pytest.raises(OverflowError):               # rosbags cannot store negative times
        w.write(h, -1, data)
    w.abort()


def test_reestimate_output_equal_with_and_without_fast_path(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    import bags.reestimate as re_mod

    src = tmp_path / 'in'
    with BagWriter(src, chunk_seconds=0.0, fast_path=False) as w:
        ts = w.typestore
        hj = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState', qos=[make_qos()])
        ht = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped',
                         qos=[make_qos()])
        for k in range(4000):
            st = T0 + k * H + (40 * H if k >= 2500 else 0)        # one gap
            w.write(hj, st + 1000, joint_state_cdr(ts, st, 4 * math.pi * k * H * 1e-9,
                                                   4 * math.pi, 2e-3 + 1e-4 * math.sin(k)))
            if k % 2:
                w.write(ht, st + 1500, torque_cdr(ts, st, 1e-3))
    settings = re_mod.settings_from_file(None, 'thesis')
    fast = tmp_path / 'fast' / 'out'
    re_mod.reestimate(src, fast, settings=settings)
    monkeypatch.setattr(re_mod, 'BagWriter', functools.partial(BagWriter, fast_path=False))
    ref = tmp_path / 'ref' / 'out'
    s = re_mod.reestimate(src, ref, settings=settings)
    assert s['estimates'] > 1000
    assert (fast / 'out.mcap').read_bytes() == (ref / 'out.mcap').read_bytes()
    assert (fast / 'metadata.yaml').read_text() == (ref / 'metadata.yaml').read_text()


def _cov6(buf: bytes, ts: Any) -> np.ndarray:
    msg = ts.deserialize_cdr(buf, 'geometry_msgs/msg/PoseWithCovarianceStamped')
    return np.asarray(msg.pose.covariance).reshape(6, 6)


def test_vectorised_encoders_equal_the_typestore() -> None:
    ts = jazzy_typestore()
    enc = FastEncoders(ts)
    rng = np.random.default_rng(11)
    stamps = np.array([0, -5, 1, 999_999_999, 1_000_000_000, T0, (2**31 - 1) * 10**9 + 7,
                       *rng.integers(0, 2**60, 9)], dtype=np.int64)
    k = stamps.size
    tq = rng.normal(size=k)
    tq[1], tq[2], tq[3] = math.nan, -0.0, math.inf
    p = rng.normal(size=(k, 3))
    cov = rng.normal(size=(k, 3, 3))
    cov[4, 2, 1] = math.nan
    want_t = [torque_cdr(ts, int(s), float(x)) for s, x in zip(stamps, tq)]
    assert enc.torque_many(stamps, tq) == want_t
    assert [enc.torque(int(s), float(x)) for s, x in zip(stamps, tq)] == want_t
    want_p = [pose_estimate_cdr(ts, int(s), pi, ci) for s, pi, ci in zip(stamps, p, cov)]
    assert enc.pose_many(stamps, p, cov) == want_p
    assert [enc.pose(int(s), pi, ci) for s, pi, ci in zip(stamps, p, cov)] == want_p
    assert enc.pose_many(stamps, p, None) == [pose_estimate_cdr(ts, int(s), pi, None)
                                              for s, pi in zip(stamps, p)]
    # lists, a float32 covariance and Python ints take the same bytes
    assert enc.pose_many(stamps.tolist(), p.tolist(), cov.astype(np.float32)) == [
        pose_estimate_cdr(ts, int(s), pi, ci) for s, pi, ci in
        zip(stamps, p, cov.astype(np.float32))]
    assert enc.torque_many([], []) == [] and enc.pose_many([], np.zeros((0, 3)), None) == []
    # covariance layout: the 3x3 block row-major in the upper left, the orientation
    # variances on the diagonal, zeros elsewhere
    c = np.arange(1.0, 10.0).reshape(3, 3)
    for buf in (enc.pose_many([T0], [[1.0, 2.0, 3.0]], [c])[0], enc.pose(T0, [1, 2, 3], c)):
        c6 = _cov6(buf, ts)
        assert_array_equal(c6[:3, :3], c)
        assert_array_equal(np.diag(c6)[3:], [UNKNOWN_ORIENTATION_VARIANCE] * 3)
        assert_array_equal(c6[:3, 3:], 0.0)
        assert_array_equal(c6[3:, :3], 0.0)
        assert np.count_nonzero(c6[3:, 3:] - np.diag(np.diag(c6)[3:])) == 0


def test_vectorised_encoders_fall_back_where_only_the_scalar_path_is_exact() -> None:
    ts = jazzy_typestore()
    enc = FastEncoders(ts)
    # float stamps (int() truncation) take the scalar path and give its bytes
    assert enc.torque_many([T0 + 0.0, 1.5e9], [1.0, 2.0]) == [
        torque_cdr(ts, int(T0 + 0.0), 1.0), torque_cdr(ts, 1_500_000_000, 2.0)]
    # seconds beyond int32: the scalar path raises, and so must the vectorised one
    with pytest.raises(Exception):  # noqa: B017 - struct.error, as torque_cdr's own packing
        enc.torque_many([2**31 * 10**9], [1.0])
    with pytest.raises(Exception):  # noqa: B017
        enc.pose_many([2**31 * 10**9], [[0.0, 0.0, 0.0]], None)
    # runs of different lengths are an error, not silently cut short
    with pytest.raises(ValueError):
        enc.torque_many([T0, T0 + H, T0 + 2 * H], [1.0, 2.0])
    with pytest.raises(ValueError):
        enc.pose_many([T0, T0 + H], np.zeros((2, 3)), np.zeros((3, 3, 3)))


@pytest.mark.parametrize('variant', ['plain', 'drop_original', 'align'])
def test_bulk_output_equals_the_message_loop(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             variant: str) -> None:
    """umd_reestimate's chunk-by-chunk writer (_write_bulk) writes the bytes of the
    message-by-message loop, on a multi-chunk bag like a recorded graph (5 topics, a refused
    sample), with dropped originals, and with --align (unpublished estimates)."""
    import bags.reestimate as re_mod
    from fakes.synthetic_bag import synthetic_bag as _synthetic_bag

    src = tmp_path / 'in'
    _synthetic_bag(tmp_path / 'full', 12.0, graph=True)
    # the live localizer started 2 s late: its first 1000 estimates are not in the bag
    with open_bag(tmp_path / 'full') as b, BagWriter(src, chunk_seconds=0.0) as w:
        hs = {t.name: w.add_topic(t.name, t.msgtype, qos=t.qos) for t in b.topics.values()}
        seen = 0
        for m in b.messages():
            if m.topic == '/umd/pose_estimate':
                seen += 1
                if seen <= 1000:
                    continue
            w.write(hs[m.topic], m.log_ns, m.data)
    used: list[bool] = []
    real = re_mod._write_bulk

    def spy(*a: Any, **kw: Any) -> bool:
        used.append(real(*a, **kw))
        return used[-1]

    kw = {'drop_original': variant == 'drop_original', 'align': variant == 'align'}
    settings = re_mod.settings_from_file(None, 'ekf')
    monkeypatch.setattr(re_mod, '_write_bulk', spy)
    fast = tmp_path / 'fast' / 'out'
    s1 = re_mod.reestimate(src, fast, settings=settings, **kw)
    monkeypatch.setattr(re_mod, '_write_bulk', lambda *a, **k: False)
    ref = tmp_path / 'ref' / 'out'
    s2 = re_mod.reestimate(src, ref, settings=settings, **kw)
    assert used == [True]
    with open_bag(src) as b:
        assert len(b._fast_plan()[0]) >= 4                        # type: ignore[index]
    assert s1['rejected'] == s2['rejected'] == {'stamp': 1}
    if variant == 'align':
        assert s1['estimates'] < s1['accepted']                   # some not published
    assert (fast / 'out.mcap').read_bytes() == (ref / 'out.mcap').read_bytes()
    assert (fast / 'metadata.yaml').read_text() == (ref / 'metadata.yaml').read_text()
