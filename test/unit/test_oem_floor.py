"""The output-error fit's covariance: the coloured-residual one floored at Cramer-Rao in
every direction (core/oem.floored_covariance)."""

from __future__ import annotations

import numpy as np

from flight_state_estimator.core.oem import floored_covariance


def _spd(rng: np.random.Generator, n: int, scales: np.ndarray) -> np.ndarray:
    A = rng.normal(size=(n, n))
    Q, _ = np.linalg.qr(A)
    return (Q * scales) @ Q.T


def _min_eig(M: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())


def test_floor_is_above_both_in_every_direction():
    rng = np.random.default_rng(3)
    n = 8
    d = np.diag(10.0 ** rng.uniform(-5, 1, n))  # badly scaled, as sigmas in mixed units
    cr = d @ _spd(rng, n, rng.uniform(0.5, 2.0, n)) @ d
    col = d @ _spd(rng, n, np.r_[0.01, 0.05, rng.uniform(0.5, 3.0, n - 2)]) @ d
    out = floored_covariance(col, cr)
    w = 1.0 / np.sqrt(np.diag(cr))
    scaled = lambda M: M * np.outer(w, w)  # noqa: E731
    assert _min_eig(scaled(out - cr)) > -1e-9
    assert _min_eig(scaled(out - col)) > -1e-9
    np.testing.assert_allclose(out, out.T)
    # negative control: the diagonal floor alone leaves a direction below Cramer-Rao
    k = np.maximum(1.0, np.sqrt(np.diag(cr) / np.diag(col)))
    assert _min_eig(scaled(col * np.outer(k, k) - cr)) < -0.1


def test_floor_keeps_a_coloured_bound_above_cramer_rao_and_cramer_rao_above_it():
    rng = np.random.default_rng(4)
    cr = _spd(rng, 5, rng.uniform(0.5, 2.0, 5))
    np.testing.assert_allclose(floored_covariance(3.0 * cr, cr), 3.0 * cr, rtol=1e-10)
    np.testing.assert_allclose(floored_covariance(0.5 * cr, cr), cr, rtol=1e-10)
