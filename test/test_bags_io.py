"""Bags without ROS: writer/reader round trip, independent reader, damaged bags, --salvage,
contract checks, offline re-estimation against the pipeline. (No rclpy in the code under test.)
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from msg_defs.errors import BagError
from msg_defs.params import PhysicalParams

from bags import info as bag_info
from bags.mcapscan import scan_mcap
from bags.messages import joint_state_cdr, pose_estimate_cdr, stamp_ns_of, torque_cdr
from bags.reader import check_contract, contract_topics, open_bag, require_topic
from bags.reestimate import reestimate, run_cores, settings_from_file
from bags.writer import BagWriter, make_qos

pytestmark = pytest.mark.unit

BIN = Path(sys.executable).parent
T0 = 1_700_000_000_000_000_000
H = 2_000_000  # 500 Hz


def _signal(k: int) -> tuple[float, float, float]:
    t = k * H * 1e-9
    return 4.0 * t + 0.2 * math.sin(5 * t), 4.0 + math.cos(5 * t), 1e-3 * math.sin(2 * t)


def write_synthetic(path: Path, n: int = 1000, *, flush_every: int = 100, compress: bool = False,
                    topic: str = '/rpm/joint_states', extra: bool = True) -> list[int]:
    """A bag of n joint states (+ torques) with a chunk every ``flush_every``; returns the
    number of messages in each chunk, in order."""
    chunks = []
    with BagWriter(path, chunk_seconds=0.0, compress=compress) as w:
        ts = w.typestore
        hj = w.add_topic(topic, 'sensor_msgs/msg/JointState', qos=[make_qos()])
        ht = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped',
                         qos=[make_qos()]) if extra else None
        in_chunk = 0
        for k in range(n):
            st = T0 + k * H
            w.write(hj, st, joint_state_cdr(ts, st, *_signal(k)))
            in_chunk += 1
            if ht is not None:
                w.write(ht, st, torque_cdr(ts, st, 1e-4 * k))
                in_chunk += 1
            if (k + 1) % flush_every == 0:
                w.flush()
                chunks.append(in_chunk)
                in_chunk = 0
        if in_chunk:
            chunks.append(in_chunk)
    return chunks


def test_round_trip_decoded_values_and_metadata(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    write_synthetic(bag, 300)
    meta = (bag / 'metadata.yaml').read_text()
    import yaml

    doc = yaml.safe_load(meta)['rosbag2_bagfile_information']
    assert doc['version'] == 9
    assert doc['storage_identifier'] == 'mcap'
    tm = {t['topic_metadata']['name']: t for t in doc['topics_with_message_count']}
    assert tm['/rpm/joint_states']['message_count'] == 300
    qos = tm['/rpm/joint_states']['topic_metadata']['offered_qos_profiles']
    assert qos[0]['reliability'] == 'reliable' and qos[0]['depth'] == 100
    assert tm['/rpm/joint_states']['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    with open_bag(bag) as b:
        assert b.message_count == 600
        assert b.salvage is None
        assert 'float64[] position' in b.topics['/rpm/joint_states'].msgdef
        got = [b.decode(m) for m in b.messages(['/rpm/joint_states'])]
    for k, msg in enumerate(got):
        th, w, tau = _signal(k)
        assert stamp_ns_of(msg) == T0 + k * H
        assert list(msg.name) == ['rpm_joint']
        assert (msg.position[0], msg.velocity[0], msg.effort[0]) == (th, w, tau)


def test_independent_reader_mcap_ros2(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / 'b'
    write_synthetic(bag, 200, compress=True)
    n = 0
    with (bag / 'b.mcap').open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages(
                topics=['/rpm/joint_states']):
            th, w, tau = _signal(n)
            assert ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec == T0 + n * H
            assert message.log_time == T0 + n * H
            assert (ros.position[0], ros.velocity[0], ros.effort[0]) == (th, w, tau)
            assert schema.name == 'sensor_msgs/msg/JointState' and schema.data
            assert 'offered_qos_profiles' in channel.metadata
            n += 1
        assert n == 200
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 400


def test_messages_match_msg_defs_convert() -> None:
    """bags.messages (typestore) and msg_defs.convert (ROS classes) give equal decoded values."""
    from rclpy.serialization import serialize_message

    from msg_defs import convert
    from bags import messages
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore()
    cov = np.array([[1e-6, 2e-9, 0], [2e-9, 3e-6, 0], [0, 0, 1e-12]])
    pairs = [
        (convert.torque_msg(T0 + 7, 1.25e-3), torque_cdr(ts, T0 + 7, 1.25e-3),
         'geometry_msgs/msg/WrenchStamped'),
        (convert.pose_estimate_msg(T0 + 9, [0.0, 0.031, -0.12], cov),
         pose_estimate_cdr(ts, T0 + 9, [0.0, 0.031, -0.12], cov),
         'geometry_msgs/msg/PoseWithCovarianceStamped'),
        (convert.joint_state(T0 + 11, 1.5, -2.0, 3e-3), joint_state_cdr(ts, T0 + 11, 1.5, -2.0,
                                                                        3e-3),
         'sensor_msgs/msg/JointState'),
    ]
    assert messages.UNKNOWN_ORIENTATION_VARIANCE == convert.UNKNOWN_ORIENTATION_VARIANCE

    def flat(o: object) -> object:
        if hasattr(o, '__dataclass_fields__'):
            return {k: flat(getattr(o, k)) for k in o.__dataclass_fields__}  # type: ignore
        if isinstance(o, np.ndarray):
            return o.tolist()
        return o

    for ros_msg, ours, typ in pairs:
        theirs = ts.deserialize_cdr(serialize_message(ros_msg), typ)
        assert flat(ts.deserialize_cdr(ours, typ)) == flat(theirs)


def _truncate(bag: Path, frac: float) -> Path:
    f = next(bag.glob('*.mcap'))
    size = f.stat().st_size
    with f.open('r+b') as fh:
        fh.truncate(int(size * frac))
    return f


def test_truncated_bag_clear_error_then_salvage(tmp_path: Path) -> None:
    bag = tmp_path / 'cut'
    chunks = write_synthetic(bag, 1000, flush_every=100)
    f = _truncate(bag, 0.55)
    with pytest.raises(BagError) as ei:
        open_bag(bag)
    text = str(ei.value)
    assert str(bag) in text and 'truncated' in text and '--salvage' in text
    scan = scan_mcap(f)
    assert not scan.complete and scan.chunks_ok == 5
    assert f'{len(scan.messages)} messages' in text
    with open_bag(bag, salvage=True) as b:
        assert b.salvage is not None and b.salvage.chunks_ok == 5
        assert b.message_count == sum(chunks[:5])          # every intact chunk, nothing else
        stamps = [stamp_ns_of(b.decode(m)) for m in b.messages(['/rpm/joint_states'])]
    assert stamps == [T0 + k * H for k in range(500)]
    # reestimate refuses without --salvage, works with it and says so
    with pytest.raises(BagError, match='--salvage'):
        reestimate(bag, tmp_path / 'o1', settings=settings_from_file(None, 'thesis'))
    assert not (tmp_path / 'o1').exists()
    s = reestimate(bag, tmp_path / 'o2', settings=settings_from_file(None, 'thesis'),
                   salvage=True)
    assert s['salvaged'] and any('damaged' in w for w in s['warnings'])
    assert s['accepted'] == 500


def test_missing_metadata_and_damaged_middle_chunk(tmp_path: Path) -> None:
    bag = tmp_path / 'killed'
    chunks = write_synthetic(bag, 600, flush_every=100, compress=True)
    (bag / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='metadata.yaml is missing.*could be read.*--salvage'):
        open_bag(bag)
    f = next(bag.glob('*.mcap'))
    raw = bytearray(f.read_bytes())
    scan = scan_mcap(f)
    assert scan.chunks_ok == 6
    # damage the compressed payload of chunk 3 (find the 3rd chunk record: opcode 0x06)
    pos, seen = 8, 0
    while True:
        op, ln = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], 'little')
        if op == 0x06:
            seen += 1
            if seen == 3:
                mid = pos + 9 + ln // 2
                raw[mid:mid + 16] = b'\xff' * 16
                break
        pos += 9 + ln
    f.write_bytes(bytes(raw))
    with open_bag(bag, salvage=True) as b:
        assert b.salvage is not None
        assert b.salvage.chunks_ok == 5 and b.salvage.chunks_bad == 1
        assert b.message_count == sum(chunks) - chunks[2]
        assert any('chunk 3' in p for p in b.salvage.problems)
    # the first chunk (which holds the schema and channel records) lost too: the top-level
    # copies of those records still let every later chunk be decoded
    pos = 8
    while True:
        op, ln = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], 'little')
        if op == 0x06:
            raw[pos + 9 + ln // 2:pos + 9 + ln // 2 + 16] = b'\xff' * 16
            break
        pos += 9 + ln
    f.write_bytes(bytes(raw))
    with open_bag(bag, salvage=True) as b:
        assert b.salvage is not None and b.salvage.chunks_bad == 2
        assert b.message_count == sum(chunks) - chunks[0] - chunks[2]
        assert not any('definition was lost' in p for p in b.salvage.problems)


def test_info_cli_and_repair(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    write_synthetic(bag, 500, flush_every=50)
    s = bag_info.bag_summary(open_bag(bag))
    js = next(t for t in s['topics'] if t['name'] == '/rpm/joint_states')
    assert js['count'] == 500 and js['type'] == 'sensor_msgs/msg/JointState'
    assert js['rate_hz'] == pytest.approx(500.0)
    assert s['duration_s'] == pytest.approx(499 * H * 1e-9)
    out = subprocess.run([str(BIN / 'umd_bag_info'), str(bag)], capture_output=True, text=True,
                         check=True).stdout
    assert 'Topic: /rpm/joint_states' in out and 'Count:     500' in out and '500.00 Hz' in out
    _truncate(bag, 0.5)
    r = subprocess.run([str(BIN / 'umd_bag_info'), str(bag)], capture_output=True, text=True)
    assert r.returncode == 2 and '--salvage' in r.stderr
    r = subprocess.run([str(BIN / 'umd_bag_info'), str(bag), '--salvage', '--repair',
                        str(tmp_path / 'fixed')], capture_output=True, text=True)
    assert r.returncode == 0 and 'SALVAGED' in r.stdout and 'warning' in r.stderr
    assert 'salvaged' in (tmp_path / 'fixed' / 'metadata.yaml').read_text()
    with open_bag(tmp_path / 'fixed') as b:
        assert b.salvage is None and b.message_count == scan_mcap(
            next(bag.glob('*.mcap'))).messages.__len__()


def test_wrong_type_and_missing_joint_states_refused(tmp_path: Path) -> None:
    bad = tmp_path / 'bad'
    with BagWriter(bad) as w:
        h = w.add_topic('/rpm/joint_states', 'geometry_msgs/msg/WrenchStamped')
        w.write(h, T0, torque_cdr(w.typestore, T0, 1.0))
    with open_bag(bad) as b, pytest.raises(BagError) as ei:
        check_contract(b)
    for word in ('/rpm/joint_states', 'geometry_msgs/msg/WrenchStamped',
                 'sensor_msgs/msg/JointState'):
        assert word in str(ei.value)
    r = subprocess.run([str(BIN / 'umd_reestimate'), str(bad), '--out', str(tmp_path / 'o')],
                       capture_output=True, text=True)
    assert r.returncode == 2 and 'geometry_msgs/msg/WrenchStamped' in r.stderr
    assert not (tmp_path / 'o').exists()
    none = tmp_path / 'none'
    with BagWriter(none) as w:
        h = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped')
        w.write(h, T0, torque_cdr(w.typestore, T0, 1.0))
    with open_bag(none) as b, pytest.raises(BagError, match="no 'rpm/joint_states'.*"
                                            'sensor_msgs/msg/JointState'):
        require_topic(b)


def test_overwrite_refused_and_safe(tmp_path: Path) -> None:
    bag = tmp_path / 'b'
    write_synthetic(bag, 10)
    with pytest.raises(BagError, match='refusing to overwrite.*--overwrite'):
        BagWriter(bag)
    r = subprocess.run([str(BIN / 'umd_bag_record'), str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and 'refusing to overwrite' in r.stderr
    w = BagWriter(bag, overwrite=True)
    w.close()
    other = tmp_path / 'notabag'
    other.mkdir()
    (other / 'thesis.tex').write_text('precious')
    with pytest.raises(BagError, match='not part of a bag'):
        BagWriter(other, overwrite=True)
    assert (other / 'thesis.tex').exists()


def test_foreign_bare_mcap_with_only_joint_states(tmp_path: Path) -> None:
    """A file from another tool (mcap_ros2 writer, no metadata.yaml, relative topic name)."""
    from mcap_ros2.writer import Writer as McapRos2Writer

    from bags.reader import jazzy_typestore

    ts = jazzy_typestore()
    msgdef, _ = ts.generate_msgdef('sensor_msgs/msg/JointState', ros_version=2)
    path = tmp_path / 'foreign.mcap'
    with path.open('wb') as fh:
        w = McapRos2Writer(fh)
        schema = w.register_msgdef('sensor_msgs/msg/JointState', msgdef)
        for k in range(400):
            th, om, tau = _signal(k)
            st = T0 + k * H
            w.write_message('rpm/joint_states', schema, {
                'header': {'stamp': {'sec': st // 10**9, 'nanosec': st % 10**9}, 'frame_id': ''},
                'name': ['rpm_joint'], 'position': [th], 'velocity': [om], 'effort': [tau]},
                log_time=st, publish_time=st)
        w.finish()
    with open_bag(path) as b:
        assert 'rpm/joint_states' in contract_topics(b)
    s = reestimate(path, tmp_path / 'out', settings=settings_from_file(None, 'thesis'))
    assert s['accepted'] == 400 and s['estimates'] == 400
    with open_bag(tmp_path / 'out') as b:
        assert b.topic('/rpm/disturbance_torque').count == 400
        assert b.topic('/umd/pose_estimate').count == 400
        assert b.topic('rpm/joint_states').count == 400


@pytest.fixture(scope='module')
def pipeline_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A bag written from umd_run.pipeline's trace: joint states and pose_true."""
    from umd_run.pipeline import run_pipeline

    tr = run_pipeline(truth=[PhysicalParams()], estimator='thesis',
                      estimator_options={'mode': '1d', 'delta': 1e-5, 'span': 1000, 'grid': 21},
                      schedule=lambda t: (np.array([4 * np.pi]), np.array([np.nan])),
                      duration=2.0)
    path = tmp_path_factory.mktemp('pipe') / 'bag'
    from bags.messages import _header  # noqa: PLC2701 - test helper use

    with BagWriter(path) as w:
        ts = w.typestore
        hj = w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState')
        hp = w.add_topic('/umd/pose_true', 'geometry_msgs/msg/PoseStamped')
        for k in range(tr.t.size):
            st = T0 + round(tr.t[k] * 1e9)
            w.write(hj, st + 1000, joint_state_cdr(ts, st, tr.theta[0, k], tr.omega[0, k],
                                                   tr.effort[0, k]))
            p = tr.p_true[0, k]
            t = ts.types
            msg = t['geometry_msgs/msg/PoseStamped'](
                header=_header(ts, st, 'rpm_base'), pose=t['geometry_msgs/msg/Pose'](
                    position=t['geometry_msgs/msg/Point'](x=p[0], y=p[1], z=p[2]),
                    orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)))
            w.write(hp, st + 2000, ts.serialize_cdr(msg, 'geometry_msgs/msg/PoseStamped'))
    return path, tr


def test_reestimate_equals_pipeline_cores(pipeline_bag: tuple[Path, object],
                                          tmp_path: Path) -> None:
    path, tr = pipeline_bag
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    sample_rate: 500.0\n'
                      'umd_localizer:\n  ros__parameters:\n    estimator: thesis\n')
    out = tmp_path / 'out'
    r = subprocess.run([str(BIN / 'umd_reestimate'), str(path), '--out', str(out),
                        '--params-file', str(params), '--json'], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s['estimator'] == 'thesis' and s['accepted'] == tr.t.size  # type: ignore[attr-defined]
    with open_bag(out) as b:
        tq = np.array([b.decode(m).wrench.torque.x
                       for m in b.messages(['/rpm/disturbance_torque'])])
        poses = [b.decode(m) for m in b.messages(['/umd/pose_estimate'])]
        assert b.topic('/umd/pose_true').count == tr.t.size  # type: ignore[attr-defined]
    assert_array_equal(tq, tr.torque_est[0])  # bit-identical  # type: ignore[attr-defined]
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                  for m in poses])
    assert_allclose(p, tr.p_est[0], rtol=0, atol=1e-12)  # type: ignore[attr-defined]
    assert_array_equal([stamp_ns_of(m) for m in poses],
                       [T0 + round(t * 1e9) for t in tr.t])  # type: ignore[attr-defined]
    err = np.linalg.norm(tr.p_est[0] - tr.p_true[0], axis=1)  # type: ignore[attr-defined]
    assert s['error_vs_true']['matched'] == tr.t.size  # type: ignore[attr-defined]
    assert s['error_vs_true']['rms_m'] == pytest.approx(float(np.sqrt(np.mean(err**2))))
    # the baseline beside it, on the same samples from the same prior (p_y only)
    dr = s['deadreckoning_vs_true']
    assert dr['matched'] == tr.t.size and dr['rms_m'] == pytest.approx(dr['rms_y_m'])
    assert 0.0 < dr['rms_m'] < 5e-3
    assert s['timing']['speed_x_total'] > 0


def test_run_cores_rejects_and_gaps_like_the_nodes() -> None:
    n = 50
    st = [T0 + k * H for k in range(n)]
    st[10] = st[9]                       # duplicate stamp: rejected
    st[30:] = [s + 20 * H for s in st[30:]]   # a gap of 20 periods: DOB restart + notify_gap
    th = [0.01 * k for k in range(n)]
    w = [1.0] * n
    tau = [1e-3] * n
    tau[5] = math.nan                    # rejected
    e = run_cores(st, th, w, tau, None, settings_from_file(None, 'thesis'))
    assert sum(e.rejected.values()) == 2 and e.gaps == 1
    assert e.stamps.size == n - 2


def test_fast_codecs_equal_the_typestore() -> None:
    from bags.messages import FastEncoders, decode_joint_state
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore()
    enc = FastEncoders(ts)
    rng = np.random.default_rng(3)
    for k in range(50):
        st = int(rng.integers(0, 2**30 * 10**9))
        cov = rng.normal(size=(3, 3))
        p = rng.normal(size=3)
        assert enc.pose(st, p, cov) == pose_estimate_cdr(ts, st, p, cov)
        assert enc.torque(st, float(p[0])) == torque_cdr(ts, st, float(p[0]))
    t = ts.types
    for frame, names, arrays in [('', ['rpm_joint'], ([1.0], [2.0], [3.0])),
                                 ('base_link_x', ['a', 'rpm_joint'], ([1.0, 5.0], [2.0, 6.0],
                                                                       [3.0, 7.0])),
                                 ('ab', ['rpm_joint'], ([0.5], [], [])),
                                 ('abc', [], ([], [], [-1.0]))]:
        msg = t['sensor_msgs/msg/JointState'](
            header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
                sec=12, nanosec=34), frame_id=frame), name=names,
            position=np.array(arrays[0]), velocity=np.array(arrays[1]),
            effort=np.array(arrays[2]))
        raw = bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
        got = decode_joint_state(raw)
        assert got is not None
        want = [a[0] if a else math.nan for a in arrays]
        assert got[0] == 12 * 10**9 + 34 and got[1] == names
        assert_array_equal(got[2:], want)


def test_vectorised_dob_is_bit_identical_to_update() -> None:
    from rpm_observer.dob import DisturbanceObserver, DobConfig

    rng = np.random.default_rng(1)
    n = 400
    st = [T0 + k * H for k in range(n)]
    st[200:] = [x + 10 * H for x in st[200:]]           # a gap: the DOB restarts
    w = (4.0 + rng.normal(size=n)).tolist()
    tau = (1e-3 * rng.normal(size=n)).tolist()
    e = run_cores(st, [0.0] * n, w, tau, None, settings_from_file(None, 'thesis'))
    dob = DisturbanceObserver(DobConfig.from_params(PhysicalParams()), 1)
    ref = []
    for k in range(n):
        if k == 200:
            dob.reset()
        ref.append(float(dob.update([tau[k]], [w[k]])[0]))
    assert_array_equal(e.torque, ref)


def test_offline_tools_import_no_ros() -> None:
    """reestimate, info and the reader run where no ROS is installed (rosbags only)."""
    code = ('import sys, bags.reestimate, bags.info, bags.reader, bags.writer; '
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', "
            "'geometry_msgs', 'builtin_interfaces', 'std_msgs', 'rosidl_runtime_py')]; "
            'print(bad); sys.exit(1 if bad else 0)')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_namespaced_bag_and_player_refuses_wrong_type(tmp_path: Path) -> None:
    bag = tmp_path / 'ns'
    write_synthetic(bag, 300, topic='/robot1/rpm/joint_states', extra=False)
    s = reestimate(bag, tmp_path / 'out', settings=settings_from_file(None, 'thesis'))
    assert s['accepted'] == 300
    with open_bag(tmp_path / 'out') as b:
        assert b.topic('/robot1/rpm/disturbance_torque').count == 300
        assert b.topic('/robot1/umd/pose_estimate').count == 300
    bad = tmp_path / 'bad'
    with BagWriter(bad) as w:
        h = w.add_topic('/umd/pose_true', 'geometry_msgs/msg/PointStamped')
    r = subprocess.run([str(BIN / 'umd_bag_play'), str(bad)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert all(x in r.stderr for x in ('/umd/pose_true', 'geometry_msgs/msg/PointStamped',
                                       'geometry_msgs/msg/PoseStamped'))
    del h


def test_run_cores_counts_refusals_by_reason() -> None:
    e = run_cores([T0, T0 + H, T0 + H, T0 + 2 * H], [0.0] * 4, [1.0, 2e4, 1.0, 1.0],
                  [0.0] * 4, None, settings_from_file(None, 'thesis'))
    assert e.rejected == {'velocity': 1} and e.stamps.tolist() == [T0, T0 + H, T0 + 2 * H]


def test_bulk_joint_state_decoding_equals_one_by_one() -> None:
    from bags.messages import decode_joint_state, decode_joint_states
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore(fresh=False)
    bufs = [joint_state_cdr(ts, T0 + k * H + (k % 7) * 10**9, 0.1 * k - 3.0, -2.0 * k,
                            1e-3 * math.sin(k)) for k in range(40)]
    bufs[5] = joint_state_cdr(ts, T0, 1.0, 2.0, 3.0, name='other')     # differs elsewhere
    bufs[9] = bufs[9][:-3]                                            # truncated
    msg = ts.types['sensor_msgs/msg/JointState'](
        header=ts.types['std_msgs/msg/Header'](
            stamp=ts.types['builtin_interfaces/msg/Time'](sec=5, nanosec=6), frame_id=''),
        name=['rpm_joint'], position=np.array([1.5]), velocity=np.zeros(0),
        effort=np.array([0.25, 9.0]))
    bufs[11] = bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))   # odd arrays
    st, names, th, w, tau = decode_joint_states(bufs)
    for i, b in enumerate(bufs):
        one = decode_joint_state(b)
        if one is None:
            assert names[i] is None
            continue
        assert (st[i], names[i]) == (one[0], one[1])
        assert_array_equal([th[i], w[i], tau[i]], one[2:])
    assert names[5] == ['other'] and math.isnan(w[11]) and tau[11] == 0.25


@pytest.mark.parametrize('msgtype', ['geometry_msgs/msg/WrenchStamped',
                                     'geometry_msgs/msg/PoseStamped',
                                     'geometry_msgs/msg/PoseWithCovarianceStamped'])
def test_bulk_stamped_decoding_equals_the_typestore(msgtype: str) -> None:
    """decode_stamped reads what the typestore reads, for every frame_id length (CDR
    alignment) and refuses (ok = False) whatever it cannot read the same way."""
    from bags.messages import decode_stamped
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore(fresh=False)
    t = ts.types
    rng = np.random.default_rng(4)

    def make(k: int, frame: str, little: bool = True) -> bytes:
        hdr = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=1000 + k, nanosec=17 * k), frame_id=frame)
        v = rng.normal(size=9)
        v3 = t['geometry_msgs/msg/Vector3']
        pose = t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=v[0], y=v[1], z=v[2]),
            orientation=t['geometry_msgs/msg/Quaternion'](x=v[3], y=v[4], z=v[5], w=v[6]))
        if msgtype.endswith('WrenchStamped'):
            msg = t[msgtype](header=hdr, wrench=t['geometry_msgs/msg/Wrench'](
                force=v3(x=v[0], y=v[1], z=v[2]), torque=v3(x=v[3], y=v[4], z=v[5])))
        elif msgtype.endswith('PoseStamped'):
            msg = t[msgtype](header=hdr, pose=pose)
        else:
            msg = t[msgtype](header=hdr, pose=t['geometry_msgs/msg/PoseWithCovariance'](
                pose=pose, covariance=rng.normal(size=36)))
        return bytes(ts.serialize_cdr(msg, msgtype, little_endian=little))

    def want(b: bytes) -> tuple[int, list[float]]:
        m = ts.deserialize_cdr(b, msgtype)
        if msgtype.endswith('WrenchStamped'):
            vals = [m.wrench.torque.x]
        elif msgtype.endswith('PoseStamped'):
            vals = [m.pose.position.x, m.pose.position.y, m.pose.position.z]
        else:
            p = m.pose.pose.position
            vals = [p.x, p.y, p.z]
        return stamp_ns_of(m), vals

    for frame in ('', 'r', 'rpm', 'rpm_base', 'a_longer_frame_name'):
        bufs = [make(k, frame) for k in range(12)]
        bufs[3] = make(3, frame + 'x' if frame else 'q')       # another frame: typestore
        bufs[5] = make(5, frame, little=False)                 # big-endian: typestore
        st, vals, ok = decode_stamped(bufs, msgtype)
        assert ok.sum() == 10 and not ok[5]
        for i in np.flatnonzero(ok):
            s0, v0 = want(bufs[i])
            assert st[i] == s0
            assert_array_equal(vals[i], v0)


@pytest.mark.parametrize('compress', [False, True])
def test_fast_chunk_reader_yields_what_rosbags_yields(tmp_path: Path, compress: bool) -> None:
    """Bag.messages reads sound MCAP files chunk by chunk itself; same messages, same order
    (ties across chunk boundaries included) as rosbags, with and without a topic filter; a
    file whose chunks overlap in time goes to rosbags."""
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore(fresh=False)
    path = tmp_path / 'b'
    with BagWriter(path, chunk_seconds=0.0, compress=compress) as w:
        hs = [w.add_topic('/rpm/joint_states', 'sensor_msgs/msg/JointState'),
              w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped'),
              w.add_topic('/other', 'std_msgs/msg/String')]
        s = ts.types['std_msgs/msg/String']
        for k in range(600):
            t = T0 + (k // 3) * H                      # three messages share each log time
            h = hs[k % 3]
            if h is hs[0]:
                data = joint_state_cdr(ts, t, 0.1 * k, 1.0, 2e-3)
            elif h is hs[1]:
                data = torque_cdr(ts, t, 1e-3 * k)
            else:
                data = bytes(ts.serialize_cdr(s(data=f'm{k}'), 'std_msgs/msg/String'))
            w.write(h, t, data)
            if k % 97 == 50:
                w.flush()                              # chunk boundaries inside a tie
    with open_bag(path) as b:
        assert b._fast_plan() is not None and len(b._fast_plan()[0]) >= 6  # type: ignore
        for topics in (None, ['/rpm/joint_states'], ['/other', '/rpm/disturbance_torque']):
            fast = list(b.messages(topics))
            b.fast_read = False
            slow = list(b.messages(topics))
            b.fast_read = True
            assert fast == slow and len(fast) == (600 if topics is None else 200 * len(topics))
    # chunks out of time order: rosbags merges them, so the fast path must not take the file
    late = tmp_path / 'late'
    with BagWriter(late, chunk_seconds=0.0) as w:
        h = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped')
        for k in list(range(50, 100)) + list(range(50)):
            w.write(h, T0 + k * H, torque_cdr(ts, T0 + k * H, float(k)))
            if k in (99, 49):
                w.flush()
    with open_bag(late) as b:
        assert b._fast_plan() is None
        got = [m.log_ns for m in b.messages()]
        assert got == sorted(got) and len(got) == 100


def test_fast_chunk_reader_reports_a_damaged_chunk(tmp_path: Path) -> None:
    from bags.reader import jazzy_typestore

    ts = jazzy_typestore(fresh=False)
    path = tmp_path / 'b'
    with BagWriter(path, chunk_seconds=0.0) as w:
        h = w.add_topic('/rpm/disturbance_torque', 'geometry_msgs/msg/WrenchStamped')
        for k in range(300):
            w.write(h, T0 + k * H, torque_cdr(ts, T0 + k * H, float(k)))
            if k % 100 == 99:
                w.flush()
    f = path / 'b.mcap'
    raw = bytearray(f.read_bytes())
    at = raw.find(torque_cdr(ts, T0 + 150 * H, 150.0))
    raw[at + 40] ^= 0xFF                               # inside chunk 2: its CRC fails
    f.write_bytes(bytes(raw))
    with open_bag(path) as b:
        assert b._fast_plan() is not None
        with pytest.raises(BagError, match='after 100 messages.*salvage'):
            list(b.messages())
