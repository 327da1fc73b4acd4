"""The thesis estimator (:mod:`umd_localizer.thesis`) for one cell over a whole sequence,
compiled with numba.

Same reason as :mod:`umd_localizer.ekf_kernel`: the batched numpy estimator spends ~150 us per
sample on numpy call overhead for one cell, which caps offline re-estimation at ~10x real time.
This is a line-by-line port of ``ThesisEstimator.update`` for ``n = 1`` (eq. 9 on a bounded
grid, parabolic refinement, moving average); ``test_ekf_kernel.py`` checks it against the numpy
class sample by sample.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from umd_physics.dipole import MU0_4PI, field_yz

__all__ = ['AVAILABLE', 'run_kernel']

_MU = MU0_4PI
_field_yz = field_yz          # compiled by _compile() where numba is there
_BIG = float(np.finfo(np.float64).max)


# NaN-propagating clip, as np.clip (Python's max and min are not). Repeated from ekf_kernel on
# purpose: numba's cache of a function is invalidated by a change of its own file only, so a
# kernel must not call compiled code from another module.
def _clip(a: float, lo: float, hi: float) -> float:
    if a != a:
        return a
    return lo if a < lo else (hi if a > hi else a)


def _model(th: float, w: float, py: float, pz: float, big: float, small: float,
           drag: float) -> float:
    """load_torque(th, p, roller_angle(th, w, p, lag='thesis')) of umd_localizer.model."""
    r2 = py * py + pz * pz
    inv3 = 1.0 / (r2 * math.sqrt(r2))
    inv5 = inv3 / r2
    c, s = math.cos(th), math.sin(th)
    k = _MU * big
    by, bz = _field_yz(c, s, py, pz, inv3, inv5)
    dby, dbz = _field_yz(-s, c, py, pz, inv3, inv5)
    by, bz, dby, dbz = k * by, k * bz, k * dby, k * dbz
    beta = math.atan2(bz, by)
    bmag = math.sqrt(by * by + bz * bz)
    fr = (by * dbz - bz * dby) / (by * by + bz * bz) * w
    sgn = 1.0 if fr > 0 else (-1.0 if fr < 0 else 0.0)
    x = _clip(drag * (abs(w) * sgn) / (small * bmag), -1.0, 1.0)
    psi = beta - math.asin(x)
    uy, uz = small * math.cos(psi), small * math.sin(psi)
    my_, mz_ = big * c, big * s
    cy, cz = _field_yz(uy, uz, py, pz, inv3, inv5)
    cy, cz = _MU * cy, _MU * cz
    return -(my_ * cz - mz_ * cy)


def _run(cfg: Any, offs: Any, state: Any, hist: Any, theta: Any, omega: Any, torque: Any,
         out_p: Any, out_var: Any) -> None:
    """cfg = (rpm_moment, umd_moment, drag, gap); state = (p_y, ring index)."""
    big, small, drag, gap = cfg[0], cfg[1], cfg[2], cfg[3]
    g = offs.shape[0]
    span = hist.shape[0]
    res = np.zeros(g)
    step = offs[1] - offs[0] if g > 1 else 0.0
    for j in range(theta.shape[0]):
        th, w, tau = theta[j], omega[j], torque[j]
        py0 = state[0]
        fin = math.isfinite(tau)
        kbest = g // 2
        for m in range(g):
            d = tau - _model(th, w, py0 + offs[m], -gap, big, small, drag)
            r = d * d
            res[m] = 0.0 if math.isnan(r) else min(r, _BIG)   # as np.nan_to_num
        if fin:
            kbest = 0
            for m in range(1, g):
                if res[m] < res[kbest]:
                    kbest = m
        best = py0 + offs[kbest]
        if 0 < kbest < g - 1:
            r0, r1, r2 = res[kbest - 1], res[kbest], res[kbest + 1]
            den = r0 - 2.0 * r1 + r2
            shift = 0.5 * (r0 - r2) / den if den > 0 else 0.0
            best = best + _clip(shift, -0.5, 0.5) * step
        state[0] = best
        i = int(state[1])
        hist[i] = best
        state[1] = (i + 1) % span
        mean = 0.0
        for m in range(span):
            mean += hist[m]
        mean /= span
        var = 0.0
        for m in range(span):
            var += (hist[m] - mean) ** 2
        out_p[j] = mean
        out_var[j] = var / span / span + 1e-12


def _compile() -> tuple[bool, Callable[..., None]]:
    try:
        import numba
    except ImportError:
        return False, _run
    global _model, _clip, _field_yz
    # error_model='numpy': inf / NaN on a division by zero, as in the numpy estimator
    jit = numba.njit(cache=True, nogil=True, error_model='numpy')
    _clip = jit(_clip)
    _field_yz = jit(field_yz)
    _model = jit(_model)
    return True, jit(_run)


#: True when numba compiled the kernel
AVAILABLE, _RUN = _compile()


def run_kernel(cfg: Any, offs: Any, state: Any, hist: Any, theta: Any, omega: Any,
               torque: Any) -> tuple[Any, Any]:
    """Run over k samples (state and hist updated in place); returns (p_y (k,), var (k,))."""
    k = int(np.shape(theta)[0])
    out_p, out_var = np.zeros(k), np.zeros(k)
    _RUN(np.asarray(cfg, dtype=np.float64), np.asarray(offs, dtype=np.float64), state, hist,
         np.ascontiguousarray(theta, dtype=np.float64),
         np.ascontiguousarray(omega, dtype=np.float64),
         np.ascontiguousarray(torque, dtype=np.float64), out_p, out_var)
    return out_p, out_var
