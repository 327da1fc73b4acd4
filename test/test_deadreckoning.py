"""Dead reckoning, the baseline: p0 + a * (theta - theta0) from the angle alone, its variance
growing with the distance rolled; run on the simulator it tracks the truth as well as the slip
factor is right."""
from __future__ import annotations

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator
from umd_localizer.registry import ESTIMATORS, make_estimator

pytestmark = pytest.mark.unit


def test_registered_and_follows_the_angle() -> None:
    assert 'deadreckoning' in ESTIMATORS
    est = make_estimator('deadreckoning', PhysicalParams(umd_initial_position=0.01), 1)
    a = PhysicalParams().slip_factor
    th = np.concatenate([np.linspace(0, 20, 50), np.linspace(20, 5, 30)])
    outs = [est.update([t], [0.0], [np.nan]) for t in th]
    p = np.array([o.p[0, 1] for o in outs])
    var = np.array([o.cov[0, 1, 1] for o in outs])
    np.testing.assert_allclose(p, 0.01 + a * th, rtol=0, atol=1e-15)
    assert np.all(np.diff(var) >= 0) and var[-1] > var[49]      # back and forth both count
    np.testing.assert_allclose(var[-1], 1e-6 + (0.05 * a * 35.0) ** 2, rtol=1e-9)


@pytest.mark.parametrize('slip_error', [0.0, 0.08])
def test_known_start_on_the_simulator_its_error_is_the_slip_error(slip_error: float) -> None:
    truth = PhysicalParams(gap=0.12)
    belief = truth.replace(slip_factor=truth.slip_factor * (1 + slip_error))
    sim = Simulator(truth, SimOptions(seed=1))
    est = make_estimator('deadreckoning', belief, 1)
    h = sim.h
    err, y = [], []
    for k in range(int(10.0 / h)):          # one way at 2 Hz: about 22 mm
        s = sim.step(4 * np.pi)
        o = est.update(s.theta, s.omega, [0.0])
        err.append(o.p[0, 1] - s.p[0, 1])
        y.append(s.p[0, 1])
    err = np.abs(np.array(err))
    travel = abs(y[-1] - y[0])
    assert travel > 0.015
    if slip_error == 0.0:
        assert err.max() < 0.03 * travel   # the slip relation's own ~1 % residual
    else:
        assert err.max() > 0.06 * travel   # an 8 % slip error shows as a drift
