"""Offline relinearization: the filter run again, linearized about a reference trajectory.

A forward EKF linearizes the model about its own running estimate. Early in a flight the
instrument errors are still of the size of their priors, so the Jacobians are taken at a
point that is far from the truth, and the information the filter takes from the early
maneuvers is partly wrong; because the instrument errors are constants it is never
forgotten, and their reported sigma ends up too small (docs/evaluation.md).

Offline the whole flight is available, so the filter can be linearized about a better
point (the classic iterated/linearized Kalman filter, one Gauss-Newton step):

1. pass 1: the filter as configured; its final instrument-error estimate b1;
2. pass 2: the same data with the instrument errors held at b1 (``estimate.*`` false,
   ``initial.*`` = b1): its state estimates along the flight and b1 form the reference
   trajectory z_ref(t) (the predicted states, before each measurement; with the lagged
   Jacobian reference on, the default, that reference's states: models/lagged.py),
   within about one final sigma of the truth everywhere;
3. pass 3: the filter as configured again (same prior, same noise, same data), with
   the process and the output models replaced by their first-order expansions about
   z_ref (a linearized Kalman filter): z_next = f(z_ref) + A(z_ref) (z - z_ref),
   y_pred = h(z_ref) + H(z_ref) (z - z_ref). Its estimates are the result.

Pure numpy; the models are generic (any ProcessModel / MeasurementModel pair, any
filter). ``run_passes`` takes a ``feed`` callable that pushes the flight's samples
through a FlightEstimator, so the replay and the Monte-Carlo study share it.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .names import ERROR_NAMES, N_STATE

__all__ = [
    "LinearizedOutputs",
    "LinearizedProcess",
    "NoEstimateError",
    "ReferenceTrajectory",
    "fixed_error_params",
    "run_passes",
]


class ReferenceTrajectory:
    """Augmented states ``z`` (K, n) at increasing times ``t`` (K,) s; ``now`` is the
    time of the next model call (set by the estimator before each predict and update).

    ``at()`` returns the reference at the latest time <= ``now`` (the first one before
    the trajectory starts).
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
        self.now = float(t[0])
        self.valid_until = math.inf
        """Beyond this time (s) the Linearized models use their ordinary model instead
        (the background relinearization of a flight's start: background_relinearize.py)."""
        self.first_pass: tuple[np.ndarray, np.ndarray] | None = None
        """(z, sigma) at the end of pass 1 (run_passes sets it): what the single pass gave."""
        self._t_list = t.tolist()

    def __len__(self) -> int:
        return self.t.size

    def at(self, time: float | None = None) -> np.ndarray:
        """z_ref at ``time`` (default: ``now``), a copy."""
        k = bisect.bisect_right(self._t_list, self.now if time is None else float(time)) - 1
        return self.z[max(k, 0)].copy()


class LinearizedProcess:
    """A ProcessModel expanded to first order about the reference at ``reference.now``:
    z_next = f(z_ref) + A(z_ref) (z - z_ref), with A, Gamma, q taken at z_ref."""

    def __init__(self, process: Any, reference: ReferenceTrajectory) -> None:
        self.process = process
        self.reference = reference

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray) -> bool | None:
        """The model's fused time update (filters/base.py): the ordinary one after
        valid_until, the one linearized about the reference before (None: it has none)."""
        ref = self.reference
        if ref.now > ref.valid_until:
            return self.process.propagate_covariance(z, P, u, dt, fixed, fixed_value)
        return self.process.linearized_propagate_covariance(
            z, ref.at(), P, u, dt, fixed, fixed_value)

    def propagate(self, z: np.ndarray, u: np.ndarray, dt: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ref = self.reference
        if ref.now > ref.valid_until:
            return self.process.propagate(z, u, dt)
        z_ref = ref.at()
        z_ref_next, A, Gamma, q = self.process.propagate(z_ref.copy(), u, dt)
        return z_ref_next + A @ (np.asarray(z, float) - z_ref), A, Gamma, q


class LinearizedOutputs:
    """A MeasurementModel expanded to first order about the reference at ``reference.now``:
    y_pred = h(z_ref) + H(z_ref) (z - z_ref), H taken at z_ref.

    After ``reference.valid_until``: the model ``after`` (default: ``measurement``)."""

    def __init__(self, measurement: Any, reference: ReferenceTrajectory,
                 after: Any = None) -> None:
        self.measurement = measurement
        self.reference = reference
        self.after = measurement if after is None else after

    def predict(self, z: np.ndarray, channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.reference.now > self.reference.valid_until:
            return self.after.predict(z, channels)
        z_ref = self.reference.at()
        y_ref, H = self.measurement.predict(z_ref, channels)
        H = np.asarray(H, float)
        return np.asarray(y_ref, float) + H @ (np.asarray(z, float) - z_ref), H

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        return self.measurement.residual(y, y_pred, channels)

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(y - y_pred with angles wrapped, H): the residual about z_ref (wrapped there)
        minus H (z - z_ref)."""
        if self.reference.now > self.reference.valid_until:
            return _innovation(self.after, z, y, channels)
        z_ref = self.reference.at()
        nu, H = _innovation(self.measurement, z_ref, y, channels)
        H = np.asarray(H, float)
        return np.asarray(nu, float) - H @ (np.asarray(z, float) - z_ref), H


def _innovation(model: Any, z: np.ndarray, y: np.ndarray, channels: np.ndarray
                ) -> tuple[Any, Any]:
    """(y - y_pred, H) of a measurement model at z."""
    return model.innovation(z, y, channels)


def fixed_error_params(params: Mapping[str, Any], errors: np.ndarray) -> dict[str, Any]:
    """``params`` with every instrument error held (``estimate.*`` false) at ``errors``
    (20,) in names.ERROR_NAMES order (``initial.*``); relinearization off."""
    errors = np.asarray(errors, float).reshape(-1)
    if errors.size != len(ERROR_NAMES) or not np.isfinite(errors).all():
        raise ValueError(f"need {len(ERROR_NAMES)} finite instrument errors")
    p = dict(params, relinearize=False)
    for i, name in enumerate(ERROR_NAMES):
        p["estimate." + name] = False
        p["initial." + name] = float(errors[i])
    return p


class NoEstimateError(RuntimeError):
    """A pass produced no estimate (no usable data): the caller's normal run says why."""


STEP_BACK_MARGIN_S = 0.1
"""A step back in time longer than twice ``reorder_window`` plus this (a backward time
jump, not a reordered message) makes run_passes refuse: two parts of the flight would
share reference times."""


Feed = Callable[[Any, Callable[[Any], None] | None], None]
"""feed(estimator, on_estimate): push the flight's samples through ``estimator``
(a FlightEstimator) in order, calling ``on_estimate(Estimate)`` on every IMU step."""


def run_passes(params: Mapping[str, Any], feed: Feed) -> ReferenceTrajectory:
    """Passes 1 and 2: the reference trajectory for the relinearized pass 3.

    Raises NoEstimateError if a pass never produces an estimate (no usable data), and
    RuntimeError if the time goes back by more than a reordered message can make it
    (a backward time jump).
    """
    from .estimator import FlightEstimator  # estimator imports this module

    # the background relinearization of the start is off in all passes: pass 3 does it
    # for the whole flight
    params = dict(params, relinearize_after=0.0)
    p1 = dict(params, relinearize=False)
    est = FlightEstimator(p1)
    feed(est, None)
    first = est.estimate()
    if first is None:
        raise NoEstimateError("relinearization: the first pass produced no estimate")
    first_z, first_sigma = np.array(first.z, dtype=float), np.array(first.sigma(), dtype=float)
    b1 = first_z[N_STATE:]

    buf = _Growing(first_z.size)
    back = [0.0]  # the longest step back in time (s)

    def keep(t: float, z: np.ndarray) -> None:
        # the predicted state, before any measurement at t: the linearization point of
        # an update must not depend on that measurement's own noise (the state after
        # it does, and that made the third pass overconfident: docs/evaluation.md).
        # With the lagged Jacobian reference on (the default), its states instead: the
        # predicted state still carries the last seconds' noise, which makes the gain
        # correlated with the innovation and the estimate drift in long trims
        # (models/lagged.py, docs/linearization.md).
        lagged = est2._lagged
        if lagged is not None and lagged.x_ref is not None:
            z = z.copy()
            z[:N_STATE] = lagged.x_ref
        t = float(t)
        last = buf.last_t()
        if last is not None and t <= last:  # re-sequencing went back: the newest states win
            back[0] = max(back[0], last - t)
            buf.drop_from(t)
        buf.append(t, z)

    est2 = FlightEstimator(fixed_error_params(params, b1))
    est2.on_predicted = keep
    feed(est2, None)
    if not buf.n:
        raise NoEstimateError("relinearization: the second pass produced no estimate")
    if back[0] > 2.0 * float(params["reorder_window"]) + STEP_BACK_MARGIN_S:
        raise RuntimeError(
            f"relinearize needs one flight with increasing stamps, but the time goes back "
            f"by {back[0]:.3g} s (a time jump): replay without relinearize, or split the bag"
        )
    ref = ReferenceTrajectory(*buf.arrays())
    ref.first_pass = (first_z, first_sigma)
    return ref


class _Growing:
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
