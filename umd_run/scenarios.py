"""Named scenarios: what the magnet is told to do, and when (pure, shared live and offline).

A scenario is a schedule: at time t it gives either an open-loop velocity command (rad/s) or a
closed-loop goal p_y (m), and it has a duration. ``umd_graph`` plays it into the live graph; the
offline pipeline plays it into the batched cores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from msg_defs.errors import ParameterError

__all__ = ['Scenario', 'SCENARIOS', 'get_scenario', 'triangle_command']


def triangle_command(t: float, omega: float, flips: tuple[float, float] = (8.0, 24.0)) -> float:
    """The thesis's Fig. 7 drive: +omega, sign flipped at 8 s and back at 24 s."""
    return -omega if flips[0] <= t < flips[1] else omega


@dataclass(frozen=True)
class Scenario:
    """Open-loop triangle for ``open_loop`` s, then closed loop to ``goal_offset`` from start."""

    name: str
    gap: float = 0.12
    start: float = 0.0
    omega_hz: float = 2.0
    open_loop: float = 32.0
    flips: tuple[float, float] = (8.0, 24.0)
    goal_offset: float = 0.02
    hold: float = 23.0
    description: str = ''
    params: dict[str, float] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return self.open_loop + self.hold

    @property
    def goal(self) -> float | None:
        return None if self.hold <= 0 else self.start + self.goal_offset

    def command(self, t: float) -> float | None:
        """Open-loop Omega_des at t (rad/s), or None once the closed loop has taken over."""
        if t < self.open_loop:
            return triangle_command(t, 2.0 * math.pi * self.omega_hz, self.flips)
        return None


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario('default', description='thesis Fig. 7 triangle at 120 mm, 2 Hz, for 32 s; then '
             'closed loop to a goal 20 mm away, held'),
    Scenario('short', open_loop=8.0, flips=(2.0, 6.0), hold=17.0,
             description='8 s triangle (flips at 2 s and 6 s), then closed loop to +20 mm; the '
             'graph tests use it'),
    Scenario('triangle', hold=0.0, description='open-loop triangle only (thesis Fig. 7)'),
)}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        msg = f'unknown scenario {name!r}; known: {sorted(SCENARIOS)}'
        raise ParameterError(msg)
    return SCENARIOS[name]
