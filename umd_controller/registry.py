"""The position controllers by name, as the estimators have theirs.

A new controller is a module with a factory ``f(n, **cfg) -> PositionController`` (flat keyword
parameters; unknown keys ignored); add one line to :data:`FACTORIES`, or call :func:`register`
from your own package.
"""
from __future__ import annotations

from typing import Any, Callable

from msg_defs.errors import ParameterError
from umd_controller.pid import PidConfig, PidController, PositionController
from umd_controller.follow import make_follow
from umd_controller.safe import make_safe

__all__ = ['FACTORIES', 'CONTROLLERS', 'register', 'make_controller']

Factory = Callable[..., PositionController]


def _pid_config(cfg: dict[str, Any]) -> PidConfig:
    return PidConfig(**{k: v for k, v in cfg.items() if k in PidConfig.__dataclass_fields__})


def make_pid(n: int = 1, **cfg: Any) -> PidController:
    """PID with a fixed clamp and anti-windup."""
    return PidController(_pid_config(cfg), n)


def make_thesis(n: int = 1, **cfg: Any) -> PidController:
    """The unclamped PID of the thesis's Fig. 13."""
    ctl = PidController(_pid_config(cfg), n, unlimited=True)
    ctl.name = 'thesis'
    return ctl


#: name -> factory. 'safe' (the default): PID with a step-out limit at the pessimistic end of
#: the estimate's uncertainty, slew limit and anti-windup (:mod:`umd_controller.safe`; takes
#: ``params=`` PhysicalParams or the shared physical names, plus SafeConfig fields). 'follow':
#: the magnet rides a stage that follows the roller (:mod:`umd_controller.follow`; also takes
#: FollowConfig fields, and the magnet's position per step).
FACTORIES: dict[str, Factory] = {'safe': make_safe, 'pid': make_pid, 'thesis': make_thesis,
                                 'follow': make_follow}
#: The names, in order (the node's ``controller`` parameter takes one of them).
CONTROLLERS: tuple[str, ...] = tuple(FACTORIES)


def register(name: str, factory: Factory) -> None:
    """Make a controller from another package available under ``name``."""
    global CONTROLLERS
    FACTORIES[name] = factory
    CONTROLLERS = tuple(FACTORIES)


def make_controller(name: str, n: int = 1, **cfg: Any) -> PositionController:
    """Build controller ``name`` for ``n`` cells from flat keyword parameters."""
    factory = FACTORIES.get(name)
    if factory is None:
        msg = f'parameter controller = {name!r} is not one of {list(FACTORIES)}'
        raise ParameterError(msg)
    return factory(n, **cfg)
