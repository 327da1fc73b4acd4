"""The estimator interface and registry.

Every estimator is batched over ``n`` independent cells and recursive: :meth:`update` takes one
sample per cell and returns the current estimate. The live node uses ``n = 1``; offline
re-estimation and experiment sweeps use the same class, so live and offline results agree.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams

__all__ = ['LocalizerOutput', 'Localizer', 'register', 'make_estimator', 'ESTIMATORS',
           'DEFAULT_ESTIMATOR', 'default_estimator']

#: The estimator the localizer node and the offline tools use unless told otherwise.
DEFAULT_ESTIMATOR = 'ekf'

Array = NDArray[np.float64]


@dataclass
class LocalizerOutput:
    """Estimate of ``n`` cells after one sample.

    p : ndarray, shape (n, 3), m, in ``rpm_base`` (p_x = 0, p_z = -gap in 1-D mode)
    cov : ndarray, shape (n, 3, 3), m^2, position covariance (1-D mode: only [1, 1] nonzero
        beyond tiny floors)
    coupled : ndarray of bool, shape (n,), the estimator believes the roller is coupled
    valid : ndarray of bool, shape (n,), an estimate is available (False during warm-up)
    """

    p: Array
    cov: Array
    coupled: NDArray[np.bool_]
    valid: NDArray[np.bool_]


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


Factory = Callable[..., Localizer]
ESTIMATORS: dict[str, Factory] = {}


def register(name: str) -> Callable[[Factory], Factory]:
    """Class decorator: make an estimator available under ``name``."""
    def deco(cls: Factory) -> Factory:
        ESTIMATORS[name] = cls
        return cls
    return deco


def make_estimator(name: str, params: PhysicalParams | list[PhysicalParams], n: int = 1,
                   **options: Any) -> Localizer:
    """Build estimator ``name`` for ``n`` cells from the (estimator's view of the) parameters."""
    _load_builtin()
    if name not in ESTIMATORS:
        msg = f'parameter estimator = {name!r} is not one of {sorted(ESTIMATORS)}'
        raise ParameterError(msg)
    plist = list(params) if isinstance(params, (list, tuple)) else [params] * n
    return ESTIMATORS[name](plist, **options)


def default_estimator() -> str:
    """:data:`DEFAULT_ESTIMATOR` (one place for the node, re-estimation and experiments)."""
    return DEFAULT_ESTIMATOR


def _load_builtin() -> None:
    # Import for the side effect of registration; new estimators add a line here.
    import umd_localizer.ekf  # noqa: F401
    import umd_localizer.thesis  # noqa: F401
