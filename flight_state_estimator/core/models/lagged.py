"""Measurement Jacobians at a lagged reference state (the default linearization point).

Why: a textbook EKF evaluates H at the running estimate. The estimate carries the
recent measurement noise, and so does the innovation, so the gain K(z_hat) and the
innovation nu are correlated and E[K nu] != 0: a bias of second order in the noise.
In the flight model it comes from alpha and beta (H of alpha = atan(w/u) depends on
the noisy w_hat, u_hat) and drives the trim-unobservable combination of u and bias_V
(with the gyro scale factors) at a steady rate while the sigmas stay: on a 900 s
flight with a 12 min trim, bias_V moved -0.22 m/s (-1.45 sigma) with the noise and
+0.0003 m/s without it (docs/linearization.md).

The fix: H is evaluated at a reference state that does not contain the last few
seconds of measurement noise: the estimate at the last reset, propagated open loop
with the IMU (corrected with the current instrument-error estimates), reset to the
estimate every ``interval`` seconds (the ``jacobian_reset_interval`` parameter;
0 = H at the running estimate). The residual is still taken at the estimate, so
only the slope changes, by the few seconds of IMU integration since the reset.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import jit
from ..names import N_STATE, OUTPUT_BIAS0, STATIC_ALPHA0, VANE_SCALE0
from . import _jit
from .aircraft import _rk4_scalar

__all__ = ["LaggedJacobianOutputs"]



class LaggedJacobianOutputs:
    """Wraps an outputs model: values at z, Jacobian state columns at the reference.

    ``advance(z, u, dt)`` must be called before every time update with the estimate
    z at the start of the step (the estimator does it); without a reference yet the
    Jacobian is the wrapped model's at z.
    """

    def __init__(self, outputs: Any, g: float, interval: float) -> None:
        if not interval > 0.0:
            raise ValueError(f"reset interval must be > 0 s, got {interval}")
        self.base = outputs
        self.g = float(g)
        self.interval = float(interval)
        self.x_ref: np.ndarray | None = None
        self.age = 0.0
        self.use_jit = jit.enabled() and bool(outputs.use_jit)

    def state(self) -> tuple[np.ndarray | None, float]:
        """A copy of what evolves (for the estimator's checkpoints)."""
        return (None if self.x_ref is None else self.x_ref.copy(), self.age)

    def set_state(self, state: tuple[np.ndarray | None, float] | None) -> None:
        """Return to a :meth:`state` (None: no reference yet)."""
        x, age = (None, 0.0) if state is None else state
        self.x_ref = None if x is None else np.array(x, dtype=float)
        self.age = float(age)

    def advance(self, z: np.ndarray, u: np.ndarray, dt: float) -> None:
        """Step the reference over dt with IMU u; reset it to z[:6] first when due."""
        if self.x_ref is None or self.age >= self.interval:
            self.x_ref = np.array(z[:N_STATE], dtype=float)
            self.age = 0.0
        if self.use_jit:
            _jit.reference_step_kernel(self.x_ref, z, u, float(dt), self.g)
        else:
            bias = z[N_STATE : N_STATE + 6]
            scale = z[N_STATE + 6 : N_STATE + 12]
            a = (np.asarray(u, float) - bias) / (1.0 + scale)
            self.x_ref = np.array(_rk4_scalar(self.x_ref, a, self.g, float(dt))[0])
        self.age += dt

    def begin_step(self, z: np.ndarray, dt: float) -> np.ndarray:
        """advance()'s bookkeeping without the step: the reference (reset to z[:6] first
        when due) that the caller then steps over dt in place with the compiled
        reference step (CompiledAircraftModel's fused IMU step)."""
        if self.x_ref is None or self.age >= self.interval:
            self.x_ref = np.array(z[:N_STATE], dtype=float)
            self.age = 0.0
        self.age += dt
        return self.x_ref

    def _z_ref(self, z: np.ndarray) -> np.ndarray:
        zr = np.array(z, dtype=float)
        zr[:N_STATE] = self.x_ref
        return zr

    def predict(self, z: np.ndarray, channels: np.ndarray,
                t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y_pred at z, H with its state columns at the reference; the reference is
        advance()'s, ``t`` unused)."""
        y, H = self.base.predict(z, channels)
        if self.x_ref is not None:
            _, H = self.base.predict(self._z_ref(z), channels)
        return y, H

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        """The wrapped model's residual (angles wrapped)."""
        return self.base.residual(y, y_pred, channels)

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(residual at z, H with its state columns at the reference)."""
        if self.x_ref is None:  # no reference yet: exactly the wrapped model
            return self.base.innovation(z, y, channels)
        if self.use_jit:
            return _jit.lagged_innovation_kernel(
                z, self.x_ref, np.asarray(y, float), np.asarray(channels, np.int64),
                OUTPUT_BIAS0, VANE_SCALE0, STATIC_ALPHA0)
        y_pred, H = self.predict(z, channels)
        return self.base.residual(y, y_pred, channels), H

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """innovation() and the covariance filters' compiled update in one compiled call
        (filters/base.py's MeasurementModel), or None without the compiled kernels."""
        if self.x_ref is None:  # no reference yet: exactly the wrapped model
            return self.base.innovation_update(z, P, y, channels, R, gate, fixed,
                                               fixed_value, t)
        if not self.use_jit:
            return None
        return _jit.innovation_update_kernel(z, self.x_ref, y, channels, OUTPUT_BIAS0,
                                             VANE_SCALE0, STATIC_ALPHA0, P, R, float(gate),
                                             fixed, fixed_value)
