"""Consistency and accuracy analysis of the estimator (pure numpy; no ROS).

Statistics (generic, any state dimension; NEES, ANEES and their chi-square bands are
in :mod:`flight_state_estimator.core.stats`):

- :func:`convergence_time`: when an error enters its +-k sigma band and stays;
- :func:`crb_recursion`: the posterior Cramer-Rao bound along a known (true)
  trajectory: the covariance-form Kalman recursion of the model linearized on
  the truth, equivalent to the information recursion
  J_{k+1} = (Q + A J_k^-1 A^T)^-1 + H^T R^-1 H (it never inverts Q, which is
  singular for constant instrument errors).

Monte Carlo on the simulator (used by ``test/integration/test_consistency.py`` and
``eval/study.py``):

- :func:`sim_config`: a simulated flight whose errors are drawn from the filter's
  priors and whose noise is the filter's (``matched``) or the simulator's own;
- :func:`samples_from_simulation`: the simulated messages as :class:`Sample` s
  (through the same FLU -> FRD and quaternion -> Euler conversion as the replay);
- :func:`run_filter`: feed them through the one sequencing path
  (:class:`Sequencer` -> :class:`FlightEstimator`) and record estimates;
- :func:`crb_along_truth`: :func:`crb_recursion` on a :class:`SimResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.estimator import KIND_ORDER, Estimate, FlightEstimator
from ..core.frames import euler_from_quat_enu_flu, flu_to_frd
from ..core.models.aircraft import AircraftModel, AircraftOutputs
from ..core.names import (
    AUG_NAMES,
    ERROR_NAMES,
    INPUT_NAMES,
    KIND_OUTPUTS,
    N_AUG,
    N_STATE,
    OUTPUT_INDEX,
    OUTPUT_NAMES,
    STATE_NAMES,
)
from ..core.sequencer import Sample, Sequencer

__all__ = [
    "ANGLE_STATES",
    "FlightRun",
    "aug_index",
    "convergence_time",
    "crb_along_truth",
    "crb_recursion",
    "error_truth",
    "measurement_schedule",
    "run_filter",
    "samples_from_simulation",
    "sim_config",
    "true_augmented",
    "wrap_error",
]

ANGLE_STATES = (STATE_NAMES.index("theta"), STATE_NAMES.index("phi"))
"""Indices of the angle states (errors wrapped to (-pi, pi])."""


# ----------------------------------------------------------------------------------
# Convergence
# ----------------------------------------------------------------------------------


def convergence_time(
    t: np.ndarray, err: np.ndarray, sigma: np.ndarray | float, k: float = 2.0
) -> float:
    """First t after which |err| <= k * sigma at every later sample; nan if never.

    ``sigma`` is an array like ``err`` (the reported sigma at each t) or one
    number (e.g. the final sigma: then this is the time to settle to the final
    accuracy). A non-finite error counts as outside.
    """
    t = np.asarray(t, dtype=float)
    e = np.abs(np.asarray(err, dtype=float))
    s = np.broadcast_to(np.asarray(sigma, dtype=float), e.shape)
    inside = np.isfinite(e) & (e <= k * s)
    if inside.size == 0 or not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    return float(t[0] if outside.size == 0 else t[outside[-1] + 1])


# ----------------------------------------------------------------------------------
# Posterior Cramer-Rao bound along a known trajectory
# ----------------------------------------------------------------------------------


def crb_recursion(
    P0: np.ndarray,
    steps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    updates: Sequence[tuple[np.ndarray, np.ndarray] | None],
    record: Sequence[int] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Covariance-form PCRB: P <- A P A^T + Gamma diag(q) Gamma^T; P <- (P^-1 + H^T R^-1 H)^-1.

    ``steps[k] = (A, Gamma, q)`` is the linearized transition from k to k+1 (on
    the truth), ``updates[k+1] = (H, r)`` (r variances) the measurements at k+1
    or None. Returns (P at the end, the diagonals at the indices in ``record``).
    The update is done as P - P H^T S^-1 H P (S = H P H^T + R), symmetrized,
    which is the information update J + H^T R^-1 H in covariance form.
    """
    P = np.array(P0, dtype=float, copy=True)
    rec = {int(i) for i in record}
    out: list[np.ndarray] = []
    if 0 in rec:
        out.append(np.diag(P).copy())
    for k, (A, G, q) in enumerate(steps):
        P = A @ P @ A.T + (G * q) @ G.T
        upd = updates[k + 1] if k + 1 < len(updates) else None
        if upd is not None:
            H, r = upd
            PHt = P @ H.T
            S = H @ PHt
            S.flat[:: S.shape[0] + 1] += r
            K = np.linalg.solve(S, PHt.T).T
            P = P - K @ PHt.T
            P = 0.5 * (P + P.T)
        if k + 1 in rec:
            out.append(np.diag(P).copy())
    return P, np.array(out)


# ----------------------------------------------------------------------------------
# Monte Carlo on the simulator
# ----------------------------------------------------------------------------------


def sim_config(
    params: Mapping[str, Any],
    seed: int,
    duration: float,
    noise: str = "matched",
    errors: str = "prior",
) -> Any:
    """A SimConfig for a Monte-Carlo run.

    noise: ``"matched"`` = the simulator's noise sigmas are the filter's ``noise.*``;
    ``"simulator"`` = the simulator's own (smaller) defaults.
    errors: ``"prior"`` = instrument errors drawn from the filter's
    ``N(initial.*, prior_sigma.*)`` (the errors the filter's prior describes);
    ``"simulator"`` = drawn with the simulator's ERROR_SIGMA.
    """
    from . import sensors as sim

    if noise == "matched":
        nz = {k: float(params["noise." + k]) for k in sim.NOISE_NAMES}
    elif noise == "simulator":
        nz = dict(sim.NOISE_SIGMA)
    else:
        raise ValueError(f"noise must be 'matched' or 'simulator', got {noise!r}")
    cfg = sim.SimConfig(duration=float(duration), seed=int(seed), noise=nz)
    if errors == "prior":
        rng = np.random.default_rng([int(seed), 7919])
        z = rng.standard_normal(len(ERROR_NAMES))
        cfg.errors = {
            k: float(params["initial." + k]) + float(params["prior_sigma." + k]) * z[i]
            for i, k in enumerate(ERROR_NAMES)
        }
    elif errors != "simulator":
        raise ValueError(f"errors must be 'prior' or 'simulator', got {errors!r}")
    return cfg


def samples_from_simulation(result: Any) -> list[Sample]:
    """The simulated input messages as Samples in stamp order (FRD, aerospace Euler, SI).

    Uses the REP-103 payloads of ``output.message_values`` and converts them
    as the replay does (FLU -> FRD, quaternion ENU/FLU -> ZYX Euler), so the
    edge conversion is exercised too. On equal stamps measurements come before
    the IMU sample (``estimator.KIND_ORDER``), as in a bag sorted by stamp.
    """
    from .output import message_values

    vals = message_values(result)
    rows: list[tuple[int, int, Sample]] = []
    imu = vals["imu"]
    acc = flu_to_frd(imu[:, 25:28])
    rate = flu_to_frd(imu[:, 13:16])
    imu_frd = np.column_stack([acc, rate]).tolist()
    for kind, values in (
        ("imu", imu_frd),
        ("air_data", vals["air_data"].tolist()),
        ("altitude", vals["altitude"][:, 2:3].tolist()),
    ):
        st = result.samples[kind]["stamp_ns"]
        o = KIND_ORDER[kind]
        rows.extend(
            (int(s), o, Sample(kind, int(s) * 1e-9, tuple(v)))
            for s, v in zip(st.tolist(), values, strict=True)
        )
    q = vals["attitude"]
    st = result.samples["attitude"]["stamp_ns"]
    if q.shape[0]:
        psi, theta, phi = euler_from_quat_enu_flu(q)
        att = np.column_stack([np.atleast_1d(theta), np.atleast_1d(phi), np.atleast_1d(psi)])
        o = KIND_ORDER["attitude"]
        rows.extend(
            (int(s), o, Sample("attitude", int(s) * 1e-9, tuple(v)))
            for s, v in zip(st.tolist(), att.tolist(), strict=True)
        )
    rows.sort(key=lambda r: (r[0], r[1]))
    return [r[2] for r in rows]


def error_truth(result: Any) -> np.ndarray:
    """The true instrument errors (N_ERROR,) in ERROR_NAMES order (FRD, SI)."""
    return np.array([float(result.errors[k]) for k in ERROR_NAMES])


def true_augmented(result: Any, idx: np.ndarray | None = None) -> np.ndarray:
    """True augmented state (K, N_AUG) at IMU indices ``idx`` (all if None)."""
    st = result.state if idx is None else result.state[np.asarray(idx)]
    b = error_truth(result)
    z = np.column_stack([st[:, :N_STATE], np.broadcast_to(b, (st.shape[0], b.size))])
    walk = result.bias_h_walk
    if walk is not None:  # a walking altitude error (sensors.SimConfig.altitude_walk)
        z[:, AUG_NAMES.index("bias_h")] += walk if idx is None else walk[np.asarray(idx)]
    return z


def truth_reference(result: Any) -> Any:
    """The true augmented states at the IMU stamps as a reference.ReferenceTrajectory
    (t in s, as the estimator's time): a filter linearized about it (``run_filter``'s
    ``reference``) is the diagnostic "what if the linearization point were the truth"."""
    from ..core.reference import ReferenceTrajectory

    stamps = np.asarray(result.samples["imu"]["stamp_ns"], dtype=np.int64)
    return ReferenceTrajectory(stamps * 1e-9, true_augmented(result))


def wrap_error(err: np.ndarray) -> np.ndarray:
    """Estimation error with the angle states wrapped to (-pi, pi] (last axis = AUG order)."""
    e = np.array(err, dtype=float, copy=True)
    for i in ANGLE_STATES:
        e[..., i] = np.pi - np.mod(np.pi - e[..., i], 2.0 * np.pi)
    return e


@dataclass
class FlightRun:
    """One filter on one simulated flight.

    t (K,) s since the first IMU sample at the recorded IMU steps ``idx`` (K,);
    z, P the estimate and covariance there; err = z - truth (angles wrapped).
    The last recorded step is always the final estimate.
    """

    filter: str
    idx: np.ndarray
    t: np.ndarray
    z: np.ndarray
    P: np.ndarray
    err: np.ndarray
    wall_s: float
    n_steps: int
    counters: dict[str, Any] = field(default_factory=dict)
    nis: dict[str, tuple[float, int, int]] = field(default_factory=dict)
    """kind -> (sum of NIS, sum of dof, number of updates)."""

    @property
    def sigma(self) -> np.ndarray:
        """sqrt(diag P) at the recorded steps (K, N_AUG)."""
        return np.sqrt(np.maximum(np.diagonal(self.P, axis1=-2, axis2=-1), 0.0))


def run_filter(
    result: Any,
    params: Mapping[str, Any],
    samples: list[Sample] | None = None,
    record_every: float = 0.5,
    reference: Any = None,
) -> FlightRun:
    """Feed a simulated flight through Sequencer -> FlightEstimator with ``params``.

    ``reference``: linearize the models about this reference.ReferenceTrajectory for
    the whole flight (e.g. ``truth_reference(result)``; not with ``relinearize``).

    Records the estimate every ``record_every`` s of flight (on IMU steps) and at
    the last IMU step. ``wall_s`` is the time of the sequencing + filtering loop
    only (as the replay would spend it, without reading a bag).
    """
    if samples is None:
        samples = samples_from_simulation(result)
    p = dict(params)
    if reference is not None and p.get("relinearize"):
        raise ValueError("run_filter: a given reference and relinearize exclude each other")
    passes_s = 0.0
    if p.get("relinearize"):  # passes 1 and 2 of the offline relinearization
        from ..core.relinearize import run_passes

        def feed(e: FlightEstimator, cb: Callable[[Estimate], None] | None) -> None:
            sq = Sequencer(e, float(p["reorder_window"]), on_estimate=cb)
            for s in samples:  # as the recorded pass below
                sq.push(s)
            sq.flush()

        started = time.perf_counter()
        reference = run_passes(p, feed)
        passes_s = time.perf_counter() - started
    est = FlightEstimator(p, reference=reference)
    imu_st = result.samples["imu"]["stamp_ns"]
    t0_s = int(imu_st[0]) * 1e-9
    rate = float(result.config.rates["imu"])
    n_imu = imu_st.size
    every = max(1, round(record_every * rate))
    rec_idx: list[int] = []
    rec_z: list[np.ndarray] = []
    rec_P: list[np.ndarray] = []
    last: list[Estimate | None] = [None]

    def on_estimate(e: Estimate) -> None:
        k = round((e.t - t0_s) * rate)
        last[0] = e
        if k % every == 0 and k < n_imu - 1:
            rec_idx.append(k)
            rec_z.append(e.z.copy())
            rec_P.append(e.P.copy())

    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=on_estimate)
    started = time.perf_counter()
    for s in samples:
        seq.push(s)
    seq.flush()  # the end of the stream: samples still held are processed
    wall = time.perf_counter() - started + passes_s
    e = last[0]
    if e is None:
        raise RuntimeError("the estimator never initialized on the simulated flight")
    rec_idx.append(round((e.t - t0_s) * rate))
    rec_z.append(e.z.copy())
    rec_P.append(e.P.copy())
    idx = np.array(rec_idx)
    z = np.array(rec_z)
    err = wrap_error(z - true_augmented(result, idx))
    nis: dict[str, list[float]] = {}
    for _t, kind, v, dof in est.nis_history:
        a = nis.setdefault(kind, [0.0, 0, 0])
        a[0] += v
        a[1] += dof
        a[2] += 1
    c = est.counters
    counters = {
        "imu_steps": c.imu_steps,
        "updates": dict(c.updates),
        "rejected_gate": dict(c.rejected_gate),
        "refused_nonfinite": c.refused_nonfinite,
        "filter": dict(est.filter.counters) if est.filter is not None else {},
    }
    return FlightRun(
        filter=str(p["filter"]), idx=idx, t=result.t_imu[idx], z=z, P=np.array(rec_P), err=err,
        wall_s=wall, n_steps=c.imu_steps, counters=counters,
        nis={k: (float(a[0]), int(a[1]), int(a[2])) for k, a in nis.items()},
    )  # fmt: skip


_KIND_CHANNELS = {k: tuple(OUTPUT_INDEX[o] for o in outs) for k, outs in KIND_OUTPUTS.items()}


def measurement_schedule(result: Any) -> list[np.ndarray]:
    """Channels (indices into OUTPUT_NAMES) measured at each IMU step, as the estimator
    applies them: a measurement stamped in (t_{k-1}, t_k] is applied in step k."""
    imu_st = result.samples["imu"]["stamp_ns"]
    chans: list[list[int]] = [[] for _ in range(imu_st.size)]
    for kind, ch in _KIND_CHANNELS.items():
        st = result.samples[kind]["stamp_ns"]
        k = np.searchsorted(imu_st, st, side="left")
        for i in k[k < imu_st.size].tolist():
            chans[i].extend(ch)
    return [np.array(sorted(c), dtype=np.intp) for c in chans]


def crb_along_truth(
    result: Any,
    params: Mapping[str, Any],
    P_start: np.ndarray,
    k_start: int,
    record: Sequence[int],
) -> np.ndarray:
    """PCRB sigmas (len(record), N_AUG) along the simulated truth, from P_start at IMU step k_start.

    The model is the filter's (same ``noise.*``, ``process_noise.*`` and random
    walks), linearized on the true state, the true instrument errors and the
    noise-free measured inputs (1 + scale) u_true + bias (so its corrected input
    is the true input), with the IMU input over a step taken as the mean of the
    two samples that bound it (as the estimator does); measurements at their
    stamps. ``P_start`` is the filter's own covariance at its first estimate,
    i.e. the same prior information.
    """
    p = params
    model = AircraftModel(
        float(p["gravity"]),
        np.array([float(p["noise." + k]) for k in INPUT_NAMES]),
        np.array([float(p["process_noise." + k]) for k in STATE_NAMES]),
        np.array([float(p["random_walk." + k]) for k in ERROR_NAMES]),
        float(p.get("altitude_scale_sigma", 0.0)),
    )
    meas = AircraftOutputs()
    r_var = np.array([float(p["noise." + k]) for k in OUTPUT_NAMES]) ** 2
    b = error_truth(result)
    bias, scale = b[:6], b[6:12]
    u_clean = (1.0 + scale) * result.inputs + bias
    z_true = true_augmented(result)
    sched = measurement_schedule(result)
    n = z_true.shape[0]
    rec = sorted({int(k) for k in record})
    if rec and (rec[0] < k_start or rec[-1] >= n):
        raise ValueError("record indices must be within [k_start, number of IMU steps)")
    P = np.array(P_start, dtype=float, copy=True)
    out = {}
    rec_set = set(rec)
    dt = 1.0 / float(result.config.rates["imu"])
    if k_start in rec_set:
        out[k_start] = np.diag(P).copy()
    last = rec[-1] if rec else k_start
    for k in range(k_start, last):
        u = 0.5 * (u_clean[k] + u_clean[k + 1])
        _, A, G, q = model.propagate(z_true[k].copy(), u, dt)
        P = A @ P @ A.T + (G * q) @ G.T
        ch = sched[k + 1]
        if ch.size:
            _, H = meas.predict(z_true[k + 1].copy(), ch)
            PHt = P @ H.T
            S = H @ PHt
            S.flat[:: S.shape[0] + 1] += r_var[ch]
            K = np.linalg.solve(S, PHt.T).T
            P = P - K @ PHt.T
            P = 0.5 * (P + P.T)
        if k + 1 in rec_set:
            out[k + 1] = np.diag(P).copy()
    return np.sqrt(np.maximum(np.array([out[k] for k in rec]), 0.0)).reshape(len(rec), N_AUG)


def aug_index(names: Sequence[str]) -> np.ndarray:
    """Indices of ``names`` in AUG_NAMES."""
    return np.array([AUG_NAMES.index(n) for n in names], dtype=np.intp)
