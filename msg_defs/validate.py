"""Validation of incoming samples, independent of ROS (so bags and live nodes share it)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from msg_defs.liveness import Throttle
from msg_defs.topics import JOINT_NAME

__all__ = ['JointSample', 'check_joint_state', 'select_joint', 'RejectionCounter',
           'MAX_ABS_VELOCITY', 'MAX_ABS_EFFORT', 'GAP_PERIODS', 'missing_time', 'reason_key']

#: rad/s; a larger |velocity| is rejected as implausible
MAX_ABS_VELOCITY = 1e4
#: N*m; a larger |effort| is rejected as implausible
MAX_ABS_EFFORT = 100.0
#: A stamp step of more than this many nominal sample periods is a data gap.
GAP_PERIODS = 3.0


def missing_time(step_s: Any, period_s: float) -> Any:
    """Seconds of data missing before a sample that came ``step_s`` after the previous one.

    The step is a data gap when it exceeds :data:`GAP_PERIODS` nominal periods ``period_s``;
    then ``step_s - period_s`` is missing (positive), else 0.0. The observer restarts its
    filter at a gap, and the localizer widens its state by the missing time. ``step_s`` may be
    a float or an ndarray of steps (then an ndarray).
    """
    if isinstance(step_s, np.ndarray):
        return np.where(step_s > GAP_PERIODS * period_s, step_s - period_s, 0.0)
    return step_s - period_s if step_s > GAP_PERIODS * period_s else 0.0


@dataclass(frozen=True)
class JointSample:
    """One validated contract joint-state sample (SI)."""

    stamp_ns: int
    theta: float     #: rad, unwrapped
    omega: float     #: rad/s
    effort: float    #: N*m, K_t * measured current


def select_joint(*, names: Sequence[str], position: Sequence[float],
                 velocity: Sequence[float], effort: Sequence[float], joint_name: str
                 ) -> tuple[float, float, float] | str:
    """Pick one joint's values out of a JointState with any number of joints, in any order.

    This is how ``joint_state_broadcaster`` publishes: every joint of the robot in one message.
    Only the selected joint's values are returned; the other joints' values are not looked at
    (their NaN is not ours to reject).

    Parameters
    ----------
    names : sequence of str, shape (n,)
        The message's joint names.
    position, velocity, effort : sequence of float, shape (n,) each
        rad, rad/s, N*m; one value per name.
    joint_name : str
        The joint to select.

    Returns
    -------
    (theta, omega, effort) : tuple of float
        The selected joint's values (rad, rad/s, N*m), not yet checked for finiteness.
    reason : str
        Why no value can be selected: the joint is missing or named twice (key ``joint``), or
        an array's length is not the number of names (key ``array``).
    """
    nm = list(names)
    n = len(nm)
    count = nm.count(joint_name)
    if count == 0:
        return f'joint {joint_name!r} missing from the joint names {nm!r}'
    if count > 1:
        return f'joint {joint_name!r} named {count} times in {nm!r}'
    if not (len(position) == len(velocity) == len(effort) == n):
        return (f'array lengths position={len(position)} velocity={len(velocity)} '
                f'effort={len(effort)}, expected {n} each (one per joint name)')
    j = nm.index(joint_name)
    return float(position[j]), float(velocity[j]), float(effort[j])


def check_joint_state(*, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                      velocity: Sequence[float], effort: Sequence[float],
                      last_stamp_ns: int | None, joint_name: str = JOINT_NAME,
                      max_abs_velocity: float = MAX_ABS_VELOCITY,
                      max_abs_effort: float = MAX_ABS_EFFORT
                      ) -> JointSample | str:
    """Validate one JointState's fields against the contract.

    The message may carry any number of joints in any order (:func:`select_joint`); only
    ``joint_name``'s values are checked. Returns the :class:`JointSample`, or a short reason
    (str) why it is rejected: the joint missing or named twice, array lengths that differ from
    the number of names, NaN/Inf in our joint, implausible magnitudes, or a stamp not newer
    than the previous accepted one. The reason's first word is its counting key.
    """
    sel = select_joint(names=names, position=position, velocity=velocity, effort=effort,
                       joint_name=joint_name)
    if isinstance(sel, str):
        return sel
    th, w, tau = sel
    if not (math.isfinite(th) and math.isfinite(w) and math.isfinite(tau)):
        return f'non-finite value (position={th}, velocity={w}, effort={tau})'
    if abs(w) > max_abs_velocity:
        return f'velocity {w} rad/s exceeds the plausible {max_abs_velocity}'
    if abs(tau) > max_abs_effort:
        return f'effort {tau} N*m exceeds the plausible {max_abs_effort}'
    if last_stamp_ns is not None and stamp_ns <= last_stamp_ns:
        return f'stamp {stamp_ns} ns is not newer than the previous {last_stamp_ns} ns'
    return JointSample(stamp_ns=stamp_ns, theta=th, omega=w, effort=tau)


def reason_key(reason: str) -> str:
    """The key a rejection is counted under: the reason's first word."""
    return reason.split(' ')[0] if reason else 'unknown'


@dataclass
class RejectionCounter:
    """Counts rejections by reason and decides when a log line is due (rate-limited)."""

    period_s: float = 2.0
    total: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)
    _log: Throttle | None = None

    def reject(self, reason: str, now_s: float) -> str | None:
        """Count one rejection; return a log message when one is due, else None."""
        self.total += 1
        key = reason_key(reason)
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        if self._log is None:
            self._log = Throttle(self.period_s)
        if (n := self._log.due(now_s)) is None:
            return None
        return f'rejected {n} sample(s) since last report ({self.total} total): {reason}'
