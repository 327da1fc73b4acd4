"""``umd_reestimate BAG --out OUT``: run the observer and localizer cores offline over a bag.

No rclpy and no ROS message packages: the bag's ``rpm/joint_states`` are decoded with rosbags
and run through the live nodes' own stream cores (:class:`rpm_observer.stream.ObserverStream`,
:class:`umd_localizer.stream.LocalizerStream`), so every per-sample rule is the nodes' rule:

* samples are validated (stamps strictly increasing, in arrival = log-time order); rejected
  samples are counted by reason and skipped;
* a data gap restarts the DOB and is passed to the estimator's ``notify_gap``;
* one ``rpm/disturbance_torque`` per accepted sample and one ``umd/pose_estimate`` per valid,
  finite estimate, stamped with the sample's stamp and logged at the sample's log time.

The output bag holds every original message (the original torque and pose estimates are kept,
renamed under ``/original/`` unless ``--drop-original``) plus the new estimates. It is written to
``OUT.partial`` and renamed to ``OUT`` only when complete, so a failure never leaves a partial
bag that looks finished.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.errors import ParameterError, UmdError
from msg_defs.params import PhysicalParams, load_params_file
from msg_defs.topics import (DISTURBANCE_TORQUE, JOINT_NAME, JOINT_STATES, MAGNET_POSE,
                             POSE_ESTIMATE, POSE_TRUE)
from rpm_observer.dob import DobConfig
from rpm_observer.stream import ObserverStream
from umd_localizer.registry import make_estimator
from umd_localizer.settings import LocalizerSettings, flatten
from umd_localizer.stream import LocalizerStream, publishable
from msg_defs.validate import select_joint

from bags.messages import FastEncoders, decode_joint_states, decode_stamped, stamp_ns_of
from bags.reader import Bag, check_contract, norm_topic, open_bag, require_topic
from bags.writer import BagWriter, make_qos, prepare_output

__all__ = ['Settings', 'Estimates', 'settings_from_file', 'run_cores', 'reestimate', 'main']

Array = NDArray[np.float64]

OBSERVER_NODE = 'rpm_observer'
LOCALIZER_NODE = 'umd_localizer'


@dataclass(frozen=True)
class Settings:
    """What the live observer and localizer nodes would have been configured with."""

    observer: PhysicalParams = field(default_factory=PhysicalParams)
    localizer_settings: LocalizerSettings = field(default_factory=LocalizerSettings)
    observer_joint_name: str = JOINT_NAME

    @property
    def localizer(self) -> PhysicalParams:
        """The localizer's physical parameters."""
        return self.localizer_settings.params

    @property
    def estimator(self) -> str:
        return self.localizer_settings.estimator

    def estimator_options(self) -> dict[str, Any]:
        """The options the localizer node passes to ``make_estimator``."""
        return self.localizer_settings.estimator_options()


def settings_from_file(path: str | Path | None, estimator: str | None = None) -> Settings:
    """Settings from a ROS parameter file (``/**`` plus the nodes' own blocks), read by the
    same declarations the nodes use.

    ``estimator`` (the ``--estimator`` option) overrides the file's ``estimator``.
    """
    obs: dict[str, Any] = {}
    loc: dict[str, Any] = {}
    if path is not None:
        obs = flatten(load_params_file(path, OBSERVER_NODE))
        loc = flatten(load_params_file(path, LOCALIZER_NODE))
    if estimator:
        loc['estimator'] = estimator
    jn = obs.get('joint_name', JOINT_NAME)
    if not isinstance(jn, str) or not jn:
        msg = f'parameter joint_name must be a non-empty string, got {jn!r}'
        raise ParameterError(msg)
    return Settings(observer=PhysicalParams.from_mapping(obs),
                    localizer_settings=LocalizerSettings.from_values(loc),
                    observer_joint_name=jn)


@dataclass
class Estimates:
    """Offline results. Arrays over accepted samples (k,) unless noted."""

    stamps: NDArray[np.int64]          #: ns, header stamps of the accepted samples
    log_ns: NDArray[np.int64]          #: ns, their log times in the bag
    torque: Array                      #: N*m, DOB output
    p: Array                           #: (k, 3), m
    cov: Array                         #: (k, 3, 3), m^2
    coupled: NDArray[np.bool_]
    published: NDArray[np.bool_]       #: the live localizer would publish this estimate
    rejected: dict[str, int]           #: reason (first word) -> count
    gaps: int
    compute_s: float
    #: (k,) m, dead reckoning's p_y from the same prior on the same samples (the baseline)
    p_deadreckoning: Array | None = None


def run_cores(stamps: Sequence[int], theta: Sequence[float], omega: Sequence[float],
              effort: Sequence[float], names: Sequence[Sequence[str]] | None,
              settings: Settings, log_ns: Sequence[int] | None = None, *,
              observer_start_ns: int | None = None, localizer_start_ns: int | None = None,
              localizer_inputs: dict[int, float] | None = None,
              magnet: tuple[Any, Any] | None = None) -> Estimates:
    """Observer + localizer over joint-state samples in arrival order (pure): the nodes'
    streams (:class:`rpm_observer.stream.ObserverStream`,
    :class:`umd_localizer.stream.LocalizerStream`) over the whole recording.

    Parameters
    ----------
    stamps : sequence of int, ns
    theta, omega, effort : sequences of float, rad, rad/s, N*m (first joint value or NaN)
    names : joint names per sample, or None for the contract name everywhere
    observer_start_ns, localizer_start_ns : int, optional, ns
        Start the observer (localizer) at the first sample stamped at or after this, as a live
        node that was started during the recording did (see ``--align``).
    localizer_inputs : dict, optional
        stamp (ns) -> torque (N*m): feed the localizer exactly these pairs (the live
        localizer's inputs, known from its recorded estimates) instead of every sample with
        the offline torque. A NaN torque means: use the offline one.
    magnet : (stamps (m,) ns, positions (m, 3) m), optional
        The recorded ``rpm/pose`` of a carried magnet: interpolated to each sample's stamp
        (held at the ends) and handed to the localizer and to dead reckoning.
    """
    t0 = time.perf_counter()
    loc = settings.localizer_settings
    obs = ObserverStream(DobConfig.from_params(settings.observer),
                         joint_name=settings.observer_joint_name).run(
        stamps, theta, omega, effort, names, start_ns=observer_start_ns)
    rejected = obs.rejected
    idx = obs.accepted
    k = idx.size
    out_stamp = np.asarray(stamps, dtype=np.int64)[idx] if k else np.zeros(0, np.int64)
    out_log = (np.asarray(log_ns, dtype=np.int64)[idx] if log_ns is not None and k
               else out_stamp.copy())
    th = np.asarray(theta, dtype=float)[idx] if k else np.zeros(0)
    om = np.asarray(omega, dtype=float)[idx] if k else np.zeros(0)
    pp = np.zeros((k, 3))
    cc = np.zeros((k, 3, 3))
    coupled = np.zeros(k, bool)
    pub = np.zeros(k, bool)
    gaps = 0
    mag = None
    if magnet is not None and k and len(magnet[0]):
        ts, pos = np.asarray(magnet[0], dtype=np.int64), np.asarray(magnet[1], dtype=float)
        order = np.argsort(ts, kind='stable')
        ts, pos = ts[order], pos[order]
        mag = np.stack([np.interp(out_stamp.astype(float), ts.astype(float), pos[:, i])
                        for i in range(3)], axis=1)
    # the localizer validates the joint states itself: with another joint name it accepts
    # none of the samples the observer accepted
    if k and loc.joint_name == settings.observer_joint_name:
        stream = LocalizerStream(loc.build(), sample_rate=loc.params.sample_rate,
                                 joint_name=loc.joint_name)
        out, fed, gap_s, failed = stream.run(out_stamp, th, om, obs.torque,
                                             start_ns=localizer_start_ns,
                                             inputs=localizer_inputs, rebuild=loc.build,
                                             magnet=mag)
        if failed:
            rejected['estimator'] = rejected.get('estimator', 0) + failed
        done = ~np.isnan(out.p[:, 1])          # NaN rows: the estimator refused the sample
        pp[fed[done]], cc[fed[done]] = out.p[done], out.cov[done]
        coupled[fed[done]] = out.coupled[done]
        pub[fed] = publishable(out)
        gaps = stream.gaps
    dr = None
    if k:
        base = make_estimator('deadreckoning', loc.params, 1,
                              sigma_p0=loc.values.get('deadreckoning.sigma_p0', 1e-3))
        dr = base.run_sequence(th, om, np.zeros(k), magnet=mag).p[:, 1]
    return Estimates(stamps=out_stamp, log_ns=out_log, torque=obs.torque, p=pp, cov=cc,
                     coupled=coupled, published=pub, rejected=rejected, gaps=gaps,
                     compute_s=time.perf_counter() - t0, p_deadreckoning=dr)


def _first(seq: Any) -> float:
    return float(seq[0]) if len(seq) else math.nan


JsColumns = tuple[list[int], list[int], list[float], list[float], list[float], list[list[str]]]
Stamped = tuple[NDArray[np.int64], Array]
_KINDS = {DISTURBANCE_TORQUE: 'torque', POSE_ESTIMATE: 'pose_cov', POSE_TRUE: 'pose',
          MAGNET_POSE: 'pose'}
_KIND_TYPES = {'torque': 'geometry_msgs/msg/WrenchStamped',
               'pose_cov': 'geometry_msgs/msg/PoseWithCovarianceStamped',
               'pose': 'geometry_msgs/msg/PoseStamped'}
_BATCH = 65536      # messages decoded at a time, so a long bag's raw messages are not all held


def _decode_js(bag: Bag, batch: list[Any], out: JsColumns, joint_name: str | None = None
               ) -> None:
    b_st, b_names, b_th, b_w, b_tau = decode_joint_states([m.data for m in batch], joint_name)
    for i in [i for i, nm in enumerate(b_names) if nm is None]:
        msg = bag.decode(batch[i])    # not little-endian CDR, or unusual: the typestore
        b_st[i], b_names[i] = stamp_ns_of(msg), list(msg.name)
        b_th[i], b_w[i] = _first(msg.position), _first(msg.velocity)
        b_tau[i] = _first(msg.effort)
        if joint_name is not None:     # the same selection as decode_joint_states
            sel = select_joint(names=msg.name, position=msg.position, velocity=msg.velocity,
                               effort=msg.effort, joint_name=joint_name)
            if isinstance(sel, str):
                b_th[i] = b_w[i] = b_tau[i] = math.nan
            else:
                b_names[i] = [joint_name]
                b_th[i], b_w[i], b_tau[i] = sel
    log, st, th, w, tau, names = out
    log.extend([m.log_ns for m in batch])
    st.extend(b_st.tolist())
    th.extend(b_th.tolist())
    w.extend(b_w.tolist())
    tau.extend(b_tau.tolist())
    names.extend(b_names)  # type: ignore[arg-type]


def _decode_stamped(bag: Bag, batch: list[Any], what: str) -> Stamped:
    st, vals, ok = decode_stamped([m.data for m in batch], _KIND_TYPES[what])
    for i in np.flatnonzero(~ok).tolist():    # unusual encoding or frame: the typestore
        msg = bag.decode(batch[i])
        st[i] = stamp_ns_of(msg)
        if what == 'torque':
            vals[i] = [msg.wrench.torque.x]
        elif what == 'pose_cov':
            q = msg.pose.pose.position
            vals[i] = [q.x, q.y, q.z]
        else:
            q = msg.pose.position
            vals[i] = [q.x, q.y, q.z]
    return st, vals


def read_inputs(bag: Bag, js_topic: str, found: dict[str, Any] | None = None,
                joint_name: str | None = None) -> tuple[JsColumns, dict[str, Stamped]]:
    """One pass over the bag: the joint-state columns (log_ns, stamps, theta, omega, effort,
    names) of ``js_topic``, and stamps and values of the recorded torques, pose estimates and
    true poses among ``found`` (the contract topics), keyed by stored topic name.

    With ``joint_name``, the values are that joint's, selected from messages with any number
    of joints (:func:`msg_defs.validate.select_joint`); the names of a row that selects are
    ``[joint_name]``, so a multi-joint bag validates as a single-joint one does."""
    kinds = {found[c].name: k for c, k in _KINDS.items()
             if found and c in found and found[c].count}
    js: JsColumns = ([], [], [], [], [], [])
    parts: dict[str, list[Stamped]] = {t: [] for t in kinds}
    batches: dict[str, list[Any]] = {t: [] for t in [js_topic, *kinds]}

    def flush(topic: str) -> None:
        batch = batches[topic]
        if topic == js_topic:
            _decode_js(bag, batch, js, joint_name)
        elif batch:
            parts[topic].append(_decode_stamped(bag, batch, kinds[topic]))
        batch.clear()

    for m in bag.messages(list(batches)):
        b = batches[m.topic]
        b.append(m)
        if len(b) >= _BATCH:
            flush(m.topic)
    for t in batches:
        flush(t)
    stamped = {t: (np.concatenate([p[0] for p in ps]) if ps else np.zeros(0, np.int64),
                   np.concatenate([p[1] for p in ps]) if ps else
                   np.zeros((0, 1 if kinds[t] == 'torque' else 3)))
               for t, ps in parts.items()}
    return js, stamped


def read_joint_states(bag: Bag, topic: str) -> JsColumns:
    """(log_ns, stamps, theta, omega, effort, names) of every message on ``topic``."""
    return read_inputs(bag, topic)[0]


def _match(a: NDArray[np.int64], b: NDArray[np.int64]
           ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices (ia, ib) of equal stamps."""
    _, ia, ib = np.intersect1d(a, b, assume_unique=False, return_indices=True)
    return ia, ib


def _errors(d: Array) -> dict[str, float]:
    norm = np.linalg.norm(d, axis=1)
    return {'rms_m': float(np.sqrt(np.mean(norm**2))), 'max_m': float(norm.max()),
            'mean_m': float(norm.mean()), 'final_m': float(norm[-1]),
            'rms_y_m': float(np.sqrt(np.mean(d[:, 1] ** 2)))}


def reestimate(bag_path: str | Path, out: str | Path | None, *, settings: Settings,
               salvage: bool = False, overwrite: bool = False, drop_original: bool = False,
               namespace: str | None = None, align: bool = False) -> dict[str, Any]:
    """Re-estimate ``bag_path``; write ``out`` (unless None); return the JSON summary.

    With ``align``, each core starts at the first stamp of the bag's own recorded output of
    that node (torque for the observer, pose estimate for the localizer), as the live node did
    when it was started after the recording began; the results then equal the live ones.
    """
    t_start = time.perf_counter()
    c_start = time.process_time()
    with open_bag(bag_path, salvage=salvage) as bag:
        found = check_contract(bag, namespace)
        js = require_topic(bag, JOINT_STATES, namespace)
        (log, st, th, w, tau, names), pre = read_inputs(bag, js.name, found,
                                                        settings.observer_joint_name)
        starts: dict[str, int | None] = {'observer': None, 'localizer': None}
        notes: list[str] = []
        inputs: dict[int, float] | None = None
        if align:
            starts, notes, inputs = _live_starts(bag, found, min(st) if st else 0, pre)
        t_read = time.perf_counter()
        mp = found.get(MAGNET_POSE)
        magnet = pre.get(mp.name) if mp is not None and mp.count else None
        est = run_cores(st, th, w, tau, names, settings, log,
                        observer_start_ns=starts['observer'],
                        localizer_start_ns=starts['localizer'], localizer_inputs=inputs,
                        magnet=magnet)
        prefix = js.name[:-len(JOINT_STATES)]          # '/' or '/ns/'
        if not prefix.startswith('/'):
            prefix = '/' + prefix
        summary = _summary(bag, found, est, settings, prefix, pre)
        summary['warnings'] += notes
        if align:
            summary['aligned_starts_ns'] = starts
        if out is not None:
            _write(bag, Path(out), est, prefix, overwrite=overwrite, drop_original=drop_original,
                   salvaged=bag.salvage is not None)
            summary['out'] = str(out)
    total = time.perf_counter() - t_start
    cpu = time.process_time() - c_start
    summary['timing'] = {'read_s': t_read - t_start, 'compute_s': est.compute_s,
                         'total_s': total, 'cpu_s': cpu,
                         'speed_x_cpu': summary['duration_s'] / max(cpu, 1e-9),
                         'speed_x_compute': summary['duration_s'] / max(est.compute_s, 1e-9),
                         'speed_x_total': summary['duration_s'] / max(total, 1e-9)}
    return summary


def _live_starts(bag: Bag, found: dict[str, Any], first_sample: int,
                 pre: dict[str, Stamped]
                 ) -> tuple[dict[str, int | None], list[str], dict[int, float] | None]:
    """--align: where the live observer started, and the live localizer's exact inputs.

    The live localizer published one estimate per (joint state, torque) pair it processed, so
    the recorded estimate stamps are its input schedule and the recorded torques its torque
    inputs (the offline torque stands in where the recording has none).
    """
    out: dict[str, int | None] = {'observer': None, 'localizer': None}
    notes: list[str] = []
    inputs: dict[int, float] | None = None
    recorded: dict[int, float] = {}
    if DISTURBANCE_TORQUE in found and found[DISTURBANCE_TORQUE].count:
        st, tv = pre[found[DISTURBANCE_TORQUE].name]
        recorded = dict(zip(st.tolist(), tv[:, 0].tolist()))
        first = int(st.min())
        if first < first_sample:
            notes.append('--align: the live observer ran before the recording began; its '
                         'start-up state is not in the bag (the DOB forgets it within ~10/g s)')
        else:
            out['observer'] = first
    else:
        notes.append('--align: no recorded rpm/disturbance_torque; the observer starts at the '
                     'first sample')
    if POSE_ESTIMATE in found and found[POSE_ESTIMATE].count:
        st, _ = pre[found[POSE_ESTIMATE].name]
        inputs = {int(x): recorded.get(int(x), math.nan) for x in st.tolist()}
        out['localizer'] = int(st.min())
        if int(st.min()) < first_sample:
            notes.append('--align: the live localizer ran before the recording began; its '
                         'start-up state is not in the bag, so estimates can differ')
    else:
        notes.append('--align: no recorded umd/pose_estimate; the localizer uses every sample')
    return out, notes, inputs


def _summary(bag: Bag, found: dict[str, Any], est: Estimates, settings: Settings,
             prefix: str, pre: dict[str, Stamped]) -> dict[str, Any]:
    n_acc = int(est.stamps.size)
    dur = float(est.stamps[-1] - est.stamps[0]) * 1e-9 if n_acc > 1 else 0.0
    dt = np.diff(est.stamps) * 1e-9
    pub = est.published
    s: dict[str, Any] = {
        'bag': str(bag.path), 'estimator': settings.estimator,
        'estimator_options': settings.estimator_options(),
        'samples': n_acc + sum(est.rejected.values()), 'accepted': n_acc,
        'rejected': dict(est.rejected), 'gaps': est.gaps, 'duration_s': dur,
        'sample_rate_param_hz': settings.observer.sample_rate,
        'sample_rate_measured_hz': float(1.0 / np.median(dt)) if dt.size else 0.0,
        'torque_messages': n_acc, 'estimates': int(pub.sum()),
        'coupled_fraction': float(est.coupled[pub].mean()) if pub.any() else 0.0,
        'final_estimate_m': est.p[pub][-1].tolist() if pub.any() else None,
        'salvaged': bag.salvage.summary() if bag.salvage is not None else None,
        'warnings': [],
    }
    if dt.size and abs(s['sample_rate_measured_hz'] / settings.observer.sample_rate - 1) > 0.05:
        s['warnings'].append(
            f'the bag\'s sample rate ({s["sample_rate_measured_hz"]:.1f} Hz) differs from the '
            f'parameter sample_rate ({settings.observer.sample_rate:g} Hz); pass the right '
            f'--params-file')
    if bag.salvage is not None:
        s['warnings'].append(f'input bag was damaged: {bag.salvage.summary()}')
    ps, pv = est.stamps[pub], est.p[pub]
    if POSE_TRUE in found and found[POSE_TRUE].count:
        ts, tv = pre[found[POSE_TRUE].name]
        ia, ib = _match(ps, ts)
        if ia.size:
            s['error_vs_true'] = {'matched': int(ia.size), **_errors(pv[ia] - tv[ib])}
            if est.p_deadreckoning is not None:   # the baseline, same prior, same samples
                d = np.zeros((ia.size, 3))
                d[:, 1] = est.p_deadreckoning[pub][ia] - tv[ib, 1]
                s['deadreckoning_vs_true'] = {'matched': int(ia.size), **_errors(d)}
        else:
            s['warnings'].append('umd/pose_true has no stamps in common with the samples')
    cmp: dict[str, Any] = {}
    if DISTURBANCE_TORQUE in found and found[DISTURBANCE_TORQUE].count:
        ts, tv = pre[found[DISTURBANCE_TORQUE].name]
        ia, ib = _match(est.stamps, ts)
        if ia.size:
            cmp['torque'] = {'matched': int(ia.size), 'recorded': int(ts.size),
                             'max_abs_diff_nm': float(np.max(np.abs(est.torque[ia] - tv[ib, 0])))}
    if POSE_ESTIMATE in found and found[POSE_ESTIMATE].count:
        ts, tv = pre[found[POSE_ESTIMATE].name]
        ia, ib = _match(ps, ts)
        if ia.size:
            cmp['pose'] = {'matched': int(ia.size), 'recorded': int(ts.size),
                           **{k.replace('_m', '_diff_m'): v
                              for k, v in _errors(pv[ia] - tv[ib]).items()}}
    if cmp:
        s['vs_recorded'] = cmp
    _ = prefix
    return s


def _write(bag: Bag, out: Path, est: Estimates, prefix: str, *, overwrite: bool,
           drop_original: bool, salvaged: bool) -> None:
    prepare_output(out, overwrite=overwrite)
    partial = out.with_name(out.name + '.partial')
    if partial.exists():
        shutil.rmtree(partial)
    new_torque = prefix + DISTURBANCE_TORQUE
    new_pose = prefix + POSE_ESTIMATE
    try:
        with BagWriter(partial, chunk_seconds=0.0) as w:
            w._w.set_custom_data('umd_reestimate', 'true')
            if salvaged:
                w._w.set_custom_data('umd_reestimate.input_salvaged', 'true')
            handles: dict[str, Any] = {}
            for name, t in bag.topics.items():
                dst = name
                if norm_topic(name) in (norm_topic(new_torque), norm_topic(new_pose)):
                    if drop_original:
                        continue
                    dst = '/original' + (name if name.startswith('/') else '/' + name)
                handles[name] = w.add_topic(dst, t.msgtype, qos=t.qos, msgdef=t.msgdef or None,
                                            digest=t.digest or None)
            ht = w.add_topic(new_torque, 'geometry_msgs/msg/WrenchStamped', qos=[make_qos()])
            hp = w.add_topic(new_pose, 'geometry_msgs/msg/PoseWithCovarianceStamped',
                             qos=[make_qos()])
            enc = FastEncoders(w.typestore)
            js_topic = prefix + JOINT_STATES
            js_name = next(n for n in bag.topics if norm_topic(n) == norm_topic(js_topic))
            if not _write_bulk(w, bag, est, enc, handles, js_name, ht, hp):
                _write_loop(w, bag, est, enc, handles, js_name, ht, hp)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    partial.rename(out)
    inner = out / f'{partial.name}.mcap'
    if inner.exists():
        # keep the storage file name in line with the directory name (metadata lists it)
        meta = (out / 'metadata.yaml').read_text().replace(inner.name, f'{out.name}.mcap')
        inner.rename(out / f'{out.name}.mcap')
        (out / 'metadata.yaml').write_text(meta)


def _write_loop(w: BagWriter, bag: Bag, est: Estimates, enc: FastEncoders,
                handles: dict[str, Any], js_name: str, ht: Any, hp: Any) -> None:
    """Message by message: every input message and, after a joint state, the new estimates
    of all samples logged up to it, handed to ``write_many`` in batches. The new payloads are
    encoded a window at a time, so the memory they take stays bounded for long bags."""
    batch, window = 1024, 1024          # records per write_many, samples per encode
    log_l: list[int] = est.log_ns.tolist()
    kmax = len(log_l)
    hs: list[Any] = []
    ts: list[int] = []
    ds: list[bytes] = []
    win: tuple[int, list[bytes], list[bytes | None]] = (0, [], [])
    k = 0

    def emit_upto(t: float) -> None:
        nonlocal k, win
        while k < kmax and log_l[k] <= t:
            base, tq_d, ps_d = win
            j = k - base
            if j >= len(tq_d):
                tq_d, ps_d = _emit(enc, est, k, k + window)
                base, j = k, 0
                win = base, tq_d, ps_d
            hs.append(ht)
            ts.append(log_l[k])
            ds.append(tq_d[j])
            pose = ps_d[j]
            if pose is not None:
                hs.append(hp)
                ts.append(log_l[k])
                ds.append(pose)
            k += 1

    for m in bag.messages():
        h = handles.get(m.topic)
        if h is not None:
            hs.append(h)
            ts.append(m.log_ns)
            ds.append(m.data)
        if m.topic == js_name:
            emit_upto(m.log_ns)
        if len(ds) >= batch:
            w.write_many(hs, ts, ds)
            hs.clear()
            ts.clear()
            ds.clear()
    emit_upto(math.inf)
    w.write_many(hs, ts, ds)


#: MCAP Message record header: opcode, record length, channel id, sequence, log and publish
#: time (31 bytes, packed)
_MSG_REC = np.dtype([('op', 'u1'), ('len', '<u8'), ('cid', '<u2'), ('seq', '<u4'),
                     ('log', '<u8'), ('pub', '<u8')])


def _new_records(payload: bytearray, size: int, cid: int, logs: NDArray[np.int64]
                 ) -> NDArray[np.uint8]:
    """(k, 31 + size) Message records of the k payloads in ``payload``."""
    k = logs.size
    rec = np.empty((k, _MSG_REC.itemsize + size), np.uint8)
    hdr = np.zeros(k, _MSG_REC)
    hdr['op'], hdr['len'], hdr['cid'] = 5, _MSG_REC.itemsize - 9 + size, cid
    hdr['log'] = hdr['pub'] = logs
    rec[:, :_MSG_REC.itemsize] = hdr.view(np.uint8).reshape(k, _MSG_REC.itemsize)
    rec[:, _MSG_REC.itemsize:] = np.frombuffer(payload, np.uint8).reshape(k, size)
    return rec


def _write_bulk(w: BagWriter, bag: Bag, est: Estimates, enc: FastEncoders,
                handles: dict[str, Any], js_name: str, ht: Any, hp: Any) -> bool:
    """What :func:`_write_loop` writes, built chunk by chunk with numpy: the input chunk's
    message records (channel id, sequence and publish time rewritten as ``write`` writes
    them) and the new records, in the loop's order, handed to ``BagWriter.write_records``.
    Returns False, having written nothing, when the input or the writer does not allow it
    (the caller then runs the loop)."""
    from bags.mcapscan import chunk_records

    plan = bag._fast_plan() if bag.fast_read else None
    if plan is None or w._fast is None or enc._stamps(est.stamps) is None:
        return False
    chunks, cmap = plan
    hlist = [*handles.values(), ht, hp]
    hpos = {id(h): i for i, h in enumerate(hlist)}
    i_ht, i_hp = len(hlist) - 2, len(hlist) - 1
    lut = {cid: (hpos[id(handles[topic])] if topic in handles else -1)
           for cid, (topic, _) in cmap.items()}
    js_cids = {cid for cid, (topic, _) in cmap.items() if topic == js_name}
    cid_of = np.array([h.connection.id for h in hlist], dtype=np.int64)
    est_log = est.log_ns.astype(np.int64)
    kmax = est_log.size
    lt, lp = len(enc.torque(0, 0.0)), len(enc.pose(0, np.zeros(3), None))
    k = 0

    def put(plain: bytes, at: NDArray[np.int64], size: NDArray[np.int64],
            hidx: NDArray[np.intp], logs: NDArray[np.int64], js_pos: NDArray[np.intp],
            upto: NDArray[np.int64]) -> None:
        """Records in order: input record i (rows of ``at``...), each joint state's new
        samples after it (``upto[j]``: samples before this index are out after js j)."""
        nonlocal k
        keep = hidx >= 0
        major = [np.flatnonzero(keep)]
        minor = [np.zeros(int(keep.sum()), np.int64)]
        starts = [at[keep]]
        sizes = [size[keep]]
        hid = [hidx[keep]]
        lg = [logs[keep]]
        srcs = [np.frombuffer(plain, np.uint8)]
        base = len(plain)
        end = int(upto[-1]) if upto.size else k
        s_idx = np.arange(k, end)
        if s_idx.size:
            attach = js_pos[np.searchsorted(upto, s_idx, side='right')]
            tq = enc.torque_block(est.stamps[s_idx], est.torque[s_idx])
            assert tq is not None
            rec_t = _new_records(tq, lt, int(cid_of[i_ht]), est_log[s_idx])
            major.append(attach)
            minor.append(1 + 2 * (s_idx - k))
            starts.append(base + np.arange(s_idx.size) * rec_t.shape[1])
            sizes.append(np.full(s_idx.size, rec_t.shape[1]))
            hid.append(np.full(s_idx.size, i_ht))
            lg.append(est_log[s_idx])
            srcs.append(rec_t.ravel())
            base += rec_t.size
            pub = est.published[s_idx]
            if pub.any():
                sp = s_idx[pub]
                ps = enc.pose_block(est.stamps[sp], est.p[sp], est.cov[sp])
                assert ps is not None
                rec_p = _new_records(ps, lp, int(cid_of[i_hp]), est_log[sp])
                major.append(attach[pub])
                minor.append(2 + 2 * (sp - k))
                starts.append(base + np.arange(sp.size) * rec_p.shape[1])
                sizes.append(np.full(sp.size, rec_p.shape[1]))
                hid.append(np.full(sp.size, i_hp))
                lg.append(est_log[sp])
                srcs.append(rec_p.ravel())
        order = np.lexsort((np.concatenate(minor), np.concatenate(major)))
        st_src = np.concatenate(starts)[order]
        sz = np.concatenate(sizes)[order].astype(np.int64)
        hx = np.concatenate(hid)[order]
        lgo = np.concatenate(lg)[order]
        is_orig = order < int(keep.sum())
        out_at = np.cumsum(sz) - sz
        src = np.concatenate(srcs)
        block = src[np.repeat(st_src - out_at, sz) + np.arange(int(sz.sum()))]
        p0 = out_at[is_orig]
        cid = cid_of[hx[is_orig]]
        block[p0 + 9] = cid & 0xFF
        block[p0 + 10] = cid >> 8
        for o in range(4):
            block[p0 + 11 + o] = 0
        for o in range(8):
            block[p0 + 23 + o] = block[p0 + 15 + o]
        w.write_records(block, sz, hlist, hx, lgo)
        k = end

    n = 0
    with open(bag.files[0], 'rb') as f:
        for c in chunks:
            try:
                plain, at_l, size_l, cid_l, log_l = chunk_records(f, c)
            except Exception as exc:  # noqa: BLE001 - as Bag.messages: a damaged chunk
                from bags.reader import _damaged
                raise _damaged(bag.path, f'reading failed after {n} messages: {exc}',
                               bag.files) from exc
            n += len(at_l)
            logs = np.asarray(log_l, dtype=np.int64)
            order = np.argsort(logs, kind='stable')   # rosbags' order within a chunk
            cids = np.asarray(cid_l, dtype=np.int64)[order]
            logs = logs[order]
            hidx = np.array([lut.get(c_, -1) for c_ in cids.tolist()], dtype=np.intp)
            js_pos = np.flatnonzero(np.isin(cids, list(js_cids)))
            upto = np.maximum.accumulate(np.maximum(
                np.searchsorted(est_log, logs[js_pos], side='right'), k)) \
                if js_pos.size else np.zeros(0, np.int64)
            put(plain, np.asarray(at_l, np.int64)[order],
                np.asarray(size_l, np.int64)[order], hidx, logs, js_pos, upto)
    if k < kmax:                 # estimates logged after the last joint state: at the end
        empty = np.zeros(0, np.int64)
        put(b'', empty, empty, np.zeros(0, np.intp), empty, np.zeros(1, np.intp),
            np.array([kmax]))
    return True


def _emit(enc: FastEncoders, est: Estimates, a: int, b: int
          ) -> tuple[list[bytes], list[bytes | None]]:
    """Payloads of samples ``a:b``: the torque of each, and its pose estimate where the live
    localizer would have published one (None elsewhere). Encoded in one vectorised pass."""
    tq = enc.torque_many(est.stamps[a:b], est.torque[a:b])
    pub = np.flatnonzero(est.published[a:b])
    if pub.size == len(tq):                 # the usual case: every estimate is published
        return tq, list(enc.pose_many(est.stamps[a:b], est.p[a:b], est.cov[a:b]))
    ps: list[bytes | None] = [None] * len(tq)
    if pub.size:
        sel = pub + a
        poses = enc.pose_many(est.stamps[sel], est.p[sel], est.cov[sel])
        for i, d in zip(pub.tolist(), poses):
            ps[i] = d
    return tq, ps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog='umd_reestimate',
        description='Run the observer and localizer cores offline over a bag\'s '
                    'rpm/joint_states and write a new bag with fresh rpm/disturbance_torque and '
                    'umd/pose_estimate.')
    ap.add_argument('bag', help='input bag directory, .mcap or .db3 file')
    ap.add_argument('--out', required=False, default=None,
                    help='output bag directory (omit with --json to only summarise)')
    ap.add_argument('--params-file', default=None,
                    help="ROS parameter YAML (the '/**', rpm_observer and umd_localizer blocks)")
    ap.add_argument('--estimator', default=None, help='estimator name (default: the file\'s '
                    "'estimator' or the live default)")
    ap.add_argument('--namespace', default=None, help='namespace of the graph in the bag')
    ap.add_argument('--json', action='store_true', help='print a JSON summary on stdout')
    ap.add_argument('--align', action='store_true',
                    help='reproduce the live run: start the observer where the recorded torques '
                    'start and feed the localizer exactly the live inputs (the samples and '
                    'torques of its recorded estimates)')
    ap.add_argument('--salvage', action='store_true', help='read a damaged input bag chunk by '
                    'chunk, keeping every intact chunk (the output says so)')
    ap.add_argument('--overwrite', action='store_true', help='replace an existing OUT')
    ap.add_argument('--drop-original', action='store_true',
                    help='leave out the bag\'s own torque and pose estimates (default: kept '
                    'under /original/...)')
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.out is None and not args.json:
        ap.error('give --out OUT, or --json to only print the summary')
    try:
        settings = settings_from_file(args.params_file, args.estimator)
        s = reestimate(args.bag, args.out, settings=settings, salvage=args.salvage,
                       overwrite=args.overwrite, drop_original=args.drop_original,
                       namespace=args.namespace, align=args.align)
    except UmdError as exc:
        print(f'umd_reestimate: error: {exc}', file=sys.stderr)
        sys.exit(2)
    for wmsg in s['warnings']:
        print(f'umd_reestimate: warning: {wmsg}', file=sys.stderr)
    if args.json:
        print(json.dumps(s, indent=2, default=_json_default))
    else:
        err = s.get('error_vs_true')
        dre = s.get('deadreckoning_vs_true')
        tail = f', RMS error vs pose_true {err["rms_m"] * 1e3:.3f} mm' if err else ''
        if dre:
            tail += f' (dead reckoning from the same prior {dre["rms_m"] * 1e3:.3f} mm)'
        print(f'umd_reestimate: {s["accepted"]} samples ({s["duration_s"]:.2f} s) -> '
              f'{s["estimates"]} estimates in {args.out} at '
              f'{s["timing"]["speed_x_total"]:.0f}x real time{tail}', file=sys.stderr)


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)  # type: ignore[arg-type]
    return str(o)
