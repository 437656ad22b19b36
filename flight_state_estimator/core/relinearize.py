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

Pure numpy; the models about the reference are reference.py's (generic: any
ProcessModel / MeasurementModel pair, any filter); this module is the driver above the
estimator that runs the three passes. ``run_passes`` takes a ``feed`` callable that
pushes the flight's samples through a FlightEstimator, so the replay and the Monte-Carlo
study share it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .estimator import FlightEstimator
from .names import ERROR_NAMES, N_STATE
from .reference import Growing, ReferenceTrajectory

__all__ = ["NoEstimateError", "fixed_error_params", "run_passes"]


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

    buf = Growing(first_z.size)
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
