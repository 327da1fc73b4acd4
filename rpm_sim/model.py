"""The simulated hardware: motor, PI velocity loop, magnet, roller and sensors (pure numpy).

The simulator is batched: every state variable is an array of shape ``(n,)``, one entry per
independent *cell* (a scenario run), so a whole experiment grid advances in one vectorised step.
A live node uses ``n = 1``.

Physics (``shared/PHYSICS.md`` §1-§5):

* electrical L dI/dt + R I = V - K_t Omega and mechanical J dOmega/dt + B Omega = K_t I - T_dis
  (eqs. 5-6), integrated exactly (zero-order hold on V and T_dis over a sub-step);
* a PI velocity loop with voltage saturation and conditional-integration anti-windup, running at
  ``substeps * sample_rate`` on the driver's internal high-resolution velocity;
* the load on the motor is the torque on the *magnet*, T_dis = -(M x B_m(-p))_x, plus an optional
  unmodelled cogging torque;
* the roller turns about x, overdamped by default, c_r dpsi/dt = (m x B_M(p))_x, integrated
  linearly-implicitly so small, stiff rollers are stable at the default step; an inertial
  variant is available;
* it rolls with slip, dp_y = -a dpsi, and stops at the tube's ends; step-out emerges when the
  field outruns the roller (a pole slip), and is detected, not imposed;
* sensors: a quantised incremental encoder, the driver's velocity as the difference of
  consecutive quantised angles over the sample period, current with white noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams, check_range
from rpm_sim import physics

__all__ = ['SimOptions', 'SimState', 'Sample', 'Simulator', 'motor_discretisation']

Array = NDArray[np.float64]
MagnetPath = Callable[[float], Array]


@dataclass(frozen=True)
class SimOptions:
    """Simulator-only settings (not shared with the estimator). SI units."""

    substeps: int = 10
    current_noise: float = 3e-3          #: A rms per sample
    encoder_counts: int = 2000           #: counts per revolution (500-line quadrature)
    supply_voltage: float = 24.0         #: V, PI output saturates at +-this
    velocity_kp: float = 0.1             #: V*s/rad
    velocity_ki: float = 6.0             #: V/rad
    roller_model: Literal['overdamped', 'inertial'] = 'overdamped'
    umd_density: float = 7500.0          #: kg/m^3, NdFeB; used by the inertial model only
    cogging_torque: float = 0.0          #: N*m amplitude of an unmodelled cogging torque
    cogging_order: int = 6               #: cogging periods per revolution
    tube_half_length: float = 0.25       #: m, the roller stops at |p_y| = this
    umd_held: bool = False               #: roller translation constrained (thesis Fig. 5)
    stepout_window: float = 1.0          #: s without a pole slip before 'coupled' again
    seed: int = 0

    def __post_init__(self) -> None:
        if self.substeps < 1:
            msg = f'parameter substeps = {self.substeps} must be >= 1'
            raise ParameterError(msg)
        if self.encoder_counts < 4:
            msg = f'parameter encoder_counts = {self.encoder_counts} must be >= 4'
            raise ParameterError(msg)
        check_range('current_noise', self.current_noise, 0.0, 10.0)
        check_range('supply_voltage', self.supply_voltage, 0.0, 1e4, lo_open=True)
        check_range('velocity_kp', self.velocity_kp, 0.0, 1e3)
        check_range('velocity_ki', self.velocity_ki, 0.0, 1e6)
        check_range('cogging_torque', self.cogging_torque, 0.0, 1.0)
        check_range('tube_half_length', self.tube_half_length, 0.0, 10.0, lo_open=True)
        check_range('stepout_window', self.stepout_window, 0.0, 100.0)
        if self.roller_model not in ('overdamped', 'inertial'):
            msg = f'parameter roller_model = {self.roller_model!r} must be overdamped|inertial'
            raise ParameterError(msg)


@dataclass
class SimState:
    """Mutable state of ``n`` cells. Arrays have shape (n,), positions (n, 3)."""

    t: float
    current: Array         #: A
    omega: Array           #: rad/s
    theta: Array           #: rad, true, unwrapped
    integ: Array           #: rad, PI integrator of the velocity error
    psi: Array             #: rad, roller magnetisation angle about x, unwrapped
    omega_r: Array         #: rad/s, roller spin (inertial model; tracked in both)
    p_rob: Array           #: m, roller centre in the world frame (n, 3)
    count: NDArray[np.int64]  #: last encoder count
    lag: Array             #: rad, wrapped field-minus-roller angle at the last sub-step
    slips: NDArray[np.int64]  #: pole slips so far
    last_slip_t: Array     #: s, time of the last pole slip (-inf if none)


@dataclass
class Sample:
    """One driver sample of ``n`` cells: what a real driver measures, plus the truth."""

    t: float
    theta: Array           #: measured (quantised) angle, rad
    omega: Array           #: measured velocity, rad/s
    current: Array         #: measured current, A
    effort: Array          #: K_t * measured current, N*m
    # ground truth
    p: Array               #: roller position relative to the magnet, (n, 3), m
    psi: Array             #: roller angle, rad
    theta_true: Array
    omega_true: Array
    t_dis: Array           #: total load torque on the motor shaft, N*m
    t_mag: Array           #: magnetic part, -(M x B_m(-p))_x, N*m
    t_umd: Array           #: torque on roller about x, N*m
    force: Array           #: magnetic force on the roller, (n, 3), N
    coupled: NDArray[np.bool_]
    slips: NDArray[np.int64]


def motor_discretisation(prm: PhysicalParams, dt: float) -> tuple[Array, Array]:
    """Exact ZOH discretisation of the motor, state (I, Omega, theta), inputs (V, T_load).

    Returns
    -------
    Phi : ndarray, shape (3, 3)
    Gamma : ndarray, shape (3, 2)
    """
    r, ll, kt = prm.winding_resistance, prm.winding_inductance, prm.torque_constant
    j, b = prm.rotor_inertia, prm.viscous_friction
    a = np.array([[-r / ll, -kt / ll, 0.0], [kt / j, -b / j, 0.0], [0.0, 1.0, 0.0]])
    bu = np.array([[1.0 / ll, 0.0], [0.0, -1.0 / j], [0.0, 0.0]])
    aug = np.zeros((5, 5))
    aug[:3, :3] = a
    aug[:3, 3:] = bu
    e = expm(aug * dt)
    return e[:3, :3], e[:3, 3:]


class Simulator:
    """Batched simulator of ``n`` cells.

    Parameters
    ----------
    params : PhysicalParams or sequence of them
        Physical truth, one per cell, or one shared by all. Cells may differ in gap, initial
        position, moments, viscosity and slip; the motor and sample rate must be shared.
    options : SimOptions
    n : int
        Number of cells when ``params`` is a single object.
    magnet_path : callable, optional
        ``f(t) -> (n, 3)`` magnet centre in the world frame, m (thesis Fig. 5: the robot arm
        lowers the magnet). Default: fixed at the origin.
    """

    def __init__(self, params: PhysicalParams | list[PhysicalParams], options: SimOptions,
                 *, n: int = 1, magnet_path: MagnetPath | None = None) -> None:
        plist = list(params) if isinstance(params, (list, tuple)) else [params] * n
        self.n = n = len(plist)
        self.params = plist
        self.options = options
        p0 = plist[0]
        for p in plist[1:]:
            for name in ('sample_rate', 'torque_constant', 'rotor_inertia', 'viscous_friction',
                         'winding_resistance', 'winding_inductance'):
                if getattr(p, name) != getattr(p0, name):
                    msg = f'parameter {name} must be equal across cells of one Simulator'
                    raise ParameterError(msg)
        self.h = 1.0 / p0.sample_rate
        self.dt = self.h / options.substeps
        self._phi, self._gam = motor_discretisation(p0, self.dt)
        self._phi_l, self._gam_l = self._phi.tolist(), self._gam.tolist()
        self._scalar_ok = True   #: use the plain-float path when n == 1 (tests may switch off)
        col = lambda name: np.array([getattr(p, name) for p in plist], dtype=float)  # noqa: E731
        self._M = col('rpm_moment')
        self._m = col('umd_moment')
        self._a = col('slip_factor')
        self._cr = np.array([physics.rotational_drag(
            viscosity=p.fluid_viscosity, radius=p.umd_radius, film_thickness=p.film_thickness,
            slip_factor=p.slip_factor) for p in plist])
        rad = col('umd_radius')
        mass = options.umd_density * 4.0 / 3.0 * math.pi * rad**3
        self._ir = 0.4 * mass * rad**2
        self._kt = p0.torque_constant
        self._magnet_path = magnet_path
        self._origin = np.zeros((n, 3))
        self._rng = np.random.default_rng(options.seed)
        self._cnt = 2.0 * math.pi / options.encoder_counts
        p_rob = np.zeros((n, 3))
        p_rob[:, 1] = col('umd_initial_position')
        p_rob[:, 2] = -col('gap')
        z = np.zeros(n)
        self.state = SimState(
            t=0.0, current=z.copy(), omega=z.copy(), theta=z.copy(), integ=z.copy(),
            psi=z.copy(), omega_r=z.copy(), p_rob=p_rob, count=np.zeros(n, dtype=np.int64),
            lag=z.copy(), slips=np.zeros(n, dtype=np.int64), last_slip_t=np.full(n, -np.inf))
        r = self._rel(0.0)
        self.state.psi = physics.field_angle(physics.dipole_field(r, physics.rpm_dipole(z, 1.0)))
        self._omega_des = z.copy()

    # ------------------------------------------------------------------ helpers
    def _p_act(self, t: float) -> Array:
        if self._magnet_path is None:
            return self._origin
        return np.broadcast_to(np.asarray(self._magnet_path(t), dtype=float), (self.n, 3))

    def _rel(self, t: float) -> Array:
        return self.state.p_rob - self._p_act(t)

    def _magnetics(self, r: Array, theta: Array, psi: Array
                   ) -> tuple[Array, Array, Array, Array, Array]:
        """Explicit-component coupling for the hot loop: T_umd,x, T_rpm,x, m.B, B_y, B_z."""
        k = physics.MU0_4PI
        rx, ry, rz = r[:, 0], r[:, 1], r[:, 2]
        r2 = rx * rx + ry * ry + rz * rz
        inv3 = 1.0 / (r2 * np.sqrt(r2))
        inv5 = inv3 / r2
        my_, mz_ = self._M * np.cos(theta), self._M * np.sin(theta)   # magnet M
        uy, uz = self._m * np.cos(psi), self._m * np.sin(psi)          # roller m
        rM = ry * my_ + rz * mz_
        rm = ry * uy + rz * uz
        by = k * (3.0 * ry * rM * inv5 - my_ * inv3)   # B_M at the roller
        bz = k * (3.0 * rz * rM * inv5 - mz_ * inv3)
        cy = k * (3.0 * ry * rm * inv5 - uy * inv3)    # B_m at the magnet (even in r)
        cz = k * (3.0 * rz * rm * inv5 - uz * inv3)
        t_umd = uy * bz - uz * by
        t_rpm = my_ * cz - mz_ * cy
        mdotb = uy * by + uz * bz
        return t_umd, t_rpm, mdotb, by, bz

    def cogging(self, theta: Array) -> Array:
        """Unmodelled cogging torque on the shaft, N*m."""
        o = self.options
        if o.cogging_torque == 0.0:
            return np.zeros_like(theta)
        return o.cogging_torque * np.sin(o.cogging_order * theta)

    # ------------------------------------------------------------------ stepping
    def step(self, omega_des: float | Array) -> Sample:
        """Advance one sample period with the velocity set point held; return the new sample."""
        self._omega_des = np.broadcast_to(np.asarray(omega_des, dtype=float), (self.n,))
        if self.n == 1 and self._scalar_ok:
            self._substeps_scalar(float(self._omega_des[0]))
        else:
            self._substeps_vector(self._omega_des)
        return self._sample()

    def _substeps_vector(self, wd: Array) -> None:
        # Hot loop: state in locals, written back once per sample; np.minimum/np.maximum instead
        # of np.clip (same values, less overhead). Bit-identical to the straightforward form.
        o, s = self.options, self.state
        (p00, p01, _), (p10, p11, _), (p20, p21, _) = self._phi_l
        (g00, g01), (g10, g11), (g20, g21) = self._gam_l
        dt = self.dt
        vs = o.supply_voltage
        kp, ki = o.velocity_kp, o.velocity_ki
        inertial = o.roller_model == 'inertial'
        held = o.umd_held
        cogging = o.cogging_torque != 0.0
        half = o.tube_half_length
        cr, a = self._cr, self._a
        pi, two_pi = math.pi, 2.0 * math.pi
        cur, w, th, integ, psi, lag0 = s.current, s.omega, s.theta, s.integ, s.psi, s.lag
        p_rob = s.p_rob
        t = s.t
        dpsi = np.zeros(self.n)
        for _ in range(o.substeps):
            r = p_rob if self._magnet_path is None else p_rob - self._p_act(t)
            t_umd, t_rpm, mdotb, by, bz = self._magnetics(r, th, psi)
            t_load = -t_rpm if not cogging else -t_rpm + self.cogging(th)
            # PI velocity loop with saturation and conditional integration
            err = wd - w
            v_raw = kp * err + ki * integ
            v = np.minimum(np.maximum(v_raw, -vs), vs)
            unsat = (v == v_raw) | (np.sign(err) != np.sign(v_raw))
            integ = integ + np.where(unsat, err * dt, 0.0)
            # exact motor update
            i0, w0 = cur, w
            cur = p00 * i0 + p01 * w0 + g00 * v + g01 * t_load
            w = p10 * i0 + p11 * w0 + g10 * v + g11 * t_load
            th = th + p20 * i0 + p21 * w0 + g20 * v + g21 * t_load
            # roller rotation, linearly implicit in the magnetic stiffness k = m.B >= 0
            stiff = np.maximum(mdotb, 0.0)
            if inertial:
                ir = self._ir
                w_new = (s.omega_r + dt * t_umd / ir) / (1.0 + dt * cr / ir
                                                        + dt * dt * stiff / ir)
                dpsi = dt * w_new
                s.omega_r = w_new
            else:
                dpsi = dt * t_umd / (cr + dt * stiff)
            psi = psi + dpsi
            if not held:
                p_rob[:, 1] = np.minimum(np.maximum(p_rob[:, 1] - a * dpsi, -half), half)
            t += dt
            # pole-slip bookkeeping: the wrapped lag jumps by ~2 pi when the roller slips
            lag = (np.arctan2(bz, by) - psi + pi) % two_pi - pi
            slip = np.abs(lag - lag0) > pi
            if slip.any():
                s.slips = s.slips + slip
                s.last_slip_t = np.where(slip, t, s.last_slip_t)
            lag0 = lag
        if not inertial:
            s.omega_r = dpsi / dt
        s.current, s.omega, s.theta, s.integ, s.psi, s.lag = cur, w, th, integ, psi, lag0
        s.t = t

    def _substeps_scalar(self, wd: float) -> None:
        """The same sub-step as :meth:`_substeps_vector` for one cell, in plain floats.

        A live driver steps one cell at 500 Hz; numpy's per-call overhead on 1-element arrays
        would cost ~10x more. ``test_model`` checks both paths agree.
        """
        o, s = self.options, self.state
        phi, gam = self._phi_l, self._gam_l
        dt, vs, kp, ki = self.dt, o.supply_voltage, o.velocity_kp, o.velocity_ki
        k = physics.MU0_4PI
        big, small, a, cr, ir = (float(self._M[0]), float(self._m[0]), float(self._a[0]),
                                 float(self._cr[0]), float(self._ir[0]))
        inertial = o.roller_model == 'inertial'
        held = o.umd_held
        cog, cog_n = o.cogging_torque, o.cogging_order
        half = o.tube_half_length
        cur, w, th, integ = (float(s.current[0]), float(s.omega[0]), float(s.theta[0]),
                             float(s.integ[0]))
        psi, wr, lag0 = float(s.psi[0]), float(s.omega_r[0]), float(s.lag[0])
        px, py, pz = (float(v) for v in s.p_rob[0])
        t = s.t
        slips, last_slip = int(s.slips[0]), float(s.last_slip_t[0])
        sqrt, cos, sin, atan2, pi = math.sqrt, math.cos, math.sin, math.atan2, math.pi
        for _ in range(o.substeps):
            if self._magnet_path is None:
                rx, ry, rz = px, py, pz
            else:
                pa = np.asarray(self._magnet_path(t), dtype=float).reshape(-1)[-3:]
                rx, ry, rz = px - pa[0], py - pa[1], pz - pa[2]
            r2 = rx * rx + ry * ry + rz * rz
            inv3 = 1.0 / (r2 * sqrt(r2))
            inv5 = inv3 / r2
            my_, mz_ = big * cos(th), big * sin(th)
            uy, uz = small * cos(psi), small * sin(psi)
            r_m = ry * my_ + rz * mz_
            r_u = ry * uy + rz * uz
            by = k * (3.0 * ry * r_m * inv5 - my_ * inv3)
            bz = k * (3.0 * rz * r_m * inv5 - mz_ * inv3)
            cy = k * (3.0 * ry * r_u * inv5 - uy * inv3)
            cz = k * (3.0 * rz * r_u * inv5 - uz * inv3)
            t_umd = uy * bz - uz * by
            t_load = -(my_ * cz - mz_ * cy)
            if cog != 0.0:
                t_load += cog * sin(cog_n * th)
            err = wd - w
            v_raw = kp * err + ki * integ
            v = min(max(v_raw, -vs), vs)
            if v == v_raw or (err > 0) != (v_raw > 0):
                integ += err * dt
            i0, w0 = cur, w
            cur = phi[0][0] * i0 + phi[0][1] * w0 + gam[0][0] * v + gam[0][1] * t_load
            w = phi[1][0] * i0 + phi[1][1] * w0 + gam[1][0] * v + gam[1][1] * t_load
            th = th + phi[2][0] * i0 + phi[2][1] * w0 + gam[2][0] * v + gam[2][1] * t_load
            stiff = max(uy * by + uz * bz, 0.0)
            if inertial:
                wr = (wr + dt * t_umd / ir) / (1.0 + dt * cr / ir + dt * dt * stiff / ir)
                dpsi = dt * wr
            else:
                dpsi = dt * t_umd / (cr + dt * stiff)
                wr = dpsi / dt
            psi += dpsi
            if not held:
                py = min(max(py - a * dpsi, -half), half)
            t += dt
            lag = (atan2(bz, by) - psi + pi) % (2.0 * pi) - pi
            if abs(lag - lag0) > pi:
                slips += 1
                last_slip = t
            lag0 = lag
        s.current[0], s.omega[0], s.theta[0], s.integ[0] = cur, w, th, integ
        s.psi[0], s.omega_r[0], s.lag[0] = psi, wr, lag0
        s.p_rob[0, 1] = py
        s.t = t
        s.slips[0], s.last_slip_t[0] = slips, last_slip

    def _sample(self) -> Sample:
        s, o = self.state, self.options
        count = np.floor(s.theta / self._cnt).astype(np.int64)
        theta_m = count * self._cnt
        omega_m = (count - s.count) * self._cnt / self.h
        s.count = count
        cur = s.current + o.current_noise * self._rng.standard_normal(self.n)
        r = self._rel(s.t)
        t_umd, t_rpm, _, _, _ = self._magnetics(r, s.theta, s.psi)
        force = physics.dipole_force(r, physics.rpm_dipole(s.theta, 1.0) * self._M[:, None],
                                     physics.umd_dipole(s.psi, 1.0) * self._m[:, None])
        coupled = (s.t - s.last_slip_t) > o.stepout_window
        return Sample(
            t=s.t, theta=theta_m, omega=omega_m, current=cur, effort=self._kt * cur,
            p=r, psi=s.psi.copy(), theta_true=s.theta.copy(), omega_true=s.omega.copy(),
            t_dis=-t_rpm + self.cogging(s.theta), t_mag=-t_rpm, t_umd=t_umd, force=force,
            coupled=coupled, slips=s.slips.copy())

    def _sample_scalar(self) -> Sample:
        """:meth:`_sample` for one cell in plain floats (same formulas, see test_model)."""
        s, o = self.state, self.options
        th = float(s.theta[0])
        count = math.floor(th / self._cnt)
        theta_m = count * self._cnt
        omega_m = (count - int(s.count[0])) * self._cnt / self.h
        s.count[0] = count
        cur = float(s.current[0]) + o.current_noise * float(self._rng.standard_normal(1)[0])
        if self._magnet_path is None:
            rx, ry, rz = (float(v) for v in s.p_rob[0])
        else:
            pa = np.asarray(self._magnet_path(s.t), dtype=float).reshape(-1)[-3:]
            rx, ry, rz = (float(s.p_rob[0, i] - pa[i]) for i in range(3))
        k = physics.MU0_4PI
        big, small = float(self._M[0]), float(self._m[0])
        psi = float(s.psi[0])
        my_, mz_ = big * math.cos(th), big * math.sin(th)
        uy, uz = small * math.cos(psi), small * math.sin(psi)
        r2 = rx * rx + ry * ry + rz * rz
        rn = math.sqrt(r2)
        inv3 = 1.0 / (r2 * rn)
        inv5 = inv3 / r2
        r_m = ry * my_ + rz * mz_
        r_u = ry * uy + rz * uz
        by = k * (3.0 * ry * r_m * inv5 - my_ * inv3)
        bz = k * (3.0 * rz * r_m * inv5 - mz_ * inv3)
        cy = k * (3.0 * ry * r_u * inv5 - uy * inv3)
        cz = k * (3.0 * rz * r_u * inv5 - uz * inv3)
        t_umd = uy * bz - uz * by
        t_rpm = my_ * cz - mz_ * cy
        # force, eq. 2, with u = r / |r|
        ux, uy_, uz_ = rx / rn, ry / rn, rz / rn
        mu = uy * uy_ + uz * uz_
        bu = my_ * uy_ + mz_ * uz_
        mb = uy * my_ + uz * mz_
        f = 3.0 * k / (r2 * r2)
        sc = mb - 5.0 * mu * bu
        force = np.array([[f * sc * ux, f * (my_ * mu + uy * bu + sc * uy_),
                           f * (mz_ * mu + uz * bu + sc * uz_)]])
        cog = o.cogging_torque * math.sin(o.cogging_order * th) if o.cogging_torque else 0.0
        arr = lambda v: np.array([v])  # noqa: E731
        return Sample(
            t=s.t, theta=arr(theta_m), omega=arr(omega_m), current=arr(cur),
            effort=arr(self._kt * cur), p=np.array([[rx, ry, rz]]), psi=arr(psi),
            theta_true=arr(th), omega_true=arr(float(s.omega[0])), t_dis=arr(-t_rpm + cog),
            t_mag=arr(-t_rpm), t_umd=arr(t_umd), force=force,
            coupled=np.array([(s.t - float(s.last_slip_t[0])) > o.stepout_window]),
            slips=s.slips.copy())

    def reset_count(self) -> None:
        """Re-reference the velocity difference to the current count (after a pause)."""
        self.state.count = np.floor(self.state.theta / self._cnt).astype(np.int64)
