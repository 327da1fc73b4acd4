"""Global acquisition: a bank of EKFs over the prior, weighed by how well each explains the torque.

Why a bank (``docs/acquisition.md``): the torque's 2 Omega component gives the distance from its
amplitude and the bearing from its phase. One EKF linearises that phase, so it converges only
from within about a quarter of its period: from a start a few centimetres off it needs tens of
seconds, and from further away it can lock onto a wrong solution. The prior, however, is one
dimensional (p_y, or p_y and the gap in 2-D) and bounded by the tube, so it can be covered by a
few hypotheses, each an ordinary EKF started from its own point of the prior with a sigma equal to
the spacing. All of them see the same samples (the EKF is batched over cells, so the bank is one
vectorised filter). Each hypothesis' weight is its measurement likelihood,
log w += -(y^2/S + log S)/2 per update, with a memory of ``weight_memory`` seconds so that an
early lead does not become permanent. Hypotheses that converge onto each other merge; those
whose weight falls below ``prune_probability`` are dropped.

What is published is the mixture: the weighted mean and the covariance *spanning* the
hypotheses, sum w (P_h + (p_h - p)(p_h - p)^T), so 2 sigma covers the truth during acquisition
too. The bank is ``acquired`` once the mixture's sigma of p_y stays below ``acquire_sigma`` for
``acquire_hold`` seconds of updates, with the spread between the hypotheses no larger than
their own uncertainty (one mode, not several).

Knowing when it is wrong: the winning hypothesis' normalised innovations squared (NIS, y^2/S,
mean 1 when the model explains the torque) are averaged over ``nis_window``. Above
``nis_limit`` the bank declares itself ``lost``: it re-seeds its hypotheses over
``reseed_sigma`` (or the filter's own sigma, if larger) around the current estimate and
acquires again. After a step-out, when the coupling monitor sees the roller coupled again, it
re-seeds the same way over the dead-reckoning bound that the EKF's covariance has grown to.

With ``initial_position_sigma`` at or below ``spacing`` (and the gap's likewise) the bank is one
hypothesis: today's single EKF started at ``umd_initial_position``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.params import PhysicalParams, check_fields, known_fields, param
from umd_localizer.base import LocalizerOutput
from umd_localizer.ekf import IDX, EkfLocalizer, magnet_steps

__all__ = ['AcquiringLocalizer', 'AcquireOptions']

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AcquireOptions:
    """The bank's own options (the EKF's options pass through to every hypothesis)."""

    initial_position_sigma: float = param(0.1, 'm', 'sigma of the prior on the start p_y '
                                          '(centre: umd_initial_position); the start is unknown',
                                          0.0, 10.0)
    gap_sigma: float = param(0.03, 'm', 'sigma of the prior on the gap (2-D; centre: gap)', 0.0,
                             1.0)
    prior_span: float = param(0.08, 'm', 'the hypotheses cover the centre +- min(2 sigma, '
                              'this) (clipped to the tube)', 0.0, 10.0, lo_open=True)
    gap_span: float = param(0.05, 'm', 'the gap hypotheses cover gap +- min(2 gap_sigma, this)',
                            0.0, 1.0, lo_open=True)
    spacing: float = param(0.01, 'm', 'spacing of the p_y hypotheses (each starts with this '
                           'sigma)', 1e-4, 1.0)
    gap_spacing: float = param(0.02, 'm', 'spacing of the gap hypotheses (2-D)', 1e-4, 1.0)
    weight_memory: float = param(10.0, 's', 'memory of the hypothesis weights', 0.0, 1e6,
                                 lo_open=True)
    prune_probability: float = param(1e-4, '-', 'a hypothesis below this weight is dropped',
                                     0.0, 0.5)
    merge_distance: float = param(1.5e-3, 'm', 'hypotheses closer than this (in p_y and gap) '
                                  'merge', 0.0, 1.0)
    acquire_sigma: float = param(2e-3, 'm', "acquired when the mixture's p_y sigma stays "
                                 'below this and the spread between hypotheses below their own '
                                 'sigma', 0.0, 1.0, lo_open=True)
    acquire_hold: float = param(1.0, 's', '... for this long', 0.0, 100.0)
    nis_window: float = param(3.0, 's', 'window of the mean NIS of the winning hypothesis', 0.0,
                              100.0, lo_open=True)
    nis_limit: float = param(8.0, '-', 'lost when the mean NIS over the window exceeds this',
                             1.0, 1e6)
    reseed_sigma: float = param(0.02, 'm', 'least sigma re-seeded over after lost or a '
                                're-coupling', 0.0, 10.0)
    bias_model: str = param('direction', '', "the hypotheses' torque bias (ekf.bias_model): "
                            "'direction' by default, since an unknown change of Coulomb "
                            'friction is what a real drive adds', choices=('constant',
                                                                           'direction'))
    lost_bias_sigma: float = param(2e-3, 'N*m', "when lost, the torque bias's sigma widens to "
                                   'this (a friction change is the likeliest cause)', 0.0, 1.0)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> AcquireOptions:
        return cls(**known_fields(cls, options))


def _grid(centre: float, sigma: float, span: float, spacing: float, lim: float) -> Array:
    """Hypothesis offsets covering centre +- min(2 sigma, span), clipped to +-lim."""
    half = min(2.0 * sigma, span)
    if half <= spacing:
        return np.array([centre])
    lo, hi = max(centre - half, -lim), min(centre + half, lim)
    k = int(math.floor((hi - lo) / spacing + 1e-9)) + 1
    return lo + (hi - lo - (k - 1) * spacing) / 2.0 + spacing * np.arange(k)


class AcquiringLocalizer:
    """A bank of EKF hypotheses per cell (the Localizer interface), batched over cells."""

    name = 'acquire'

    def __init__(self, params: list[PhysicalParams], *, mode: str = '1d', **options: Any
                 ) -> None:
        o = self.options = AcquireOptions.from_options(options)
        self.n = n = len(params)
        self.mode = mode
        own = AcquireOptions.__dataclass_fields__
        ekf_opts = {k: v for k, v in options.items() if k not in own}
        lim = float(ekf_opts.get('tube_half_length', 0.25))
        p0 = params[0]
        ys = _grid(p0.umd_initial_position, o.initial_position_sigma, o.prior_span, o.spacing, lim)
        gs = (_grid(p0.gap, o.gap_sigma, o.gap_span, o.gap_spacing, 10.0) if mode == '2d'
              else np.array([p0.gap]))
        gy, gg = np.meshgrid(ys - p0.umd_initial_position, gs - p0.gap, indexing='ij')
        off_y, off_g = gy.ravel(), gg.ravel()
        self.H = H = off_y.size
        self._sig_y = o.spacing if ys.size > 1 else float(ekf_opts.get('sigma_p0', 1e-3))
        self._sig_g = o.gap_spacing if gs.size > 1 else float(ekf_opts.get('sigma_gap0', 5e-3))
        if ys.size > 1 and mode == '2d' and gs.size == 1:
            self._sig_g = o.gap_sigma     # one gap hypothesis: the prior's own sigma
        inner = [p.replace(umd_initial_position=p.umd_initial_position + dy, gap=p.gap + dg)
                 for p in params for dy, dg in zip(off_y, off_g)]
        ekf_opts.update(cell_sigma_p0=self._sig_y, cell_sigma_gap0=self._sig_g,
                        nis_window=o.nis_window, bias_model=o.bias_model)
        self.ekf = EkfLocalizer(inner, mode=mode, **ekf_opts)
        if n == 1:      # one cell's hypotheses: few enough for the kernel's per-sample path
            self.ekf.kernel_max_cells = H
        self.block = self.ekf.block
        t_b = self.block / p0.sample_rate
        self._lam = math.exp(-t_b / o.weight_memory)
        self._hold_blocks = max(1, int(round(o.acquire_hold / t_b)))
        self.H0 = H        #: the bank's size; once acquired a lone survivor runs alone (H = 1)
        self._tube = lim
        self.logw = np.full((n, H), -math.log(H))
        self.alive = np.ones((n, H), dtype=bool)
        self.acquired = np.zeros(n, dtype=bool)
        self.lost = np.zeros(n, dtype=bool)
        self.nis = np.ones(n)
        self._good = np.zeros(n, dtype=int)
        self._was_coupled = np.ones(n, dtype=bool)

    # --------------------------------------------------------------------------- the bank
    @property
    def hypotheses(self) -> NDArray[np.int64]:
        """Live hypotheses per cell, shape (n,)."""
        return self.alive.sum(axis=1)

    @property
    def coupled(self) -> NDArray[np.bool_]:
        return self.ekf.coupled.reshape(self.n, self.H).any(axis=1)

    def weights(self) -> Array:
        """Normalised hypothesis weights, shape (n, H); 0 for dropped ones."""
        lw = np.where(self.alive, self.logw, -np.inf)
        lw = lw - lw.max(axis=1, keepdims=True)
        w = np.exp(lw)
        return w / w.sum(axis=1, keepdims=True)

    def notify_gap(self, mask: ArrayLike, seconds: float) -> None:
        m = np.broadcast_to(np.asarray(mask, dtype=bool), (self.n,))
        self.ekf.notify_gap(np.repeat(m, self.H), seconds)

    def update(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike) -> LocalizerOutput:
        n, H = self.n, self.H

        def rep(v: ArrayLike) -> Array:
            return np.repeat(np.broadcast_to(np.asarray(v, dtype=float), (n,)), H)
        if n * H == 1:     # the lone EKF (acquired): no copies to make
            out = self.ekf.update(theta, omega, torque)
        else:
            out = self.ekf.update(rep(theta), rep(omega), rep(torque))
        if self.ekf.block_done:
            self._after_block()
            out = self.ekf._output()
        return self._mix(out)

    def shift_magnet(self, d: ArrayLike) -> None:
        """The magnet moved by ``d`` (n, 3) or (3,) in world: every hypothesis moves by -d."""
        d = np.broadcast_to(np.asarray(d, dtype=float), (self.n, 3))
        self.ekf.shift_magnet(np.repeat(d, self.H, axis=0))

    def run_sequence(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike,
                     gap_s: ArrayLike | None = None, magnet: ArrayLike | None = None
                     ) -> LocalizerOutput:
        """:meth:`notify_gap` (where ``gap_s[j] > 0``, s) then :meth:`update` for every sample
        of one cell; the outputs stacked. Once the bank has become one EKF (acquired, one
        hypothesis), it runs the EKF's compiled kernel over whole chunks and applies the same
        end-of-block rules where they act (:meth:`_kernel_chunk`), so the result is the
        per-sample path's (to rounding). ``magnet`` (k, 3), the magnet's position in world per
        sample, moves the bank (:meth:`shift_magnet`; the per-sample path)."""
        from umd_localizer import ekf_kernel as kern
        th = np.asarray(theta, dtype=float).reshape(-1)
        w = np.asarray(omega, dtype=float).reshape(-1)
        tq = np.asarray(torque, dtype=float).reshape(-1)
        gaps = np.zeros(th.size) if gap_s is None else np.asarray(gap_s, dtype=float).reshape(-1)
        if self.n != 1:
            msg = 'run_sequence: one cell only'
            raise ValueError(msg)
        k = th.size
        steps = magnet_steps(self.ekf.magnet[:1], magnet, k)
        p, cov = np.zeros((k, 3)), np.zeros((k, 3, 3))
        flags = {f: np.zeros(k, bool) for f in ('coupled', 'valid', 'acquired', 'lost')}
        hyp, nis = np.zeros(k, np.int64), np.zeros(k)
        one = np.ones(1, bool)
        j = 0
        while j < k:
            e = self.ekf
            fast = (steps is None and self.H == 1 and kern.AVAILABLE and e._th_prev is not None
                    and e._count % self.block == 0 and k - j >= self.block)
            if not fast:
                if gaps[j] > 0.0:
                    self.notify_gap(one, float(gaps[j]))
                if steps is not None:
                    self.shift_magnet(steps[j])
                o = self.update(th[j], w[j], tq[j])
                sl = slice(j, j + 1)
                j += 1
            else:
                m = min(k - j, self.CHUNK) // self.block * self.block
                o, end = self._kernel_chunk(th, w, tq, gaps, j, j + m)
                sl = slice(j, end)
                j = end
            p[sl], cov[sl] = o.p, o.cov
            for f, arr in flags.items():
                arr[sl] = getattr(o, f)
            hyp[sl], nis[sl] = o.hypotheses, o.nis
        return LocalizerOutput(p=p, cov=cov, hypotheses=hyp, nis=nis, **flags)

    #: most samples the compiled path runs at once (rounded down to whole blocks)
    CHUNK = 3000

    def _kernel_chunk(self, th: Array, w: Array, tq: Array, gaps: Array, j: int, end: int
                      ) -> tuple[LocalizerOutput, int]:
        """Samples j..end-1 through the lone EKF's kernel. The bank's rules act only at block
        ends, and only on an event (the NIS over its limit: lost; coupled again): the chunk runs
        optimistically from a snapshot, and is re-run up to the first event's block end, where
        :meth:`_after_block` then acts, exactly as the per-sample path does."""
        import copy
        e = self.ekf
        snap = copy.deepcopy(e)
        c0 = e._count
        r = e.run_sequence(th[j:end], w[j:end], tq[j:end], gaps[j:end])
        ends = np.nonzero((c0 + 1 + np.arange(end - j)) % self.block == 0)[0]
        lim = self.options.nis_limit
        prev = bool(self._was_coupled[0])
        hit = None
        for b in ends:
            cp = bool(r.coupled[b])
            if (self.acquired[0] and r.nis[b] > lim) or (cp and not prev):
                hit = b
                break
            prev = cp
        if hit is not None:
            self.ekf = e = snap
            end = j + hit + 1
            r = e.run_sequence(th[j:end], w[j:end], tq[j:end], gaps[j:end])
            self._after_block()
        elif ends.size:
            self._was_coupled[0] = bool(r.coupled[ends[-1]])
            self.nis[0] = float(r.nis[ends[-1]])
        mixed = self._mix(e._output())
        m = end - j
        o = LocalizerOutput(p=r.p, cov=r.cov, coupled=r.coupled, valid=r.valid,
                            acquired=np.repeat(mixed.acquired, m), lost=np.repeat(mixed.lost, m),
                            hypotheses=np.repeat(mixed.hypotheses, m), nis=r.nis.copy())
        if hit is not None:    # the rules acted at the last sample: report what they left
            o.p[-1], o.cov[-1] = mixed.p[0], mixed.cov[0]
            o.acquired[:-1], o.lost[:-1] = True, False
            o.hypotheses[:-1] = 1
        return o, end

    def _after_block(self) -> None:
        n, H, o, e = self.n, self.H, self.options, self.ekf
        upd = e.updated.reshape(n, H) & self.alive
        y = e.y.reshape(n, H)
        S = np.where(upd, e.S.reshape(n, H), 1.0)   # the others' S may be unset (0, NaN)
        ll = -0.5 * (y * y / S + np.log(S))
        any_upd = upd.any(axis=1)
        # the weights forget, and only the hypotheses that were updated are compared
        lw = np.where(upd, self._lam * self.logw + ll, self.logw)
        lw = np.where(self.alive, lw, -np.inf)
        lw -= lw.max(axis=1, keepdims=True)
        self.logw = np.where(any_upd[:, None], lw, self.logw)
        w = self.weights()
        best = np.argmax(w, axis=1)
        rows = np.arange(n)
        self.nis = e.nis.reshape(n, H)[rows, best]
        if H > 1:
            self._merge_and_prune(w)
        coupled = e.coupled.reshape(n, H)[rows, best]
        recoupled = coupled & ~self._was_coupled
        self._was_coupled = coupled
        lost = self.acquired & (self.nis > o.nis_limit)
        if self.H0 > 1 and (lost | recoupled).any():
            self._expand()
            self._reseed(lost | recoupled, widen_bias=lost)
        # acquisition: the mixture is one narrow mode for long enough
        _, cov, within = self._mixture(parts=True)
        v, vw = cov[:, 1, 1], within[:, 1, 1]
        narrow = (v <= o.acquire_sigma ** 2) & (v - vw <= vw) & any_upd & coupled
        self._good = np.where(narrow, self._good + 1, np.where(any_upd, 0, self._good))
        newly = ~self.acquired & (self._good >= self._hold_blocks)
        self.acquired = (self.acquired | newly) & ~(lost | recoupled)
        self.lost = (self.lost | lost) & ~newly
        if n == 1 and self.H > 1 and self.acquired[0] and self.alive.sum() == 1:
            self._compact()

    def _compact(self) -> None:
        """One cell, acquired, one hypothesis left: drop the others (the bank becomes the one
        EKF, at its cost; :meth:`run_sequence` can then use the compiled kernel)."""
        keep = int(np.nonzero(self.alive[0])[0][0])
        self.ekf.select([keep])
        self.H = 1
        self.alive = np.ones((1, 1), dtype=bool)
        self.logw = np.zeros((1, 1))

    def _expand(self) -> None:
        """Back to H0 hypotheses, each a copy of the lone one (before a re-seed)."""
        if self.H == self.H0:
            return
        self.ekf.select(np.repeat(np.arange(self.n), self.H0))
        self.H = self.H0
        self.alive = np.ones((self.n, self.H0), dtype=bool)
        self.logw = np.full((self.n, self.H0), -math.log(self.H0))

    def _merge_and_prune(self, w: Array) -> None:
        n, H, o, e = self.n, self.H, self.options, self.ekf
        self.alive &= w >= o.prune_probability
        x = e.x.reshape(n, H, -1)
        py, pz = x[:, :, IDX['py']], x[:, :, IDX['pz']]
        close = ((np.abs(py[:, :, None] - py[:, None, :]) < o.merge_distance)
                 & (np.abs(pz[:, :, None] - pz[:, None, :]) < o.merge_distance))
        order = np.arange(H)
        heavier = (w[:, None, :] > w[:, :, None]) | (
            (w[:, None, :] == w[:, :, None]) & (order[None, :] < order[:, None])[None])
        absorbed = (close & heavier & self.alive[:, None, :]).any(axis=2) & self.alive
        if absorbed.any():
            for i, h in zip(*np.nonzero(absorbed)):
                tgt = np.nonzero(close[i, h] & heavier[i, h] & self.alive[i])[0]
                k = tgt[np.argmax(w[i, tgt])]
                self.logw[i, k] = np.logaddexp(self.logw[i, k], self.logw[i, h])
            self.alive &= ~absorbed
        keep = self.alive.any(axis=1)
        if not keep.all():      # never empty a cell: keep its best
            b = np.argmax(w, axis=1)
            self.alive[~keep, b[~keep]] = True

    def _reseed(self, mask: NDArray[np.bool_], widen_bias: NDArray[np.bool_]) -> None:
        """Spread the hypotheses of the cells in ``mask`` over the current estimate's sigma
        (at least ``reseed_sigma``) and restart their weights and NIS; where ``widen_bias``, the
        torque bias's sigma becomes at least ``lost_bias_sigma``."""
        n, H, o, e = self.n, self.H, self.options, self.ekf
        mean, cov = self._mixture()
        py = np.zeros((n, H))
        sig = np.zeros(n)
        gap = -mean[:, 2]
        for i in np.nonzero(mask)[0]:
            s = max(math.sqrt(cov[i, 1, 1]), o.reseed_sigma)
            half = min(2.0 * s, o.prior_span)
            lo, hi = (b[i * H] for b in e.tube_bounds())
            py[i] = np.clip(mean[i, 1] + np.linspace(-half, half, H), lo, hi)
            sig[i] = max(2.0 * half / max(H - 1, 1), o.spacing / 2.0)
        m = np.repeat(mask, H)
        e.reseed(m, py.ravel(), np.repeat(sig, H), gap=np.repeat(gap, H))
        e.nis[m] = 1.0
        wb = np.repeat(widen_bias & mask, H)
        b = IDX['b']
        e.P[wb, b, b] = np.maximum(e.P[wb, b, b], o.lost_bias_sigma ** 2)
        e._begin_block()
        self.alive[mask] = True
        self.logw[mask] = -math.log(H)
        self._good[mask] = 0

    def _mixture(self, out: LocalizerOutput | None = None, parts: bool = False) -> Any:
        """The weighted mean (n, 3) and the covariance spanning the hypotheses (n, 3, 3)
        (``parts``: also the within-hypothesis part, sum w P_h)."""
        n, H = self.n, self.H
        if out is None:
            out = self.ekf._output()
        p = out.p.reshape(n, H, 3)
        c = out.cov.reshape(n, H, 3, 3)
        w = self.weights()
        mean = np.einsum('nh,nhi->ni', w, p)
        d = p - mean[:, None, :]
        within = np.einsum('nh,nhij->nij', w, c)
        cov = within + np.einsum('nh,nhij->nij', w, d[..., :, None] * d[..., None, :])
        return (mean, cov, within) if parts else (mean, cov)

    def _mix(self, out: LocalizerOutput) -> LocalizerOutput:
        if self.H == 1:         # one EKF: its estimate is the mixture (weight 1, no spread)
            mean, cov, valid = out.p, out.cov, out.valid
        else:
            mean, cov = self._mixture(out)
            valid = np.isfinite(mean).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
        return LocalizerOutput(p=mean, cov=cov, coupled=self.coupled, valid=valid,
                               acquired=self.acquired.copy(), lost=self.lost.copy(),
                               hypotheses=self.hypotheses, nis=self.nis.copy())
