"""The whole graph offline: simulator, observer, localizer and controller, batched, no DDS.

The loop is sample-synchronous, as in the live graph: sample k is measured, the DOB and the
localizer consume it, the controller computes a set point that the driver applies over the next
sample interval. Deterministic for a given seed, and much faster than real time.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from msg_defs.params import PhysicalParams
from rpm_observer.dob import CellObservers, DobConfig
from rpm_sim.model import SimOptions, Simulator
from umd_controller.pid import PositionController
from umd_localizer.base import Localizer
from umd_localizer.registry import make_estimator
from umd_run.loop import command_after_sample

__all__ = ['Trace', 'run_pipeline', 'Schedule']

Array = NDArray[np.float64]
#: t -> (open-loop command (n,), NaN where the controller is in charge; goal p_y (n,), NaN: none)
Schedule = Callable[[float], tuple[Array, Array]]


@dataclass
class Trace:
    """Recorded signals, arrays of shape (n, k) unless noted."""

    t: Array                       #: (k,), s
    theta: Array
    omega: Array
    effort: Array
    torque_est: Array              #: DOB output, N*m
    torque_true: Array             #: true load torque (magnetic + cogging), N*m
    p_true: Array                  #: (n, k, 3)
    p_est: Array                   #: (n, k, 3)
    cov: Array                     #: (n, k, 3, 3)
    coupled_true: NDArray[np.bool_]
    coupled_est: NDArray[np.bool_]
    command: Array                 #: applied Omega_des over the interval after each sample
    goal: Array
    slips: NDArray[np.int64]       #: (n,), pole slips during the run
    extra: dict[str, Array] = field(default_factory=dict)


def run_pipeline(*, truth: list[PhysicalParams], belief: list[PhysicalParams] | None = None,
                 sim_options: SimOptions | None = None, estimator: str | Localizer = 'thesis',
                 estimator_options: dict[str, object] | None = None,
                 controller: PositionController | None = None, schedule: Schedule,
                 duration: float, magnet_path: Callable[[float], Array] | None = None,
                 magnet_known: bool = False, record_every: int = 1) -> Trace:
    """Run ``len(truth)`` cells for ``duration`` s and return the trace.

    ``truth`` parameterises the simulator; ``belief`` (default: the truth) the DOB, the
    localizer and the controller, which lets experiments run with mismatched models.
    ``magnet_known``: the localizer is told the magnet's motion along ``magnet_path`` (its
    ``shift_magnet`` before each sample's update, as the node does from ``rpm/pose``); the
    magnet's position at each sample is recorded in ``extra['magnet']`` (n, k, 3).
    """
    belief = belief or truth
    n = len(truth)
    sim = Simulator(truth, sim_options or SimOptions(), magnet_path=magnet_path)
    dob = CellObservers([DobConfig.from_params(b) for b in belief])
    est = estimator if not isinstance(estimator, str) else make_estimator(
        estimator, belief, n, **(estimator_options or {}))
    h = sim.h
    k_total = int(round(duration / h))
    m = (k_total + record_every - 1) // record_every
    tr = Trace(
        t=np.zeros(m), theta=np.zeros((n, m)), omega=np.zeros((n, m)), effort=np.zeros((n, m)),
        torque_est=np.zeros((n, m)), torque_true=np.zeros((n, m)), p_true=np.zeros((n, m, 3)),
        p_est=np.zeros((n, m, 3)), cov=np.zeros((n, m, 3, 3)),
        coupled_true=np.zeros((n, m), bool), coupled_est=np.zeros((n, m), bool),
        command=np.zeros((n, m)), goal=np.full((n, m), np.nan), slips=np.zeros(n, np.int64))
    cmd = np.zeros(n)
    goal3 = np.zeros((n, 3))
    tell = magnet_known and magnet_path is not None
    if tell:
        tr.extra['magnet'] = np.zeros((n, m, 3))
    mag_prev = np.zeros((n, 3))
    for k in range(k_total):
        s = sim.step(cmd)
        torque = dob.update(s.effort, s.omega, theta=s.theta)
        if tell:
            mag = np.broadcast_to(np.asarray(magnet_path(s.t), dtype=float), (n, 3))
            est.shift_magnet(mag - mag_prev)        # type: ignore[attr-defined]
            mag_prev = mag.copy()
            if k % record_every == 0:
                tr.extra['magnet'][:, k // record_every] = mag
        out = est.update(s.theta, s.omega, torque)
        open_cmd, goal_y = schedule(s.t)
        cmd = command_after_sample(open_cmd, lambda g=goal_y: g, out, controller, dt=h,
                                   goal3=goal3)
        if k % record_every == 0:
            j = k // record_every
            tr.t[j] = s.t
            tr.theta[:, j], tr.omega[:, j], tr.effort[:, j] = s.theta, s.omega, s.effort
            tr.torque_est[:, j], tr.torque_true[:, j] = torque, s.t_dis
            tr.p_true[:, j], tr.p_est[:, j], tr.cov[:, j] = s.p, out.p, out.cov
            tr.coupled_true[:, j], tr.coupled_est[:, j] = s.coupled, out.coupled
            tr.command[:, j], tr.goal[:, j] = cmd, goal_y
    tr.slips = sim.state.slips.copy()
    return tr
