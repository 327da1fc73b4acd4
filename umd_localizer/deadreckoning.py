"""Dead reckoning: the baseline every accuracy figure stands beside.

The roller rolls once per magnet turn while it is coupled, so its position follows the encoder
angle alone: p_y = p0 + a (theta - theta_0) (the contract's sign: a positive Omega moves the
roller toward +y), clipped to the tube. It never looks at the torque. Its variance is the
prior's plus the slip factor's uncertainty times the distance rolled,

    sigma^2 = sigma_p0^2 + (slip_sigma * a * sum |d theta|)^2,

so it grows with every turn, back and forth: a relative slip error accumulates with the
distance travelled, not with the displacement. With the same prior (p0, sigma_p0) as an
estimator, on the same data, it is what the torque measurement has to beat.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.params import PhysicalParams, check_fields, known_fields, param
from umd_localizer.base import LocalizerOutput

__all__ = ['DeadReckoning', 'DeadReckoningOptions']

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DeadReckoningOptions:
    """The dead reckoner's options; the node declares them as ``deadreckoning.<name>``."""

    sigma_p0: float = param(1e-3, 'm', 'standard deviation of the start p_y (the prior)', 0.0,
                            10.0)
    slip_sigma: float = param(0.05, '-', 'relative standard deviation of the slip factor', 0.0,
                              10.0)
    tube_half_length: float = param(0.25, 'm', 'the roller stays within |p_y| <= this', 0.0,
                                    10.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> DeadReckoningOptions:
        """From estimator options; keys that are not options of this estimator are ignored."""
        return cls(**known_fields(cls, options))


class DeadReckoning:
    """p_y from the encoder angle alone, batched over cells (the Localizer interface)."""

    name = 'deadreckoning'

    def __init__(self, params: list[PhysicalParams], *, mode: str = '1d',
                 **options: Any) -> None:
        o = self.options = DeadReckoningOptions.from_options(options)
        self.n = n = len(params)
        self.mode = mode
        self._a = np.array([p.slip_factor for p in params], dtype=float)
        self._p = np.array([p.umd_initial_position for p in params], dtype=float)
        self._gap = np.array([p.gap for p in params], dtype=float)
        self._travel = np.zeros(n)               #: rad, sum of |d theta|
        self._th: Array | None = None
        self._var0 = o.sigma_p0 ** 2
        self.magnet = np.zeros((n, 3))          #: the magnet's displacement in world

    def shift_magnet(self, d: ArrayLike) -> None:
        """The magnet moved by ``d`` (n, 3) or (3,) in world: p relative to it moves by -d."""
        d = np.broadcast_to(np.asarray(d, dtype=float), (self.n, 3))
        self.magnet = self.magnet + d
        self._p = self._p - d[:, 1]
        self._gap = self._gap + d[:, 2]

    def notify_gap(self, mask: ArrayLike, seconds: float) -> None:
        """Nothing is lost: the angle is absolute (the encoder counts through a gap)."""

    def run_sequence(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike,
                     gap_s: ArrayLike | None = None, magnet: ArrayLike | None = None
                     ) -> LocalizerOutput:
        """:meth:`update` for every sample of one cell, vectorised; the outputs stacked.
        ``magnet`` (k, 3): the magnet's position in world per sample (step by step)."""
        from umd_localizer.ekf import magnet_steps
        th = np.asarray(theta, dtype=float).reshape(-1)
        if self.n != 1 or th.size == 0:
            msg = 'run_sequence: one cell and at least one sample'
            raise ValueError(msg)
        d = np.diff(th, prepend=th[0] if self._th is None else self._th[0])
        lim = self.options.tube_half_length
        p = self._p[0] + self._a[0] * np.cumsum(d)
        steps = magnet_steps(self.magnet, magnet, th.size)
        if steps is not None or np.any(np.abs(p) > lim):   # tube ends clip, magnet moves
            outs = []
            for j, t in enumerate(th):
                if steps is not None:
                    self.shift_magnet(steps[j])
                outs.append(self.update(t, 0.0, 0.0))
            return LocalizerOutput(p=np.concatenate([o.p for o in outs]),
                                   cov=np.concatenate([o.cov for o in outs]),
                                   coupled=np.ones(th.size, bool), valid=np.ones(th.size, bool))
        travel = self._travel[0] + np.cumsum(np.abs(d))
        self._p[0], self._travel[0], self._th = p[-1], travel[-1], th[-1:].copy()
        k = th.size
        out = np.zeros((k, 3))
        out[:, 1], out[:, 2] = p, -self._gap[0]
        cov = np.zeros((k, 3, 3))
        cov[:, 0, 0] = cov[:, 2, 2] = 1e-12
        cov[:, 1, 1] = self._var0 + (self.options.slip_sigma * self._a[0] * travel) ** 2
        return LocalizerOutput(p=out, cov=cov, coupled=np.ones(k, bool),
                               valid=np.isfinite(p))

    def update(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike) -> LocalizerOutput:
        th = np.broadcast_to(np.asarray(theta, dtype=float), (self.n,)).copy()
        if self._th is not None:
            d = th - self._th
            lim = self.options.tube_half_length
            self._p = np.clip(self._p + self._a * d, -lim - self.magnet[:, 1],
                              lim - self.magnet[:, 1])
            self._travel += np.abs(d)
        self._th = th
        n = self.n
        p = np.zeros((n, 3))
        p[:, 1] = self._p
        p[:, 2] = -self._gap
        cov = np.zeros((n, 3, 3))
        cov[:, 0, 0] = cov[:, 2, 2] = 1e-12
        cov[:, 1, 1] = self._var0 + (self.options.slip_sigma * self._a * self._travel) ** 2
        return LocalizerOutput(p=p, cov=cov, coupled=np.ones(n, bool),
                               valid=np.isfinite(self._p))
