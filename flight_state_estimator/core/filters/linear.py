"""A linear process and measurement model: z_next = A z + B u, y = H z.

The filters are generic; these run them on a linear system (the tests compare the filters
with each other and with the Kalman filter's exact answer there, the benchmarks time them).
"""

from __future__ import annotations

import numpy as np

from .base import MeasurementModelBase, ProcessModelBase


class LinearProcess(ProcessModelBase):
    """z_next = A z + B u with constant A, Gamma, q (the noise variances)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, Gamma: np.ndarray, q: np.ndarray) -> None:
        self.A, self.B, self.Gamma, self.q = A, B, Gamma, q

    def propagate(self, z: np.ndarray, u: np.ndarray, dt: float, t: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.A @ z + self.B @ u, self.A, self.Gamma, self.q


class LinearMeasurement(MeasurementModelBase):
    """y = H z, the rows of H selected by channel."""

    def __init__(self, H: np.ndarray) -> None:
        self.H = H

    def predict(self, z: np.ndarray, channels: np.ndarray,
                t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        H = self.H[channels]
        return H @ z, H

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        return y - y_pred
