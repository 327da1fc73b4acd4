"""The estimators by name: the one table the node, re-estimation and the experiments build from.

A new estimator is a module with a class ``Cls(params: list[PhysicalParams], **options)`` that
satisfies :class:`umd_localizer.base.Localizer`; add one line to :data:`ESTIMATORS`, or call
:func:`register` from your own package.
"""
from __future__ import annotations

from typing import Any, Callable

from msg_defs.errors import ParameterError
from msg_defs.params import PhysicalParams
from umd_localizer.base import Localizer
from umd_localizer.acquire import AcquireOptions, AcquiringLocalizer
from umd_localizer.deadreckoning import DeadReckoning, DeadReckoningOptions
from umd_localizer.ekf import EkfLocalizer, EkfOptions
from umd_localizer.thesis import ThesisEstimator, ThesisOptions

__all__ = ['ESTIMATORS', 'OPTIONS', 'BASES', 'DEFAULT_ESTIMATOR', 'register', 'make_estimator',
           'default_estimator']

Factory = Callable[..., Localizer]

#: The estimator the localizer node and the offline tools use unless told otherwise.
DEFAULT_ESTIMATOR = 'acquire'
ESTIMATORS: dict[str, Factory] = {'ekf': EkfLocalizer, 'thesis': ThesisEstimator,
                                  'deadreckoning': DeadReckoning, 'acquire': AcquiringLocalizer}


def register(name: str, options: type | None = None) -> Callable[[Factory], Factory]:
    """Class decorator: make an estimator from another package available under ``name``
    (with its options dataclass, whose :func:`msg_defs.params.param` fields the node declares
    as ``<name>.<field>``)."""
    def deco(cls: Factory) -> Factory:
        ESTIMATORS[name] = cls
        if options is not None:
            OPTIONS[name] = options
        return cls
    return deco


def make_estimator(name: str, params: PhysicalParams | list[PhysicalParams], n: int = 1,
                   **options: Any) -> Localizer:
    """Build estimator ``name`` for ``n`` cells from the (estimator's view of the) parameters."""
    if name not in ESTIMATORS:
        msg = f'parameter estimator = {name!r} is not one of {sorted(ESTIMATORS)}'
        raise ParameterError(msg)
    plist = list(params) if isinstance(params, (list, tuple)) else [params] * n
    return ESTIMATORS[name](plist, **options)


def default_estimator() -> str:
    """:data:`DEFAULT_ESTIMATOR` (one place for the node, re-estimation and experiments)."""
    return DEFAULT_ESTIMATOR


#: estimator name -> the estimator whose options it also takes (the bank's hypotheses are
#: EKFs: ``acquire`` takes the ``ekf.*`` options as well as its own ``acquire.*``)
BASES: dict[str, str] = {'acquire': 'ekf'}

#: estimator name -> the frozen dataclass of its options (declared as ROS parameters
#: ``<name>.<option>`` by the node; an estimator without one takes no options).
OPTIONS: dict[str, type] = {'ekf': EkfOptions, 'thesis': ThesisOptions,
                            'deadreckoning': DeadReckoningOptions, 'acquire': AcquireOptions}
