"""The observer's per-sample rules, once, for the live node and every offline path (pure).

A contract joint-state sample is validated (:func:`msg_defs.validate.check_joint_state`: joint
name, lengths, finiteness, plausible magnitudes, a stamp newer than the last accepted one); an
accepted sample whose stamp step is a data gap (:func:`msg_defs.validate.missing_time`) restarts
the DOB; the DOB then gives the torque estimate for that sample's stamp.

:meth:`ObserverStream.push` applies the rules to one sample (the node); :meth:`ObserverStream.run`
applies them to a whole recording at once, vectorised (re-estimation), and is tested equal to a
loop of :meth:`push`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.topics import JOINT_NAME
from msg_defs.validate import (MAX_ABS_EFFORT, MAX_ABS_VELOCITY, JointSample,
                               check_joint_state, missing_time, reason_key)
from rpm_observer.dob import DisturbanceObserver, DobConfig, observer_input, q_recursion, \
    smoothed_speed, speed_residual
from umd_physics.qfilter import q_coefficient

__all__ = ['TorqueSample', 'ObserverRun', 'ObserverStream']

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TorqueSample:
    """The observer's output for one accepted sample."""

    sample: JointSample
    torque: float        #: T_est, N*m
    step_s: float        #: s since the previous accepted sample (0.0 for the first)
    gap: bool            #: the step was a data gap; the DOB restarted at this sample


@dataclass
class ObserverRun:
    """:meth:`ObserverStream.run` over a recording of k samples, of which m were accepted."""

    accepted: NDArray[np.intp]      #: (m,) indices of the accepted samples
    torque: Array                   #: (m,) T_est, N*m
    restarts: list[int]             #: positions in ``accepted`` where the DOB (re)started
    rejected: dict[str, int]        #: reason key -> count


class ObserverStream:
    """Validation, gap handling and the DOB for one joint-state stream.

    Parameters
    ----------
    cfg : DobConfig
        The observer's motor model and cut-off.
    joint_name : str
        The joint whose samples are used.
    """

    def __init__(self, cfg: DobConfig, *, joint_name: str = JOINT_NAME) -> None:
        self.cfg = cfg
        self.joint_name = joint_name
        self.dob = DisturbanceObserver(cfg, 1)
        self.last_stamp: int | None = None
        self.samples = 0
        self.gaps = 0

    def configure(self, cfg: DobConfig) -> None:
        """A new model: the DOB restarts at the next sample."""
        self.cfg = cfg
        self.dob = DisturbanceObserver(cfg, 1)

    def push(self, *, stamp_ns: int, names: Sequence[str], position: Sequence[float],
             velocity: Sequence[float], effort: Sequence[float]) -> TorqueSample | str:
        """One JointState's fields; returns the torque, or the reason the sample is refused."""
        s = check_joint_state(stamp_ns=stamp_ns, names=names, position=position,
                              velocity=velocity, effort=effort, last_stamp_ns=self.last_stamp,
                              joint_name=self.joint_name)
        if isinstance(s, str):
            return s
        h = 1.0 / self.cfg.sample_rate
        step = 0.0 if self.last_stamp is None else (s.stamp_ns - self.last_stamp) * 1e-9
        gap = self.last_stamp is not None and missing_time(step, h) > 0.0
        if gap:
            self.gaps += 1
            self.dob.reset()
        self.last_stamp = s.stamp_ns
        self.samples += 1
        t_est = float(self.dob.update([s.effort], [s.omega], theta=[s.theta])[0])
        if not math.isfinite(t_est):  # pragma: no cover - finite inputs give finite output
            self.dob.reset()
            return 'non-finite torque estimate'
        return TorqueSample(sample=s, torque=t_est, step_s=step, gap=gap)

    def run(self, stamps: Sequence[int], theta: Sequence[float], omega: Sequence[float],
            effort: Sequence[float], names: Sequence[Sequence[str]] | None = None, *,
            start_ns: int | None = None) -> ObserverRun:
        """The rules of :meth:`push` over a whole recording in arrival order, vectorised.

        Parameters
        ----------
        stamps : sequence of int, shape (k,), ns
        theta, omega, effort : sequences of float, shape (k,), rad, rad/s, N*m
            The joint's values (NaN where a message had none).
        names : joint names per sample, or None for this stream's joint everywhere
        start_ns : int, optional
            Use only samples stamped at or after this (a node started during the recording);
            earlier samples still count their rejections.

        The sequential rule is "accept a sample whose values pass and whose stamp is newer than
        the last accepted one". The newest accepted stamp before sample i is the running
        maximum of the stamps of the value-valid samples before i (one refused for its stamp is
        no newer than that maximum anyway), so the rule needs no loop; the reasons of the few
        refused samples come from :func:`check_joint_state` itself. The stream's own state is
        not changed.
        """
        st = np.asarray(stamps, dtype=np.int64)
        if st.size == 0:
            return ObserverRun(np.zeros(0, np.intp), np.zeros(0), [], {})
        accepted, rejected = self.validate(stamps, theta, omega, effort, names, start_ns=start_ns)
        w, ef, th = (np.asarray(v, dtype=float) for v in (omega, effort, theta))
        step = np.diff(st[accepted]).astype(float) * 1e-9
        h = 1.0 / self.cfg.sample_rate
        restarts = [0, *(np.flatnonzero(missing_time(step, h) > 0.0) + 1).tolist()] \
            if accepted.size else []
        tq = np.zeros(accepted.size)
        ef_a, w_a, th_a = ef[accepted], w[accepted], th[accepted]
        bounds = [*restarts, accepted.size]
        for a, b in zip(bounds[:-1], bounds[1:]):
            tq[a:b] = self._dob_segment(ef_a[a:b], w_a[a:b], th_a[a:b])
        return ObserverRun(accepted=accepted, torque=tq, restarts=restarts, rejected=rejected)

    def validate(self, stamps: Sequence[int], theta: Sequence[float], omega: Sequence[float],
                 effort: Sequence[float], names: Sequence[Sequence[str]] | None = None, *,
                 start_ns: int | None = None) -> tuple[NDArray[np.intp], dict[str, int]]:
        """The validation of :meth:`run` alone: (accepted indices, refusals by reason)."""
        jn = self.joint_name
        st = np.asarray(stamps, dtype=np.int64)
        k = st.size
        if k == 0:
            return np.zeros(0, np.intp), {}
        th, w, ef = (np.asarray(v, dtype=float) for v in (theta, omega, effort))
        want = [jn]
        names_ok = np.ones(k, bool) if names is None else np.fromiter(
            (list(nm) == want for nm in names), dtype=bool, count=k)
        with np.errstate(invalid='ignore'):
            vals_ok = (np.isfinite(th) & np.isfinite(w) & np.isfinite(ef)
                       & (np.abs(w) <= MAX_ABS_VELOCITY) & (np.abs(ef) <= MAX_ABS_EFFORT))
        ok = names_ok & vals_ok
        eligible = ok if start_ns is None else ok & (st >= start_ns)
        lowest = np.iinfo(np.int64).min
        running = np.maximum.accumulate(np.where(eligible, st, lowest))
        last = np.empty(k, np.int64)
        last[0] = lowest
        last[1:] = running[:-1]
        has_last = last != lowest
        stale = ok & has_last & (st <= last)
        accepted = np.flatnonzero(eligible & ~stale)
        rejected: dict[str, int] = {}
        for i in np.flatnonzero(~ok | stale).tolist():
            reason = check_joint_state(stamp_ns=int(st[i]), names=want if names is None
                                       else names[i], position=(theta[i],),
                                       velocity=(omega[i],), effort=(effort[i],), joint_name=jn,
                                       last_stamp_ns=int(last[i]) if has_last[i] else None)
            key = reason_key(reason) if isinstance(reason, str) else 'unknown'
            rejected[key] = rejected.get(key, 0) + 1
        return accepted, rejected

    def _dob_segment(self, tau: Array, w: Array, theta: Array) -> Array:
        """:meth:`DisturbanceObserver.update` over one restart-free segment, vectorised
        (bit-identical: the first sample initialises the filter, then
        :func:`rpm_observer.dob.q_recursion`)."""
        c = self.cfg
        jg = c.rotor_inertia * c.observer_cutoff
        u = observer_input(c, tau, w, theta, jg, c.viscous_friction)
        if u.size == 0:
            return u
        a = q_coefficient(c.observer_cutoff, 1.0 / c.sample_rate)
        out = q_recursion(u, a) - jg * w
        if c.speed_residual_table:
            out = out - speed_residual(c, smoothed_speed(w, 1.0 / c.sample_rate), theta)
        return out
