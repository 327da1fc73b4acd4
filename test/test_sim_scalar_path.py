"""The plain-float fast path of the simulator (one live cell) equals the vectorised path."""
from __future__ import annotations

import numpy as np
import pytest

from msg_defs.params import PhysicalParams
from rpm_sim.model import SimOptions, Simulator

pytestmark = pytest.mark.unit

FIELDS = ('theta', 'omega', 'current', 'effort', 'p', 'psi', 't_dis', 't_mag', 't_umd',
          'force', 'coupled', 'slips', 'theta_true', 'omega_true')


@pytest.mark.parametrize('opts', [
    SimOptions(),
    SimOptions(roller_model='inertial', cogging_torque=1e-5, seed=3),
    SimOptions(umd_held=True),
    SimOptions(sim_coulomb_friction=2e-3, sim_coulomb_asymmetry=3e-4, stribeck_torque=5e-4,
               sim_cogging_harmonics=(1e-4, -2e-4, 3e-4, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                      5e-4, 2e-4),
               ripple_harmonics=(0.0, 0.0, 0.01, -0.005), seed=5),
])
def test_scalar_path_equals_vector_path(opts: SimOptions) -> None:
    prm = PhysicalParams(umd_initial_position=0.01, gap=0.1)
    fast = Simulator(prm, opts)
    ref = Simulator(prm, opts)
    ref._scalar_ok = False
    for k in range(1500):
        w = 12.0 if k < 700 else -25.0
        a, b = fast.step(w), ref.step(w)
        for f in FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(a, f), float),
                                       np.asarray(getattr(b, f), float), rtol=1e-12,
                                       atol=1e-15, err_msg=f'{f} at sample {k}')
    assert fast.state.slips[0] == ref.state.slips[0]


def test_magnet_path_scalar_equals_vector() -> None:
    prm = PhysicalParams(gap=0.1)
    path = lambda t: np.array([[0.0, 0.0, -0.01 * t]])  # noqa: E731
    opts = SimOptions(umd_held=True)
    fast = Simulator(prm, opts, magnet_path=path)
    ref = Simulator(prm, opts, magnet_path=path)
    ref._scalar_ok = False
    for _ in range(500):
        a, b = fast.step(6.0), ref.step(6.0)
    np.testing.assert_allclose(a.t_dis, b.t_dis, rtol=1e-12)
    np.testing.assert_allclose(a.p, b.p, rtol=1e-12)
    assert a.p[0, 2] > -0.1   # the magnet came down: the gap closed
