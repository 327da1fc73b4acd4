"""The closed-loop rule of the offline runs, once: who commands each cell after a sample.

A cell whose open-loop command is NaN is handed to the controller; the controller drives it
toward its goal, or holds it where it is estimated to be when its goal is NaN. The offline
pipeline (:mod:`umd_run.pipeline`) and the experiments' runner
(:func:`umd_run.experiments.common.run_cells`) both call :func:`command_after_sample`.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

from umd_controller.pid import PositionController
from umd_localizer.base import LocalizerOutput

__all__ = ['command_after_sample']

Array = NDArray[np.float64]


def command_after_sample(open_cmd: Array, goal: Callable[[], Array], out: LocalizerOutput | None,
                         controller: PositionController | None, *, dt: float,
                         goal3: Array, magnet: Array | None = None) -> Array:
    """The set point Omega_des (rad/s, shape (n,)) applied over the next sample interval.

    Parameters
    ----------
    open_cmd : ndarray, shape (n,), rad/s
        The scenario's open-loop command; NaN hands the cell to the controller.
    goal : callable
        ``() -> (n,)`` goal p_y (m), NaN: hold; called only when a cell is closed-loop.
    out : LocalizerOutput or None
        The estimate the controller acts on (None: no estimator, nothing closes the loop).
    goal3 : ndarray, shape (n, 3)
        Scratch space for the 3-D goal (its p_y column is overwritten).
    magnet : ndarray, shape (n, 3), optional
        A carried magnet's position in world: a controller that ``needs_magnet`` gets it, and
        its goals (and the hold position) are in world.
    """
    closed = np.isnan(open_cmd)
    cmd = np.where(closed, 0.0, open_cmd)
    if controller is not None and out is not None and closed.any():
        goal_y = goal()
        carried = magnet is not None and getattr(controller, 'needs_magnet', False)
        here = out.p[:, 1] + (magnet[:, 1] if carried else 0.0)
        goal3[:, 1] = np.where(np.isnan(goal_y), here, goal_y)
        extra = {'magnet': magnet} if carried else {}
        u = controller.update(dt=dt, p_est=out.p, cov=out.cov, coupled=out.coupled, goal=goal3,
                              **extra)
        cmd = np.where(closed & ~np.isnan(goal_y), u, cmd)
    return cmd
