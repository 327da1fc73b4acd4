"""The position controllers by name, as the estimators have theirs."""
from __future__ import annotations

from typing import Any

from msg_defs.errors import ParameterError
from umd_controller.pid import PidConfig, PidController, PositionController
from umd_controller.safe import make_safe

__all__ = ['CONTROLLERS', 'make_controller']

CONTROLLERS = ('safe', 'pid', 'thesis')


def make_controller(name: str, n: int = 1, **cfg: Any) -> PositionController:
    """Build controller ``name`` for ``n`` cells from flat keyword parameters.

    'safe' (recommended default): PID with a step-out limit at the pessimistic end of the
    estimate's uncertainty, slew limit and anti-windup (:mod:`umd_controller.safe`; takes
    ``params=`` PhysicalParams or the shared physical names, plus SafeConfig fields).
    'pid': PID with a fixed clamp. 'thesis': the unclamped PID of the thesis's Fig. 13.
    Unknown keys are ignored.
    """
    if name == 'safe':
        return make_safe(n, **cfg)
    known = {k: v for k, v in cfg.items() if k in PidConfig.__dataclass_fields__}
    if name == 'pid':
        return PidController(PidConfig(**known), n)
    if name == 'thesis':
        ctl = PidController(PidConfig(**known), n, unlimited=True)
        ctl.name = 'thesis'
        return ctl
    msg = f'parameter controller = {name!r} is not one of {list(CONTROLLERS)}'
    raise ParameterError(msg)
