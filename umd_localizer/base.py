"""The estimator interface (the registry is :mod:`umd_localizer.registry`).

Every estimator is batched over ``n`` independent cells and recursive: :meth:`update` takes one
sample per cell and returns the current estimate. The live node uses ``n = 1``; offline
re-estimation and experiment sweeps use the same class, so live and offline results agree.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray


__all__ = ['LocalizerOutput', 'Localizer']

Array = NDArray[np.float64]


@dataclass
class LocalizerOutput:
    """Estimate of ``n`` cells after one sample.

    p : ndarray, shape (n, 3), m, in ``rpm_base`` (p_x = 0, p_z = -gap in 1-D mode)
    cov : ndarray, shape (n, 3, 3), m^2, position covariance (1-D mode: only [1, 1] nonzero
        beyond tiny floors)
    coupled : ndarray of bool, shape (n,), the estimator believes the roller is coupled
    valid : ndarray of bool, shape (n,), an estimate is available (False during warm-up)
    acquired, lost : ndarray of bool, shape (n,), or None
        Estimators that acquire globally (:mod:`umd_localizer.acquire`): the estimate has
        locked on; the model stopped explaining the torque. None: the estimator does not
        acquire (it is given its start), so it counts as acquired and never lost.
    hypotheses : ndarray of int, shape (n,), or None: live hypotheses
    nis : ndarray, shape (n,), or None: the windowed normalised innovation squared
    """

    p: Array
    cov: Array
    coupled: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    acquired: NDArray[np.bool_] | None = None
    lost: NDArray[np.bool_] | None = None
    hypotheses: NDArray[np.int64] | None = None
    nis: Array | None = None


class Localizer(Protocol):
    """What the node, the bag re-estimator and the experiments need from an estimator."""

    name: str
    n: int

    def update(self, theta: ArrayLike, omega: ArrayLike, torque: ArrayLike) -> LocalizerOutput:
        """One sample per cell: encoder angle (rad), velocity (rad/s), DOB torque T_est (N*m)."""
        ...

    def notify_gap(self, mask: ArrayLike, seconds: float) -> None:
        """Samples were missing for ``seconds`` in the cells selected by ``mask``."""
        ...
