"""The thesis's estimator (eq. 9): per-sample bounded fit, then a moving average.

At every sample the scalar residual (T_est - T_model(p_y))^2 is minimised over p_y within
[p0 - delta, p0 + delta], p0 being the previous per-sample solution (the thesis's fmincon
set-up, ``docs/physics.md`` §2 explains why this is badly conditioned). The model is eq. 9 with
the roller's moment along the local field, lagging by the eq. 4 phase
phi = asin(kappa eta V Omega / (m B)).
The published estimate is the moving average of the last ``span`` solutions (MATLAB ``smooth``'s
trailing window). The minimisation is a vectorised bounded grid search plus a parabolic
refinement, identical in every cell, so a whole grid is estimated at once.

The thesis estimator has no error model; its covariance is the variance of the window mean
computed from the jitter of the per-sample solutions (not a calibrated uncertainty).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from msg_defs.params import PhysicalParams, check_fields, known_fields, param
from umd_localizer.base import LocalizerOutput
from umd_localizer.model import load_torque, roller_angle

__all__ = ['ThesisEstimator', 'ThesisOptions']


@dataclass(frozen=True)
class ThesisOptions:
    """The thesis estimator's options, each declared once; the node declares ``thesis.<name>``."""

    delta: float = param(1e-5, 'm', 'bound p0 +- delta on the per-sample step', 0.0, 0.1,
                         lo_open=True)
    span: int = param(1000, 'samples', 'moving-average length n', 1, 1_000_000)
    grid: int = param(21, '-', 'candidates per bound interval of the grid search (made odd)', 1,
                      100_001)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> ThesisOptions:
        """From estimator options; keys that are not options of this estimator are ignored."""
        return cls(**known_fields(cls, options))


class ThesisEstimator:
    """Eq. 9 per sample within p0 +- delta, then a moving average over ``span`` samples.

    Parameters
    ----------
    params : list of PhysicalParams, length n
        The estimator's (possibly mismatched) view of the physics; gap is known.
    delta : float, m
        Bound on the per-sample step.
    span : int
        Moving-average length n (samples).
    grid : int
        Candidates per bound interval for the grid search (odd).
    """

    name = 'thesis'

    def __init__(self, params: list[PhysicalParams], **options: Any) -> None:
        o = self.options = ThesisOptions.from_options(options)
        self.n = len(params)
        self.delta = float(o.delta)
        self.span = int(o.span)
        g = int(o.grid) | 1
        self._offs = np.linspace(-1.0, 1.0, g) * self.delta
        self._M = np.array([p.rpm_moment for p in params])[:, None]
        self._m = np.array([p.umd_moment for p in params])[:, None]
        # eq. 4: kappa eta V with kappa = 6 for a sphere (bulk fluid, as in the thesis)
        self._drag = np.array([6.0 * p.fluid_viscosity * 4.0 / 3.0 * math.pi * p.umd_radius**3
                               for p in params])[:, None]
        self._gap = np.array([p.gap for p in params])
        self._py = np.array([p.umd_initial_position for p in params], dtype=float)
        self._hist = np.repeat(self._py[:, None], self.span, axis=1)
        self._i = 0

    def notify_gap(self, mask: ArrayLike, seconds: float) -> None:
        """Nothing to do: the fit is memoryless apart from the bound's centre."""

    def run_sequence(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike,
                     gap_s: ArrayLike | None = None) -> LocalizerOutput:
        """:meth:`update` for every sample of one cell (``gap_s`` is ignored, as
        :meth:`notify_gap` ignores it); outputs stacked over the k samples.

        With ``n == 1`` and numba installed this runs the compiled port
        (:mod:`umd_localizer.thesis_kernel`), else it loops over :meth:`update`; the state
        afterwards is the same either way.
        """
        th = np.asarray(theta, dtype=float).reshape(-1)
        w = np.asarray(omega, dtype=float).reshape(-1)
        tq = np.asarray(torque, dtype=float).reshape(-1)
        if not (th.size == w.size == tq.size) or (
                gap_s is not None and np.size(gap_s) != th.size):
            msg = 'run_sequence: theta, omega, torque and gap_s must have the same length'
            raise ValueError(msg)
        from umd_localizer import thesis_kernel as kern
        k = th.size
        if self.n != 1 or not kern.AVAILABLE:
            p, cov = np.zeros((k, 3)), np.zeros((k, 3, 3))
            for j in range(k):
                o = self.update(th[j], w[j], tq[j])
                p[j], cov[j] = o.p[0], o.cov[0]
            return LocalizerOutput(p=p, cov=cov, coupled=np.ones(k, bool),
                                   valid=np.ones(k, bool))
        cfg = np.array([self._M[0, 0], self._m[0, 0], self._drag[0, 0], self._gap[0]])
        state = np.array([self._py[0], float(self._i)])
        hist = self._hist[0].copy()
        py, var = kern.run_kernel(cfg, self._offs, state, hist, th, w, tq)
        self._py = np.array([state[0]])
        self._i = int(state[1])
        self._hist[0] = hist
        p = np.zeros((k, 3))
        p[:, 1] = py
        p[:, 2] = -self._gap[0]
        cov = np.zeros((k, 3, 3))
        cov[:, 0, 0] = cov[:, 2, 2] = 1e-12
        cov[:, 1, 1] = var
        return LocalizerOutput(p=p, cov=cov, coupled=np.ones(k, bool), valid=np.ones(k, bool))

    def update(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike) -> LocalizerOutput:
        n = self.n
        th = np.broadcast_to(np.asarray(theta, dtype=float), (n,))[:, None]
        w = np.broadcast_to(np.asarray(omega, dtype=float), (n,))[:, None]
        tau = np.broadcast_to(np.asarray(torque, dtype=float), (n,))[:, None]
        cand = self._py[:, None] + self._offs[None, :]              # (n, g)
        p = np.zeros(cand.shape + (3,))
        p[..., 1] = cand
        p[..., 2] = -self._gap[:, None]
        psi = roller_angle(th, w, p, rpm_moment=self._M, umd_moment=self._m, drag=self._drag,
                           lag='thesis')
        model = load_torque(th, p, psi, rpm_moment=self._M, umd_moment=self._m)
        # a sample without torque (NaN) has nothing to fit: its cell holds the bound's centre
        res = np.nan_to_num((tau - model) ** 2, nan=0.0)
        k = np.where(np.isfinite(tau[:, 0]), np.argmin(res, axis=1), self._offs.size // 2)
        best = cand[np.arange(n), k]
        # parabolic refinement through the neighbours, where both exist
        inner = (k > 0) & (k < cand.shape[1] - 1)
        if inner.any():
            idx = np.arange(n)[inner]
            kk = k[inner]
            r0, r1, r2 = res[idx, kk - 1], res[idx, kk], res[idx, kk + 1]
            den = r0 - 2.0 * r1 + r2
            step = self._offs[1] - self._offs[0]
            shift = np.where(den > 0, 0.5 * (r0 - r2) / np.where(den > 0, den, 1.0), 0.0)
            best[inner] = best[inner] + np.clip(shift, -0.5, 0.5) * step
        self._py = best
        self._hist[:, self._i] = best
        self._i = (self._i + 1) % self.span
        # the window starts filled with the known initial position
        mean = self._hist.mean(axis=1)
        var = self._hist.var(axis=1) / self.span + 1e-12
        out_p = np.zeros((n, 3))
        out_p[:, 1] = mean
        out_p[:, 2] = -self._gap
        cov = np.zeros((n, 3, 3))
        cov[:, 0, 0] = cov[:, 2, 2] = 1e-12
        cov[:, 1, 1] = var
        return LocalizerOutput(p=out_p, cov=cov, coupled=np.ones(n, dtype=bool),
                               valid=np.ones(n, dtype=bool))
