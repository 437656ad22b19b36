"""The aircraft model with its compiled fast paths (models/_jit.py): the fused EKF time
update and the one-call innovation. The estimator uses these when core/jit.py enables
numba; the plain models in aircraft.py are the references they are tested against."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..names import OUTPUT_BIAS0, STATIC_ALPHA0, VANE_SCALE0
from . import _jit
from .aircraft import ALTITUDE_SCALE_TIME, AircraftModel, AircraftOutputs

_NO_REFERENCE = np.zeros(0)
"""innovation_update_kernel's x_ref for H at z itself."""


class CompiledAircraftModel(AircraftModel):
    """The aircraft model plus its fused compiled EKF time update (``propagate_covariance``,
    used by filters that support it: propagate() and P = A P A^T + Gamma diag(q) Gamma^T
    in one call, models/_jit.py), and bias_h's walk of each step compiled too."""

    def _altitude_walk_compiled(self, z: np.ndarray) -> None:
        """AircraftModel._altitude_walk (the reference) in one compiled call."""
        k = self._alt_slot
        if k >= 0:
            _jit.altitude_walk_kernel(z, self._rw_var, self._rw_base_var, k,
                                      self.altitude_scale_sigma, ALTITUDE_SCALE_TIME)

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray,
                             t: float | None = None, reference: Any = None) -> bool:
        """z, P <- the time update over dt, in place; False (untouched) if refused.
        ``reference`` (a LaggedJacobianOutputs, or None): stepped over dt from z first; a
        compiled one in the same compiled call."""
        if reference is not None:
            if not reference.use_jit:
                reference.advance(z, u, dt)
            else:
                x_ref = reference.begin_step(z, dt)
                return bool(_jit.lagged_propagate_covariance_kernel(
                    x_ref, z, P, u, dt, self.g, self.input_var, self._pn_idx, self._pn_var,
                    self._rw_idx, self._rw_var, self._rw_base_var, self._alt_slot,
                    self.altitude_scale_sigma, ALTITUDE_SCALE_TIME, fixed, fixed_value))
        self._altitude_walk_compiled(z)
        return bool(_jit.propagate_covariance_kernel(
            z, P, u, dt, self.g, self.input_var, self._pn_idx, self._pn_var, self._rw_idx,
            self._rw_var, fixed, fixed_value))

    def linearized_propagate_covariance(self, z: np.ndarray, z_ref: np.ndarray, P: np.ndarray,
                                        u: np.ndarray, dt: float, fixed: np.ndarray,
                                        fixed_value: np.ndarray) -> bool:
        """The same linearized about z_ref (reference.LinearizedProcess), in place."""
        self._altitude_walk_compiled(z_ref)
        return bool(_jit.linearized_propagate_covariance_kernel(
            z, z_ref, P, u, dt, self.g, self.input_var, self._pn_idx, self._pn_var,
            self._rw_idx, self._rw_var, fixed, fixed_value))


class CompiledAircraftOutputs(AircraftOutputs):
    """The aircraft outputs plus ``innovation`` (predict and residual in one compiled call,
    models/_jit.py), which Filter.update uses when present."""

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y - y_pred with angles wrapped, H) for channel indices into OUTPUT_NAMES."""
        return _jit.innovation_kernel(z, y, channels, OUTPUT_BIAS0, VANE_SCALE0,
                                    STATIC_ALPHA0)

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """innovation() and the covariance filters' compiled update in one compiled call
        (filters/base.py's MeasurementModel): (status, nis, nu, S, accepted)."""
        return _jit.innovation_update_kernel(z, _NO_REFERENCE, y, channels, OUTPUT_BIAS0,
                                             VANE_SCALE0, STATIC_ALPHA0, P, R, float(gate),
                                             fixed, fixed_value)
