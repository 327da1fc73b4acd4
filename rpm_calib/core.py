"""Identification of the drive's inertia, friction and cogging from a run without the roller.

The motor's own equation, with nothing coupled,

    K_t I (1 + r(theta)) = J dOmega/dt + B Omega + T_c sign(Omega) + dT |sign(Omega)| + C(theta),
    C(theta) = sum_k a_k cos(k theta) + b_k sin(k theta),
    r(theta) = sum_k c_k cos(k theta) + d_k sin(k theta)   (the torque constant's ripple),

is, moved to K_t I = ... - K_t I r(theta), linear in the unknowns (J, B, T_c, dT, a_1, b_1,
..., c_1, d_1, ...). It is integrated over windows [t_a, t_b] so that no derivative of the
coarse velocity is needed:

    int K_t I dt = J (Omega_b - Omega_a) + B (theta_b - theta_a) + T_c int sign(Omega) dt
                   + dT int |sign(Omega)| dt + sum_k a_k int cos(k theta) dt + b_k int sin...
                   - sum_k c_k int K_t I cos(k theta) dt + d_k int K_t I sin(k theta) dt.

Cogging and ripple are both fixed to the angle; the ripple's torque scales with the current,
so it flips with the friction when the motor turns the other way, and the two directions of
the motion tell them apart.

``K_t I`` is the JointState effort, the angle is the precise unwrapped encoder angle, and the
velocities at the window boundaries come from a local quadratic (Savitzky-Golay) fit of the
angle. Boundaries are only placed where the speed is steady, so a window that holds a velocity
ramp reaches from the steady speed before it to the steady speed after it and J is seen
through the current the drive needed to accelerate. The integrals use the trapezoid rule on
the samples; the least-squares weights are 1/duration (the variance of an integrated white
noise grows with the window). Uncertainties are the residual-scaled covariance.

What cannot be identified is refused with a reason (:class:`msg_defs.errors.CalibrationRefused`):
one direction only (T_c and dT are then one constant), too few distinct speeds (B against
T_c), no velocity change (J), no slow turn covering the revolution (the cogging map), and a
coupled roller: its torque at 2 theta changes from one speed or direction to the next (its
lag does), while cogging against the encoder angle does not; and a ripple larger than a
motor's (``max_ripple``), which is what a roller's direction-dependent 2 theta torque would be
read as if the roller check missed it. K_t is not identifiable at all without a torque
reference: every term above scales with it; the datasheet value stays (the ripple is relative
to it).

Pure numpy/scipy, no ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import CalibrationRefused, ParameterError
from msg_defs.params import PhysicalParams, check_range
from umd_physics.friction import harmonic_basis

__all__ = ['CalibConfig', 'Calibration', 'Windows', 'identify', 'make_windows', 'Recording',
           'motion_setpoint',
           'calibration_motion', 'MotionConfig', 'KT_NOTE', 'summary_lines', 'base_motion_end',
           'fit_2theta', 'shrink_2theta']

Array = NDArray[np.float64]

KT_NOTE = ('K_t is not identifiable without a torque reference (every identified torque scales '
           'with it); the datasheet value is kept')


@dataclass(frozen=True)
class CalibConfig:
    """Settings of the identification. SI units.

    Attributes
    ----------
    harmonics : int
        Highest cogging order K identified (2K coefficients).
    ripple_harmonics : int
        Highest order R of the torque constant's ripple identified (2R relative coefficients;
        0: none). The orders up to 4 are those that fall on the roller's 2 theta carrier and
        its harmonic.
    max_ripple : float
        An identified ripple amplitude above this (relative, at any order) is refused.
    ripple_sigma_max : float
        The ripple is left out (with a note) when its one-sigma would exceed this (relative):
        on a drive with little friction the current is too small to show it.
    window : int
        Samples between candidate window boundaries.
    fit_half : int
        Half-width (samples) of the local angle fit for the boundary speeds (short, so that
        the speed ripple cogging causes is seen where it matters).
    steady_half : int
        Half-width (samples) of the wider fit whose acceleration decides what is steady.
    steady_accel : float, rad/s^2
        A boundary needs |dOmega/dt| below this (ramps of the motion are far steeper).
    min_speed : float, rad/s
        Windows where the speed drops below this are dropped (reversals, Stribeck, stiction).
    min_speeds : int
        Distinct steady speeds needed in each direction.
    speed_tolerance : float
        Relative difference of two speeds that counts as distinct.
    min_velocity_change : float, rad/s
        The velocity change that counts as a step for the inertia.
    roller_sigma : float
        Per-speed 2 theta deviation, in standard deviations, that reveals a roller.
    roller_floor : float, N*m
        ... and that is also at least this large.
    max_window_s : float, s
        Longer windows (a run that never becomes steady) are dropped.
    """

    harmonics: int = 12
    ripple_harmonics: int = 4
    max_ripple: float = 0.05
    ripple_sigma_max: float = 0.01
    window: int = 10
    fit_half: int = 8
    steady_half: int = 25
    steady_accel: float = 4.0
    min_speed: float = 1.0
    min_speeds: int = 3
    speed_tolerance: float = 0.1
    min_velocity_change: float = 2.0
    roller_sigma: float = 6.0
    roller_floor: float = 5e-5
    max_window_s: float = 2.0

    def __post_init__(self) -> None:
        for name, lo in (('harmonics', 0), ('ripple_harmonics', 0), ('window', 1),
                         ('fit_half', 2), ('steady_half', 2), ('min_speeds', 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                msg = f'parameter {name} = {v!r} must be an integer >= {lo}'
                raise ParameterError(msg)
        check_range('max_ripple', self.max_ripple, 0.0, 0.5, lo_open=True)
        check_range('ripple_sigma_max', self.ripple_sigma_max, 0.0, 1.0, lo_open=True)
        check_range('steady_accel', self.steady_accel, 0.0, 1e6, lo_open=True)
        check_range('min_speed', self.min_speed, 0.0, 1e4)
        check_range('speed_tolerance', self.speed_tolerance, 0.0, 10.0, lo_open=True)
        check_range('min_velocity_change', self.min_velocity_change, 0.0, 1e4, lo_open=True)
        check_range('roller_sigma', self.roller_sigma, 0.0, 1e6, lo_open=True)
        check_range('roller_floor', self.roller_floor, 0.0, 1.0)
        check_range('max_window_s', self.max_window_s, 0.0, 1e4, lo_open=True)


@dataclass(frozen=True)
class Windows:
    """The integrated regression: one row per window.

    Attributes
    ----------
    a, b : ndarray of int, shape (m,)
        First and last sample of each window.
    duration : ndarray, shape (m,), s
    y : ndarray, shape (m,), N*m*s
        Integral of the effort K_t I.
    regressors : ndarray, shape (m, 4 + 2K + 2R)
        Columns: Omega_b - Omega_a (rad/s), theta_b - theta_a (rad), int sign(Omega) dt (s),
        int |sign(Omega)| dt (s), int cos(k theta) dt, int sin(k theta) dt (s), then
        -int K_t I cos(k theta) dt, -int K_t I sin(k theta) dt (N*m*s) for the ripple.
    speed : ndarray, shape (m,), rad/s
        Mean speed (theta_b - theta_a) / duration.
    """

    a: NDArray[np.intp]
    b: NDArray[np.intp]
    duration: Array
    y: Array
    regressors: Array
    speed: Array


@dataclass(frozen=True)
class Calibration:
    """Identified drive parameters with one-sigma uncertainties (SI).

    ``cogging_harmonics`` is flat ``[a1, b1, a2, b2, ...]`` in N*m against the encoder angle,
    the convention of the shared parameter of the same name; ``torque_ripple_harmonics`` flat
    ``[c1, d1, ...]``, relative to K_t I (the shared parameter of that name).
    """

    rotor_inertia: float
    viscous_friction: float
    coulomb_friction: float
    coulomb_friction_asymmetry: float
    cogging_harmonics: tuple[float, ...]
    sigma: dict[str, float | tuple[float, ...]]
    residual_rms: float                 #: N*m, rms of the window residuals / duration
    speeds: tuple[float, ...]           #: rad/s, the distinct steady speeds found
    roller_deviation: float             #: N*m, largest per-speed 2 theta deviation
    roller_deviation_sigma: float       #: the same, in its standard deviations
    n_windows: int
    n_samples: int
    notes: tuple[str, ...] = (KT_NOTE,)
    torque_ripple_harmonics: tuple[float, ...] = ()
    #: flat [W1, a1, b1, ...] (rad/s, N*m): the observer's 2 theta residual per speed
    speed_residual_table: tuple[float, ...] = ()
    #: the same as measured, before :func:`shrink_2theta`
    speed_residual_raw: tuple[float, ...] = ()
    windows: Windows | None = field(default=None, compare=False, repr=False)
    residuals: Array | None = field(default=None, compare=False, repr=False)

    @property
    def coulomb_positive(self) -> float:
        """T_c+ = T_c + dT, N*m, friction turning forward."""
        return self.coulomb_friction + self.coulomb_friction_asymmetry

    @property
    def coulomb_negative(self) -> float:
        """T_c- = T_c - dT, N*m, friction turning backward (magnitude)."""
        return self.coulomb_friction - self.coulomb_friction_asymmetry

    def shared_values(self) -> dict[str, float | list[float]]:
        """The shared parameters this calibration sets, by name (SI)."""
        return {'rotor_inertia': self.rotor_inertia,
                'viscous_friction': max(self.viscous_friction, 0.0),
                'coulomb_friction': max(self.coulomb_friction, 0.0),
                'coulomb_friction_asymmetry': float(np.clip(
                    self.coulomb_friction_asymmetry, -max(self.coulomb_friction, 0.0),
                    max(self.coulomb_friction, 0.0))),
                'cogging_harmonics': list(self.cogging_harmonics),
                'torque_ripple_harmonics': list(self.torque_ripple_harmonics),
                **({'speed_residual_table': list(self.speed_residual_table)}
                   if self.speed_residual_table else {})}

    def apply(self, base: PhysicalParams) -> PhysicalParams:
        """``base`` with the identified values (K_t and everything else kept)."""
        v = self.shared_values()
        return base.replace(**{k: (tuple(x) if isinstance(x, list) else x)
                               for k, x in v.items()})


# --------------------------------------------------------------------------------- the motion
@dataclass(frozen=True)
class MotionConfig:
    """The calibration motion (velocity set points), SI.

    Per direction: the plateau speeds in order, each held ``hold`` s, reached by a ramp of
    ``ramp`` s from the previous one (the ramps are the velocity steps for J: a step sharper
    than a few sample periods would hide the current's transient between samples), then a
    slow turn of ``slow_turns`` revolutions at ``slow_speed``, then a ramp to rest and a pause.
    Then, when ``residual_speeds_hz`` is set, the speed-residual part: per direction, each of
    those speeds held ``residual_hold`` s, then rest and a pause (:func:`base_motion_end` is
    where it begins; the identification of :func:`identify` uses the part before it).
    """

    speeds_hz: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0)
    hold: float = 1.5
    ramp: float = 0.25
    slow_speed_hz: float = 0.5
    slow_turns: float = 8.0
    pause: float = 0.5
    directions: tuple[int, ...] = (1, -1)
    residual_speeds_hz: tuple[float, ...] = ()
    residual_hold: float = 6.0

    def __post_init__(self) -> None:
        if not self.speeds_hz or any(not (0.0 < s <= 100.0) for s in self.speeds_hz):
            msg = f'parameter speeds_hz = {self.speeds_hz!r} needs speeds in (0, 100] Hz'
            raise ParameterError(msg)
        if not self.directions or any(d not in (1, -1) for d in self.directions):
            msg = f'parameter directions = {self.directions!r} must hold 1 and/or -1'
            raise ParameterError(msg)
        check_range('hold', self.hold, 0.0, 600.0, lo_open=True)
        check_range('ramp', self.ramp, 0.0, 60.0, lo_open=True)
        check_range('slow_speed_hz', self.slow_speed_hz, 0.0, 100.0, lo_open=True)
        check_range('slow_turns', self.slow_turns, 0.0, 1000.0)
        check_range('pause', self.pause, 0.0, 600.0)
        if any(not (0.0 < s <= 100.0) for s in self.residual_speeds_hz):
            msg = (f'parameter residual_speeds_hz = {self.residual_speeds_hz!r} needs speeds in '
                   '(0, 100] Hz')
            raise ParameterError(msg)
        check_range('residual_hold', self.residual_hold, 0.0, 600.0, lo_open=True)


def calibration_motion(cfg: MotionConfig | None = None) -> tuple[Array, Array]:
    """Knots of the piecewise-linear set point: times (s) and Omega_des (rad/s), shape (m,).

    Evaluate with ``numpy.interp(t, times, omega)``; the motion ends at rest at ``times[-1]``.
    """
    c = cfg or MotionConfig()
    t, w = [0.0], [0.0]

    def go(target: float, hold: float) -> None:
        t.append(t[-1] + c.ramp)
        w.append(target)
        t.append(t[-1] + hold)
        w.append(target)

    for d in c.directions:
        for s in c.speeds_hz:
            go(d * 2.0 * math.pi * s, c.hold)
        go(d * 2.0 * math.pi * c.slow_speed_hz, c.slow_turns / c.slow_speed_hz)
        go(0.0, c.pause)
    if c.residual_speeds_hz:
        for d in c.directions:
            for s in c.residual_speeds_hz:
                go(d * 2.0 * math.pi * s, c.residual_hold)
            go(0.0, c.pause)
    return np.array(t), np.array(w)


def base_motion_end(cfg: MotionConfig | None = None) -> float:
    """s from the motion's start where its speed-residual part begins (its end if none)."""
    from dataclasses import replace

    return float(calibration_motion(replace(cfg or MotionConfig(), residual_speeds_hz=()))[0][-1])


def fit_2theta(torque: ArrayLike, theta: ArrayLike, segments: int = 8
               ) -> tuple[float, float, float]:
    """Least squares of ``torque`` (N*m) on c + a cos 2 theta + b sin 2 theta: (a, b, sigma).

    sigma is the one-sigma of a and of b from the scatter of the same fit over ``segments``
    consecutive parts of the samples (the observer's noise is neither white nor, at a whole
    number of counts per sample, independent of the angle, so a residual-scaled covariance
    would not say how well (a, b) is known).
    """
    y = np.asarray(torque, dtype=float)
    th2 = 2.0 * np.asarray(theta, dtype=float)
    if y.size < 10 * segments:
        msg = f'too few samples ({y.size}) to fit a 2 theta component'
        raise CalibrationRefused(msg)

    def fit(i: slice) -> complex:
        x = np.column_stack((np.ones(y[i].size), np.cos(th2[i]), np.sin(th2[i])))
        coef = np.linalg.lstsq(x, y[i], rcond=None)[0]
        return complex(coef[1], coef[2])

    whole = fit(slice(None))
    edges = np.linspace(0, y.size, segments + 1).astype(int)
    parts = np.array([fit(slice(a, b)) for a, b in zip(edges[:-1], edges[1:])])
    var = float(np.sum(np.abs(parts - parts.mean()) ** 2)) / (2.0 * (segments - 1) * segments)
    return whole.real, whole.imag, math.sqrt(var)


def shrink_2theta(a: float, b: float, sigma: float) -> float:
    """The factor max(0, 1 - 2 sigma^2 / (a^2 + b^2)) that makes c (a, b) the least-squares
    choice of what to subtract when (a, b) is the true residual plus noise of ``sigma`` per
    component: subtracting c r_hat leaves |r|^2 (1 - c)^2 + 2 c^2 sigma^2 on average, least at
    c = |r|^2 / (|r|^2 + 2 sigma^2), with |r|^2 estimated by |r_hat|^2 - 2 sigma^2. An entry
    no larger than its noise is not subtracted at all (0)."""
    r2 = a * a + b * b
    return 0.0 if r2 <= 0.0 else max(0.0, 1.0 - 2.0 * sigma * sigma / r2)


# ------------------------------------------------------------------------------ the regression
def _segments(t: Array, gap_periods: float = 3.0) -> list[tuple[int, int]]:
    """[start, stop) index ranges without a stamp gap."""
    h = np.diff(t)
    if h.size == 0:
        return [(0, t.size)]
    nominal = float(np.median(h))
    cut = np.flatnonzero(h > gap_periods * nominal) + 1
    edges = [0, *cut.tolist(), t.size]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _local_fit(theta: Array, h: float, half: int) -> tuple[Array, Array, Array]:
    """Smoothed angle, speed and acceleration (quadratic Savitzky-Golay, 2 half + 1 samples)."""
    from scipy.signal import savgol_filter

    n = 2 * half + 1
    th0 = savgol_filter(theta, n, 2, deriv=0, mode='interp')
    w = savgol_filter(theta, n, 2, deriv=1, delta=h, mode='interp')
    acc = savgol_filter(theta, n, 2, deriv=2, delta=h, mode='interp')
    return th0, w, acc


def make_windows(t: ArrayLike, theta: ArrayLike, effort: ArrayLike,
                 cfg: CalibConfig | None = None) -> Windows:
    """Build the integrated regression of the module docstring.

    Parameters
    ----------
    t : array_like, shape (k,), s
        Sample times (stamps), increasing.
    theta : array_like, shape (k,), rad
        Unwrapped encoder angle.
    effort : array_like, shape (k,), N*m
        K_t I from the measured current.
    """
    c = cfg or CalibConfig()
    t = np.asarray(t, dtype=float)
    th = np.asarray(theta, dtype=float)
    ef = np.asarray(effort, dtype=float)
    if not (t.shape == th.shape == ef.shape) or t.ndim != 1:
        msg = (f'calibration needs equal 1-D t, theta, effort; got {t.shape}, {th.shape}, '
               f'{ef.shape}')
        raise ParameterError(msg)
    if not (np.isfinite(t).all() and np.isfinite(th).all() and np.isfinite(ef).all()):
        msg = 'calibration data contain NaN or inf'
        raise ParameterError(msg)
    k_cog = 4 + 2 * c.harmonics
    k_reg = k_cog + 2 * c.ripple_harmonics
    h_nom = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    # above this speed the highest harmonic turns more than pi/2 within a window: whole
    # revolutions there (the cogging's speed ripple then cancels between the boundaries)
    top = max(c.harmonics, c.ripple_harmonics)
    fast = math.inf if top == 0 else math.pi / (2 * top * c.window * h_nom)
    rows_a: list[Array] = []
    rows_b: list[Array] = []
    for s0, s1 in _segments(t):
        n = s1 - s0
        half = max(c.fit_half, c.steady_half)
        if n < 2 * half + 1 + c.window:
            continue
        ts, ths, efs = t[s0:s1], th[s0:s1], ef[s0:s1]
        h = float(np.median(np.diff(ts)))
        th_s, w_s, _ = _local_fit(ths, h, c.fit_half)
        _, w_wide, acc = _local_fit(ths, h, c.steady_half)
        cand = np.arange(half, n - half, c.window)
        ok = (np.abs(acc[cand]) < c.steady_accel) & (np.abs(w_wide[cand]) >= c.min_speed)
        bnd = _boundaries(cand, ok, th_s, w_wide, fast)
        if bnd.size < 2:
            continue
        a, b = bnd[:-1], bnd[1:]
        # a window must keep turning one way, above min_speed, and not be too long
        slow = np.abs(w_s) < c.min_speed
        n_slow = np.concatenate(([0], np.cumsum(slow)))
        keep = ((n_slow[b + 1] - n_slow[a]) == 0) & (np.sign(w_s[a]) == np.sign(w_s[b])) \
            & ((ts[b] - ts[a]) <= c.max_window_s)
        a, b = a[keep], b[keep]
        if a.size == 0:
            continue
        # trapezoid integrals via cumulative sums of the per-interval means
        dt = np.diff(ts)
        sg = np.sign(w_s)
        per = [efs, sg, np.abs(sg)]
        basis = harmonic_basis(ths, c.harmonics) if c.harmonics else np.zeros((n, 0))
        rip = (-efs[:, None] * harmonic_basis(ths, c.ripple_harmonics) if c.ripple_harmonics
               else np.zeros((n, 0)))
        cols = np.column_stack([*per, basis, rip])                  # (n, 3 + 2K + 2R)
        mid = 0.5 * (cols[1:] + cols[:-1]) * dt[:, None]
        cum = np.vstack((np.zeros((1, cols.shape[1])), np.cumsum(mid, axis=0)))
        ints = cum[b] - cum[a]                                       # (m, 3 + 2K + 2R)
        reg = np.empty((a.size, k_reg))
        reg[:, 0] = w_s[b] - w_s[a]
        reg[:, 1] = th_s[b] - th_s[a]
        reg[:, 2:] = ints[:, 1:]
        rows_a.append(np.column_stack((a + s0, b + s0, ts[b] - ts[a], ints[:, 0])))
        rows_b.append(reg)
    if not rows_a:
        return Windows(a=np.zeros(0, np.intp), b=np.zeros(0, np.intp), duration=np.zeros(0),
                       y=np.zeros(0), regressors=np.zeros((0, k_reg)), speed=np.zeros(0))
    meta = np.vstack(rows_a)
    reg = np.vstack(rows_b)
    dur = meta[:, 2]
    return Windows(a=meta[:, 0].astype(np.intp), b=meta[:, 1].astype(np.intp), duration=dur,
                   y=meta[:, 3], regressors=reg, speed=reg[:, 1] / dur)


def _boundaries(cand: NDArray[np.intp], ok: NDArray[np.bool_], theta: Array, speed: Array,
                fast: float) -> NDArray[np.intp]:
    """Window boundaries: the steady candidates, except that in a steady run faster than
    ``fast`` (rad/s) they sit one revolution apart (the samples nearest to each 2 pi)."""
    out: list[int] = []
    i = 0
    m = cand.size
    while i < m:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < m and ok[j + 1]:
            j += 1
        run = cand[i:j + 1]
        if float(np.mean(np.abs(speed[run]))) <= fast or run.size < 2:
            out.extend(run.tolist())
        else:
            lo, hi = int(run[0]), int(run[-1])
            rel = np.abs(theta[lo:hi + 1] - theta[lo]) / (2.0 * math.pi)
            turns = int(rel[-1])
            out.extend((lo + int(np.argmin(np.abs(rel - q)))) for q in range(turns + 1))
        i = j + 1
    return np.asarray(out, dtype=np.intp)


def _wls(a_mat: Array, y: Array, wt: Array) -> tuple[Array, Array, Array, float]:
    """Weighted least squares with column scaling: (x, cov, residuals, sigma^2)."""
    sw = np.sqrt(wt)
    aw = a_mat * sw[:, None]
    scale = np.sqrt(np.sum(aw * aw, axis=0))
    scale[scale == 0.0] = 1.0
    x_s, *_ = np.linalg.lstsq(aw / scale, y * sw, rcond=None)
    x = x_s / scale
    r = y - a_mat @ x
    dof = max(a_mat.shape[0] - a_mat.shape[1], 1)
    s2 = float(np.sum(wt * r * r) / dof)
    info = (aw / scale).T @ (aw / scale)
    cov = np.linalg.pinv(info) / np.outer(scale, scale) * s2
    return x, cov, r, s2


def _speed_groups(speed: Array, tol: float) -> list[NDArray[np.intp]]:
    """Indices of windows grouped by mean speed (same sign, within ``tol`` relative)."""
    groups: list[NDArray[np.intp]] = []
    for sgn in (1.0, -1.0):
        idx = np.flatnonzero(np.sign(speed) == sgn)
        if idx.size == 0:
            continue
        order = idx[np.argsort(np.abs(speed[idx]))]
        sp = np.abs(speed[order])
        start = 0
        for i in range(1, order.size + 1):
            if i == order.size or sp[i] > sp[start] * (1.0 + tol):
                groups.append(order[start:i])
                start = i
    return groups


def identify(t: ArrayLike, theta: ArrayLike, effort: ArrayLike,
             cfg: CalibConfig | None = None) -> Calibration:
    """Identify J, B, T_c, dT and the cogging map from a run without the roller.

    Parameters
    ----------
    t, theta, effort : array_like, shape (k,)
        Stamps (s), unwrapped encoder angle (rad), K_t I (N*m); see :func:`make_windows`.
    cfg : CalibConfig, optional

    Returns
    -------
    Calibration

    Raises
    ------
    CalibrationRefused
        When the data cannot identify a parameter; the message lists every reason.
    """
    c = cfg or CalibConfig()
    win = make_windows(t, theta, effort, c)
    reasons: list[str] = []
    if win.y.size < 5:
        msg = (f'calibration refused: only {win.y.size} usable windows (steady, turning, '
               f'|Omega| >= {c.min_speed:g} rad/s); run the calibration motion')
        raise CalibrationRefused(msg)
    flat = np.flatnonzero(np.abs(win.regressors[:, 0]) < c.min_velocity_change)
    groups = [flat[g] for g in _speed_groups(win.speed[flat], c.speed_tolerance)]
    # a steady speed is a group of windows that together last at least 0.3 s
    steady = [g for g in groups if float(np.sum(win.duration[g])) >= 0.3]
    pos = sorted({round(float(np.mean(win.speed[g])), 3) for g in steady
                  if win.speed[g[0]] > 0})
    neg = sorted({round(float(np.mean(win.speed[g])), 3) for g in steady
                  if win.speed[g[0]] < 0})
    if not pos or not neg:
        have = 'forward' if pos else 'backward'
        reasons.append(f'one direction only ({have}): Coulomb friction and its asymmetry are '
                       'then one constant; turn both ways')
    for name, sp in (('forward', pos), ('backward', neg)):
        if sp and len(sp) < c.min_speeds:
            reasons.append(f'too few speeds {name}: {len(sp)} distinct steady speed(s) '
                           f'{[round(abs(s), 2) for s in sp]} rad/s, need {c.min_speeds} to '
                           'separate viscous from Coulomb friction')
    dv = np.abs(win.regressors[:, 0])
    if np.count_nonzero(dv >= c.min_velocity_change) < 2:
        reasons.append(f'no velocity steps (fewer than 2 windows change speed by >= '
                       f'{c.min_velocity_change:g} rad/s): the inertia J is not identifiable')
    order = max(c.harmonics, c.ripple_harmonics)
    if order:
        # informative windows: the highest harmonic turns less than pi within the window
        turn = np.abs(win.regressors[:, 1]) * order
        slow = turn < math.pi
        th = np.asarray(theta, dtype=float)
        bins = 4 * order
        hit = np.zeros(bins, bool)
        for a, b in zip(win.a[slow].tolist(), win.b[slow].tolist()):
            lo = float(th[a]) % (2 * math.pi)
            span = abs(float(th[b] - th[a]))
            j0 = int(lo / (2 * math.pi) * bins)
            nb = int(span / (2 * math.pi) * bins) + 1
            hit[[(j0 + i) % bins for i in range(nb)]] = True
            if float(th[b] - th[a]) < 0:
                hit[[(j0 - i) % bins for i in range(nb)]] = True
        if not hit.all():
            reasons.append(f'no slow turn covering the revolution: windows slow enough for '
                           f'cogging and ripple order {order} cover {100 * hit.mean():.0f} % '
                           'of the angle; add a slow full turn or lower --harmonics and '
                           '--ripple-harmonics')
    n_unknown = 4 + 2 * c.harmonics + 2 * c.ripple_harmonics
    if not reasons and win.y.size < 2 * n_unknown:
        reasons.append(f'only {win.y.size} usable windows for {n_unknown} unknowns; '
                       'hold the speeds longer')
    if reasons:
        msg = 'calibration refused: ' + '; '.join(reasons)
        raise CalibrationRefused(msg)
    wt = 1.0 / win.duration
    x, cov, r, s2 = _wls(win.regressors, win.y, wt)
    k_cog = 4 + 2 * c.harmonics
    notes = [KT_NOTE]
    if c.ripple_harmonics:
        # the ripple shows only through the current: on a drive with little friction the
        # data cannot resolve a motor's ripple, and it is left out (not refused)
        rsd = np.sqrt(np.maximum(np.diag(cov), 0.0))[k_cog:]
        worst = float(np.max(rsd))
        if worst > c.ripple_sigma_max:
            x, cov, r, s2 = _wls(win.regressors[:, :k_cog], win.y, wt)
            notes.append(f'torque ripple not identified: its sigma would be {100 * worst:.2g} % '
                         'of K_t I, the current is too small to show it; none written')
    # -- roller check: per steady speed, the 2 theta part of the residual, against a pooled
    # noise level from local fits (constant + 2 theta per speed), which a roller cannot inflate
    dev, dev_sig, bad = 0.0, 0.0, []
    for speed, amp, chi in _roller_check(win, r, wt, steady, np.asarray(theta, dtype=float),
                                         np.asarray(t, dtype=float)):
        if amp > dev:
            dev, dev_sig = amp, chi
        if chi > c.roller_sigma and amp > c.roller_floor:
            bad.append((speed, amp, chi))
    if bad:
        desc = ', '.join(f'{s:+.1f} rad/s: {1e3 * a:.3f} mN*m ({k:.0f} sigma)'
                         for s, a, k in bad[:4])
        msg = ('calibration refused: a roller is evidently coupled: the torque at twice '
               'the rotation frequency changes with speed and direction beyond the noise '
               f'({desc}); remove the roller or move it far away')
        raise CalibrationRefused(msg)
    rip = tuple(float(v) for v in x[k_cog:])
    amps = [math.hypot(rip[2 * k], rip[2 * k + 1]) for k in range(len(rip) // 2)]
    if amps and max(amps) > c.max_ripple:
        k = int(np.argmax(amps))
        msg = (f'calibration refused: the identified torque ripple at order {k + 1} is '
               f'{100 * amps[k]:.1f} % of K_t I, more than a motor\'s ({100 * c.max_ripple:g} %, '
               'max_ripple): a roller may be coupled, or the effort is not K_t I')
        raise CalibrationRefused(msg)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    cog = tuple(float(v) for v in x[4:k_cog])
    sig: dict[str, float | tuple[float, ...]] = {
        'rotor_inertia': float(sd[0]), 'viscous_friction': float(sd[1]),
        'coulomb_friction': float(sd[2]), 'coulomb_friction_asymmetry': float(sd[3]),
        'cogging_harmonics': tuple(float(v) for v in sd[4:k_cog]),
        'torque_ripple_harmonics': tuple(float(v) for v in sd[k_cog:])}
    all_speeds = tuple(sorted([*pos, *neg]))
    if x[0] <= 0.0:
        notes.append('identified J <= 0: the velocity steps are not resolved; check the data')
    return Calibration(
        rotor_inertia=float(x[0]), viscous_friction=float(x[1]), coulomb_friction=float(x[2]),
        coulomb_friction_asymmetry=float(x[3]), cogging_harmonics=cog, sigma=sig,
        residual_rms=float(np.sqrt(np.mean((r / win.duration) ** 2))), speeds=all_speeds,
        roller_deviation=dev, roller_deviation_sigma=dev_sig, n_windows=int(win.y.size),
        n_samples=int(np.asarray(t).size), notes=tuple(notes), torque_ripple_harmonics=rip,
        windows=win, residuals=r)


def _roller_check(win: Windows, r: Array, wt: Array, steady: list[NDArray[np.intp]],
                  theta: Array, t: Array) -> list[tuple[float, float, float]]:
    """Per steady speed: (mean speed rad/s, amplitude N*m, deviation in sigma) of the 2 theta
    part of the global fit's residual.

    The noise level is pooled from local fits (a constant and 2 theta per speed), which a
    roller's speed-dependent torque cannot inflate the way it inflates the global residual.
    """
    ints2 = _second_harmonic(win, theta, t)
    loc_rss, loc_dof = 0.0, 0
    fits = []
    for g in steady:
        g = g[np.abs(win.regressors[g, 1]) < 0.5 * math.pi]    # 2 theta turns < pi
        # and together a whole turn, or a constant and 2 theta are not told apart (a speed
        # the motion only passes through for a moment fits any 2 theta amplitude)
        if g.size < 6 or float(np.sum(np.abs(win.regressors[g, 1]))) < 2.0 * math.pi:
            continue
        a_mat = np.column_stack((win.duration[g], ints2[g]))
        xg, _, rg, _ = _wls(a_mat, r[g], wt[g])
        loc_rss += float(np.sum(wt[g] * rg * rg))
        loc_dof += g.size - 3
        fits.append((g, a_mat, xg))
    s2_loc = loc_rss / max(loc_dof, 1)
    covs = []
    for g, a_mat, _ in fits:
        aw = a_mat * np.sqrt(wt[g])[:, None]
        covs.append(np.linalg.pinv(aw.T @ aw)[1:, 1:] * s2_loc)
    if not fits:
        return []
    # what all speeds share (cogging the fit did not model) is not a roller: deviations from
    # the inverse-covariance-weighted mean over the speeds
    infos = [np.linalg.pinv(cg) for cg in covs]
    common = np.linalg.solve(sum(infos), sum(i @ xg[1:] for i, (_, _, xg) in zip(infos, fits)))
    out = []
    for (g, _, xg), info in zip(fits, infos):
        d = xg[1:] - common
        chi = float(np.sqrt(max(float(d @ info @ d), 0.0)))
        out.append((float(np.mean(win.speed[g])), float(np.hypot(*d)), chi))
    return out


def _second_harmonic(win: Windows, theta: Array, t: Array) -> Array:
    """int cos(2 theta) dt, int sin(2 theta) dt per window, shape (m, 2)."""
    basis = harmonic_basis(theta, 2)[:, 2:]
    dt = np.diff(t)
    mid = 0.5 * (basis[1:] + basis[:-1]) * dt[:, None]
    cum = np.vstack((np.zeros((1, 2)), np.cumsum(mid, axis=0)))
    return cum[win.b] - cum[win.a]


def summary_lines(cal: Calibration, truth: dict[str, float] | None = None) -> list[str]:
    """A plain-text report of ``cal`` (mN*m, kg*m^2, ...); ``truth`` adds a column."""
    def row(name: str, v: float, s: float, scale: float, unit: str) -> str:
        line = f'  {name:<28s} {v * scale:12.5g} +- {s * scale:9.3g} {unit}'
        if truth and name in truth:
            line += f'   (truth {truth[name] * scale:.5g})'
        return line

    sg = cal.sigma
    out = [f'calibration from {cal.n_samples} samples, {cal.n_windows} windows, steady speeds '
           f'{", ".join(f"{s:.2f}" for s in cal.speeds)} rad/s',
           row('rotor_inertia', cal.rotor_inertia, float(sg['rotor_inertia']), 1.0, 'kg*m^2'),
           row('viscous_friction', cal.viscous_friction, float(sg['viscous_friction']), 1.0,
               'N*m*s'),
           row('coulomb_friction', cal.coulomb_friction, float(sg['coulomb_friction']), 1e3,
               'mN*m'),
           row('coulomb_friction_asymmetry', cal.coulomb_friction_asymmetry,
               float(sg['coulomb_friction_asymmetry']), 1e3, 'mN*m'),
           f'  friction forward T_c+ = {1e3 * cal.coulomb_positive:.4f} mN*m, backward '
           f'T_c- = {1e3 * cal.coulomb_negative:.4f} mN*m']
    ch = cal.cogging_harmonics
    csd = sg['cogging_harmonics']
    assert isinstance(csd, tuple)
    for k in range(len(ch) // 2):
        amp = math.hypot(ch[2 * k], ch[2 * k + 1])
        out.append(f'  cogging k={k + 1:<2d} a={1e3 * ch[2 * k]:+.4f} b={1e3 * ch[2 * k + 1]:+.4f}'
                   f' +- {1e3 * max(csd[2 * k], csd[2 * k + 1]):.4f} mN*m (|.| {1e3 * amp:.4f})')
    rh = cal.torque_ripple_harmonics
    rsd = sg.get('torque_ripple_harmonics', ())
    assert isinstance(rsd, tuple)
    for k in range(len(rh) // 2):
        amp = math.hypot(rh[2 * k], rh[2 * k + 1])
        out.append(f'  ripple  k={k + 1:<2d} c={100 * rh[2 * k]:+.4f} d={100 * rh[2 * k + 1]:+.4f}'
                   f' +- {100 * max(rsd[2 * k], rsd[2 * k + 1]):.4f} % of K_t I '
                   f'(|.| {100 * amp:.4f} %)')
    tab = cal.speed_residual_table
    tsd = sg.get('speed_residual_table', ())
    assert isinstance(tsd, tuple)
    raw = cal.speed_residual_raw
    for k in range(len(tab) // 3):
        w, a, b = tab[3 * k:3 * k + 3]
        sd = f' +- {1e6 * tsd[k]:.1f}' if k < len(tsd) else ''
        meas = (f' (measured {1e6 * math.hypot(raw[3 * k + 1], raw[3 * k + 2]):.1f}{sd} uN*m, '
                'shrunk by its noise)' if len(raw) == len(tab) else '')
        out.append(f'  speed residual at {w / (2 * math.pi):+.3f} Hz: 2 theta '
                   f'{1e6 * math.hypot(a, b):.1f} uN*m @ {math.atan2(b, a):+.2f} rad{meas}')
    out.append(f'  residual rms {1e3 * cal.residual_rms:.4f} mN*m (window means); largest '
               f'per-speed 2-theta deviation {1e3 * cal.roller_deviation:.4f} mN*m '
               f'({cal.roller_deviation_sigma:.1f} sigma): no roller coupled')
    out += [f'  note: {n}' for n in cal.notes]
    return out


@dataclass(frozen=True)
class Recording:
    """What a calibration run recorded: stamps (ns), angle (rad), velocity (rad/s), effort
    (N*m), shapes (k,), and the number of rejected samples."""

    stamps: NDArray[np.int64]
    theta: Array
    omega: Array
    effort: Array
    rejected: int

    @classmethod
    def from_rows(cls, rows: list[tuple[int, float, float, float]], *, rejected: int
                  ) -> Recording:
        """From (stamp ns, theta, omega, effort) rows."""
        a = np.array(rows, dtype=float).reshape(-1, 4)
        return cls(stamps=np.array([r[0] for r in rows], dtype=np.int64), theta=a[:, 1].copy(),
                   omega=a[:, 2].copy(), effort=a[:, 3].copy(), rejected=rejected)


def motion_setpoint(knots_t: Array, knots_w: Array, t: float) -> float:
    """Omega_des (rad/s) of the calibration motion at ``t`` s; 0 before and after."""
    if t < 0.0 or t >= float(knots_t[-1]):
        return 0.0
    return float(np.interp(t, knots_t, knots_w))
