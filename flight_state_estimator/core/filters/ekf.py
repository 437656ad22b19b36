"""Jazwinski's augmented EKF (the baseline, filter = "ekf").

z = [x; b] with b modelled as constant (or a random walk through Gamma's b rows).
Predict: z = f(z, u), P = A P A^T + Gamma diag(q) Gamma^T.
Update: standard EKF, K = P H^T S^-1 (solve), Joseph form, P symmetrized.
"""

from __future__ import annotations

import numpy as np

from . import _compiled
from .base import CovarianceFilter, sandwich

__all__ = ["AugmentedEKF"]


class AugmentedEKF(CovarianceFilter):
    """Augmented-state extended Kalman filter."""

    name = "ekf"
    _FUSED_TIME_UPDATE = True

    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray,
        t: float | None,
    ) -> bool:
        if _compiled.use_kernels():  # the same steps in one compiled call
            P, ok = _compiled.cov_predict(A, self._P, Gamma, q, z_next, self._fixed)
            if ok:
                self._z, self._P = z_next, P
            return ok
        P, sym = sandwich(A, self._P, Gamma, q)  # A P A^T + Gamma diag(q) Gamma^T
        return self._commit(z_next, P, sym)
