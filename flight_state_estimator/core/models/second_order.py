"""The pressure altitude's second-order terms (a Gaussian second-order filter's h row).

The measured pressure altitude is h + bias_h + c * alpha * V^2 / (2 G_STATIC) with
c = static_alpha, alpha = atan2(w, u), V^2 = u^2 + v^2 + w^2: linear in h and bias_h,
a product of unknowns in (u, v, w, c). A first-order update takes the product's other
factor as known (about c = 0 the Jacobian says h does not depend on alpha). A Gaussian
second-order filter adds, for a scalar measurement with Hessian M over the prior N(z, P),

    E[y] - y(z) = 1/2 tr(M P),       Var[y] - H P H^T = 1/2 tr(M P M P)

(exact for a quadratic measurement; the cross-covariance P H^T is unchanged, the third
moments of a Gaussian being zero). :func:`h_hessian` is M over (u, v, w, c), analytic.

Not in the filters' update (it did not meet the real-data requirement on its own:
docs/design/background_relinearization.md); eval/attas_swap_diagnosis.py replays with it.
"""

from __future__ import annotations

import math

import numpy as np

from ..names import G_STATIC, STATIC_ALPHA0

__all__ = ["H_HESSIAN_INDEX", "h_hessian", "h_second_order"]

H_HESSIAN_INDEX = np.array([0, 1, 2, STATIC_ALPHA0], dtype=np.intp)
"""The elements of z the h row's Hessian involves: u, v, w, static_alpha."""


def h_hessian(z: np.ndarray, static_only: bool = False) -> np.ndarray:
    """d^2 (measured h) / dz_i dz_j (4, 4) over H_HESSIAN_INDEX (u, v, w, static_alpha), at z.

    ``static_only``: only the product's alpha-static_alpha cross terms, V^2 held at z's
    (k d alpha / d(u, w) in the static_alpha row and column; the reduced form)."""
    u, v, w = float(z[0]), float(z[1]), float(z[2])
    c = float(z[STATIC_ALPHA0])
    uw2 = u * u + w * w
    a = math.atan2(w, u)
    k = (uw2 + v * v) / (2.0 * G_STATIC)
    ga = np.array([-w / uw2, 0.0, u / uw2])  # d alpha / d(u, v, w)
    M = np.zeros((4, 4))
    if static_only:
        M[:3, 3] = M[3, :3] = k * ga
        return M
    d = uw2 * uw2
    Ha = np.array([[2.0 * u * w / d, 0.0, (w * w - u * u) / d],
                   [0.0, 0.0, 0.0],
                   [(w * w - u * u) / d, 0.0, -2.0 * u * w / d]])
    gk = np.array([u, v, w]) / G_STATIC  # d k / d(u, v, w); d^2 k = I / G_STATIC
    gg = k * ga + a * gk  # d (alpha k) / d(u, v, w)
    Hg = k * Ha + np.outer(ga, gk) + np.outer(gk, ga) + (a / G_STATIC) * np.eye(3)
    M[:3, :3] = c * Hg
    M[:3, 3] = M[3, :3] = gg
    return M


def h_second_order(z: np.ndarray, P: np.ndarray, static_only: bool = False
                   ) -> tuple[float, float]:
    """(mean offset 1/2 tr(M P) (m), variance 1/2 tr(M P M P) (m^2)) of the h measurement
    over N(z, P) (P the full covariance, n x n)."""
    M = h_hessian(z, static_only)
    idx = H_HESSIAN_INDEX
    Ps = P[np.ix_(idx, idx)]
    MP = M @ Ps
    return 0.5 * float(np.trace(MP)), 0.5 * float(np.sum(MP * MP.T))
