"""Cramer-Rao bounds of the position for the thesis-grid cells, one function per estimator.

A bound needs the simulator (to produce the noise-free trajectory) and the estimator's own
measurement model, so it lives above both. :data:`BOUNDS` maps an estimator name to its bound;
an estimator registered from outside may instead define ``crlb()`` in its own module.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator
from umd_localizer.ekf import _D, _NL, IDX, EkfLocalizer
from umd_run.scenarios import triangle_command

__all__ = ['BOUNDS', 'acquire_crlb', 'ekf_crlb', 'ekf_crlb_series']

Array = NDArray[np.float64]


def ekf_crlb(params: PhysicalParams, *, omega: float, duration: float = 32.0,
             sim_options: Any = None, mode: str = '1d', flips: tuple[float, float] = (8.0, 24.0),
             **options: Any) -> Array:
    """The bound of :func:`ekf_crlb_series` for the Fig. 7 triangle, as its RMS over the run.

    Returns
    -------
    ndarray, shape (2,)
        RMS over the run of the bound on sigma(p_y(t)) and on sigma(p_z) (0 in 1-D), m.
    """
    _, sd = ekf_crlb_series(params, command=lambda t: triangle_command(t, omega, flips),
                            duration=duration, sim_options=sim_options, mode=mode, **options)
    out = np.sqrt(np.mean(sd ** 2, axis=0))
    if mode == '1d':
        out[1] = 0.0
    return out


def ekf_crlb_series(params: PhysicalParams, *, command: Callable[[float], float],
                    duration: float, sim_options: Any = None, mode: str = '1d',
                    causal: bool = False, **options: Any) -> tuple[Array, Array]:
    """Cramer-Rao bound of the position over time, at the configured noise.

    The roller is driven open loop by ``command`` (t -> Omega_des, rad/s). The parameters are the
    filter's static unknowns: p_y(0), (p_z in 2-D), ls, lc, a and b, with the filter's own
    priors as prior information (a Bayesian bound: in 2-D the coupling scale and the gap are
    not separable without a prior, ``docs/physics.md`` §2). The measurements are the same block
    means of the Q-filtered model torque that the filter uses, each with the noise at the 2 Omega
    carrier (current noise, and the encoder quantisation's power there,
    :meth:`EkfLocalizer.carrier_r`, whichever R the filter itself assumes; no model error),
    blocks around velocity reversals excluded as in the filter. Process noise is ignored, so
    this bounds any unbiased estimator that knows the model exactly. The priors on the nuisance
    states are the filter's options ``sigma_ls0``, ``sigma_lc0`` and ``sigma_a0``; set to the
    spread an experiment draws its beliefs from, the bound is on the MSE over those draws.
    In 2-D they set the gap's bound: scaling the gap, p_y and a by one factor leaves the
    bearings as they were and scales the amplitude as |p|^-3, which only the prior on ls (and
    on lc, through the lag's field strength) tells from a stronger coupling
    (``test_crlb.py``). The DOB residual j is not a parameter here: the triangle runs at
    constant speed between its reversals, whose blocks are excluded, so j has no effect.

    Returns
    -------
    t : ndarray, shape (blocks,), s, the end of each block
    sd : ndarray, shape (blocks, 2), m, the bound on sigma(p_y(t)) and on sigma(p_z)
        given every block of the whole run (a smoother's bound), or with ``causal`` given the
        blocks up to each one only (the bound for a filter at that time).
    """
    opts = {k: v for k, v in options.items() if k in (
        'block', 'current_noise', 'encoder_counts', 'substeps', 'sigma_p0', 'sigma_gap0',
        'sigma_b0', 'sigma_ls0', 'sigma_lc0', 'sigma_a0')}
    if sim_options is not None:
        opts.setdefault('current_noise', getattr(sim_options, 'current_noise', 3e-3))
        opts.setdefault('encoder_counts', getattr(sim_options, 'encoder_counts', 2000))
    opts['substeps'] = 1   # sensitivities only; one sub-step is ample and 2x faster
    # the bound is the data's, whichever R a filter assumes: the quantisation's power at the
    # carrier (above what test_physics measures; the per-block variance overstates it there)
    opts['quantisation_r'] = 'carrier'
    opts['model_error_floor'] = opts['pattern_error'] = 0.0   # model error, not noise
    est = EkfLocalizer([params], mode=mode, **opts)
    sim = Simulator(params, SimOptions(current_noise=0.0))
    h = sim.h
    k_total = int(round(duration / h))
    th = np.empty(k_total + 1)
    w = np.empty(k_total + 1)
    s = sim.step(0.0)
    th[0], w[0] = s.theta_true[0], s.omega_true[0]
    for k in range(1, k_total + 1):
        s = sim.step(float(command(k * h)))
        th[k], w[k] = s.theta_true[0], s.omega_true[0]
    prior_sd = {0: est._sigma_p0, 1: est._sigma_gap0, 5: est._sigma_ls0, 6: est._sigma_lc0,
                7: est._sigma_a0 * params.slip_factor, 8: est._sigma_b0}
    # a parameter with a zero prior sigma is known: it is not an unknown of the bound
    names = [i for i in ([0, 1, 5, 6, 7, 8] if mode == '2d' else [0, 5, 6, 7, 8])
             if float(np.max(prior_sd[i])) > 0.0]   # x indices
    eps = {0: 1e-6, 1: 1e-6, 5: 1e-5, 6: 1e-5, 7: 1e-8, 8: 1e-8}
    kk = len(names) + 1
    x0 = np.zeros(_D)
    x0[IDX['py']] = params.umd_initial_position
    x0[IDX['pz']] = -params.gap
    x0[IDX['a']] = params.slip_factor
    x0[IDX['psi']] = float(est._roller_eq_angle(th[:1], x0[:1], x0[1:2])[0])
    X = np.repeat(x0[None, None, :], kk, axis=1)
    for j, i in enumerate(names):
        X[0, j + 1, i] += eps[i]
    al = est._alpha
    nb = est.block
    y = np.zeros(kk)
    acc = np.zeros(kk)
    sens: list[Array] = []
    grads: list[Array] = []
    used_flags: list[bool] = []
    wprev = np.nan
    gate = est._holdoff
    wsum = 0.0
    for k in range(1, k_total + 1):
        py, pz, psi, t = est._nonlinear(X[..., _NL], th[k - 1:k, None], th[k:k + 1, None])
        if mode == '1d':
            pz = X[..., IDX['pz']]
        X[..., IDX['py']], X[..., IDX['pz']], X[..., IDX['psi']] = py, pz, psi
        u = t[0] + X[0, :, IDX['b']]
        y = u if k == 1 else al * y + (1.0 - al) * u
        acc += y
        wsum += w[k]
        if k % nb == 0:
            wm = wsum / nb
            gate = est._holdoff if abs(wm - wprev) > est._accel_gate else gate - 1
            wprev, wsum = wm, 0.0
            if gate < 0:
                d = (acc[1:] - acc[0]) / nb
                # each block weighed by its noise at the 2 Omega carrier (the filter's R)
                r_k = float(est.carrier_r(wm)[0])
                sens.append(d / np.array([eps[i] for i in names]) / math.sqrt(r_k))
            used_flags.append(gate < 0)
            acc[:] = 0.0
            gp = (X[0, 1:, IDX['py']] - X[0, 0, IDX['py']]) / np.array([eps[i] for i in names])
            gz = (X[0, 1:, IDX['pz']] - X[0, 0, IDX['pz']]) / np.array([eps[i] for i in names])
            grads.append(np.stack([gp, gz]))
    jac = np.array(sens)
    prior = np.diag([1.0 / prior_sd[i] ** 2 for i in names])
    g = np.array(grads)                                  # (blocks, 2, params)
    if not causal:
        cov = np.linalg.inv(jac.T @ jac + prior)
        var = np.einsum('bip,pq,biq->bi', g, cov, g)
    else:   # the information of the blocks up to each block only (a filter's bound)
        used = np.cumsum(np.array(used_flags))           # measurements up to each block
        cum = np.concatenate([np.zeros((1, len(names), len(names))),
                              np.cumsum(jac[:, :, None] * jac[:, None, :], axis=0)])
        cov = np.linalg.inv(cum[used] + prior[None])
        var = np.einsum('bip,bpq,biq->bi', g, cov, g)
    t_b = h * nb * np.arange(1, len(grads) + 1)
    return t_b, np.sqrt(np.maximum(var, 0.0))


def acquire_crlb(params: PhysicalParams, *, omega: float, mode: str = '1d',
                 **options: Any) -> Array:
    """The bound for the ``acquire`` bank: the EKF's model and noise, with the bank's prior
    (``initial_position_sigma`` on p_y, ``gap_sigma`` on the gap) as the prior information."""
    from umd_localizer.acquire import AcquireOptions
    d = AcquireOptions()
    rest = {k: v for k, v in options.items()
            if k not in ('initial_position_sigma', 'gap_sigma', 'sigma_p0', 'sigma_gap0')}
    return ekf_crlb(params, omega=omega, mode=mode,
                    sigma_p0=float(options.get('initial_position_sigma',
                                               d.initial_position_sigma)),
                    sigma_gap0=float(options.get('gap_sigma', d.gap_sigma)), **rest)


#: estimator name -> bound function ``f(params, *, omega, duration, sim_options, flips, **opts)``
BOUNDS: dict[str, Callable[..., Array]] = {'ekf': ekf_crlb, 'acquire': acquire_crlb}
