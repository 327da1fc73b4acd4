"""Validation of incoming samples, independent of ROS (so bags and live nodes share it)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from msg_defs.topics import JOINT_NAME

__all__ = ['JointSample', 'check_joint_state', 'RejectionCounter', 'MAX_ABS_VELOCITY',
           'MAX_ABS_EFFORT', 'GAP_PERIODS', 'missing_time', 'reason_key']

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


def check_joint_state(*, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                      velocity: Sequence[float], effort: Sequence[float],
                      last_stamp_ns: int | None, joint_name: str = JOINT_NAME,
                      max_abs_velocity: float = MAX_ABS_VELOCITY,
                      max_abs_effort: float = MAX_ABS_EFFORT
                      ) -> JointSample | str:
    """Validate one JointState's fields against the contract.

    Returns the :class:`JointSample`, or a short reason (str) why it is rejected: wrong joint
    names, mismatched or empty arrays, NaN/Inf, implausible magnitudes, or a stamp not newer
    than the previous accepted one.
    """
    if list(names) != [joint_name]:
        return f'joint names {list(names)!r} != [{joint_name!r}]'
    if not (len(position) == len(velocity) == len(effort) == 1):
        return (f'array lengths position={len(position)} velocity={len(velocity)} '
                f'effort={len(effort)}, expected 1 each')
    th, w, tau = float(position[0]), float(velocity[0]), float(effort[0])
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
    _last_log: float = -math.inf
    _since_log: int = 0

    def reject(self, reason: str, now_s: float) -> str | None:
        """Count one rejection; return a log message when one is due, else None."""
        self.total += 1
        key = reason_key(reason)
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        self._since_log += 1
        if now_s - self._last_log >= self.period_s:
            n, self._since_log, self._last_log = self._since_log, 0, now_s
            return f'rejected {n} sample(s) since last report ({self.total} total): {reason}'
        return None
