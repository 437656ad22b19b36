"""Jazwinski's augmented EKF (the baseline, filter = "ekf").

z = [x; b] with b modelled as constant (or a random walk through Gamma's b rows).
Predict: z = f(z, u), P = A P A^T + Gamma diag(q) Gamma^T.
Update: standard EKF, K = P H^T S^-1 (solve), Joseph form, P symmetrized.
"""

from __future__ import annotations

import numpy as np

from .base import CovarianceFilter, sandwich

__all__ = ["AugmentedEKF"]


class AugmentedEKF(CovarianceFilter):
    """Augmented-state extended Kalman filter."""

    name = "ekf"

    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray
    ) -> bool:
        P, sym = sandwich(A, self._P, Gamma, q)  # A P A^T + Gamma diag(q) Gamma^T
        return self._commit(z_next, P, sym)
