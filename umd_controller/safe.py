"""The safe position controller: a time-optimal approach on the estimated p_y that never commands
step-out.

Per control step and cell (all batched, pure numpy; the plant is dp_y/dt = a Omega,
``docs/physics.md``; the profile rules are :mod:`umd_controller.profile`):

1. Speed toward the goal, e = goal_y - p_y_est: the approach law
   v = sqrt(2 D |e| + (D/kp)^2) - D/kp with D = brake_fraction a accel_limit, i.e. the
   time-optimal braking curve far from the goal and a linear law of slope kp at it (finite gain
   on a noisy estimate; the deceleration along it never exceeds D).
2. Step-out limit along the path: v is also at most the backward pass of the time-optimal
   profile, min over the path ahead of sqrt(v_lim(y')^2 + 2 D |y' - y|), so the command can
   always slow to the lower step-out limit further from the magnet before it gets there. v_lim
   is a min(omega_max, margin Omega_c(d)) at the pessimistic distance d = |p| + k_sigma sigma_d,
   sigma_d^2 = p_hat^T Sigma p_hat the estimate's variance along the line of sight (so in 1-D
   mode it carries the p_y uncertainty and in 2-D mode also the estimated gap's).
3. Raw command u = sign(e) v / a + (ki I - kd dy_f) / a, with the derivative on the filtered
   *measurement* (``derivative_tau``), clipped to the step-out limit at the current position.
4. Slew (acceleration) limit accel_limit on the command; then the step-out limit again, which
   overrides the slew limit when the limit drops (safety first).
5. Anti-windup: the integrator runs only within ``integral_zone`` of the goal and not while the
   output is limited in the direction of the error (conditional integration), and is clamped
   to +-integral_limit.
6. The localizer reports step-out (coupled = False), or the estimate is not finite: the command
   ramps to zero at ``stop_decel`` and the integrator is frozen; tracking resumes when the
   localizer reports coupled again.

Rest to rest, steps 1 and 2 are the two passes of the minimum-time profile
(:func:`umd_controller.profile.time_optimal`) closed around the estimate, so a move takes
about t_min / sqrt(brake_fraction) at worst, plus the linear tail of time constant 1/kp.

Every step leaves its diagnostics in ``last_*`` attributes
(see :meth:`SafeController.diagnostics`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import (ParamSpec, PhysicalParams, check_fields, known_fields, param,
                             specs_of)
from umd_controller.profile import allowed_speed, approach_speed, speed_limit
from umd_physics.stepout import EPS_C, StepoutModel

__all__ = ['SafeConfig', 'SafeController', 'STATES', 'SAFE_SPECS', 'SAFE_PHYSICAL', 'make_safe']

Array = NDArray[np.float64]

#: per-cell state codes reported in ``last_state``
#: tracking: the approach law sets the speed; limited: the step-out limit here; braking: a lower
#: step-out limit ahead; slewing: the acceleration limit
STATES = ('tracking', 'limited', 'braking', 'slewing', 'stepped_out', 'invalid')


@dataclass(frozen=True)
class SafeConfig:
    """Parameters of :class:`SafeController` (SI units), each declared once."""

    kp: float = param(1.0, '1/s', 'slope of the approach law at the goal (velocity per metre)',
                      0.0, 1e3)
    ki: float = param(0.05, '1/s^2', 'integral gain', 0.0, 1e3)
    kd: float = param(0.0, '-', 'derivative gain, on the filtered measurement', 0.0, 1e3)
    derivative_tau: float = param(0.05, 's', 'filter of the measured derivative', 0.0, 100.0)
    integral_limit: float = param(0.002, 'm*s', 'integrator clamp', 0.0, 10.0)
    integral_zone: float = param(0.005, 'm', 'integrate only within this of the goal', 0.0,
                                 10.0)
    margin: float = param(0.6, '-', 'command <= margin * predicted step-out frequency', 0.0,
                          1.0, lo_open=True)
    k_sigma: float = param(3.0, '-', 'limit at distance |p| + k_sigma * sigma', 0.0, 100.0)
    accel_limit: float = param(5.0, 'rad/s^2', 'slew limit of the command', 0.0, 1e6,
                               lo_open=True)
    brake_fraction: float = param(0.8, '-', 'plan braking at this fraction of accel_limit', 0.0,
                                  1.0, lo_open=True)
    stop_decel: float = param(100.0, 'rad/s^2', 'ramp to zero on step-out or invalid estimate',
                              0.0, 1e6, lo_open=True)
    omega_max: float = param(40.0 * math.pi, 'rad/s', 'absolute |Omega_des| clamp (hardware)',
                             0.0, 1e4, lo_open=True)
    min_distance: float = param(0.01, 'm', 'floor of the distance used in the step-out limit',
                                0.0, 10.0, lo_open=True)
    eps_c: float = param(EPS_C, '-', 'c_r Omega_c / (m B0), from the step-out model', 0.0,
                         10.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> SafeConfig:
        """Build from a mapping; keys that are not fields are ignored."""
        return cls(**known_fields(cls, values))


#: the node's parameter declarations for 'safe' (defaults, units, descriptions, ranges)
SAFE_SPECS: tuple[ParamSpec, ...] = specs_of(SafeConfig)
#: shared physical parameters the safe controller reads (belief: plant gain and step-out)
SAFE_PHYSICAL = ('rpm_moment', 'umd_moment', 'umd_radius', 'fluid_viscosity', 'slip_factor',
                 'film_thickness', 'gap')


class SafeController:
    """PID on p_y with a step-out limit at the pessimistic distance, slew limit, anti-windup.

    Parameters
    ----------
    cfg : SafeConfig
    params : PhysicalParams or sequence of them (length n)
        The controller's belief of the physics: slip_factor (plant gain) and the moments,
        viscosity, radius and film thickness that set the step-out frequency.
    n : int
        Number of cells.
    look_ahead : bool
        Plan the braking for the step-out limit along the path to the goal (step 2). Off when
        the magnet is carried along with the roller (:mod:`umd_controller.follow`): the
        distance then stays about the gap, and the limit here is the one that matters.
    """

    name = 'safe'

    def __init__(self, cfg: SafeConfig, params: PhysicalParams | Sequence[PhysicalParams],
                 n: int = 1, *, look_ahead: bool = True) -> None:
        self.look_ahead = look_ahead
        plist = list(params) if isinstance(params, (list, tuple)) else [params] * n
        if len(plist) != n:
            msg = f'parameter params has {len(plist)} entries for n = {n} cells'
            raise ParameterError(msg)
        self.cfg = cfg
        self.n = n
        self.params = plist
        self.models = [StepoutModel.from_params(p, eps_c=cfg.eps_c) for p in plist]
        self._coef = np.array([m.coefficient for m in self.models])
        self._a = np.array([p.slip_factor for p in plist])
        self.reset()

    def reset(self) -> None:
        n = self.n
        self._i = np.zeros(n)
        self._prev_y: Array | None = None
        self._dy = np.zeros(n)
        self._cmd = np.zeros(n)
        self.last_limit = np.zeros(n)       #: rad/s, the step-out limit applied
        self.last_omega_c = np.zeros(n)     #: rad/s, predicted Omega_c at the pessimistic d
        self.last_distance = np.zeros(n)    #: m, pessimistic distance used
        self.last_sigma = np.zeros(n)       #: m, line-of-sight standard deviation
        self.last_gap = np.zeros(n)         #: m, estimated gap -p_z
        self.last_error = np.zeros(n)       #: m, goal_y - p_y_est
        self.last_raw = np.zeros(n)         #: rad/s, the PID output before any limit
        self.last_command = np.zeros(n)     #: rad/s
        self.last_state = np.zeros(n, dtype=np.int64)  #: index into STATES

    # ------------------------------------------------------------------ pieces
    def limit_for(self, p_est: ArrayLike, cov: ArrayLike) -> tuple[Array, Array, Array, Array]:
        """Step-out limit for estimates p (n, 3) with covariances (n, 3, 3).

        Returns
        -------
        limit, omega_c, distance, sigma : ndarray, shape (n,)
            rad/s, rad/s, m (pessimistic), m.
        """
        c = self.cfg
        p = np.asarray(p_est, dtype=float).reshape(self.n, 3)
        s = np.asarray(cov, dtype=float).reshape(self.n, 3, 3)
        r = np.linalg.norm(p, axis=1)
        u = p / np.maximum(r, 1e-12)[:, None]
        var = np.einsum('ni,nij,nj->n', u, s, u)
        sigma = np.sqrt(np.maximum(var, 0.0))
        d = np.maximum(r + c.k_sigma * sigma, c.min_distance)
        oc = self._coef / d**3
        lim = np.minimum(c.omega_max, c.margin * oc)
        return lim, oc, d, sigma

    # ------------------------------------------------------------------ step
    def update(self, *, dt: float, p_est: ArrayLike, cov: ArrayLike, coupled: ArrayLike,
               goal: ArrayLike) -> Array:
        """One control step. p_est (n, 3) m, cov (n, 3, 3) m^2, coupled (n,), goal (n, 3) m
        -> Omega_des (n,) rad/s."""
        c, n = self.cfg, self.n
        if not dt > 0.0:
            msg = f'dt = {dt} must be > 0'
            raise ParameterError(msg)
        p = np.asarray(p_est, dtype=float).reshape(n, 3)
        sv = np.asarray(cov, dtype=float).reshape(n, 3, 3)
        cpl = np.broadcast_to(np.asarray(coupled, dtype=bool), (n,))
        gy = np.asarray(goal, dtype=float).reshape(n, 3)[:, 1]
        finite = np.isfinite(p).all(axis=1) & np.isfinite(sv).all(axis=(1, 2)) & np.isfinite(gy)
        p = np.where(finite[:, None], p, 0.0)
        sv = np.where(finite[:, None, None], sv, 0.0)
        gy = np.where(finite, gy, 0.0)
        y = p[:, 1]
        e = gy - y
        # derivative on the measurement, first-order filtered
        if self._prev_y is None:
            self._prev_y = y.copy()
        raw_dy = np.where(finite, (y - self._prev_y) / dt, 0.0)
        alpha = dt / (c.derivative_tau + dt)
        self._dy = np.where(finite, self._dy + alpha * (raw_dy - self._dy), self._dy)
        self._prev_y = np.where(finite, y, self._prev_y)
        a = self._a
        ae = np.abs(e)
        dec = c.brake_fraction * c.accel_limit * a
        lim, oc, d, sigma = self.limit_for(p, sv)
        v_goal = approach_speed(ae, decel=dec, slope=c.kp)
        off_line = np.hypot(p[:, 0], p[:, 2])
        extra = c.k_sigma * sigma
        v_path = allowed_speed(y, gy, decel=dec, limit_at=lambda yy: speed_limit(
            yy, gap=off_line[:, None], coefficient=self._coef[:, None], margin=c.margin,
            omega_max=c.omega_max, slip_factor=a[:, None], extra_distance=extra[:, None],
            min_distance=c.min_distance)) if self.look_ahead else np.full(n, np.inf)
        speed = np.minimum(v_goal, v_path)
        u_raw = (np.sign(e) * speed + c.ki * self._i - c.kd * self._dy) / a
        u1 = np.clip(u_raw, -lim, lim)
        step = c.accel_limit * dt
        cmd = self._cmd + np.clip(u1 - self._cmd, -step, step)
        cmd = np.clip(cmd, -lim, lim)
        # loss of coupling or of the estimate: ramp to zero
        stop = ~cpl | ~finite
        stop_step = c.stop_decel * dt
        ramp = self._cmd - np.clip(self._cmd, -stop_step, stop_step)
        cmd = np.where(stop, np.clip(ramp, -lim, lim), cmd)
        # anti-windup: conditional integration near the goal
        limited = np.abs(cmd - u_raw) > 1e-12
        grows = np.sign(e) == np.sign(u_raw)
        integrate = (~stop) & (np.abs(e) < c.integral_zone) & ~(limited & grows)
        self._i = np.where(integrate, np.clip(self._i + e * dt, -c.integral_limit,
                                              c.integral_limit), self._i)
        # diagnostics
        state = np.where(v_path < v_goal, 2, 0)
        state = np.where(np.abs(u1) < np.abs(u_raw) - 1e-12, 1, state)
        state = np.where(np.abs(cmd) < np.abs(u1) - 1e-12, 3, state)
        state = np.where(stop, 4, state)
        state = np.where(~finite, 5, state)
        self.last_limit, self.last_omega_c, self.last_distance = lim, oc, d
        self.last_sigma, self.last_gap, self.last_error = sigma, -p[:, 2], e
        self.last_raw, self.last_command, self.last_state = u_raw, cmd.copy(), state
        self._cmd = cmd
        return cmd.copy()

    def diagnostics(self, i: int = 0) -> dict[str, str]:
        """Key/value strings of cell ``i`` for ``/diagnostics`` (units in the keys)."""
        return {
            'state': STATES[int(self.last_state[i])],
            'command_rad_s': f'{self.last_command[i]:.4g}',
            'stepout_limit_rad_s': f'{self.last_limit[i]:.4g}',
            'stepout_omega_c_rad_s': f'{self.last_omega_c[i]:.4g}',
            'pessimistic_distance_m': f'{self.last_distance[i]:.5g}',
            'distance_sigma_m': f'{self.last_sigma[i]:.3g}',
            'gap_m': f'{self.last_gap[i]:.5g}',
            'error_m': f'{self.last_error[i]:.5g}',
            'margin': f'{self.cfg.margin:g}',
            'k_sigma': f'{self.cfg.k_sigma:g}',
        }


def make_safe(n: int = 1, **cfg: Any) -> SafeController:
    """Build the safe controller from flat keyword parameters.

    ``params=`` (a PhysicalParams or a list of n) gives the belief; otherwise the shared
    physical parameter names in ``cfg`` (e.g. ``rpm_moment``) override the defaults.
    """
    params = cfg.pop('params', None)
    if params is None:
        params = PhysicalParams.from_mapping(cfg)
    return SafeController(SafeConfig.from_mapping(cfg), params, n)
