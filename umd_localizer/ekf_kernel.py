"""The EKF of :mod:`umd_localizer.ekf` for one cell over a whole sequence, compiled with numba.

Why a second implementation: the batched numpy filter costs ~150 us per sample for one cell,
almost all of it numpy's per-call overhead on (1, 9)-sized arrays, which caps offline
re-estimation of a bag (``umd_reestimate``) at ~10x real time. The same arithmetic as scalar
loops, compiled, costs ~1-2 us per sample. Where numba is importable and ``n == 1`` it is used
by :meth:`EkfLocalizer.run_sequence` over whole sequences and, with the EKF's ``compiled``
option (the default), by :meth:`EkfLocalizer.update` for each sample (the live node's path:
the state is packed, advanced by one sample and unpacked, ~6x cheaper than the numpy path).
Batches of cells (``n > 1``: the experiments, the acquisition bank's hypotheses) keep the
numpy class. ``test_ekf_kernel.py`` checks the kernel against the numpy class sample by sample
(step-out, lost samples, NaN torques, gaps and a moving magnet included).

This is a line-by-line port of ``EkfLocalizer.update`` and its helpers for ``n = 1``; when one
changes, the other must too (the equivalence test fails otherwise). The filter state travels
as arrays: ``x`` (10,), ``P`` (10, 10), ``X`` (9, 10) (the block's mean and finite-difference
copies) and ``s`` (the scalar state, indices ``S_*`` below); the configuration as ``c``
(indices ``C_*``).
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from umd_physics.dipole import field_yz
from umd_physics.stepout import EPS_C

__all__ = ['AVAILABLE', 'run_kernel', 'run_kernel_cells', 'warm_up', 'C_LEN', 'S_LEN']

_field_yz = field_yz          # compiled by _compile() where numba is there

# configuration vector c
(C_H, C_ALPHA, C_SUB, C_BLOCK, C_2D, C_KAPPA0, C_MM, C_GAP, C_RNOISE, C_MODEL_ERR,
 C_SIG_P0, C_SIG_GAP0, C_SIG_B0, C_SIG_J0, C_ACC_BETA, C_SIG_ACC, C_COH_BB, C_COH_LO,
 C_COH_HI, C_MEAN_BB, C_COH_HOLD, C_ACC_GATE, C_OMEGA_MIN, C_TUBE, C_MAX_STEP, C_HOLDOFF,
 C_STEPOUT, C_A0, C_PY0, C_NIS_BETA, C_BIAS_DIR, C_QC) = range(32)
C_MAGY = C_QC + 10          # the magnet's displacement along y in world (tube bounds)
# R's parts (EkfLocalizer.carrier_r): white current noise, the quantisation's boundary term,
# the block's duration, and 1.0 when R takes the quantisation's power at the carrier
C_RWHITE, C_RQUANT, C_TBLOCK, C_CARRIER = C_MAGY + 1, C_MAGY + 2, C_MAGY + 3, C_MAGY + 4
# the quantisation pattern's amplitude per (rad/s)^2 and the observer's cutoff
C_PAT, C_G = C_MAGY + 5, C_MAGY + 6
# the over-speed rule's factor (EkfOptions.overspeed_factor)
C_OVER = C_G + 1
# the pattern's lock detector (EkfLocalizer._lock_factor): counts per sample per rad/s, the
# lock's width (0: off), the unlocked fraction, the mean's memory and its least length, blocks
C_CPS, C_LOCKW, C_UNLOCKED, C_LOCKMEM, C_LOCKMIN = range(C_OVER + 1, C_OVER + 6)
# the starting sigmas of the log coupling scale, the log lag constant and the slip factor
# (relative)
C_SIG_LS0, C_SIG_LC0, C_SIG_A0 = range(C_LOCKMIN + 1, C_LOCKMIN + 4)
C_LEN = C_SIG_A0 + 1
#: the entries of c that differ between cells, in the order EkfLocalizer._kernel_pack sets them
C_PER_CELL = [C_KAPPA0, C_MM, C_GAP, C_A0, C_PY0, C_SIG_P0, C_SIG_GAP0, C_MAGY]
# scalar state vector s (S_Y, S_S, S_UPD: the last update's innovation, its variance, and
# whether it was applied, as EkfLocalizer.y, .S and .updated)
(S_STARTED, S_TH_PREV, S_W_LP, S_SINCE_GATE, S_C2R, S_C2I, S_DSR, S_DSI, S_ESR, S_ESI,
 S_TMEAN, S_TVAR, S_COH_N, S_COH, S_WABS, S_T_OUT, S_WSUM, S_WPREV, S_GATE, S_ZSUM, S_ZCNT,
 S_ZLAST, S_HAVE_Y, S_COUNT, S_COUPLED, S_AMP, S_RESYNC, S_NIS, S_Y, S_S, S_UPD,
 S_OVER, S_WLOCK) = range(33)
S_LEN = 33
#: the entries of s that mirror one per-cell array each of the numpy class, in the order of
#: EkfLocalizer._kernel_scalars
S_MIRRORED = [S_W_LP, S_SINCE_GATE, S_TMEAN, S_TVAR, S_COH_N, S_COH, S_WABS, S_T_OUT, S_WSUM,
              S_WPREV, S_GATE, S_ZSUM, S_ZCNT, S_ZLAST, S_HAVE_Y, S_COUPLED, S_AMP, S_NIS, S_Y,
              S_S, S_UPD, S_OVER, S_WLOCK]

# state indices (as umd_localizer.ekf.IDX)
PY, PZ, PSI, Y, A, LS, LC, AA, B, J = range(10)
_D = 10
_K = 9
# perturbed states and their steps (as umd_localizer.ekf._PERT, _EPS)
_PERT = (0, 1, 2, 3, 5, 6, 7, 8)
_EPS = (1e-6, 1e-6, 1e-5, 1e-7, 1e-5, 1e-5, 1e-8, 1e-7)


# NaN-propagating max / clip, as np.maximum / np.clip (Python's max and min are not). They are
# repeated in each kernel module on purpose: numba's cache of a function is invalidated by a
# change of its own file only, so a kernel must not call compiled code from another module.
def _maximum(a: float, b: float) -> float:
    if a != a or b != b:
        return math.nan
    return a if a > b else b


def _clip(a: float, lo: float, hi: float) -> float:
    if a != a:
        return a
    return lo if a < lo else (hi if a > hi else a)


def _unit_field(th: float, py: float, pz: float) -> tuple[float, float]:
    """(B_y, B_z) of a unit dipole at angle th, at (py, pz), over mu0/4pi (ekf._unit_fields)."""
    inv3, inv5 = _inverse_powers(py, pz)
    return _field_yz(math.cos(th), math.sin(th), py, pz, inv3, inv5)


def _inverse_powers(py: float, pz: float) -> tuple[float, float]:
    """umd_physics.dipole.inverse_powers with math.sqrt (numba takes no function arguments)."""
    r2 = py * py + pz * pz
    inv3 = 1.0 / (r2 * math.sqrt(r2))
    return inv3, inv3 / r2


def _step_out_frequency(omc: float, py: float, pz: float) -> float:
    """EkfLocalizer._step_out_frequency for one copy."""
    r2 = py * py + pz * pz
    return omc / (r2 * math.sqrt(r2))


def _slip_rate_fraction(w: float, omc: float, py: float, pz: float) -> float:
    """EkfLocalizer._slip_rate_fraction for one copy."""
    wc = _step_out_frequency(omc, py, pz)
    if not w > wc:
        return 1.0
    q = wc / _maximum(w, 1e-300)
    f = 2.0 * (1.0 - math.sqrt(1.0 - q * q))
    return f if f < 1.0 else 1.0


def _eq_angle(th: float, py: float, pz: float) -> float:
    by, bz = _unit_field(th, py, pz)
    return math.atan2(bz, by)


def _propagate(c: Any, s: Any, X: Any, th0: float, th1: float, sgn: float) -> None:
    """EkfLocalizer._propagate (and _nonlinear) for every copy of one cell."""
    h = c[C_H]
    ns = int(c[C_SUB])
    dt = 1.0 / ns
    hdt = h * dt
    al = c[C_ALPHA]
    lo, hi = -c[C_TUBE] - c[C_MAGY], c[C_TUBE] - c[C_MAGY]
    coupled = s[S_COUPLED] > 0.5
    is2d = c[C_2D] > 0.5
    my_, mz_ = math.cos(th1), math.sin(th1)
    t0 = 0.0
    f0 = 1.0
    omc = EPS_C * c[C_KAPPA0]
    for k in range(_K):
        py, pz, psi = X[k, PY], X[k, PZ], X[k, PSI]
        ls, lc, a = X[k, LS], X[k, LC], X[k, AA]
        kappa = c[C_KAPPA0] * math.exp(-lc)
        for j in range(ns):
            th = th0 + (th1 - th0) * ((j + 0.5) * dt)
            by, bz = _unit_field(th, py, pz)
            cp, sp = math.cos(psi), math.sin(psi)
            g = cp * bz - sp * by
            stiff = _maximum(cp * by + sp * bz, 0.0)
            dpsi = hdt * kappa * g / (1.0 + hdt * kappa * stiff)
            psi = psi + dpsi
            py = py - a * dpsi
        cy, cz = _unit_field(psi, py, pz)      # the roller's field at the magnet (even in r)
        t = -(my_ * cz - mz_ * cy) * c[C_MM] * math.exp(ls)
        if not is2d:
            pz = X[k, PZ]
        if not coupled:
            f = _slip_rate_fraction(abs(th1 - th0) / h, omc, X[k, PY], X[k, PZ])
            py = X[k, PY] + 0.5 * X[k, AA] * (th1 - th0) * f
            pz = X[k, PZ]
            if k == 0:
                f0 = f
        py = _clip(py, lo, hi)
        X[k, PY], X[k, PZ], X[k, PSI] = py, pz, psi
        y = al * X[k, Y] + (1.0 - al) * (t + X[k, B] * sgn)
        X[k, Y] = y
        X[k, A] += y
        if k == 0:
            t0 = t
    if not coupled:
        s[S_WABS] += abs(th1 - th0) * (f0 - 1.0)
    s[S_WABS] += abs(th1 - th0)
    amp = abs(t0)
    if math.isnan(s[S_AMP]):
        s[S_AMP] = amp
    else:
        s[S_AMP] = _maximum(0.999 * s[S_AMP], amp)


def _start(c: Any, s: Any, x: Any, P: Any, th: float, tau: float) -> None:
    x[PY] = c[C_PY0]
    x[PZ] = -c[C_GAP]
    x[PSI] = _eq_angle(th, x[PY], x[PZ])
    x[AA] = c[C_A0]
    x[LS] = 0.0
    x[LC] = 0.0
    x[B] = 0.0
    x[A] = 0.0
    fin = math.isfinite(tau)
    x[Y] = tau if fin else 0.0
    s[S_HAVE_Y] = 1.0 if fin else 0.0
    sd = np.zeros(_D)
    sd[PY] = c[C_SIG_P0]
    sd[PZ] = c[C_SIG_GAP0] if c[C_2D] > 0.5 else 0.0
    sd[PSI] = 0.3
    sd[Y] = 1e-4
    sd[LS] = c[C_SIG_LS0]
    sd[LC] = c[C_SIG_LC0]
    sd[AA] = c[C_SIG_A0] * c[C_A0]
    sd[B] = c[C_SIG_B0]
    sd[J] = c[C_SIG_J0]
    for i in range(_D):
        for k in range(_D):
            P[i, k] = 0.0
        P[i, i] = sd[i] ** 2


def _begin_block(s: Any, x: Any, X: Any) -> None:
    x[A] = 0.0
    for k in range(_K):
        for i in range(_D):
            X[k, i] = x[i]
    for m in range(_K - 1):
        X[m + 1, _PERT[m]] += _EPS[m]
    s[S_RESYNC] = 0.0


def _sandwich(F: Any, P: Any) -> Any:
    """F P F^T."""
    T = np.zeros((_D, _D))
    for i in range(_D):
        for k in range(_D):
            acc = 0.0
            for m in range(_D):
                acc += F[i, m] * P[m, k]
            T[i, k] = acc
    out = np.zeros((_D, _D))
    for i in range(_D):
        for k in range(_D):
            acc = 0.0
            for m in range(_D):
                acc += T[i, m] * F[k, m]
            out[i, k] = acc
    return out


def _end_block(c: Any, s: Any, x: Any, P: Any, X: Any) -> None:
    F = np.zeros((_D, _D))
    for m in range(_K - 1):
        e = _EPS[m]
        col = _PERT[m]
        for i in range(_D):
            F[i, col] = (X[m + 1, i] - X[0, i]) / e
    F[J, J] = 1.0
    resync = s[S_RESYNC] > 0.5
    if resync:
        for k in range(_D):
            F[Y, k] = 0.0
    for i in range(_D):
        x[i] = X[0, i]
    hb = c[C_H] * c[C_BLOCK]
    q = np.zeros(_D)
    for i in range(_D):
        q[i] = c[C_QC + i] * c[C_H] * c[C_BLOCK]
    if resync:
        q[Y] += c[C_RNOISE] * c[C_BLOCK]
    if s[S_COUPLED] < 0.5:
        s[S_T_OUT] = s[S_T_OUT] + hb
        v = c[C_A0] * s[S_WABS] / hb
        q[PY] += (v ** 2) * s[S_T_OUT] / 6.0 * hb + 1e-9 * hb
    else:
        s[S_T_OUT] = 0.0
    s[S_WABS] = 0.0
    Pn = _sandwich(F, P)
    for i in range(_D):
        for k in range(_D):
            P[i, k] = Pn[i, k]
        P[i, i] += q[i]


def _correct(c: Any, s: Any, x: Any, P: Any) -> None:
    cnt = s[S_ZCNT]
    ok = cnt > 0
    z = s[S_ZSUM] / max(cnt, 1.0) if ok else 0.0
    nb = c[C_BLOCK]
    h = c[C_H]
    wmean = s[S_WSUM] / nb
    prev = s[S_W_LP]
    beta = c[C_ACC_BETA]
    wlp = beta * prev + (1.0 - beta) * wmean if math.isfinite(prev) else wmean
    s[S_W_LP] = wlp
    acc = (wlp - prev) / (nb * h) if (math.isfinite(wlp) and math.isfinite(prev)) else 0.0
    hv = np.zeros(_D)
    hv[A] = 1.0 / nb
    hv[J] = acc
    zhat = x[A] / nb + x[J] * acc
    pa = np.zeros(_D)
    for i in range(_D):
        v = 0.0
        for k in range(_D):
            v += P[i, k] * hv[k]
        pa[i] = v
    fq = 1.0
    if c[C_CARRIER] > 0.5 and math.isfinite(wmean):
        fq = 2.0 * math.sin(wmean * c[C_TBLOCK]) ** 2
    pat = 0.0
    if c[C_PAT] > 0.0:
        w2 = 2.0 * wmean if math.isfinite(wmean) else 0.0
        pat = (c[C_PAT] * w2 * w2 * c[C_G] / math.sqrt(c[C_G] ** 2 + w2 * w2)) ** 2 / 2.0
        if c[C_LOCKW] > 0.0 and s[S_SINCE_GATE] >= c[C_LOCKMIN]:
            cps = s[S_WLOCK] * c[C_CPS]
            d = abs(cps - math.floor(cps + 0.5))
            u = c[C_UNLOCKED]
            f = u + (1.0 - u) * math.exp(-(d / c[C_LOCKW]) ** 2)
            pat *= f * f
    r_c = c[C_RWHITE] + 2.0 * c[C_RQUANT] * fq + pat
    r = (r_c + (c[C_MODEL_ERR] * s[S_AMP]) ** 2 + (x[J] * c[C_SIG_ACC]) ** 2)
    sv = 0.0
    for i in range(_D):
        sv += hv[i] * pa[i]
    sv += r
    innov = z - zhat
    if c[C_LOCKW] > 0.0 and math.isfinite(wmean):
        kl = min(s[S_SINCE_GATE] + 1.0, c[C_LOCKMEM])
        s[S_WLOCK] = abs(wmean) if kl <= 1.0 else s[S_WLOCK] + (abs(wmean) - s[S_WLOCK]) / kl
    jump = abs(wmean - s[S_WPREV]) > c[C_ACC_GATE]
    s[S_WPREV] = wmean
    s[S_WSUM] = 0.0
    s[S_GATE] = c[C_HOLDOFF] if (jump or not math.isfinite(wmean)) else s[S_GATE] - 1.0
    if jump:
        s[S_COH_N] = 0.0
    gated = s[S_GATE] > 0
    s[S_SINCE_GATE] = 0.0 if gated else s[S_SINCE_GATE] + 1.0
    realign = s[S_GATE] == 0
    if realign:
        x[Y] = s[S_ZLAST]
        for k in range(_D):
            P[Y, k] = 0.0
            P[k, Y] = 0.0
        P[Y, Y] = c[C_RNOISE] * c[C_BLOCK] + 1e-7
    live = ok and not gated and not realign
    spinning = abs(wmean) > c[C_OMEGA_MIN]
    if not spinning:
        s[S_COH_N] = 0.0
    upd = live and spinning and (s[S_SINCE_GATE] * nb * h >= c[C_COH_HOLD])
    bb = c[C_COH_BB] if upd else 1.0
    bm = c[C_MEAN_BB] if upd else 1.0
    first = upd and s[S_COH_N] == 0
    if first:
        s[S_TMEAN] = z
        s[S_TVAR] = 0.0
    dn = max(cnt, 1.0)
    dr = (s[S_DSR] - s[S_TMEAN] * s[S_ESR]) / dn
    di = (s[S_DSI] - s[S_TMEAN] * s[S_ESI]) / dn
    if first:
        s[S_C2R], s[S_C2I] = dr, di
    s[S_TMEAN] = bm * s[S_TMEAN] + (1.0 - bm) * z
    s[S_TVAR] = bb * s[S_TVAR] + (1.0 - bb) * (z - s[S_TMEAN]) ** 2
    s[S_C2R] = bb * s[S_C2R] + (1.0 - bb) * dr
    s[S_C2I] = bb * s[S_C2I] + (1.0 - bb) * di
    s[S_DSR] = s[S_DSI] = s[S_ESR] = s[S_ESI] = 0.0
    if upd:
        s[S_COH_N] += 1.0
    mag = math.hypot(s[S_C2R], s[S_C2I])
    s[S_COH] = 2.0 * mag ** 2 / _maximum(s[S_TVAR], 1e-30)
    warm = s[S_COH_N] * c[C_BLOCK] * h > 1.5
    if c[C_STEPOUT] > 0.5:
        was = s[S_COUPLED] > 0.5
        now = was
        if warm:
            now = s[S_COH] > c[C_COH_LO] if was else s[S_COH] > c[C_COH_HI]
        ended = False
        if c[C_OVER] > 0.0:
            wc = _step_out_frequency(EPS_C * c[C_KAPPA0], x[PY], x[PZ])
            fast = spinning and abs(wmean) > c[C_OVER] * wc
            settled = s[S_SINCE_GATE] * nb * h >= c[C_COH_HOLD]
            over = fast or (s[S_OVER] > 0.5 and not settled)
            ended = s[S_OVER] > 0.5 and not over
            if over:
                now = False
                s[S_COH_N] = 0.0
            elif ended:
                now = True
            s[S_OVER] = 1.0 if over else 0.0
        s[S_COUPLED] = 1.0 if now else 0.0
        if (now and not was) or ended:
            x[PSI] = _eq_angle(s[S_TH_PREV], x[PY], x[PZ])
            for k in range(_D):
                P[PSI, k] = 0.0
                P[k, PSI] = 0.0
            P[PSI, PSI] = 0.3
    use = live and spinning and s[S_COUPLED] > 0.5
    s[S_Y], s[S_S], s[S_UPD] = innov, sv, 1.0 if use else 0.0
    gain = np.zeros(_D)
    for i in range(_D):
        gain[i] = pa[i] / sv
    if use:
        nb_ = c[C_NIS_BETA]
        s[S_NIS] = nb_ * s[S_NIS] + (1.0 - nb_) * innov * innov / (sv + c[C_RNOISE] - r_c)
        for i in range(_D):
            x[i] += gain[i] * innov
        ikh = np.zeros((_D, _D))
        for i in range(_D):
            for k in range(_D):
                ikh[i, k] = (1.0 if i == k else 0.0) - gain[i] * hv[k]
        Pn = _sandwich(ikh, P)
        for i in range(_D):
            for k in range(_D):
                P[i, k] = Pn[i, k] + r * (gain[i] * gain[k])
    else:
        for i in range(_D):
            x[i] += gain[i] * 0.0
    x[A] = 0.0
    for k in range(_D):
        P[A, k] = 0.0
        P[k, A] = 0.0
    s[S_ZSUM] = 0.0
    s[S_ZCNT] = 0.0
    for i in range(_D):
        for k in range(i + 1, _D):
            m = 0.5 * (P[i, k] + P[k, i])
            P[i, k] = m
            P[k, i] = m


def _jump(c: Any, s: Any, P: Any, X: Any, th0: float, th1: float) -> None:
    d = th1 - th0
    lo, hi = -c[C_TUBE] - c[C_MAGY], c[C_TUBE] - c[C_MAGY]
    for k in range(_K):
        X[k, PY] = _clip(X[k, PY] + X[k, AA] * d, lo, hi)
    eq = _eq_angle(th1, X[0, PY], X[0, PZ])
    for k in range(_K):
        X[k, PSI] = eq
    P[PY, PY] += (0.1 * c[C_A0] * d) ** 2 + 1e-8
    for k in range(_D):
        P[PSI, k] = 0.0
        P[k, PSI] = 0.0
    P[PSI, PSI] = 0.3
    s[S_HAVE_Y] = 0.0


def _output(c: Any, P: Any, X: Any, j: int, out_p: Any, out_cov: Any, out_valid: Any) -> None:
    out_p[j, 0] = 0.0
    out_p[j, 1] = X[0, PY]
    out_p[j, 2] = X[0, PZ]
    for a in range(3):
        for b in range(3):
            out_cov[j, a, b] = 0.0
    out_cov[j, 1, 1] = P[0, 0]
    out_cov[j, 1, 2] = P[0, 1]
    out_cov[j, 2, 1] = P[1, 0]
    out_cov[j, 2, 2] = P[1, 1]
    out_cov[j, 0, 0] = 1e-12
    if c[C_2D] < 0.5:
        out_cov[j, 2, 2] = 1e-12
    ok = math.isfinite(X[0, PY]) and math.isfinite(X[0, PZ])
    for a in range(3):
        for b in range(3):
            ok = ok and math.isfinite(out_cov[j, a, b])
    out_valid[j] = ok


def _run(c: Any, s: Any, x: Any, P: Any, X: Any, theta: Any, omega: Any, torque: Any,
         gap_s: Any, out_p: Any, out_cov: Any, out_coupled: Any, out_valid: Any,
         out_nis: Any) -> None:
    """EkfLocalizer.notify_gap (where gap_s[j] > 0) then .update for every sample j."""
    for j in range(theta.shape[0]):
        if gap_s[j] > 0.0 and s[S_STARTED] > 0.5:
            for i in range(_D):
                q = c[C_QC + i] * gap_s[j]
                if i == PSI:
                    q += 1.0
                P[i, i] += q
            s[S_HAVE_Y] = 0.0
        th = theta[j]
        tau = torque[j]
        if s[S_STARTED] < 0.5:
            _start(c, s, x, P, th, tau)
            s[S_STARTED] = 1.0
            s[S_TH_PREV] = th
            _begin_block(s, x, X)
        else:
            w_j = omega[j]
            w_abs = abs(w_j) if math.isfinite(w_j) else 0.0
            if abs(th - s[S_TH_PREV]) > c[C_MAX_STEP] + 1.5 * c[C_H] * w_abs:
                _jump(c, s, P, X, s[S_TH_PREV], th)
            sgn = 1.0
            if c[C_BIAS_DIR] > 0.5:
                sgn = 1.0 if w_j > 0.0 else (-1.0 if w_j < 0.0 else 0.0)
            _propagate(c, s, X, s[S_TH_PREV], th, sgn)
            s[S_TH_PREV] = th
            have = math.isfinite(tau)
            if have and s[S_HAVE_Y] < 0.5:
                dy = tau - X[0, Y]
                for k in range(_K):
                    X[k, Y] += dy
                s[S_RESYNC] = 1.0
            if have:
                s[S_HAVE_Y] = 1.0
                e2r, e2i = math.cos(-2.0 * th), math.sin(-2.0 * th)
                s[S_DSR] += tau * e2r
                s[S_DSI] += tau * e2i
                s[S_ESR] += e2r
                s[S_ESI] += e2i
                s[S_ZSUM] += tau
                s[S_ZCNT] += 1.0
                s[S_ZLAST] = tau
            s[S_WSUM] += omega[j]
            s[S_COUNT] += 1.0
            if int(s[S_COUNT]) % int(c[C_BLOCK]) == 0:
                _end_block(c, s, x, P, X)
                _correct(c, s, x, P)
                _begin_block(s, x, X)
        _output(c, P, X, j, out_p, out_cov, out_valid)
        out_coupled[j] = s[S_COUPLED] > 0.5
        out_nis[j] = s[S_NIS]


def _run_cells(c: Any, s: Any, x: Any, P: Any, X: Any, theta: Any, omega: Any, torque: Any,
               gap_s: Any, out_p: Any, out_cov: Any, out_coupled: Any, out_valid: Any,
               out_nis: Any) -> None:
    """:func:`_run` for each cell i of a batch: every argument has the cell axis first
    (c (n, C_LEN), s (n, S_LEN), x (n, 10), P (n, 10, 10), X (n, 9, 10), theta (n, k), ...)."""
    for i in range(c.shape[0]):
        _run(c[i], s[i], x[i], P[i], X[i], theta[i], omega[i], torque[i], gap_s[i], out_p[i],
             out_cov[i], out_coupled[i], out_valid[i], out_nis[i])


def _compile() -> tuple[bool, Callable[..., None], Callable[..., None]]:
    try:
        import numba
    except ImportError:
        return False, _run, _run_cells
    # error_model='numpy': a division by zero gives inf / NaN as in the numpy class, not an
    # exception
    jit = numba.njit(cache=True, fastmath=False, nogil=True, error_model='numpy')
    g = globals()
    g['_field_yz'] = jit(field_yz)
    for name in ('_maximum', '_clip', '_inverse_powers', '_unit_field', '_step_out_frequency',
                 '_slip_rate_fraction', '_eq_angle', '_propagate', '_start', '_begin_block',
                 '_sandwich', '_end_block', '_correct', '_jump', '_output', '_run'):
        g[name] = jit(g[name])
    return True, g['_run'], jit(_run_cells)


#: True when numba compiled the kernel (else :func:`run_kernel` is plain, slow Python)
AVAILABLE, _RUN, _RUN_CELLS = _compile()


def warm_up() -> None:
    """Compile the kernel, or load it from numba's cache (~0.7 s; ~6 s the first time on a
    machine), so that the first call on the live path does not pay for it."""
    if AVAILABLE:
        one = np.zeros(1)
        run_kernel(np.zeros(C_LEN), np.zeros(S_LEN), np.zeros(_D), np.zeros((_D, _D)),
                   np.zeros((_K, _D)), one, one, one, one)
        one = np.zeros((1, 1))
        run_kernel_cells(np.zeros((1, C_LEN)), np.zeros((1, S_LEN)), np.zeros((1, _D)),
                         np.zeros((1, _D, _D)), np.zeros((1, _K, _D)), one, one, one, one)


def run_kernel_cells(c: Any, s: Any, x: Any, P: Any, X: Any, theta: Any, omega: Any,
                     torque: Any, gap_s: Any) -> tuple[Any, Any, Any, Any, Any]:
    """:func:`run_kernel` for a batch of n cells, each with its own state and its own k
    samples (theta, omega, torque, gap_s: (n, k)); the state arrays (cell axis first) are
    updated in place. Returns (p (n, k, 3), cov (n, k, 3, 3), coupled, valid, nis (n, k))."""
    n, k = theta.shape
    out_p = np.zeros((n, k, 3))
    out_cov = np.zeros((n, k, 3, 3))
    out_c = np.zeros((n, k), dtype=np.bool_)
    out_v = np.zeros((n, k), dtype=np.bool_)
    out_n = np.zeros((n, k))
    f64 = np.float64
    _RUN_CELLS(c, s, x, P, X, np.ascontiguousarray(theta, dtype=f64),
               np.ascontiguousarray(omega, dtype=f64), np.ascontiguousarray(torque, dtype=f64),
               np.ascontiguousarray(gap_s, dtype=f64), out_p, out_cov, out_c, out_v, out_n)
    return out_p, out_cov, out_c, out_v, out_n


def run_kernel(c: Any, s: Any, x: Any, P: Any, X: Any, theta: Any, omega: Any, torque: Any,
               gap_s: Any) -> tuple[Any, Any, Any, Any, Any]:
    """Run the filter over k samples; the state arrays are updated in place.

    Returns (p (k, 3), cov (k, 3, 3), coupled (k,), valid (k,), nis (k,)).
    """
    k = int(theta.shape[0])
    out_p = np.zeros((k, 3))
    out_cov = np.zeros((k, 3, 3))
    out_c = np.zeros(k, dtype=np.bool_)
    out_v = np.zeros(k, dtype=np.bool_)
    out_n = np.zeros(k)
    _RUN(c, s, x, P, X, np.ascontiguousarray(theta, dtype=np.float64),
         np.ascontiguousarray(omega, dtype=np.float64),
         np.ascontiguousarray(torque, dtype=np.float64),
         np.ascontiguousarray(gap_s, dtype=np.float64), out_p, out_cov, out_c, out_v, out_n)
    return out_p, out_cov, out_c, out_v, out_n
