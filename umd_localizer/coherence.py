"""The coupling (step-out) monitor: model-free, from the coherence of the torque's 2 Omega
component with the encoder angle (pure numpy, batched over cells).

While the roller follows the field, the load torque carries a component at twice the magnet's
angle whose phase is locked to the encoder; after a step-out it drifts. Per block the monitor
demodulates the mean-removed torque at 2 theta and tracks, with exponential windows,

    coherence = 2 |E[T e^{-2 i theta}]|^2 / Var(T),

1 for a pure 2 Omega sinusoid locked to the angle, 0 for noise or an unlocked roller. With
hysteresis: coupled -> stepped out below ``low``, stepped out -> coupled above ``high``. The
statistics restart at velocity jumps (a reversal flips the lag, so the phase) and count only
blocks of a spinning magnet, past a hold-off after a transient. So the monitor cannot see an
over-speed burst shorter than its warm-up; the EKF's over-speed rule sets the state then
(:meth:`CoherenceMonitor.force`).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ['CoherenceMonitor']

Array = NDArray[np.float64]


class CoherenceMonitor:
    """Coupling state of ``n`` cells.

    Parameters
    ----------
    n : int
    h : float, s
        Sample period.
    block : int
        Samples per block (the statistics advance once per block).
    window : float, s
        Time constant of the coherence's averages.
    low, high : float
        Hysteresis thresholds on the coherence.
    enabled : bool
        False: the state stays coupled (the statistics still run).
    """

    #: s of statistics before the monitor may change the state
    WARM_UP = 1.5
    #: s after a transient before the statistics count again
    HOLDOFF = 0.3

    def __init__(self, n: int, *, h: float, block: int, window: float, low: float,
                 high: float, enabled: bool = True) -> None:
        self.h, self.block = h, block
        self.blk_beta = math.exp(-h * block / float(window))
        self.mean_blk_beta = math.exp(-h * block / 0.2)   # the mean follows slow load changes
        self.low, self.high = float(low), float(high)
        self.enabled = enabled
        self.c2 = np.zeros(n, dtype=complex)
        self.dsum = np.zeros(n, dtype=complex)
        self.esum = np.zeros(n, dtype=complex)
        self.tmean = np.zeros(n)
        self.tvar = np.zeros(n)
        self.n_blocks = np.zeros(n)
        self.coherence = np.ones(n)
        self.coupled = np.ones(n, dtype=bool)

    def add(self, torque: Array, e2: Array, have: NDArray[np.bool_]) -> None:
        """One sample: the torque (N*m) and e^{-2 i theta}, where ``have`` a torque."""
        self.dsum += np.where(have, torque, 0.0) * e2
        self.esum += np.where(have, e2, 0.0)

    def restart(self, mask: NDArray[np.bool_]) -> None:
        """Forget the statistics where ``mask`` (a velocity reversal flips the 2 Omega phase)."""
        self.n_blocks = np.where(mask, 0.0, self.n_blocks)

    def force(self, *, out: NDArray[np.bool_], back: NDArray[np.bool_]) -> None:
        """Set the state from outside: stepped out where ``out`` (the statistics restart),
        coupled where ``back`` (the EKF's over-speed rule, which knows the step-out
        frequency)."""
        if not self.enabled:
            return
        self.coupled = np.where(out, False, np.where(back, True, self.coupled))
        self.n_blocks = np.where(out, 0.0, self.n_blocks)

    def end_block(self, z: Array, cnt: Array, *, live: NDArray[np.bool_],
                  spinning: NDArray[np.bool_], since_transient_s: Array) -> NDArray[np.bool_]:
        """Close a block with mean torque ``z`` over ``cnt`` samples; returns the cells that
        have just become coupled again (to re-acquire)."""
        n = z.shape[0]
        self.n_blocks = np.where(spinning, self.n_blocks, 0.0)
        upd = live & spinning & (since_transient_s >= self.HOLDOFF)
        bb = np.where(upd, self.blk_beta, 1.0)
        bm = np.where(upd, self.mean_blk_beta, 1.0)
        first = upd & (self.n_blocks == 0)
        self.tmean = np.where(first, z, self.tmean)
        self.tvar = np.where(first, 0.0, self.tvar)
        # demodulate the mean-removed torque, so a partial turn does not leak the mean in
        d = (self.dsum - self.tmean * self.esum) / np.maximum(cnt, 1)
        self.c2 = np.where(first, d, self.c2)
        self.tmean = bm * self.tmean + (1.0 - bm) * z
        self.tvar = bb * self.tvar + (1.0 - bb) * (z - self.tmean) ** 2
        self.c2 = bb * self.c2 + (1.0 - bb) * d
        self.dsum = np.zeros(n, dtype=complex)
        self.esum = np.zeros(n, dtype=complex)
        self.n_blocks = self.n_blocks + upd
        self.coherence = 2.0 * np.abs(self.c2) ** 2 / np.maximum(self.tvar, 1e-30)
        if not self.enabled:
            return np.zeros(n, dtype=bool)
        warm = self.n_blocks * self.block * self.h > self.WARM_UP
        was = self.coupled
        self.coupled = np.where(~warm, was, np.where(was, self.coherence > self.low,
                                                     self.coherence > self.high))
        return self.coupled & ~was
