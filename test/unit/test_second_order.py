"""The h row's second-order terms (models/second_order.py): the analytic Hessian against
finite differences of the model's analytic Jacobian, the moments against sampling."""

import math

import numpy as np
import pytest

from flight_state_estimator.core.models.aircraft import AircraftOutputs
from flight_state_estimator.core.models.second_order import (
    H_HESSIAN_INDEX,
    h_hessian,
    h_second_order,
)
from flight_state_estimator.core.names import CH_H, G_STATIC, N_AUG, OUTPUT_BIAS0, STATIC_ALPHA0

CH = np.array([CH_H])


def _point(rng: np.random.Generator) -> np.ndarray:
    z = np.zeros(N_AUG)
    z[:3] = (rng.uniform(40, 130), rng.uniform(-6, 6), rng.uniform(-8, 14))
    z[5] = rng.uniform(0, 5000)
    z[STATIC_ALPHA0] = rng.uniform(-0.4, 0.4)
    return z


def _h(z: np.ndarray) -> np.ndarray:
    """The measured h over samples z (N, n), the model's definition written out."""
    u, v, w = z[:, 0], z[:, 1], z[:, 2]
    return (z[:, 5] + z[:, OUTPUT_BIAS0 + CH_H] + z[:, STATIC_ALPHA0] * np.arctan2(w, u)
            * (u * u + v * v + w * w) / (2.0 * G_STATIC))


@pytest.mark.parametrize("seed", range(5))
def test_hessian_matches_finite_differences_of_the_jacobian(seed):
    rng = np.random.default_rng(seed)
    model = AircraftOutputs()
    z = _point(rng)
    M = h_hessian(z)
    fd = np.zeros((4, 4))
    for j, i in enumerate(H_HESSIAN_INDEX):
        e = 1e-5 * max(1.0, abs(z[i]))
        zp, zm = z.copy(), z.copy()
        zp[i] += e
        zm[i] -= e
        dH = model.predict_numpy(zp, CH)[1][0] - model.predict_numpy(zm, CH)[1][0]
        fd[:, j] = dH[H_HESSIAN_INDEX] / (2.0 * e)
    np.testing.assert_allclose(M, fd, rtol=1e-6, atol=1e-8 * np.abs(M).max())
    np.testing.assert_array_equal(M, M.T)
    assert M[3, 3] == 0.0  # linear in static_alpha


def test_static_only_is_the_cross_term_of_alpha_and_static_alpha():
    z = _point(np.random.default_rng(7))
    M = h_hessian(z, static_only=True)
    k = float(z[:3] @ z[:3]) / (2.0 * G_STATIC)
    uw2 = z[0] ** 2 + z[2] ** 2
    np.testing.assert_allclose(M[3, :3], k * np.array([-z[2] / uw2, 0.0, z[0] / uw2]))
    assert not M[:3, :3].any()


def test_moments_match_sampling():
    """Mean and variance beyond the first order, against 400 000 draws from N(z, P)."""
    rng = np.random.default_rng(3)
    z = np.zeros(N_AUG)
    z[:3], z[5], z[STATIC_ALPHA0] = (100.0, 2.0, 8.0), 1000.0, -0.2
    P = np.eye(N_AUG) * 1e-6
    P[:3, :3] = [[4.0, 0.2, 0.6], [0.2, 1.0, 0.0], [0.6, 0.0, 4.0]]
    P[STATIC_ALPHA0, STATIC_ALPHA0] = 0.04
    P[2, STATIC_ALPHA0] = P[STATIC_ALPHA0, 2] = 0.2
    y = _h(rng.multivariate_normal(z, P, size=400_000))
    y0 = float(_h(z[None])[0])
    H = AircraftOutputs().predict_numpy(z, CH)[1][0]
    mean, var = h_second_order(z, P)
    assert mean == pytest.approx(y.mean() - y0, rel=0.05)
    assert var == pytest.approx(y.var() - H @ P @ H, rel=0.05)
    assert var > 0.0 and math.isfinite(mean)
