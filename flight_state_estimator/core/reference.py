"""A reference trajectory and the models expanded to first order about it.

:class:`ReferenceTrajectory` holds z_ref(t) (the states of an earlier pass at its IMU
stamps); :class:`LinearizedProcess` and :class:`LinearizedOutputs` wrap a process and a
measurement model so that a filter run with them is a linearized Kalman filter about
z_ref: z_next = f(z_ref) + A(z_ref) (z - z_ref), y_pred = h(z_ref) + H(z_ref) (z - z_ref).
The estimator builds its models from these when it is given a reference (the offline
relinearized pass, relinearize.py, and the background one, background_relinearize.py,
both drivers above the estimator). :class:`Growing` is the growing (t, z) table both
record references in. Pure numpy, no estimator.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np

__all__ = ["Growing", "LinearizedOutputs", "LinearizedProcess", "ReferenceTrajectory"]


class ReferenceTrajectory:
    """Augmented states ``z`` (K, n) at increasing times ``t`` (K,) s, a value: the
    linearized models look the reference up at the time they are called with (``at``).
    """

    def __init__(self, t: np.ndarray, z: np.ndarray) -> None:
        t = np.asarray(t, dtype=float).reshape(-1)
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[0] != t.size or t.size == 0:
            raise ValueError(f"need t (K,) and z (K, n) with K >= 1, got {t.shape}, {z.shape}")
        if not (np.isfinite(t).all() and np.isfinite(z).all()):
            raise ValueError("the reference trajectory must be finite")
        if t.size > 1 and not (np.diff(t) > 0.0).all():
            raise ValueError("reference times must increase strictly")
        self.t = t
        self.z = z
        self.valid_until = math.inf
        """Beyond this time (s) the Linearized models use their ordinary model instead
        (the background relinearization of a flight's start: background_relinearize.py)."""
        self.first_pass: tuple[np.ndarray, np.ndarray] | None = None
        """(z, sigma) at the end of pass 1 (run_passes sets it): what the single pass gave."""
        self._t_list = t.tolist()

    def __len__(self) -> int:
        return self.t.size

    def at(self, time: float) -> np.ndarray:
        """z_ref at ``time`` (s): the latest row at or before it (the first row before the
        trajectory starts), a copy."""
        k = bisect.bisect_right(self._t_list, float(time)) - 1
        return self.z[max(k, 0)].copy()

    def point(self, time: float | None) -> np.ndarray | None:
        """The linearization point at ``time``: z_ref (a copy), or None after
        ``valid_until`` (the ordinary models' turn). The linearized models need the time:
        None raises ValueError."""
        if time is None:
            raise ValueError("a model linearized about a reference trajectory needs the time "
                             "of the step (t)")
        return None if time > self.valid_until else self.at(time)


class LinearizedProcess:
    """A ProcessModel expanded to first order about the reference at the step's start t:
    z_next = f(z_ref) + A(z_ref) (z - z_ref), with A, Gamma, q taken at z_ref."""

    def __init__(self, process: Any, reference: ReferenceTrajectory) -> None:
        self.process = process
        self.reference = reference

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray,
                             t: float | None = None, reference: Any = None) -> bool | None:
        """The model's fused time update (filters/base.py): the ordinary one after
        valid_until, the one linearized about the reference before (None: it has none);
        ``reference`` (or None) is stepped from z first in either case."""
        z_ref = self.reference.point(t)
        if z_ref is None:
            return self.process.propagate_covariance(z, P, u, dt, fixed, fixed_value, t,
                                                     reference)
        if reference is not None:
            reference.advance(z, u, dt)
        return self.process.linearized_propagate_covariance(
            z, z_ref, P, u, dt, fixed, fixed_value)

    def propagate(self, z: np.ndarray, u: np.ndarray, dt: float, t: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        z_ref = self.reference.point(t)
        if z_ref is None:
            return self.process.propagate(z, u, dt, t)
        z_ref_next, A, Gamma, q = self.process.propagate(z_ref.copy(), u, dt, t)
        return z_ref_next + A @ (np.asarray(z, float) - z_ref), A, Gamma, q


class LinearizedOutputs:
    """A MeasurementModel expanded to first order about the reference at the measurement's
    time t: y_pred = h(z_ref) + H(z_ref) (z - z_ref), H taken at z_ref.

    After ``reference.valid_until``: the model ``after`` (default: ``measurement``)."""

    def __init__(self, measurement: Any, reference: ReferenceTrajectory,
                 after: Any = None) -> None:
        self.measurement = measurement
        self.reference = reference
        self.after = measurement if after is None else after

    def predict(self, z: np.ndarray, channels: np.ndarray,
                t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        z_ref = self.reference.point(t)
        if z_ref is None:
            return self.after.predict(z, channels, t)
        y_ref, H = self.measurement.predict(z_ref, channels, t)
        H = np.asarray(H, float)
        return np.asarray(y_ref, float) + H @ (np.asarray(z, float) - z_ref), H

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        return self.measurement.residual(y, y_pred, channels)

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y - y_pred with angles wrapped, H): the residual about z_ref (wrapped there)
        minus H (z - z_ref)."""
        z_ref = self.reference.point(t)
        if z_ref is None:
            return self.after.innovation(z, y, channels, t)
        nu, H = self.measurement.innovation(z_ref, y, channels, t)
        H = np.asarray(H, float)
        return np.asarray(nu, float) - H @ (np.asarray(z, float) - z_ref), H

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """After valid_until the model ``after``'s (filters/base.py's MeasurementModel);
        None before (the linearized innovation, then the update)."""
        if self.reference.point(t) is None:
            return self.after.innovation_update(z, P, y, channels, R, gate, fixed,
                                                fixed_value, t)
        return None


class Growing:
    """Rows (t, z) appended in time order into arrays that double when full (a 2 h flight
    at 200 Hz is 1.4 M rows of 25 floats: 290 MB, without a Python object per row)."""

    def __init__(self, n: int, capacity: int = 1 << 14) -> None:
        self.t = np.empty(capacity)
        self.z = np.empty((capacity, n))
        self.n = 0

    def last_t(self) -> float | None:
        return float(self.t[self.n - 1]) if self.n else None

    def drop_from(self, t: float) -> None:
        """Forget the rows at times >= t."""
        self.n = int(np.searchsorted(self.t[: self.n], t, side="left"))

    def append(self, t: float, z: np.ndarray, lead: float | None = None) -> None:
        """Copy z into a new row at t (after ``lead`` in the row's first column if given)."""
        if self.n == self.t.size:
            self.t = np.concatenate([self.t, np.empty(self.t.size)])
            self.z = np.concatenate([self.z, np.empty_like(self.z)])
        self.t[self.n] = t
        if lead is None:
            self.z[self.n] = z
        else:
            row = self.z[self.n]
            row[0] = lead
            row[1:] = z
        self.n += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self.t[: self.n], self.z[: self.n]
