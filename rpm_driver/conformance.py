"""Conformance analysis of a motor driver's joint states against the contract (pure, no ROS).

``umd_driver_check`` records what a live driver publishes for a while and hands the records to
:func:`analyse`. The analysis checks what ``docs/contract.md`` requires of
``rpm/joint_states``:

* the joint name and the array lengths, and that every value is finite;
* strictly increasing, set stamps, the sample rate and its jitter, missing samples;
* the velocity against the derivative of the angle (over short windows, robust to encoder
  quantisation), with a diagnosis of the usual unit mix-ups (turns, turns/s, rpm, degrees);
* the plausibility of units: a wrapped (not unwrapped) angle, an effort too large for a torque
  (a current in mA), a measured velocity that is 1/(2 pi) or 60/(2 pi) of the command;
* the QoS of the publishers and its compatibility with the subscribers.

Every check returns figures as well as a verdict, so the report says what was measured.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from numpy.typing import NDArray

from msg_defs.topics import JOINT_NAME, QOS_DEPTH

__all__ = ['RawSample', 'CommandSample', 'EndpointQos', 'CheckConfig', 'Check', 'Report',
           'analyse', 'check_qos', 'qos_compatible', 'diagnose_ratio', 'Status']

Status = Literal['pass', 'warn', 'fail', 'skip']
Array = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class RawSample:
    """One received JointState as recorded, before any validation.

    Attributes
    ----------
    recv_ns : int
        Receive time on the checker's clock, ns.
    stamp_ns : int
        ``header.stamp``, ns.
    names, position, velocity, effort : tuple
        The message's arrays, as published.
    """

    recv_ns: int
    stamp_ns: int
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


@dataclass(frozen=True)
class CommandSample:
    """A velocity command seen on (or sent to) ``rpm/velocity_command``: recv time ns, rad/s."""

    recv_ns: int
    value: float


@dataclass(frozen=True)
class EndpointQos:
    """QoS facts of one publisher or subscriber, as plain strings (the node converts rclpy's).

    reliability : 'reliable' | 'best_effort' | 'unknown'
    durability : 'volatile' | 'transient_local' | 'unknown'
    history : 'keep_last' | 'keep_all' | 'unknown'
    depth : int, 0 when the middleware does not report it
    """

    node: str
    topic_type: str
    reliability: str
    durability: str
    history: str = 'unknown'
    depth: int = 0


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds of the checks (SI; fractions are relative)."""

    joint_name: str = JOINT_NAME
    expected_rate: float = 500.0          #: Hz, the driver's ``sample_rate``
    rate_tolerance: float = 0.1           #: |rate / expected - 1| allowed
    max_jitter: float = 0.5               #: std of stamp intervals allowed, fraction of period
    max_missing: float = 0.01             #: fraction of samples missing (stamp gaps) allowed
    min_samples: int = 20
    window: float = 0.1                   #: s, window of the velocity-vs-angle comparison
    min_window_motion: float = 0.05       #: |delta angle| in a window to use it (driver units)
    min_windows: int = 3
    velocity_tolerance: float = 0.15      #: |ratio - 1| allowed, velocity vs d(angle)/dt
    command_tolerance: float = 0.25       #: |ratio - 1| allowed, velocity vs command
    command_settle: float = 0.4           #: s after a command change before comparing
    command_hold: float = 0.8             #: s a command must be held to be compared
    min_command: float = 0.5              #: rad/s, smaller commands are not compared
    max_effort: float = 2.0               #: N*m, larger |effort| is implausible as K_t*I
    max_velocity: float = 1e4             #: rad/s
    min_depth: int = QOS_DEPTH


@dataclass(frozen=True)
class Check:
    """One verdict with its measured figures."""

    name: str
    status: Status
    detail: str
    figures: dict[str, float | int | str] = field(default_factory=dict)


@dataclass(frozen=True)
class Report:
    """All checks of one run."""

    topic: str
    duration: float
    checks: tuple[Check, ...]

    def passed(self, *, strict: bool = False) -> bool:
        """True when no check failed (with ``strict``, when none warned either)."""
        bad = {'fail', 'warn'} if strict else {'fail'}
        return not any(c.status in bad for c in self.checks)

    def by_name(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        msg = f'no check named {name!r}'
        raise KeyError(msg)

    def failed(self) -> list[str]:
        return [c.name for c in self.checks if c.status == 'fail']

    def format(self, *, strict: bool = False) -> str:
        """Human-readable report, one line per check plus its figures."""
        verdict = 'PASS' if self.passed(strict=strict) else 'FAIL'
        lines = [f'umd_driver_check: {self.topic!r} over {self.duration:.1f} s: {verdict}']
        for c in self.checks:
            lines.append(f'  [{c.status.upper():4s}] {c.name:16s} {c.detail}')
            if c.figures:
                figs = ', '.join(f'{k}={_fmt(v)}' for k, v in c.figures.items())
                lines.append(f'  {"":6s} {"":16s} ({figs})')
        if not self.passed(strict=strict):
            lines.append(f'failed: {", ".join(self.failed()) or "warnings (strict)"}')
        return '\n'.join(lines)


def _fmt(v: float | int | str) -> str:
    if isinstance(v, float):
        return f'{v:.4g}'
    return str(v)


# ---------------------------------------------------------------------------------- ratios
#: Known ratios of two quantities that should be equal, and what a driver did to produce them.
_VELOCITY_RATIOS: tuple[tuple[float, str], ...] = (
    (1.0, 'consistent'),
    (-1.0, 'the velocity has the opposite sign of the angle'),
    (TWO_PI, 'the angle looks like turns while the velocity is in rad/s'),
    (1.0 / TWO_PI, 'the velocity looks like turns/s while the angle is in rad'),
    (60.0 / TWO_PI, 'the velocity looks like rpm while the angle is in rad'),
    (60.0, 'the velocity looks like rpm while the angle is in turns'),
    (180.0 / math.pi, 'the velocity looks like deg/s while the angle is in rad'),
    (math.pi / 180.0, 'the angle looks like degrees while the velocity is in rad/s'),
    (1000.0, 'the velocity is 1000x the angle rate (mrad/s?)'),
    (0.0, 'the velocity is ~0 while the angle changes'),
)
_COMMAND_RATIOS: tuple[tuple[float, str], ...] = (
    (1.0, 'consistent'),
    (-1.0, 'the motor turns against the command (sign convention reversed)'),
    (1.0 / TWO_PI, 'the velocity looks like turns/s (and the angle probably turns)'),
    (60.0 / TWO_PI, 'the velocity looks like rpm'),
    (180.0 / math.pi, 'the velocity looks like deg/s'),
    (TWO_PI, 'the command is taken in turns/s: the motor turns 2 pi times too fast'),
    (TWO_PI / 60.0, 'the command is taken in rpm: the motor turns far too slowly'),
    (0.0, 'the motor does not follow the command'),
)


def diagnose_ratio(ratio: float, *, tolerance: float, table: str = 'velocity'
                   ) -> tuple[bool, str]:
    """Classify ``ratio`` (should be 1): ``(ok, explanation)``.

    ``table`` is 'velocity' (velocity / d(angle)/dt) or 'command' (velocity / command).
    The nearest known ratio within 15 % names the likely unit mix-up.
    """
    if not math.isfinite(ratio):
        return False, f'ratio {ratio} is not finite'
    if abs(ratio - 1.0) <= tolerance:
        return True, 'consistent'
    known = _VELOCITY_RATIOS if table == 'velocity' else _COMMAND_RATIOS
    for r, why in known[1:]:
        if (r == 0.0 and abs(ratio) < 0.05) or (r != 0.0 and abs(ratio / r - 1.0) <= 0.15):
            return False, why
    return False, 'no known unit mix-up explains it'


# ---------------------------------------------------------------------------------- QoS
def qos_compatible(pub: EndpointQos, sub: EndpointQos) -> tuple[bool, str]:
    """Whether a subscriber can receive from a publisher (DDS request/offer rules)."""
    if pub.reliability == 'best_effort' and sub.reliability == 'reliable':
        return False, (f'{sub.node} requests reliable but {pub.node} offers best effort')
    if pub.durability == 'volatile' and sub.durability == 'transient_local':
        return False, (f'{sub.node} requests transient local but {pub.node} offers volatile')
    if 'unknown' in (pub.reliability, sub.reliability, pub.durability, sub.durability):
        return True, 'compatible as far as the middleware reports'
    return True, 'compatible'


def check_qos(publishers: Sequence[EndpointQos], subscribers: Sequence[EndpointQos], *,
              expected_type: str = 'sensor_msgs/msg/JointState',
              min_depth: int = QOS_DEPTH) -> Check:
    """The contract's publisher QoS (reliable, volatile, keep-last >= 100) and compatibility.

    A reliable, volatile publisher matches both reliable and best-effort (sensor-data)
    subscribers; a best-effort publisher reaches no reliable subscriber, which fails.
    """
    if not publishers:
        return Check('qos', 'fail', 'no publisher on the topic', {'publishers': 0})
    problems: list[str] = []
    notes: list[str] = []
    for p in publishers:
        if p.topic_type != expected_type:
            problems.append(f'{p.node} publishes {p.topic_type}, expected {expected_type}')
        if p.reliability == 'best_effort':
            problems.append(f'{p.node} is best effort: reliable subscribers (the observer) '
                            'receive nothing; the contract requires reliable')
        elif p.reliability != 'reliable':
            notes.append(f'{p.node} reliability {p.reliability}')
        if p.durability == 'transient_local':
            notes.append(f'{p.node} is transient local (compatible, contract says volatile)')
        if p.history == 'keep_last' and 0 < p.depth < min_depth:
            notes.append(f'{p.node} history depth {p.depth} < {min_depth}')
    if len(publishers) > 1:
        notes.append(f'{len(publishers)} publishers on one joint-state topic')
    for s in subscribers:
        for p in publishers:
            ok, why = qos_compatible(p, s)
            if not ok:
                problems.append(why)
    figs: dict[str, float | int | str] = {
        'publishers': len(publishers), 'subscribers': len(subscribers),
        'reliability': ','.join(sorted({p.reliability for p in publishers})),
        'durability': ','.join(sorted({p.durability for p in publishers})),
        'depth': ','.join(str(p.depth) for p in publishers)}
    if problems:
        return Check('qos', 'fail', '; '.join(problems + notes), figs)
    if notes:
        return Check('qos', 'warn', '; '.join(notes), figs)
    return Check('qos', 'pass', 'reliable, volatile; matches reliable and best-effort '
                 'subscribers', figs)


# ---------------------------------------------------------------------------------- samples
def _content_checks(samples: Sequence[RawSample], cfg: CheckConfig) -> list[Check]:
    n = len(samples)
    names_bad = [s.names for s in samples if list(s.names) != [cfg.joint_name]]
    if names_bad:
        seen = sorted({repr(list(x)) for x in names_bad})[:3]
        c_names = Check('joint_names', 'fail',
                        f'names {", ".join(seen)} != [{cfg.joint_name!r}] in '
                        f'{len(names_bad)}/{n} samples (rpm_driver_adapter input_joint_name '
                        'renames)', {'bad': len(names_bad), 'total': n})
    else:
        c_names = Check('joint_names', 'pass', f'[{cfg.joint_name!r}] in {n}/{n}',
                        {'total': n})
    bad_len: dict[str, int] = {}
    for s in samples:
        k = len(s.names)
        for fname in ('position', 'velocity', 'effort'):
            if len(getattr(s, fname)) != k or k != 1:
                bad_len[fname] = bad_len.get(fname, 0) + 1
    if bad_len:
        ex = samples[0]
        hint = ''
        if bad_len.get('effort') and not ex.effort:
            hint = '; effort is empty but the observer needs the measured current (K_t*I)'
        c_len = Check('array_lengths', 'fail',
                      'expected 1 name and 1 value each; bad: '
                      + ', '.join(f'{k} in {v}/{n}' for k, v in bad_len.items()) + hint,
                      {f'bad_{k}': v for k, v in bad_len.items()})
    else:
        c_len = Check('array_lengths', 'pass', '1 name, 1 position, 1 velocity, 1 effort')
    nonfinite = {'position': 0, 'velocity': 0, 'effort': 0}
    for s in samples:
        for fname in nonfinite:
            if any(not math.isfinite(float(v)) for v in getattr(s, fname)):
                nonfinite[fname] += 1
    total_nf = sum(nonfinite.values())
    c_fin = Check('finite', 'fail' if total_nf else 'pass',
                  (f'non-finite values in {total_nf} arrays' if total_nf
                   else 'every value finite'), {f'nonfinite_{k}': v for k, v in
                                                nonfinite.items()})
    return [c_names, c_len, c_fin]


def _stamp_checks(stamps: NDArray[np.int64], recv: NDArray[np.int64], cfg: CheckConfig
                  ) -> list[Check]:
    n = len(stamps)
    if n < 2:
        return [Check('stamps', 'skip', 'fewer than 2 samples'),
                Check('rate', 'fail' if n == 0 else 'skip', 'not enough samples')]
    d = np.diff(stamps)
    dup, back = int(np.sum(d == 0)), int(np.sum(d < 0))
    zero = int(np.sum(stamps == 0))
    offset = float(np.median(recv - stamps)) * 1e-9
    figs: dict[str, float | int | str] = {'duplicates': dup, 'backwards': back,
                                          'zero_stamps': zero, 'recv_minus_stamp_s': offset}
    if zero == n:
        c_st = Check('stamps', 'fail', 'header.stamp is never set (always 0)', figs)
    elif dup or back or zero:
        c_st = Check('stamps', 'fail', f'{dup} duplicate, {back} backwards, {zero} zero stamps; '
                     'stamps must strictly increase', figs)
    elif abs(offset) > 1.0:
        c_st = Check('stamps', 'warn', f'strictly increasing, but {offset:.3g} s off this '
                     "host's clock (simulated time, or an unsynchronised driver clock?)", figs)
    else:
        c_st = Check('stamps', 'pass', 'strictly increasing', figs)
    # rate and jitter from the stamps (sorted, unique), arrival rate from the receive times
    su = np.unique(stamps)
    out = [c_st]
    if len(su) < 3:
        out.append(Check('rate', 'fail', 'fewer than 3 distinct stamps'))
        return out
    ds = np.diff(su) * 1e-9
    med = float(np.median(ds))
    span = (su[-1] - su[0]) * 1e-9
    rate = (len(su) - 1) / span if span > 0 else math.inf
    rspan = (recv.max() - recv.min()) * 1e-9
    rate_recv = (n - 1) / rspan if rspan > 0 else math.inf
    missing = int(np.sum(np.maximum(np.rint(ds / med) - 1, 0))) if med > 0 else 0
    period = 1.0 / cfg.expected_rate
    jit = float(np.std(ds))
    p99 = float(np.percentile(np.abs(ds - med), 99))
    dr = np.diff(np.sort(recv)) * 1e-9
    figs = {'rate_hz': rate, 'expected_hz': cfg.expected_rate, 'rate_recv_hz': rate_recv,
            'missing': missing}
    rel = rate / cfg.expected_rate - 1.0
    if abs(rel) > cfg.rate_tolerance:
        out.append(Check('rate', 'fail', f'{rate:.1f} Hz from the stamps, expected '
                         f'{cfg.expected_rate:.1f} Hz +- {100 * cfg.rate_tolerance:.0f} % (set '
                         'sample_rate to match, or fix the driver)', figs))
    elif missing > cfg.max_missing * len(su):
        out.append(Check('rate', 'fail', f'{missing} samples missing (gaps in the stamps)',
                         figs))
    else:
        out.append(Check('rate', 'pass', f'{rate:.1f} Hz (expected {cfg.expected_rate:.1f})',
                         figs))
    jfigs: dict[str, float | int | str] = {
        'stamp_std_ms': jit * 1e3, 'stamp_p99_ms': p99 * 1e3, 'max_gap_ms': float(ds.max()) * 1e3,
        'recv_std_ms': float(np.std(dr)) * 1e3 if len(dr) else 0.0,
        'recv_max_gap_ms': float(dr.max()) * 1e3 if len(dr) else 0.0}
    if jit > cfg.max_jitter * period:
        out.append(Check('jitter', 'fail', f'stamp interval std {jit * 1e3:.3g} ms > '
                         f'{cfg.max_jitter:.2g} x the period', jfigs))
    else:
        out.append(Check('jitter', 'pass', f'stamp interval std {jit * 1e3:.3g} ms', jfigs))
    return out


def _clean_series(samples: Sequence[RawSample], cfg: CheckConfig
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64], Array, Array, Array]:
    """Samples usable for the numeric checks: one finite value each, strictly newer stamp."""
    rec, st, th, w, ef = [], [], [], [], []
    last = None
    for s in samples:
        idx = s.names.index(cfg.joint_name) if cfg.joint_name in s.names else 0
        try:
            vals = (float(s.position[idx]), float(s.velocity[idx]),
                    float(s.effort[idx]) if len(s.effort) > idx else 0.0)
        except IndexError:
            continue
        if not all(math.isfinite(v) for v in vals):
            continue
        if last is not None and s.stamp_ns <= last:
            continue
        last = s.stamp_ns
        rec.append(s.recv_ns)
        st.append(s.stamp_ns)
        th.append(vals[0])
        w.append(vals[1])
        ef.append(vals[2])
    return (np.array(rec, dtype=np.int64), np.array(st, dtype=np.int64),
            np.array(th), np.array(w), np.array(ef))


def _jumps(theta: Array) -> tuple[int, float]:
    """Steps of the angle far larger than its typical step: (count, median jump size)."""
    if len(theta) < 3:
        return 0, 0.0
    d = np.abs(np.diff(theta))
    typ = float(np.median(d))
    big = d[(d > 50.0 * typ) & (d > 0.2)]
    return int(len(big)), float(np.median(big)) if len(big) else 0.0


def _velocity_check(t: Array, theta: Array, omega: Array, cfg: CheckConfig
                    ) -> tuple[Check, Check]:
    """Velocity vs d(angle)/dt over windows, and the angle's continuity."""
    njump, jsize = _jumps(theta)
    if njump:
        unit = ('rad wrapped at 2 pi' if abs(jsize - TWO_PI) < 0.5 else
                'turns wrapped at 1' if abs(jsize - 1.0) < 0.1 else
                'degrees wrapped at 360' if abs(jsize - 360.0) < 20 else 'unknown')
        c_cont = Check('angle_continuity', 'fail',
                       f'the angle jumps {njump} times by ~{jsize:.4g} ({unit}); the contract '
                       'requires an unwrapped, continuous angle', {'jumps': njump,
                                                                   'jump_size': jsize})
    else:
        c_cont = Check('angle_continuity', 'pass', 'no jumps (unwrapped)',
                       {'range': float(np.ptp(theta)) if len(theta) else 0.0})
    if len(t) < 3:
        return Check('velocity', 'skip', 'not enough samples'), c_cont
    dt = np.diff(t)
    inc = omega[1:] * dt                    # backward-difference convention of a driver
    dth = np.diff(theta)
    jump = np.abs(dth) > np.maximum(50.0 * np.median(np.abs(dth)), 0.2) if njump else \
        np.zeros(len(dth), dtype=bool)
    edges = np.arange(t[0], t[-1] + cfg.window, cfg.window)
    k = np.clip(np.searchsorted(edges, t[1:], side='right') - 1, 0, None)
    ratios, nmoved, nvel_only = [], 0, 0
    for w in np.unique(k):
        m = (k == w)
        if jump[m].any():
            continue
        a, b = float(dth[m].sum()), float(inc[m].sum())
        if abs(a) >= cfg.min_window_motion:
            nmoved += 1
            ratios.append(b / a)
        elif abs(b) >= cfg.min_window_motion:
            nvel_only += 1
    figs: dict[str, float | int | str] = {'windows_moving': nmoved,
                                          'mean_abs_velocity': float(np.mean(np.abs(omega)))}
    if nvel_only >= cfg.min_windows and nvel_only > nmoved:
        return Check('velocity', 'fail', f'velocity reported in {nvel_only} windows while the '
                     'angle stays constant', figs), c_cont
    if nmoved < cfg.min_windows:
        return Check('velocity', 'skip', 'the motor hardly moved: velocity and unit checks '
                     'need motion (run with --command-velocity, motor free to turn)',
                     figs), c_cont
    r = float(np.median(ratios))
    figs['velocity_over_dangle_dt'] = r
    figs['ratio_iqr'] = float(np.subtract(*np.percentile(ratios, [75, 25])))
    ok, why = diagnose_ratio(r, tolerance=cfg.velocity_tolerance, table='velocity')
    if ok:
        return Check('velocity', 'pass', f'velocity = {r:.3f} x d(angle)/dt', figs), c_cont
    return Check('velocity', 'fail', f'velocity = {r:.4g} x d(angle)/dt: {why}', figs), c_cont


def _command_check(recv: NDArray[np.int64], omega: Array, commands: Sequence[CommandSample],
                   cfg: CheckConfig) -> Check:
    """Measured velocity against commands held long enough to settle."""
    if not commands:
        return Check('command_units', 'skip', 'no velocity commands seen (turns vs rad with a '
                     'consistent velocity cannot be told apart without one)')
    cmds = sorted(commands, key=lambda c: c.recv_ns)
    runs: list[tuple[int, int, float]] = []   # (start ns, end ns, value)
    start, val = cmds[0].recv_ns, cmds[0].value
    for c in cmds[1:]:
        if abs(c.value - val) > max(0.05 * abs(val), 0.05):
            runs.append((start, c.recv_ns, val))
            start, val = c.recv_ns, c.value
    end = int(max(recv.max() if len(recv) else 0, cmds[-1].recv_ns))
    runs.append((start, end, val))
    ratios, used = [], 0
    for a, b, v in runs:
        if abs(v) < cfg.min_command or (b - a) * 1e-9 < cfg.command_hold:
            continue
        m = (recv >= a + cfg.command_settle * 1e9) & (recv <= b)
        if m.sum() < 10:
            continue
        used += 1
        ratios.append(float(np.mean(omega[m])) / v)
    if not ratios:
        return Check('command_units', 'skip', f'no command of at least {cfg.min_command} rad/s '
                     f'held for {cfg.command_hold} s', {'commands': len(cmds)})
    r = float(np.median(ratios))
    figs: dict[str, float | int | str] = {'velocity_over_command': r, 'holds': used}
    ok, why = diagnose_ratio(r, tolerance=cfg.command_tolerance, table='command')
    if ok:
        return Check('command_units', 'pass', f'measured velocity = {r:.3f} x command', figs)
    return Check('command_units', 'fail', f'measured velocity = {r:.4g} x command: {why}',
                 figs)


def _magnitude_check(omega: Array, effort: Array, cfg: CheckConfig) -> Check:
    figs: dict[str, float | int | str] = {
        'max_abs_velocity': float(np.max(np.abs(omega))) if len(omega) else 0.0,
        'max_abs_effort': float(np.max(np.abs(effort))) if len(effort) else 0.0,
        'effort_std': float(np.std(effort)) if len(effort) else 0.0}
    probs = []
    if figs['max_abs_velocity'] > cfg.max_velocity:  # type: ignore[operator]
        probs.append(f'velocity up to {figs["max_abs_velocity"]:.4g} > {cfg.max_velocity:g} '
                     'rad/s is implausible')
    if figs['max_abs_effort'] > cfg.max_effort:  # type: ignore[operator]
        probs.append(f'effort up to {figs["max_abs_effort"]:.4g} > {cfg.max_effort:g} N*m is '
                     'implausible as K_t*I: it looks like a current in mA (or A) or a raw value')
    if probs:
        return Check('magnitudes', 'fail', '; '.join(probs), figs)
    if len(effort) and not np.any(effort):
        return Check('magnitudes', 'warn', 'effort is always exactly 0: the observer needs the '
                     'measured current', figs)
    return Check('magnitudes', 'pass', 'velocity and effort within plausible ranges', figs)


def analyse(samples: Sequence[RawSample], *, topic: str = 'rpm/joint_states',
            duration: float = 0.0, config: CheckConfig | None = None,
            commands: Sequence[CommandSample] = (),
            publishers: Sequence[EndpointQos] | None = None,
            subscribers: Sequence[EndpointQos] = ()) -> Report:
    """Run every check on the recorded samples (in arrival order).

    Parameters
    ----------
    samples : sequence of RawSample
    topic : str
        For the report only.
    duration : float, s
        How long the checker listened (for the report).
    config : CheckConfig, optional
    commands : sequence of CommandSample
        Velocity commands seen during the run, rad/s (contract units).
    publishers, subscribers : sequence of EndpointQos, optional
        QoS facts of the topic's endpoints; ``publishers=None`` skips the QoS check.
    """
    cfg = config or CheckConfig()
    n = len(samples)
    checks: list[Check] = []
    if n < cfg.min_samples:
        checks.append(Check('received', 'fail', f'{n} samples (need >= {cfg.min_samples}): is '
                            'the driver publishing on this topic, with a compatible QoS?',
                            {'samples': n}))
    else:
        checks.append(Check('received', 'pass', f'{n} samples', {'samples': n}))
    if publishers is not None:
        checks.append(check_qos(publishers, subscribers, min_depth=cfg.min_depth))
    if n == 0:
        return Report(topic, duration, tuple(checks))
    checks += _content_checks(samples, cfg)
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    recv = np.array([s.recv_ns for s in samples], dtype=np.int64)
    checks += _stamp_checks(stamps, recv, cfg)
    rc, st, th, w, ef = _clean_series(samples, cfg)
    c_vel, c_cont = _velocity_check((st - (st[0] if len(st) else 0)) * 1e-9, th, w, cfg)
    checks += [c_cont, c_vel, _command_check(rc, w, commands, cfg), _magnitude_check(w, ef, cfg)]
    return Report(topic, duration, tuple(checks))
