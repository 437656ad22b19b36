"""What the estimator gives out: :class:`Estimate` (one IMU step's state, lazily
completed), :class:`Counters` (every message used, dropped or skipped, by reason), and
the corrected IMU's covariance."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .models.aircraft import corrected_imu
from .names import N_INPUT, N_STATE
from .stamps import stamp_ns

if TYPE_CHECKING:
    from .estimator import FlightEstimator

MAX_EVENTS = 100
"""Restart events kept with their times (all are counted)."""


class Estimate:
    """One estimate: time t (s), augmented state z (24,), FRD body axes, SI units.

    t is the stamp of the input sample the estimate stands at (the estimator's times are
    always its inputs' stamps, assigned, never computed): a stamps.Stamp when the inputs
    carry one, so :attr:`stamp_ns` is exactly that message's header stamp.

    imu_meas / imu_corrected: (ax, ay, az, p, q, r) FRD; psi: last measured heading
    (rad, NED, from north clockwise) or nan.  The covariance `P` (24x24) and
    `imu_corrected_cov` (6x6) are computed on first use, which must happen before
    the estimator changes again (e.g. inside the on_estimate callback); later use
    raises RuntimeError rather than return another step's covariance.
    """

    __slots__ = ("_P", "_corr", "_cov", "_owner", "_sigma", "_var", "_version", "imu_meas",
                 "psi", "t", "z")

    def __init__(self, t: float, z: np.ndarray, P: np.ndarray, psi: float,
                 imu_meas: np.ndarray, imu_corrected: np.ndarray,
                 imu_corrected_cov: np.ndarray) -> None:
        self.t, self.z, self.psi = t, z, psi
        self.imu_meas, self._corr = imu_meas, imu_corrected
        self._P: np.ndarray | None = P
        self._cov: np.ndarray | None = imu_corrected_cov
        self._var = np.diagonal(P).copy()
        self._sigma: np.ndarray | None = None
        self._owner: FlightEstimator | None = None
        self._version = 0

    @classmethod
    def lazy(cls, owner: FlightEstimator, t: float, z: np.ndarray, variance: np.ndarray,
             psi: float, imu_meas: np.ndarray) -> Estimate:
        """An estimate whose covariances are computed from `owner` on first use
        (``variance``: the diagonal of P; z, variance and imu_meas are owned by the
        estimate; the corrected IMU is computed from them on first use)."""
        e = cls.__new__(cls)
        e.t, e.z, e._var, e.psi, e.imu_meas = t, z, variance, psi, imu_meas
        e._P = e._cov = e._sigma = e._corr = None
        e._owner, e._version = owner, owner.version
        return e

    @property
    def stamp_ns(self) -> int:
        """The time in integer nanoseconds: exact for a Stamp t, else rounded from t."""
        return stamp_ns(self.t)

    @property
    def imu_corrected(self) -> np.ndarray:
        """The IMU sample (ax, ay, az, p, q, r; FRD) with the estimated biases and scale
        factors removed: (measured - bias) / (1 + scale)."""
        if self._corr is None:
            z = self.z
            self._corr = corrected_imu(self.imu_meas, z[N_STATE : N_STATE + N_INPUT],
                                       z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT])
        return self._corr

    def sigma(self) -> np.ndarray:
        """One-sigma of every augmented element (sqrt of the diagonal of P)."""
        if self._sigma is None:
            self._sigma = np.sqrt(np.maximum(self._var, 0.0))
        return self._sigma

    def variance(self) -> np.ndarray:
        """The diagonal of P (sigma() = sqrt(max(variance(), 0)))."""
        return self._var

    @property
    def P(self) -> np.ndarray:
        """Covariance of z (24x24)."""
        if self._P is None:
            o = self._owner
            if o is None or o.version != self._version or o.filter is None:
                raise RuntimeError("Estimate.P used after the estimator moved on")
            self._P = o.filter.covariance()
        return self._P

    @property
    def imu_corrected_cov(self) -> np.ndarray:
        """Covariance (6x6, FRD) of the corrected IMU: noise plus bias/scale uncertainty."""
        if self._cov is None:
            P = self.P
            assert self._owner is not None
            self._cov = self._owner.corrected_imu_cov(P, self.z, self.imu_corrected)
        return self._cov


@dataclass
class Counters:
    """Counts of what the estimator did with its input, by reason."""

    imu_steps: int = 0
    updates: dict[str, int] = field(default_factory=dict)
    rejected_gate: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    imu_gaps: int = 0
    longest_imu_gap_s: float = 0.0
    time_jumps_forward: int = 0
    """Forward jumps of every input's stamps (nothing stamped in between): restarts."""
    longest_time_jump_s: float = 0.0
    refused_nonfinite: int = 0
    relinearized: int = 0
    """Background relinearizations swapped in (background_relinearize.py)."""
    relinearize_rejected: int = 0
    """Background relinearizations refused: they fitted the measurements worse."""
    relinearize_cancelled: int = 0
    """Background relinearizations given up because the motion states restarted first."""
    swap_jumps: list[tuple[float, str, float]] = field(default_factory=list)
    """(time, element, jump in the combined sigma before and after) of each background
    swap: the element it moved most, then every other instrument error it moved by more
    than background_relinearize.RECORD_JUMP_SIGMA (one entry each, the same time)."""
    restarts: dict[str, int] = field(default_factory=dict)
    """Restarts of the motion states by reason (gap, lockout:<kind>, maneuver, ...)."""
    restart_events: list[tuple[float, str]] = field(default_factory=list)
    """(time, reason) of the first MAX_EVENTS restarts."""

    used: dict[str, int] = field(default_factory=dict)
    """Input messages that entered the estimate, by kind (imu: a propagation step; a
    measurement: an update with at least one channel applied, or the initialization)."""
    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    """Input messages the estimator did not use, by kind and reason (before_init, late,
    gap, time_jump, restart, reset, queue_overflow, empty, gate, refused, behind_estimate;
    IMU: stuck, spike)."""

    def bump(self, table: dict[str, int], key: str, n: int = 1) -> None:
        table[key] = table.get(key, 0) + n

    def drop(self, kind: str, reason: str, n: int = 1) -> None:
        """Count n messages of ``kind`` not used, for ``reason``."""
        table = self.dropped.setdefault(kind, {})
        table[reason] = table.get(reason, 0) + n

    def copy(self) -> Counters:
        """An independent copy (cheaper than deepcopy)."""
        c = Counters.__new__(Counters)
        d = c.__dict__
        d.update(self.__dict__)
        d["updates"] = self.updates.copy()
        d["rejected_gate"] = self.rejected_gate.copy()
        d["skipped"] = self.skipped.copy()
        d["restarts"] = self.restarts.copy()
        d["restart_events"] = self.restart_events.copy()
        d["swap_jumps"] = self.swap_jumps.copy()
        d["used"] = self.used.copy()
        d["dropped"] = {k: v.copy() for k, v in self.dropped.items()}
        return c


_DIAG6 = np.arange(N_INPUT)


def corrected_imu_covariance(P: np.ndarray, z: np.ndarray, a: np.ndarray,
                             input_var: np.ndarray) -> np.ndarray:
    """Covariance (6x6, FRD) of the corrected IMU a = (m - b) / (1 + s) of estimate (z, P).

    J P_bs J^T + diag(input_var / (1 + s)^2), J = [diag(-1 / (1 + s)), diag(-a / (1 + s))],
    computed elementwise; works on stacks of estimates too (P (..., 24, 24), z (..., 24),
    a (..., 6) -> (..., 6, 6)) with the same numbers.
    """
    b0, s0 = N_STATE, N_STATE + N_INPUT
    inv = 1.0 / (1.0 + z[..., s0 : s0 + N_INPUT])
    ai, aj = a[..., :, None], a[..., None, :]
    Pbb = P[..., b0:s0, b0:s0]
    Pbs = P[..., b0:s0, s0 : s0 + N_INPUT]
    Psb = P[..., s0 : s0 + N_INPUT, b0:s0]
    Pss = P[..., s0 : s0 + N_INPUT, s0 : s0 + N_INPUT]
    cov = (Pbb + Pbs * aj + ai * Psb + ai * aj * Pss) * (inv[..., :, None] * inv[..., None, :])
    cov[..., _DIAG6, _DIAG6] += input_var * inv * inv
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))
