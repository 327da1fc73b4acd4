"""Named scenarios: what the magnet is told to do, and when (pure, shared live and offline).

A scenario is a schedule: at time t it gives either an open-loop velocity command (rad/s) or a
closed-loop goal p_y (m), and it has a duration. ``umd_graph`` plays it into the live graph; the
offline pipeline plays it into the batched cores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from msg_defs.errors import ParameterError

__all__ = ['Scenario', 'SCENARIOS', 'get_scenario', 'triangle_command']


def triangle_command(t: float, omega: float, flips: tuple[float, float] = (8.0, 24.0)) -> float:
    """The thesis's Fig. 7 drive: +omega, sign flipped at 8 s and back at 24 s."""
    return -omega if flips[0] <= t < flips[1] else omega


@dataclass(frozen=True)
class Scenario:
    """Open-loop triangle for ``open_loop`` s, then closed loop to ``goal_offset`` from start.

    ``start`` is where the roller truly is (the simulator's); ``belief_start`` is what the
    localizer is told, the centre of its prior (``umd_initial_position``; None: the truth,
    which no scenario should claim to know).
    """

    name: str
    gap: float = 0.12
    start: float = 0.0
    belief_start: float | None = None
    #: the believed gap minus the true gap (m): the localizer and the controller are told
    #: gap + this; the simulator has the true gap
    belief_gap_error: float = 0.0
    omega_hz: float = 2.0
    open_loop: float = 32.0
    flips: tuple[float, float] = (8.0, 24.0)
    goal_offset: float = 0.02
    hold: float = 23.0
    description: str = ''
    #: parameters of every node (the ``/**`` block)
    params: dict[str, float] = field(default_factory=dict)
    #: parameters of one node, by node name (the simulator's stage, the controller's kind)
    node_params: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def prior_centre(self) -> float:
        return self.start if self.belief_start is None else self.belief_start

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
    # The true starts lie between the acquisition bank's hypotheses (10 mm apart about the
    # prior's centre), so no hypothesis starts at the truth; the gap is "measured" 1-1.5 mm off.
    Scenario('default', start=0.035, belief_start=0.0, belief_gap_error=0.0015,
             description='the roller 35 mm from where the localizer is told (its prior is '
             '+-80 mm), the gap believed 1.5 mm too large; thesis Fig. 7 triangle at 120 mm, '
             '2 Hz, for 32 s; then closed loop to a goal 20 mm further, held'),
    Scenario('short', start=0.025, belief_start=0.0, belief_gap_error=-0.001, open_loop=8.0,
             flips=(2.0, 6.0), hold=17.0,
             description='the roller 25 mm off the prior centre, the gap believed 1 mm too '
             'small; 8 s triangle (flips at 2 s and 6 s), then closed loop to +20 mm from it; '
             'the graph tests use it'),
    Scenario('search', start=-0.045, belief_start=0.0, belief_gap_error=0.001, open_loop=0.0,
             goal_offset=0.06, hold=30.0,
             description='no open loop: a goal at once, the roller 45 mm off the prior centre, '
             'the gap believed 1 mm too large; the controller searches until the localizer has '
             'acquired, then drives to p_y = +15 mm'),
    Scenario('follow', gap=0.15, start=-0.15, belief_start=-0.14, belief_gap_error=0.001,
             open_loop=0.0, goal_offset=0.3, hold=90.0,
             node_params={'rpm_sim': {'stage': 'y', 'stage_start': -0.15},
                          'umd_localizer': {'ekf.tube_half_length': 0.5,
                                            'acquire.initial_position_sigma': 0.02},
                          'umd_controller': {'controller': 'follow'}},
             description='the magnet rides a simulated stage (in the simulator) along a 1 m '
             'tube, at a 150 mm gap; the roller at -150 mm in world, the localizer told a prior '
             'centred 10 mm off (sigma 20 mm) and a gap 1 mm too large; the follow controller '
             'moves the roller 0.3 m, to +150 mm, twice a fixed magnet\'s reach, and holds'),
    Scenario('triangle', start=0.015, belief_start=0.0, belief_gap_error=0.0015, hold=0.0,
             description='open-loop triangle only (thesis Fig. 7), the roller 15 mm off the '
             'prior centre, the gap believed 1.5 mm too large'),
)}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        msg = f'unknown scenario {name!r}; known: {sorted(SCENARIOS)}'
        raise ParameterError(msg)
    return SCENARIOS[name]
