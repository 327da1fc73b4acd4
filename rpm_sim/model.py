"""The simulated hardware: motor, PI velocity loop, magnet, roller and sensors (pure numpy).

The simulator is batched: every state variable is an array of shape ``(n,)``, one entry per
independent *cell* (a scenario run), so a whole experiment grid advances in one vectorised step.
A live node uses ``n = 1``.

Physics (``docs/physics.md`` §1-§5):

* electrical L dI/dt + R I = V - K_t Omega and mechanical J dOmega/dt + B Omega = K_t I - T_dis
  (eqs. 5-6), integrated exactly (zero-order hold on V and T_dis over a sub-step);
* a PI velocity loop with voltage saturation and conditional-integration anti-windup, running at
  ``substeps * sample_rate`` on the driver's internal high-resolution velocity;
* the load on the motor is the torque on the *magnet*, T_dis = -(M x B_m(-p))_x, plus an optional
  unmodelled cogging torque, and optionally what a real drive adds (:meth:`Simulator.friction`):
  Coulomb friction per direction with a Stribeck rise near rest, cogging harmonics against the
  true angle, and torque ripple (a relative modulation of K_t I with the angle);
* the roller turns about x, overdamped by default, c_r dpsi/dt = (m x B_M(p))_x, integrated
  linearly-implicitly so small, stiff rollers are stable at the default step; an inertial
  variant is available;
* it rolls with slip, dp_y = -a dpsi, and stops at the tube's ends; step-out emerges when the
  field outruns the roller (a pole slip), and is detected, not imposed;
* sensors: a quantised incremental encoder, the driver's velocity as the difference of
  consecutive quantised angles over the sample period, current with white noise.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from msg_defs.errors import ParameterError
from msg_defs.params import ArraySpec, PhysicalParams, check_fields, param
from umd_physics import dipole as physics
from umd_physics.dipole import coupling_x, field_lag
from umd_physics.drag import rotational_drag

__all__ = ['SimOptions', 'SimState', 'Sample', 'Simulator', 'motor_discretisation']

Array = NDArray[np.float64]
MagnetPath = Callable[[float], Array]


@dataclass(frozen=True)
class SimOptions:
    """Simulator-only settings (not shared with the estimator), each declared once. SI units."""

    substeps: int = param(10, '-', 'integration sub-steps per sample', 1, 10000)
    current_noise: float = param(3e-3, 'A', 'current-sense noise, rms per sample', 0.0, 10.0)
    encoder_counts: int = param(2000, 'counts/rev', 'encoder counts per revolution (500-line '
                                'quadrature: 2000)', 4, 1 << 30)
    supply_voltage: float = param(24.0, 'V', 'PI output saturation +-V', 0.0, 1e4, lo_open=True)
    velocity_kp: float = param(0.1, 'V*s/rad', 'velocity-loop proportional gain', 0.0, 1e3)
    velocity_ki: float = param(6.0, 'V/rad', 'velocity-loop integral gain', 0.0, 1e6)
    roller_model: str = param('overdamped', '', "roller rotation model: 'overdamped' or "
                              "'inertial'", choices=('overdamped', 'inertial'))
    umd_density: float = param(7500.0, 'kg/m^3', 'roller density, inertial model only', 0.0,
                               1e5, lo_open=True)
    cogging_torque: float = param(0.0, 'N*m', 'amplitude of an unmodelled cogging torque', 0.0,
                                  1.0)
    cogging_order: int = param(6, '-', 'cogging periods per revolution', 0, 1000)
    tube_half_length: float = param(0.25, 'm', 'the roller stops at |p_y| = this', 0.0, 10.0,
                                    lo_open=True)
    umd_held: bool = param(False, '', 'roller translation constrained (thesis Fig. 5)')
    stepout_window: float = param(1.0, 's', "seconds without a pole slip before 'coupled' "
                                  'again', 0.0, 100.0)
    seed: int = param(0, '-', 'random seed of the sensor noise', 0, 2**32 - 1)
    # what a real drive adds (all off by default; the names differ from the shared belief
    # parameters coulomb_friction/cogging_harmonics so one YAML can hold both)
    sim_coulomb_friction: float = param(0.0, 'N*m', 'true Coulomb friction T_c, mean of both '
                                        'directions', 0.0, 1.0)
    sim_coulomb_asymmetry: float = param(0.0, 'N*m', 'true dT: T_c + dT forward, T_c - dT '
                                         'backward', -1.0, 1.0)
    stribeck_torque: float = param(0.0, 'N*m', 'true extra friction at rest, '
                                   'T_s/(1+(w/w_s)^2)', 0.0, 1.0)
    stribeck_velocity: float = param(1.0, 'rad/s', 'Stribeck velocity w_s', 0.0, 1e4,
                                     lo_open=True)
    friction_smoothing: float = param(0.05, 'rad/s', 'sign(w) ~ clip(w/this, -1, 1) near rest',
                                      0.0, 1e3, lo_open=True)
    sim_cogging_harmonics: tuple[float, ...] = field(default=(), metadata={'array': ArraySpec(
        'sim_cogging_harmonics', 'N*m', 'true cogging [a1, b1, a2, b2, ...] against the true '
        'angle', 1.0, 256, 2)})
    ripple_harmonics: tuple[float, ...] = field(default=(), metadata={'array': ArraySpec(
        'ripple_harmonics', '-', 'true torque ripple, relative [c1, d1, ...]: K_t I (1 + r)',
        1.0, 256, 2)})
    # what a real tube adds (issue 14; all off by default, all on under --mismatch)
    slip_variation: float = param(0.0, '-', 'the slip factor varies along the tube by up to '
                                  '+- this (relative; a smooth random field)', 0.0, 0.5)
    slip_wavelength: float = param(0.06, 'm', 'shortest wavelength of the slip field', 1e-3,
                                   10.0)
    slip_speed: float = param(0.0, 's/rad', 'the slip factor falls by this, relative, per rad/s '
                              'of roller rotation speed', 0.0, 0.1)
    tube_tilt: float = param(0.0, 'm', 'the gap grows by this from the tube centre to its +y end '
                             '(and falls by it to the -y end): a tube that is not level', -0.1,
                             0.1)
    magnet_shape: str = param('dipole', '', "the rotating magnet's field: 'dipole', or "
                              "'cylinder' (the exact field of a diametrically magnetised "
                              'cylinder turning about its axis, from a magpylib table)',
                              choices=('dipole', 'cylinder'))
    magnet_diameter: float = param(0.025, 'm', "the cylinder's diameter (magnet_shape: cylinder)",
                                   0.0, 1.0, lo_open=True)
    magnet_length: float = param(0.045, 'm', "the cylinder's length along its rotation axis",
                                 0.0, 1.0, lo_open=True)
    fault_friction: float = param(0.0, 'N*m', 'fault injection: Coulomb friction added from '
                                  'fault_time on (a torque nobody calibrated)', 0.0, 1.0)
    fault_time: float = param(0.0, 's', 'when fault_friction starts (simulated time)', 0.0, 1e9)
    current_sampling: str = param('point', '', "current reading: 'point' (at the sample) or "
                                  "'mean' (over the sample period, as a filtering drive reports "
                                  'it)', choices=('point', 'mean'))

    def __post_init__(self) -> None:
        check_fields(self)
        if abs(self.sim_coulomb_asymmetry) > self.sim_coulomb_friction:
            msg = (f'parameter sim_coulomb_asymmetry = {self.sim_coulomb_asymmetry} must not '
                   f'exceed sim_coulomb_friction = {self.sim_coulomb_friction} in magnitude')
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
    coupled: NDArray[np.bool_]
    slips: NDArray[np.int64]
    moments: tuple[Array, Array] = field(default=(np.zeros(0), np.zeros(0)), repr=False)

    @property
    def force(self) -> Array:
        """Magnetic force on the roller, (n, 3), N (eq. 2; computed on demand: nothing in the
        graph publishes it, and it would cost the batched simulator ~15 % per sample)."""
        big, small = self.moments
        return physics.dipole_force(self.p,
                                    physics.rpm_dipole(self.theta_true, 1.0) * big[:, None],
                                    physics.umd_dipole(self.psi, 1.0) * small[:, None])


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


def _pairs(flat: tuple[float, ...]) -> tuple[tuple[float, float, float], ...]:
    """(k, a_k, b_k) of a flat [a1, b1, a2, b2, ...], zero pairs left out."""
    return tuple((float(i + 1), flat[2 * i], flat[2 * i + 1]) for i in range(len(flat) // 2)
                 if flat[2 * i] != 0.0 or flat[2 * i + 1] != 0.0)


def _extra_torque(sim: Simulator, w: Any, th: Any, cur: Any, lo: Any, hi: Any, ab: Any,
                  cos: Any, sin: Any) -> Any:
    """Friction, Stribeck, cogging harmonics and ripple of a real drive as load torque, N*m.

    Written once for both hot loops: called with numpy's functions on arrays and with
    math's on floats, it performs the same IEEE operations in the same order.
    """
    o = sim.options
    t = 0.0 * w
    if sim._fric:
        z = lo(hi(w / o.friction_smoothing, -1.0), 1.0)
        q = w / o.stribeck_velocity
        t = t + (z * (o.sim_coulomb_friction + o.stribeck_torque / (1.0 + q * q))
                 + o.sim_coulomb_asymmetry * ab(z))
    for k, ak, bk in sim._harm:
        kth = k * th
        t = t + (ak * cos(kth) + bk * sin(kth))
    if sim._ripple:
        r = 0.0 * th
        for k, ck, dk in sim._ripple:
            kth = k * th
            r = r + (ck * cos(kth) + dk * sin(kth))
        t = t - sim._kt * cur * r
    return t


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
        self._kmm = physics.MU0_4PI * self._M * self._m
        # motor update as column coefficients of (I, Omega, V, T_load); theta adds its own
        # value (the integrator row), I and Omega do not depend on it
        self._motor_cols = (self._phi[:, 0:1].copy(),
                            self._phi[:, 1:2].copy(), self._gam[:, 0:1].copy(),
                            self._gam[:, 1:2].copy())
        self._a = col('slip_factor')
        self._gap0 = col('gap')
        #: the slip field's phases, (n, 3) per cell (experiments set them per cell's index)
        self.slip_phase = np.random.default_rng([options.seed, 7]).uniform(
            0.0, 2.0 * math.pi, (n, 3))
        self._tube_extra = (options.slip_variation != 0.0 or options.slip_speed != 0.0
                            or options.tube_tilt != 0.0)
        if self._tube_extra:
            self._scalar_ok = False
        self._finite = None
        if options.magnet_shape == 'cylinder':
            from umd_physics.finite_magnet import cylinder_table
            self._finite = cylinder_table(options.magnet_diameter, options.magnet_length)
            self._scalar_ok = False
        self._cr = np.array([rotational_drag(
            viscosity=p.fluid_viscosity, radius=p.umd_radius, film_thickness=p.film_thickness,
            slip_factor=p.slip_factor) for p in plist])
        rad = col('umd_radius')
        mass = options.umd_density * 4.0 / 3.0 * math.pi * rad**3
        self._ir = 0.4 * mass * rad**2
        self._kt = p0.torque_constant
        self._fric = (options.sim_coulomb_friction != 0.0 or options.stribeck_torque != 0.0
                      or options.sim_coulomb_asymmetry != 0.0)
        self._harm = _pairs(options.sim_cogging_harmonics)
        self._ripple = _pairs(options.ripple_harmonics)
        self._extra = self._fric or bool(self._harm) or bool(self._ripple)
        self._i_mean = np.zeros(n)
        self._magnet_path = magnet_path
        self._origin = np.zeros((n, 3))
        self._rng = np.random.default_rng(options.seed)
        self._cnt = 2.0 * math.pi / options.encoder_counts
        p_rob = np.zeros((n, 3))
        p_rob[:, 1] = col('umd_initial_position')
        p_rob[:, 2] = -(col('gap') + options.tube_tilt * p_rob[:, 1] / options.tube_half_length)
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

    def slip_at(self, py: Array, omega_r: Array) -> Array:
        """The true slip factor (m/rad) at p_y and roller speed omega_r (rad/s): a smooth random
        field of relative amplitude ``slip_variation`` along the tube (three sinusoids of
        wavelengths l, 1.9 l and 3.7 l with this cell's phases), falling with speed."""
        o = self.options
        a = self._a
        if o.slip_variation != 0.0:
            k = 2.0 * math.pi / (o.slip_wavelength * np.array([1.0, 1.9, 3.7]))
            f = np.sin(py[:, None] * k[None, :] + self.slip_phase).sum(axis=1) / 3.0
            a = a * (1.0 + o.slip_variation * f)
        if o.slip_speed != 0.0:
            a = a * (1.0 - o.slip_speed * np.abs(omega_r))
        return a

    def _rel(self, t: float) -> Array:
        return self.state.p_rob - self._p_act(t)

    def _magnetics(self, r: Array, theta: Array, psi: Array) -> tuple[Array, Array]:
        """T_umd,x and T_rpm,x of every cell (:func:`coupling_x`, as in the hot loop)."""
        rx = r[:, 0]
        t_umd, t_rpm, _, _, _ = coupling_x(r[:, 1], r[:, 2], rx * rx, theta, psi, self._kmm,
                                           np.cos, np.sin, np.arctan2, np.sqrt)
        return t_umd, t_rpm

    def cogging(self, theta: Array) -> Array:
        """Unmodelled cogging torque on the shaft, N*m."""
        o = self.options
        if o.cogging_torque == 0.0:
            return np.zeros_like(theta)
        return o.cogging_torque * np.sin(o.cogging_order * theta)

    @property
    def drive_friction(self) -> bool:
        """True when the options add a real drive's friction, cogging harmonics or ripple."""
        return self._extra

    def friction(self, omega: Array, theta: Array, current: Array) -> Array:
        """What a real drive adds to the load, N*m (:class:`SimOptions` ``sim_*``, Stribeck,
        ripple), at true velocity (rad/s), true angle (rad) and current (A), shapes (n,).

        The same operations in the same order as the two hot loops.
        """
        return _extra_torque(self, omega, theta, current, np.minimum, np.maximum, np.abs,
                             np.cos, np.sin)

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
        # Hot loop, bound by numpy's per-call overhead (24 cells are a few hundred bytes, one
        # ufunc call costs ~0.5 us): the state is in locals and written back once per sample;
        # the coupling is the angle form of coupling_x (a third of the Cartesian form's calls);
        # the motor's three states are one (3, n) array updated by four broadcast products; the
        # pole-slip check runs once per sample. Every element sees the same operations in the
        # same order as the plain-float path: bit-identical results (test_sim_scalar_path).
        o, s = self.options, self.state
        c_i, c_w, c_v, c_t = self._motor_cols
        dt = self.dt
        vs = o.supply_voltage
        kp, ki = o.velocity_kp, o.velocity_ki
        inertial = o.roller_model == 'inertial'
        held = o.umd_held
        cogging = o.cogging_torque != 0.0
        extra = self._extra
        fault = o.fault_friction != 0.0
        half = o.tube_half_length
        cr, a = self._cr, self._a
        mean_i = o.current_sampling == 'mean'
        i_sum = np.zeros(self.n)
        kmm = self._kmm
        cos, sin, atan2, sqrt = np.cos, np.sin, np.arctan2, np.sqrt
        pi, two_pi = math.pi, 2.0 * math.pi
        x = np.stack((s.current, s.omega, s.theta))
        w, th = x[1], x[2]
        integ, psi, lag = s.integ, s.psi, s.lag
        p_rob = s.p_rob
        py = p_rob[:, 1].copy()              # world y of the roller, the only coordinate it moves
        t = s.t
        dpsi = np.zeros(self.n)
        last = o.substeps - 1
        fixed = self._magnet_path is None
        if fixed:
            rx, rz = p_rob[:, 0], p_rob[:, 2]
            rx2 = rx * rx
        for j in range(o.substeps):
            if fixed:
                ry = py
            else:
                pa = self._p_act(t)
                rx, ry, rz = p_rob[:, 0] - pa[:, 0], py - pa[:, 1], p_rob[:, 2] - pa[:, 2]
                rx2 = rx * rx
            t_umd, t_rpm, mdotb, ab, q3 = coupling_x(ry, rz, rx2, th, psi, kmm,
                                                     cos, sin, atan2, sqrt)
            if self._finite is not None:     # the cylinder's field beyond the dipole's
                rho = sqrt(ry * ry + rz * rz)
                kk = kmm / (rho * rho * rho)
                du, dr, dm = self._finite.correction(rho, ab[0], ab[1])
                t_umd, t_rpm, mdotb = t_umd + kk * du, t_rpm + kk * dr, mdotb + kk * dm
            t_load = -t_rpm if not cogging else -t_rpm + self.cogging(th)
            if extra:
                t_load = t_load + _extra_torque(self, w, th, x[0], np.minimum, np.maximum,
                                                np.abs, np.cos, np.sin)
            if fault and t >= o.fault_time:
                t_load = t_load + o.fault_friction * np.minimum(np.maximum(
                    w / o.friction_smoothing, -1.0), 1.0)
            # PI velocity loop with saturation and conditional integration
            err = wd - w
            v_raw = kp * err + ki * integ
            v = np.minimum(np.maximum(v_raw, -vs), vs)
            # integrate unless saturated with the error pushing further (err * v_raw <= 0
            # differs from a sign test only where err * dt is 0 or v == v_raw anyway)
            unsat = (v == v_raw) | (err * v_raw <= 0.0)
            integ = integ + err * dt * unsat
            # exact motor update, rows I, Omega, theta
            x_th = th
            x = c_i * x[0] + c_w * w + c_v * v + c_t * t_load
            x[2] += x_th
            if mean_i:
                i_sum = i_sum + x[0]
            w, th = x[1], x[2]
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
            if j == last:
                # pole-slip bookkeeping, once per sample (a slip moves the wrapped lag by ~2 pi;
                # per sample it moves by less than pi below 1500 rad/s)
                new_lag = (field_lag(ab, q3, cos, sin, atan2) + pi) % two_pi - pi
                slip = np.abs(new_lag - lag) > pi
                if slip.any():
                    s.slips = s.slips + slip
                    s.last_slip_t = np.where(slip, t + dt, s.last_slip_t)
                lag = new_lag
            psi = psi + dpsi
            if not held:
                a_eff = a if not self._tube_extra else self.slip_at(py, dpsi / dt)
                py = np.minimum(np.maximum(py - a_eff * dpsi, -half), half)
                if self._tube_extra and o.tube_tilt != 0.0:
                    rz = -(self._gap0 + o.tube_tilt * py / half)
                    p_rob[:, 2] = rz
            t += dt
        if not inertial:
            s.omega_r = dpsi / dt
        s.current, s.omega, s.theta = x[0].copy(), w.copy(), th.copy()
        if mean_i:
            self._i_mean = i_sum / o.substeps
        s.integ, s.psi, s.lag = integ, psi, lag
        p_rob[:, 1] = py
        s.t = t

    def _substeps_scalar(self, wd: float) -> None:
        """The same sub-step as :meth:`_substeps_vector` for one cell, in plain floats.

        A live driver steps one cell at 500 Hz; numpy's per-call overhead on 1-element arrays
        would cost ~10x more. ``test_model`` checks both paths agree.
        """
        o, s = self.options, self.state
        phi, gam = self._phi_l, self._gam_l
        dt, vs, kp, ki = self.dt, o.supply_voltage, o.velocity_kp, o.velocity_ki
        kmm, a, cr, ir = (float(self._kmm[0]), float(self._a[0]), float(self._cr[0]),
                          float(self._ir[0]))
        inertial = o.roller_model == 'inertial'
        held = o.umd_held
        cog, cog_n = o.cogging_torque, o.cogging_order
        extra = self._extra
        fault = o.fault_friction != 0.0
        mean_i = o.current_sampling == 'mean'
        i_sum = 0.0
        half = o.tube_half_length
        cur, w, th, integ = (float(s.current[0]), float(s.omega[0]), float(s.theta[0]),
                             float(s.integ[0]))
        psi, wr, lag0 = float(s.psi[0]), float(s.omega_r[0]), float(s.lag[0])
        px, py, pz = (float(v) for v in s.p_rob[0])
        t = s.t
        slips, last_slip = int(s.slips[0]), float(s.last_slip_t[0])
        sqrt, cos, sin, atan2, pi = math.sqrt, math.cos, math.sin, math.atan2, math.pi
        last = o.substeps - 1
        for j in range(o.substeps):
            if self._magnet_path is None:
                rx, ry, rz = px, py, pz
            else:
                pa = np.asarray(self._magnet_path(t), dtype=float).reshape(-1)[-3:]
                rx, ry, rz = px - pa[0], py - pa[1], pz - pa[2]
            t_umd, t_rpm, mdotb, ab, q3 = coupling_x(ry, rz, rx * rx, th, psi, kmm,
                                                     cos, sin, atan2, sqrt)
            t_load = -t_rpm
            if cog != 0.0:
                t_load += cog * sin(cog_n * th)
            if extra:
                t_load = t_load + _extra_torque(self, w, th, cur, min, max, abs, cos, sin)
            if fault and t >= o.fault_time:
                t_load += o.fault_friction * min(max(w / o.friction_smoothing, -1.0), 1.0)
            err = wd - w
            v_raw = kp * err + ki * integ
            v = min(max(v_raw, -vs), vs)
            if v == v_raw or (err > 0) != (v_raw > 0):
                integ += err * dt
            i0, w0 = cur, w
            cur = phi[0][0] * i0 + phi[0][1] * w0 + gam[0][0] * v + gam[0][1] * t_load
            w = phi[1][0] * i0 + phi[1][1] * w0 + gam[1][0] * v + gam[1][1] * t_load
            th = th + (phi[2][0] * i0 + phi[2][1] * w0 + gam[2][0] * v + gam[2][1] * t_load)
            if mean_i:
                i_sum = i_sum + cur
            stiff = max(mdotb, 0.0)
            if inertial:
                wr = (wr + dt * t_umd / ir) / (1.0 + dt * cr / ir + dt * dt * stiff / ir)
                dpsi = dt * wr
            else:
                dpsi = dt * t_umd / (cr + dt * stiff)
                wr = dpsi / dt
            if j == last:   # pole-slip bookkeeping once per sample, as in the vector path
                lag = (field_lag(ab, q3, cos, sin, atan2) + pi) % (2.0 * pi) - pi
                if abs(lag - lag0) > pi:
                    slips += 1
                    last_slip = t + dt
                lag0 = lag
            psi += dpsi
            if not held:
                py = min(max(py - a * dpsi, -half), half)
            t += dt
        s.current[0], s.omega[0], s.theta[0], s.integ[0] = cur, w, th, integ
        if mean_i:
            self._i_mean = np.array([i_sum / o.substeps])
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
        cur = (s.current if o.current_sampling == 'point' else self._i_mean) \
            + o.current_noise * self._rng.standard_normal(self.n)
        r = self._rel(s.t)
        t_umd, t_rpm = self._magnetics(r, s.theta, s.psi)
        coupled = (s.t - s.last_slip_t) > o.stepout_window
        return Sample(
            t=s.t, theta=theta_m, omega=omega_m, current=cur, effort=self._kt * cur,
            p=r, psi=s.psi.copy(), theta_true=s.theta.copy(), omega_true=s.omega.copy(),
            t_dis=(-t_rpm + self.cogging(s.theta) if not self._extra else -t_rpm
                   + self.cogging(s.theta) + self.friction(s.omega, s.theta, s.current)),
            t_mag=-t_rpm, t_umd=t_umd,
            coupled=coupled, slips=s.slips.copy(), moments=(self._M, self._m))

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
        psi = float(s.psi[0])
        t_umd, t_rpm, _, _, _ = coupling_x(ry, rz, rx * rx, th, psi, float(self._kmm[0]),
                                           math.cos, math.sin, math.atan2, math.sqrt)
        cog = o.cogging_torque * math.sin(o.cogging_order * th) if o.cogging_torque else 0.0
        arr = lambda v: np.array([v])  # noqa: E731
        return Sample(
            t=s.t, theta=arr(theta_m), omega=arr(omega_m), current=arr(cur),
            effort=arr(self._kt * cur), p=np.array([[rx, ry, rz]]), psi=arr(psi),
            theta_true=arr(th), omega_true=arr(float(s.omega[0])),
            t_dis=(arr(-t_rpm + cog) if not self._extra
                   else arr(-t_rpm + cog) + self.friction(s.omega, s.theta, s.current)),
            t_mag=arr(-t_rpm), t_umd=arr(t_umd), moments=(self._M, self._m),
            coupled=np.array([(s.t - float(s.last_slip_t[0])) > o.stepout_window]),
            slips=s.slips.copy())

    def reconfigured(self, params: PhysicalParams, options: SimOptions) -> Simulator:
        """A one-cell simulator with new truth and options that continues this one's run (its
        state carried over; a new gap moves the magnet, so the roller's p_z follows)."""
        sim = Simulator(params, options, n=1, magnet_path=self._magnet_path)
        st = dataclasses.replace(self.state)
        if params.gap != self.params[0].gap:
            st.p_rob = st.p_rob.copy()
            st.p_rob[:, 2] = -params.gap
        sim.state = st
        return sim

    def reset_count(self) -> None:
        """Re-reference the velocity difference to the current count (after a pause)."""
        self.state.count = np.floor(self.state.theta / self._cnt).astype(np.int64)
