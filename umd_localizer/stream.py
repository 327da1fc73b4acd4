"""The localizer's per-sample rules, once, for the live node and every offline path (pure).

Joint states (validated like the observer does) and observer torques (finite, stamps strictly
increasing) are paired by exact stamp, each unpaired side kept in a bounded buffer; a pair whose
stamp step is a data gap (:func:`msg_defs.validate.missing_time`) first tells the estimator how
long it was blind; the estimate is published only when the estimator says it is valid (after
its warm-up) and every number is finite; changes of the coupling state are reported. With a
carried magnet (``rpm/pose``, :meth:`LocalizerStream.push_pose`), each pair first tells the
estimator how far the magnet moved since the previous pair (its position interpolated to the
pair's stamp, :class:`umd_physics.magnet_track.MagnetTrack`), and the estimate is also given in
``world``.

:meth:`LocalizerStream.push_joint` / :meth:`LocalizerStream.push_torque` apply the rules one
message at a time (the node); :meth:`LocalizerStream.run` applies them to a whole recording in
which every sample has its torque (re-estimation), and is tested equal to the message loop.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.topics import JOINT_NAME, EstimateState
from msg_defs.validate import JointSample, check_joint_state, missing_time
from umd_localizer.base import Localizer, LocalizerOutput
from umd_physics.magnet_track import MagnetTrack

__all__ = ['PAIR_BUFFER', 'Estimate', 'LocalizerStream', 'publishable']

Array = NDArray[np.float64]

#: Most unpaired samples kept per input (about 1 s at 500 Hz).
PAIR_BUFFER = 500


def publishable(out: LocalizerOutput) -> NDArray[np.bool_]:
    """Which cells' estimates may be published: valid (past warm-up) and finite, shape (n,)."""
    return (np.asarray(out.valid, bool) & np.isfinite(out.p).all(axis=-1)
            & np.isfinite(out.cov).all(axis=(-2, -1)))


@dataclass(frozen=True)
class Estimate:
    """What one pair produced. ``p``/``cov`` are None when nothing is to be published."""

    stamp_ns: int
    p: Array | None = None          #: (3,), m, in rpm_base
    cov: Array | None = None        #: (3, 3), m^2
    p_world: Array | None = None    #: (3,), m, in world (p plus the magnet's position)
    coupled: bool | None = None     #: the estimator's coupling state after this pair
    coupled_changed: bool = False   #: it differs from the previous pair's (not at the first)
    gap_s: float = 0.0              #: s of data missing before this pair (0: none)
    #: what changed with this pair, to log: 'coupled', 'stepped out', 'acquired', 'lost'
    event: str | None = None
    reason: str | None = None       #: why the pair was refused, if it was


class LocalizerStream:
    """Pairing, gaps, warm-up, finiteness and coupling state around one estimator (n = 1).

    Parameters
    ----------
    estimator : Localizer
        Built for one cell.
    sample_rate : float, Hz
        The nominal sample rate, for the gap rule.
    joint_name : str
        The joint whose samples are used.
    """

    def __init__(self, estimator: Localizer, *, sample_rate: float,
                 joint_name: str = JOINT_NAME, pose_timeout: float | None = None) -> None:
        self.estimator = estimator
        self.magnet = MagnetTrack() if pose_timeout is None else MagnetTrack(pose_timeout)
        self.magnet_at = np.zeros(3)        #: where the estimator was last told the magnet is
        #: s, the longest a sample's stamp ran ahead of the newest pose (extrapolated)
        self.pose_lead_max = -math.inf
        self.magnet_unsupported = 0         #: pairs whose magnet motion the estimator cannot use
        self.sample_rate = sample_rate
        self.joint_name = joint_name
        self._joints: OrderedDict[int, JointSample] = OrderedDict()
        self._torques: OrderedDict[int, float] = OrderedDict()
        self.last_joint: int | None = None
        self.last_torque: int | None = None
        self.last_paired: int | None = None
        self.estimates = 0
        self.unmatched = 0
        self.gaps = 0
        self.invalid = 0
        self.coupled: bool | None = None
        #: an acquiring estimator's flags (None: the estimator is given its start)
        self.acquired: bool | None = None
        self.lost = False
        self.hypotheses: int | None = None
        self.nis: float | None = None
        self.acquisitions = 0
        self.losses = 0
        self.last_p: Array | None = None

    def state(self, *, stalled: bool) -> EstimateState:
        """What ``umd/estimate_state`` says now (``stalled``: the inputs stopped)."""
        if stalled or (self.magnet.active and self.magnet.stale):
            return EstimateState.STALLED
        if self.coupled is None:
            return EstimateState.NO_ESTIMATE
        if not self.coupled:
            return EstimateState.STEPPED_OUT
        if self.lost:
            return EstimateState.LOST
        if self.acquired is False:
            return EstimateState.ACQUIRING
        return EstimateState.COUPLED

    def status(self, *, stalled: bool, rate_hz: float, p0: Array
               ) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for ``/diagnostics``; ``p0``: the position before the
        first estimate."""
        coupled = True if self.coupled is None else self.coupled
        pose_stale = self.magnet.active and self.magnet.stale
        level, msg = ((1, 'stall: no inputs') if stalled else
                      (1, 'stall: rpm/pose is stale') if pose_stale else
                      (1, 'stepped out') if not coupled else
                      (1, 'lost: re-acquiring') if self.lost else
                      (1, 'acquiring') if self.acquired is False else (0, 'coupled'))
        if self.gaps:
            msg += f', {self.gaps} data gap(s)'
        p = self.last_p if self.last_p is not None else p0
        return level, msg, {
            'estimate_rate_hz': f'{rate_hz:.1f}', 'estimates': self.estimates,
            'coupled': coupled, 'gaps': self.gaps, 'unmatched': self.unmatched,
            'invalid_estimates': self.invalid, 'stalled': stalled, 'p_y': f'{p[1]:.5f}',
            'p_z': f'{p[2]:.5f}',
            'acquired': True if self.acquired is None else self.acquired, 'lost': self.lost,
            'hypotheses': 1 if self.hypotheses is None else self.hypotheses,
            'nis': 'none' if self.nis is None else f'{self.nis:.2f}',
            'acquisitions': self.acquisitions, 'losses': self.losses,
            **({'magnet_m': ' '.join(f'{v:.5f}' for v in self.magnet_at),
                'magnet_poses': self.magnet.received, 'magnet_pose_stale': pose_stale,
                'magnet_pose_lead_max_ms': f'{max(self.pose_lead_max, 0.0) * 1e3:.1f}',
                'magnet_unsupported': self.magnet_unsupported}
               if self.magnet.active else {})}

    def restart(self, build: Callable[[float], Localizer], default_start: float) -> float:
        """A new estimator (changed parameters) that continues from the latest estimate, not
        from the configured start: ``build(p_y in world)``; returns that p_y. A carried
        magnet's position is handed to it as its first shift (priors are in world)."""
        start = (float(self.last_p[1] + self.magnet_at[1]) if self.last_p is not None
                 else default_start)
        self.estimator = build(start)
        if self.magnet_at.any() and hasattr(self.estimator, 'shift_magnet'):
            self.estimator.shift_magnet(self.magnet_at[None, :])
        return start

    def push_pose(self, stamp_ns: int, position: Sequence[float]) -> str | None:
        """One ``rpm/pose`` (the magnet centre in world, m): a refusal reason, or None."""
        return self.magnet.push(stamp_ns, np.asarray(position, dtype=float))

    # ------------------------------------------------------------------ one message at a time
    def push_joint(self, *, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                   velocity: Sequence[float], effort: Sequence[float]) -> Estimate | str | None:
        """One JointState's fields: a refusal reason, the pair's result, or None (waiting)."""
        s = check_joint_state(stamp_ns=stamp_ns, names=names, position=position,
                              velocity=velocity, effort=effort, last_stamp_ns=self.last_joint,
                              joint_name=self.joint_name)
        if isinstance(s, str):
            return s
        self.last_joint = s.stamp_ns
        if s.stamp_ns in self._torques:
            return self._pair(s, self._torques.pop(s.stamp_ns))
        self._joints[s.stamp_ns] = s
        self._bound(self._joints)
        return None

    def push_torque(self, stamp_ns: int, torque: float) -> Estimate | str | None:
        """One observer torque (N*m): a refusal reason, the pair's result, or None."""
        if not math.isfinite(torque):
            return f'torque {torque} is not finite'
        if self.last_torque is not None and stamp_ns <= self.last_torque:
            return (f'torque stamp {stamp_ns} ns is not newer than the previous '
                    f'{self.last_torque} ns')
        self.last_torque = stamp_ns
        s = self._joints.pop(stamp_ns, None)
        if s is None:
            self._torques[stamp_ns] = torque
            self._bound(self._torques)
            return None
        return self._pair(s, torque)

    def _bound(self, buf: OrderedDict[int, Any]) -> None:
        while len(buf) > PAIR_BUFFER:
            buf.popitem(last=False)
            self.unmatched += 1

    def _pair(self, s: JointSample, tau: float) -> Estimate | str:
        for buf in (self._joints, self._torques):        # older halves will never pair
            while buf and next(iter(buf)) < s.stamp_ns:
                buf.popitem(last=False)
                self.unmatched += 1
        gap_s = 0.0
        if self.last_paired is not None:
            step = (s.stamp_ns - self.last_paired) * 1e-9
            if step <= 0:
                return 'paired stamp not newer than the previous pair'
            gap_s = missing_time(step, 1.0 / self.sample_rate)
            if gap_s > 0.0:
                self.gaps += 1
                self.estimator.notify_gap(np.array([True]), gap_s)
        self.last_paired = s.stamp_ns
        if self.magnet.active:
            mag = self.magnet.at(s.stamp_ns)
            self.pose_lead_max = max(self.pose_lead_max, self.magnet.age(s.stamp_ns))
        else:
            mag = self.magnet_at
        moved = mag - self.magnet_at
        if moved.any():
            shift = getattr(self.estimator, 'shift_magnet', None)
            if shift is None:
                self.magnet_unsupported += 1
                return (f'estimator {self.estimator.name!r} cannot take a moving magnet '
                        '(rpm/pose); use acquire, ekf or deadreckoning')
            shift(moved[None, :])
            self.magnet_at = mag
        try:
            out = self.estimator.update([s.theta], [s.omega], [tau])
        except (ValueError, FloatingPointError, ArithmeticError) as exc:
            return f'estimator failed: {exc}'
        if not bool(out.valid[0]):
            self.invalid += 1                  # warm-up: nothing to publish yet
            return Estimate(s.stamp_ns, gap_s=gap_s)
        if not publishable(out)[0]:
            self.invalid += 1
            return 'non-finite estimate (not published)'
        p, cov = out.p[0].copy(), out.cov[0].copy()
        self.last_p = p
        self.estimates += 1
        coupled = bool(out.coupled[0])
        changed = self.coupled is not None and coupled != self.coupled
        self.coupled = coupled
        event = ('coupled' if coupled else 'stepped out') if changed else None
        if out.acquired is not None:
            acq, lost = bool(out.acquired[0]), bool(out.lost[0])
            if acq and self.acquired is not True:
                self.acquisitions += 1
                event = 'acquired'
            if lost and not self.lost:
                self.losses += 1
                event = 'lost: the model no longer explains the torque'
            self.acquired, self.lost = acq, lost
            self.hypotheses = int(out.hypotheses[0])
            self.nis = float(out.nis[0])
        return Estimate(s.stamp_ns, p=p, cov=cov, p_world=p + self.magnet_at, coupled=coupled,
                        coupled_changed=changed, gap_s=gap_s, event=event)

    # ------------------------------------------------------------------ a whole recording
    def run(self, stamps: Sequence[int], theta: Array, omega: Array, torque: Array, *,
            start_ns: int | None = None, inputs: Mapping[int, float] | None = None,
            rebuild: Callable[[], Localizer] | None = None, magnet: Array | None = None
            ) -> tuple[LocalizerOutput, NDArray[np.intp], Array, int]:
        """The rules over accepted samples that each have their torque, as the node sees a
        loss-free recording (every joint state pairs with its torque).

        Parameters
        ----------
        stamps : sequence of int, shape (k,), ns, strictly increasing
        theta, omega, torque : ndarray, shape (k,), rad, rad/s, N*m
        start_ns : int, optional
            Feed only samples stamped at or after this (a node started during the recording).
        inputs : mapping, optional
            stamp -> torque: feed exactly these pairs (a live localizer's recorded inputs);
            a NaN torque means: use ``torque``.
        rebuild : callable, optional
            A fresh estimator, to start over one sample at a time when a whole-sequence run
            (``run_sequence``) fails, so that the failing samples are counted.
        magnet : ndarray, shape (k, 3), optional
            The magnet's position in world at each sample (a carried magnet, from
            ``rpm/pose``); the estimator needs ``run_sequence(..., magnet=)``.

        Returns
        -------
        out : LocalizerOutput
            Stacked over the fed samples (NaN rows where the estimator refused a sample).
        fed : ndarray of intp, positions of the fed samples in ``stamps``
        gap_s : ndarray, s missing before each fed sample
        failed : int, samples the estimator refused
        """
        h = 1.0 / self.sample_rate
        st = np.asarray(stamps, dtype=np.int64)
        take = np.ones(st.size, bool) if start_ns is None else st >= start_ns
        tau = np.asarray(torque, dtype=float).copy()
        if inputs is not None:
            live = np.array([inputs.get(int(x), math.inf) for x in st.tolist()], float)
            take &= ~np.isinf(live)            # the live localizer did not process these
            use = take & ~np.isnan(live)
            tau[use] = live[use]
        fed = np.flatnonzero(take)
        step = np.diff(st[fed]).astype(float) * 1e-9
        gap_s = np.concatenate([np.zeros(min(1, fed.size)), missing_time(step, h)])
        self.gaps += int(np.count_nonzero(gap_s))
        mag = None if magnet is None else np.asarray(magnet, dtype=float).reshape(-1, 3)[fed]
        out, failed = self._estimate_all(theta[fed], omega[fed], tau[fed], gap_s, rebuild, mag)
        return out, fed, gap_s, failed

    def _estimate_all(self, th: Array, om: Array, tau: Array, gap_s: Array,
                      rebuild: Callable[[], Localizer] | None, magnet: Array | None = None
                      ) -> tuple[LocalizerOutput, int]:
        est = self.estimator
        run = getattr(est, 'run_sequence', None)
        if magnet is not None:
            if run is None or not hasattr(est, 'shift_magnet'):
                msg = f'estimator {est.name!r} cannot take a moving magnet'
                raise ValueError(msg)
            return run(th, om, tau, gap_s, magnet=magnet), 0
        if run is not None:
            try:
                return run(th, om, tau, gap_s), 0
            except (ValueError, FloatingPointError, ArithmeticError):
                if rebuild is None:
                    raise
                est = self.estimator = rebuild()     # start over, one sample at a time
        k = th.size
        p = np.full((k, 3), np.nan)
        cov = np.zeros((k, 3, 3))
        coupled = np.zeros(k, bool)
        valid = np.zeros(k, bool)
        mask = np.array([True])
        failed = 0
        th_l, om_l, tau_l, gap_l = th.tolist(), om.tolist(), tau.tolist(), gap_s.tolist()
        for j in range(k):
            if gap_l[j] > 0.0:
                est.notify_gap(mask, gap_l[j])
            try:
                o = est.update([th_l[j]], [om_l[j]], [tau_l[j]])
            except (ValueError, FloatingPointError, ArithmeticError):
                failed += 1
                continue
            p[j], cov[j], coupled[j], valid[j] = o.p[0], o.cov[0], o.coupled[0], o.valid[0]
        return LocalizerOutput(p=p, cov=cov, coupled=coupled, valid=valid), failed
