"""umd_physics: the physics the simulator, the estimators and the controllers share.

The bottom floor of the house: point-dipole magnetics (:mod:`umd_physics.dipole`), near-wall
drag (:mod:`umd_physics.drag`), the step-out limit (:mod:`umd_physics.stepout`), the
observer's Q-filter (:mod:`umd_physics.qfilter`) and the motor's friction and cogging
(:mod:`umd_physics.friction`). Pure numpy; it imports nothing of the project
but the contract's parameters and errors (:mod:`msg_defs`).
"""
from __future__ import annotations

__all__ = ['dipole', 'drag', 'friction', 'qfilter', 'stepout']
