"""The ``follow`` controller: the magnet rides a stage and follows the roller (pure numpy).

A fixed magnet can only drive the roller within about +-15 cm: the step-out frequency falls with
the cube of the distance. Carried by a stage that keeps it near above the roller, the magnet
keeps the distance at about the gap, where the step-out frequency is highest, for the whole
length of the tube. Per control step and cell, with s the magnet's position in ``world``
(``rpm/pose``) and p the estimate relative to the magnet (``umd/pose_estimate``):

* **Spin.** The roller's world position is y = p_y + s_y and the goal g is in world. The spin
  is the ``safe`` controller's (:mod:`umd_controller.safe`) on the relative goal g - s, so its
  error is g - y, its speed the time-optimal approach law, and its step-out limit the one at the
  pessimistic *relative* distance, |p| + k_sigma sigma. Its look-ahead along the path is off:
  the magnet comes along, so the distance ahead stays about the gap.
* **Live timing.** y uses s at the estimate's stamp, and the stage's s_y below is its present
  position (the newest pose, or s at the stamp when the poses are the later ones): an estimate
  arrives after its sample, and the stage moves meanwhile (``magnet_now`` in :meth:`update`).
* **Stage.** v_s = a Omega + ``stage_gain`` (h - s_y) + dh/dt, with the hold point
  h = y + ``follow_offset`` + ``follow_dither`` sin(2 pi t / ``follow_dither_period``): the
  roller's believed speed as a feedforward, plus a proportional pull toward the hold point.
  The swing matters: with the magnet always straight above, the bearing of the roller never
  changes during a one-way move, and the torque cannot tell a bearing error from a lag error
  (the lag flips only when the spin reverses); a known swing of the magnet is a known baseline
  that separates them (the thesis moves its magnet for the same reason, Fig. 5). Clipped to
  ``stage_speed_limit`` and never pushing past ``stage_travel`` (the magnet is never commanded
  past its travel, so the controller does not push against a limit; the roller may still roll a
  little beyond, below the step-out limit).
* **Stop.** A stepped-out or invalid estimate stops the stage and ramps the spin to zero (the
  ``safe`` rule); a stale ``rpm/pose`` is the node's rule (:mod:`umd_controller.stream`).

Goals are refused beyond the stage's travel (:meth:`FollowController.workspace`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_defs.errors import ParameterError
from msg_defs.params import (ParamSpec, PhysicalParams, check_fields, known_fields, param,
                             specs_of)
from umd_controller.safe import SafeConfig, SafeController

__all__ = ['FollowConfig', 'FollowController', 'FOLLOW_SPECS', 'make_follow']

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FollowConfig:
    """Parameters of :class:`FollowController` beyond the spin's (``SafeConfig``)."""

    stage_gain: float = param(2.0, '1/s', 'follow: stage velocity per metre between the hold '
                              'point and the magnet', 0.0, 1e3)
    follow_offset: float = param(0.0, 'm', 'follow: hold the magnet this far along +y from the '
                                 'roller', -0.5, 0.5)
    follow_dither: float = param(0.02, 'm', 'follow: the hold point swings +- this along y (a '
                                 'known baseline that separates the bearing from the lag; 0: '
                                 'off)', 0.0, 0.5)
    follow_dither_period: float = param(8.0, 's', 'follow: period of that swing', 0.0, 1e4,
                                        lo_open=True)
    stage_speed_limit: float = param(0.05, 'm/s', "follow: the carrier's speed limit (commands "
                                     'are clipped to it)', 0.0, 10.0, lo_open=True)
    stage_travel: float = param(0.5, 'm', "follow: the carrier's travel about its home (world "
                                'origin); goals beyond it are refused', 0.0, 100.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> FollowConfig:
        return cls(**known_fields(cls, values))


#: the node's parameter declarations for 'follow' (beyond SAFE_SPECS)
FOLLOW_SPECS: tuple[ParamSpec, ...] = specs_of(FollowConfig)


class FollowController:
    """Spin and stage velocity for n cells; the stage command is :attr:`last_stage`."""

    name = 'follow'
    needs_magnet = True         #: the node passes the magnet's position (rpm/pose)

    def __init__(self, safe: SafeConfig, cfg: FollowConfig,
                 params: PhysicalParams | Sequence[PhysicalParams], n: int = 1) -> None:
        self.cfg = cfg
        self.n = n
        self.spin = SafeController(safe, params, n, look_ahead=False)
        self._a = self.spin._a
        self.reset()

    def reset(self) -> None:
        self.spin.reset()
        self.last_stage = np.zeros((self.n, 3))          #: m/s, the stage command in world
        self.last_world = np.zeros(self.n)                #: m, the roller's y in world
        self.last_at_travel = np.zeros(self.n, dtype=bool)
        self.t = 0.0                                      #: s, the swing's clock

    def workspace(self) -> float:
        """|goal_y| in world must not exceed this (m)."""
        return self.cfg.stage_travel

    def update(self, *, dt: float, p_est: ArrayLike, cov: ArrayLike, coupled: ArrayLike,
               goal: ArrayLike, magnet: ArrayLike | None = None,
               magnet_now: ArrayLike | None = None) -> Array:
        """One step: p (n, 3) relative to the magnet, goal (n, 3) and magnet (n, 3) in world
        -> Omega_des (n,); the stage command is left in :attr:`last_stage` (n, 3).

        ``magnet`` is where the magnet was at the estimate's stamp (it places the roller in
        world); ``magnet_now`` (default: the same) is where it is now, for the stage's pull
        toward the hold point. Live, the estimate arrives after its sample, and the stage has
        moved meanwhile: adding the newest pose to an old relative estimate would misplace the
        roller by the stage's travel over the latency, and the spin and the stage would chase
        that error."""
        c, n = self.cfg, self.n
        s = self._magnet(magnet)
        s_now = s if magnet_now is None else self._magnet(magnet_now)
        p = np.asarray(p_est, dtype=float).reshape(n, 3)
        g = np.asarray(goal, dtype=float).reshape(n, 3)
        u = self.spin.update(dt=dt, p_est=p, cov=cov, coupled=coupled, goal=g - s)
        y = p[:, 1] + s[:, 1]
        lim = c.stage_travel
        self.t += dt
        ph = 2.0 * math.pi / c.follow_dither_period
        swing = c.follow_dither * math.sin(ph * self.t)
        target = np.clip(y + c.follow_offset + swing, -lim, lim)
        v = (self._a * u + c.stage_gain * (target - s_now[:, 1])
             + c.follow_dither * ph * math.cos(ph * self.t))
        v = np.clip(v, -c.stage_speed_limit, c.stage_speed_limit)
        at_hi, at_lo = s_now[:, 1] >= lim, s_now[:, 1] <= -lim
        v = np.where((at_hi & (v > 0.0)) | (at_lo & (v < 0.0)), 0.0, v)
        stopped = self.spin.last_state >= 4                    # stepped out or invalid
        v = np.where(stopped | ~np.isfinite(v), 0.0, v)
        self.last_stage = np.zeros((n, 3))
        self.last_stage[:, 1] = v
        self.last_world = np.where(np.isfinite(y), y, self.last_world)
        self.last_at_travel = at_hi | at_lo
        return u

    def _magnet(self, magnet: ArrayLike | None) -> Array:
        s = (np.zeros((self.n, 3)) if magnet is None
             else np.broadcast_to(np.asarray(magnet, dtype=float), (self.n, 3)).copy())
        if not np.isfinite(s).all():
            msg = 'follow: the magnet position is not finite'
            raise ParameterError(msg)
        return s

    def diagnostics(self, i: int = 0) -> dict[str, str]:
        return {**self.spin.diagnostics(i),
                'stage_command_m_s': f'{self.last_stage[i, 1]:.5f}',
                'roller_world_y_m': f'{self.last_world[i]:.5f}',
                'stage_at_travel': str(bool(self.last_at_travel[i]))}


def make_follow(n: int = 1, **cfg: Any) -> FollowController:
    """Build the follow controller from flat keyword parameters (``params=`` the belief)."""
    params = cfg.pop('params', None)
    if params is None:
        params = PhysicalParams.from_mapping(cfg)
    return FollowController(SafeConfig.from_mapping(cfg), FollowConfig.from_mapping(cfg),
                            params, n)
