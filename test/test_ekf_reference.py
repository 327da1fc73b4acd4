"""The EKF's predict and update steps against filterpy's textbook Kalman filter (an independent
implementation): one block's P = F P F^T + Q, and one measurement update in Joseph form."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from msg_defs.params import PhysicalParams
from umd_localizer.ekf import EkfLocalizer

pytestmark = pytest.mark.unit
import filterpy.kalman as filterpy_kf  # noqa: E402  (requirements-dev.txt)


def _running_filter(blocks: int = 40) -> EkfLocalizer:
    """An EKF some blocks into a spin, so P is full and the state is not the prior."""
    est = EkfLocalizer([PhysicalParams(gap=0.12)])
    w = 4 * math.pi
    for k in range(blocks * est.block + 3):
        th = w * k / 500.0
        est.update([th], [w], [1e-3 * math.sin(2 * th + 0.4) + 3e-5])
    return est


def test_predict_is_f_p_ft_plus_q() -> None:
    est = _running_filter()
    p0 = est.P[0].copy()
    est.predict()
    kf = filterpy_kf.KalmanFilter(dim_x=p0.shape[0], dim_z=1)
    kf.P, kf.F, kf.Q = p0, est.F[0], np.diag(est.Q[0])
    kf.predict()
    assert_allclose(est.P[0], kf.P, rtol=1e-12, atol=1e-30)
    assert not np.allclose(p0, est.P[0])          # the step did something


def test_update_is_the_joseph_form_kalman_update() -> None:
    est = _running_filter()
    rng = np.random.default_rng(3)
    D = est.x.shape[1]
    H = np.zeros((1, D))
    H[0, rng.choice(D, 3, replace=False)] = rng.normal(size=3)
    R = np.array([2e-9])
    z = float(H[0] @ est.x[0]) + 3e-5
    x0, p0 = est.x[0].copy(), est.P[0].copy()
    pht = np.einsum('nij,nj->ni', est.P, H)
    s = np.einsum('ni,ni->n', H, pht) + R
    est.kf_update(np.array([z - H[0] @ x0]), H, R, np.array([True]), pht=pht, s=s)
    kf = filterpy_kf.KalmanFilter(dim_x=D, dim_z=1)
    kf.x, kf.P = x0.copy(), p0.copy()
    kf.update(np.array([z]), R=R.reshape(1, 1), H=H)
    assert_allclose(est.x[0], kf.x.reshape(-1), rtol=1e-9, atol=1e-15)
    assert_allclose(est.P[0], kf.P, rtol=1e-7, atol=1e-22)
    assert_allclose(est.K[0], kf.K.reshape(-1), rtol=1e-9, atol=1e-15)
    assert_allclose(est.y[0], kf.y.reshape(-1)[0], rtol=1e-12)
    # a masked cell is left alone
    x1, p1 = est.x[0].copy(), est.P[0].copy()
    est.kf_update(np.array([1.0]), H, R, np.array([False]), pht=pht, s=s)
    assert np.array_equal(est.x[0], x1) and np.array_equal(est.P[0], p1)
