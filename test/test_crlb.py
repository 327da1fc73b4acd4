"""The 2-D bound on the gap against its closed form (umd_run.crlb).

Scaling the gap, p_y and the slip factor a by one factor k leaves every bearing as it was; the
2 Omega amplitude then scales as k^-3 (which only the prior on the torque's log scale ls tells
from a stronger coupling) and the lag's field strength too (the prior on the lag's log
constant lc). So along that direction the data say nothing, and the gap's relative bound is at
least (1/s_a^2 + 9/s_ls^2 + 9/s_lc^2)^-1/2, whatever the run's length. The numeric bound has
the other unknowns too, so it lies a little above.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from umd_controller.search import search_command
from umd_run.crlb import ekf_crlb_series
from umd_run.experiments.acquisition import belief_nuisance_sd

pytestmark = pytest.mark.physics


def _scale_floor(gap: float, sd: dict[str, float]) -> float:
    return gap / math.sqrt(1.0 / sd['sigma_a0'] ** 2 + 9.0 / sd['sigma_ls0'] ** 2
                           + 9.0 / sd['sigma_lc0'] ** 2)


@pytest.mark.parametrize('sd', [{'sigma_ls0': 0.15, 'sigma_lc0': 0.3,   # the filter's own
                                 'sigma_a0': 0.1},
                                belief_nuisance_sd(0.05)],               # the experiment's
                         ids=['filter priors', 'belief spread'])
def test_the_gap_bound_sits_on_the_scale_floor_and_does_not_shrink(sd: dict[str, float]) -> None:
    gap, w = 0.15, 2.0 * math.pi
    t, b = ekf_crlb_series(PhysicalParams(gap=gap), duration=20.0, mode='2d', causal=True,
                           command=lambda tt: float(search_command(tt, w, 2.0)),
                           sigma_p0=0.08 / math.sqrt(3.0), sigma_gap0=0.05 / math.sqrt(3.0),
                           **sd)
    floor = _scale_floor(gap, sd)
    at10 = float(b[np.searchsorted(t, 10.0), 1])
    assert floor <= at10 <= 1.15 * floor, (at10, floor)
    # ten more seconds of rolling leave it where it was (p_y's own bound keeps falling)
    assert b[-1, 1] > 0.97 * at10
    assert b[-1, 0] < 0.9 * b[np.searchsorted(t, 10.0), 0]
    # the prior on the gap itself hardly matters: it is more than 4 times wider
    assert floor < 0.25 * 0.05 / math.sqrt(3.0)
