"""Generic filter interface and the parts common to all filters.

A filter estimates z = [x; b] (n_state dynamic states x, then parameters /
instrument errors b) from a duck-typed :class:`ProcessModel` and
:class:`MeasurementModel`. It knows nothing of aircraft or ROS.

Common behaviour implemented here:

- measurement noise R given as (m,) variances or an (m, m) matrix;
- per-channel innovation gate |nu_i| / sqrt(S_ii) > gate_sigma -> channel rejected;
- NIS nu^T S^-1 nu over the accepted channels (Cholesky solve, never an inverse);
- numerical guards: a step whose result is non-finite (or whose covariance gets a
  negative diagonal) is refused, the state is left unchanged and counted;
- fixed elements: held at their value with zero variance and zero cross-covariance.

About 850 lines: the interfaces, the shared steps and the covariance form's hooks stay
in one module so that the three filters (ekf, joint, joint_ud) differ only in theirs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from . import _compiled
from ._compiled import sandwich

__all__ = [
    "COUNTER_NAMES",
    "CovarianceFilter",
    "Filter",
    "FilterState",
    "MeasurementModel",
    "PendingMeasurement",
    "ProcessModel",
    "UpdateResult",
    "as_noise",
    "chol_solve",
    "sandwich",
]

COUNTER_NAMES = ("updates", "rejected_gate", "refused_nonfinite", "predicts")


@runtime_checkable
class ProcessModel(Protocol):
    """Discrete process model.

    ``t`` (s), every model call's last argument: the time of the step's start (of the
    measurement, for a measurement model). A time-varying model takes its linearization
    point there (reference.py's models, expanded about a reference trajectory); a
    time-invariant one ignores it. The filters pass on the time they are given."""

    def propagate(
        self, z: np.ndarray, u: np.ndarray, dt: float, t: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """z_next (n,), A = dz_next/dz (n,n), Gamma (n,nw), q (nw,) noise variances."""
        ...

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray,
                             t: float | None = None, reference: Any = None) -> bool | None:
        """The covariance form's whole time update in one (compiled) call, z and P in place
        (fixed elements held): True done, False refused (untouched), None: the model has
        none (the filter takes propagate's generic path). ``reference``: an object with
        ``advance(z, u, dt)`` (models/lagged.py) stepped from z before the time update,
        whatever the result (in the same compiled call where the model can); the filters
        pass it only when there is one (a model without it is called without)."""
        ...


@runtime_checkable
class MeasurementModel(Protocol):
    """Measurement model over integer channel indices (``t``: as for ProcessModel)."""

    def predict(self, z: np.ndarray, channels: np.ndarray,
                t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """y_pred (m,), H (m,n) for the given channels."""
        ...

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        """y - y_pred, wrapped where a channel is an angle."""
        ...

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(residual(y, predict(z)), H) in one call (compiled where it matters; z is not
        modified). The filters call this; MeasurementModelBase has the plain one."""
        ...

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """innovation() and the covariance filters' compiled update (R as variances, z and
        P in place, filters/_compiled.cov_update's steps) in one compiled call:
        (status, nis, nu, S, accepted); None: the model has none (innovation() and the
        update are called one after the other)."""
        ...


class ProcessModelBase:
    """What a process model without a fused time update inherits."""

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray,
                             t: float | None = None, reference: Any = None) -> bool | None:
        """None: no fused time update (the filter calls propagate); ``reference`` is
        stepped all the same."""
        if reference is not None:
            reference.advance(z, u, dt)
        return None


class MeasurementModelBase:
    """What a measurement model inherits: ``innovation`` from its predict and residual."""

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(residual(y, predict(z)), H), z untouched."""
        y_pred, H = self.predict(z.copy(), channels, t)  # type: ignore[attr-defined]
        return self.residual(y, np.asarray(y_pred, float), channels), H  # type: ignore[attr-defined]

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """None: no compiled innovation to fuse with the update."""
        return None


@dataclass
class UpdateResult:
    """Outcome of one :meth:`Filter.update` call (all channels as given)."""

    channels: np.ndarray
    innovation: np.ndarray
    """Prior innovation nu = residual(y, h(z_prior)) (m,)."""
    S: np.ndarray
    """Prior innovation covariance H P H^T + R (m, m)."""
    nis: float
    """nu^T S^-1 nu over the accepted channels; nan if none."""
    accepted: np.ndarray
    """Bool per channel: passed the gate (and was applied if ``applied``)."""
    applied: bool


# ----------------------------------------------------------------------------------
# Small numerical helpers
# ----------------------------------------------------------------------------------


def as_noise(R: Any, m: int) -> np.ndarray:
    """Measurement noise as (m,) variances if diagonal, else a symmetric (m, m) matrix.

    Accepts a scalar, (m,) variances or an (m, m) matrix (a diagonal matrix is
    returned as its diagonal). Raises ValueError for a wrong shape, a non-finite
    value or a non-positive variance.
    """
    R = np.asarray(R, dtype=float)
    if R.ndim == 1:  # the common case: variances; one pass over the values
        if R.size != m:
            raise ValueError(f"R must be ({m},) or ({m},{m}), got shape {R.shape}")
        for r in R.tolist():
            if not 0.0 < r < math.inf:
                raise ValueError("R variances must be finite and > 0")
        return R
    if R.ndim == 0:
        R = np.full(m, float(R))
    if R.ndim == 2:
        if R.shape != (m, m):
            raise ValueError(f"R must be ({m},) or ({m},{m}), got {R.shape}")
        if not np.isfinite(R).all():
            raise ValueError("R must be finite")
        diag = np.diagonal(R)
        if np.count_nonzero(R - np.diag(diag)) == 0:
            R = diag.copy()
        else:
            R = 0.5 * (R + R.T)
            if not (diag > 0.0).all():
                raise ValueError("R variances must be > 0")
            return R
    if R.ndim != 1 or R.size != m:
        raise ValueError(f"R must be ({m},) or ({m},{m}), got shape {R.shape}")
    if m and not (R.min() > 0.0 and R.max() < np.inf):
        raise ValueError("R variances must be finite and > 0")
    return R


def noise_subset(R: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """R restricted to channels idx (vector or matrix form kept)."""
    return R[idx] if R.ndim == 1 else R[np.ix_(idx, idx)]


def add_noise(S: np.ndarray, R: np.ndarray) -> np.ndarray:
    """S + R in place for R as variances (m,) or a matrix (m, m); returns S."""
    if R.ndim == 1:
        S.reshape(-1)[:: S.shape[0] + 1] += R  # S is C-contiguous: a view of its diagonal
    else:
        S += R
    return S


def noise_matrix(R: np.ndarray) -> np.ndarray:
    """R as an (m, m) matrix."""
    return np.diag(R) if R.ndim == 1 else R


def chol_solve(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X = S^-1 B for symmetric positive definite S by Cholesky (LAPACK dposv).

    Raises numpy.linalg.LinAlgError if S is not positive definite.
    """
    _, X, info = _dposv(S, B)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix not positive definite (dposv info={info})")
    return X


_add_reduce = np.add.reduce
_isfinite = math.isfinite


def _finite(*arrays: np.ndarray) -> bool:
    """True if every element of every array is finite.

    Fast path: a sum is finite only if every term is (a NaN or an infinity
    anywhere makes it NaN or infinite); only a non-finite sum (which may also be
    an overflow of finite terms) is checked element by element.
    """
    for a in arrays:
        if not _isfinite(_add_reduce(a, None)) and not np.isfinite(a).all():
            return False
    return True


def _finite1(a: np.ndarray) -> bool:
    """_finite for one array."""
    return _isfinite(_add_reduce(a, None)) or bool(np.isfinite(a).all())


_F8 = np.dtype(float)
_INTP = np.dtype(np.intp)
_APPLIED = _compiled.APPLIED


def _vec(a: Any) -> np.ndarray:
    """a as a float (k,) array (no copy when it already is one)."""
    if a.__class__ is np.ndarray and a.dtype == _F8 and a.ndim == 1:
        return a
    return np.asarray(a, dtype=float).reshape(-1)


def _mat(a: Any, m: int, n: int) -> np.ndarray:
    """a as a float (m, n) array (no copy when it already is one)."""
    if a.__class__ is np.ndarray and a.dtype == _F8 and a.shape == (m, n):
        return a
    return np.asarray(a, dtype=float).reshape(m, n)


_EYE: dict[int, np.ndarray] = {}


def eye(n: int) -> np.ndarray:
    """A cached, read-only identity matrix (n, n)."""
    e = _EYE.get(n)
    if e is None:
        e = np.eye(n)
        e.flags.writeable = False
        _EYE[n] = e
    return e


def symmetrize(P: np.ndarray) -> np.ndarray:
    """0.5 (P + P^T) as a new array (the transpose copied first: faster)."""
    S = P.T.copy()
    S += P
    S *= 0.5
    return S


# ----------------------------------------------------------------------------------
# Pending measurement of the joint filters
# ----------------------------------------------------------------------------------


Pending = tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
"""A pending measurement's items: (channels, y, R) per update since the last predict."""


class PendingMeasurement:
    """Accepted channels, y and R of the updates since the last predict (joint filters).

    Immutable storage (a tuple of copied arrays, ``items``), so a filter state shares it
    with the filter instead of copying it.
    """

    __slots__ = ("_items",)

    def __init__(self, items: Pending = ()) -> None:
        self._items: Pending = items

    @property
    def items(self) -> Pending:
        """The (channels, y, R) of each update, in order (never modified: shared)."""
        return self._items

    def __bool__(self) -> bool:
        return bool(self._items)

    def __copy__(self) -> PendingMeasurement:
        new = PendingMeasurement()
        new._items = self._items
        return new

    def __deepcopy__(self, memo: dict) -> PendingMeasurement:
        return self.__copy__()

    def clear(self) -> None:
        self._items = ()

    def add(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray) -> None:
        self._items = (*self._items, (ch.copy(), y.copy(), R.copy()))

    def channels(self) -> np.ndarray:
        if not self._items:
            return np.zeros(0, dtype=np.intp)
        return np.concatenate([it[0] for it in self._items])

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(channels, y, R) concatenated; R as variances if all diagonal, else block matrix."""
        if len(self._items) == 1:
            return self._items[0]
        ch = np.concatenate([it[0] for it in self._items])
        y = np.concatenate([it[1] for it in self._items])
        if all(it[2].ndim == 1 for it in self._items):
            return ch, y, np.concatenate([it[2] for it in self._items])
        m = ch.size
        R = np.zeros((m, m))
        k = 0
        for it in self._items:
            mi = it[0].size
            R[k : k + mi, k : k + mi] = noise_matrix(it[2])
            k += mi
        return ch, y, R


# ----------------------------------------------------------------------------------
# The common base
# ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class FilterState:
    """Everything of a filter that evolves, as a value (:meth:`Filter.snapshot`,
    :meth:`Filter.restore`; the estimator's checkpoints hold these). Not the models and
    not the counters. Its arrays are the state's own copies: restore copies them again,
    so one state can be restored any number of times; do not modify them."""

    z: np.ndarray
    """The estimate (n,)."""
    factors: tuple[np.ndarray, ...]
    """The covariance as the filter keeps it: (P,) in the covariance forms (ekf, joint),
    (U, d) in the U-D form (joint_ud)."""
    pending: Pending
    """The joint filters' pending measurement (PendingMeasurement.items; empty: none)."""
    fixed: np.ndarray
    """Bool (n,): the elements held (set_fixed)."""
    fixed_value: np.ndarray
    """(n,): the values they are held at."""
    saved_var: np.ndarray
    """(n,): the variances they had when fixed (what releasing restores)."""
    gate_sigma: float
    """The innovation gate (standard deviations; inf: off)."""


class Filter:
    """Common base: state handling, gating, guards, counters, fixed elements.

    Subclasses implement the covariance representation through the hooks
    ``_init_cov``, ``_get_factors`` / ``_set_factors`` (the snapshot's), ``_cov``, ``_var``,
    ``_innovation_cov``, ``_apply_update`` and ``_time_update``.
    """

    name: str = "base"
    _FUSED_TIME_UPDATE = False
    """True for a filter whose time update is the covariance form's z = f(z, u),
    P = A P A^T + Gamma diag(q) Gamma^T: it then calls the process model's
    ``propagate_covariance(z, P, u, dt, fixed, fixed_value)`` while the compiled kernels
    are on (a compiled step that updates z and P in place, fixed elements held; False,
    state untouched, if refused; None: the model has none, propagate is used)."""

    def __init__(
        self,
        z0: np.ndarray,
        P0: np.ndarray,
        process: ProcessModel,
        measurement: MeasurementModel,
        n_state: int,
        *,
        gate_sigma: float = 5.0,
    ) -> None:
        z0 = np.array(z0, dtype=float).reshape(-1)
        n = z0.size
        if not 0 <= n_state <= n:
            raise ValueError(f"n_state={n_state} must be within [0, {n}]")
        self.process = process
        self.measurement = measurement
        self.n = n
        self.n_state = int(n_state)
        self.gate_sigma = gate_sigma
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._fixed = np.zeros(n, dtype=bool)
        self._any_fixed = False
        self._fixed_value = np.zeros(n)
        self._saved_var = np.zeros(n)
        self.reset(z0, P0)

    # ------------------------------------------------------------------ properties
    @property
    def z(self) -> np.ndarray:
        """Current estimate (a copy)."""
        return self._z.copy()

    def z_view(self) -> np.ndarray:
        """The current estimate itself, not a copy: read only, and only until the next
        predict, update or restore (the estimator's per-step bookkeeping)."""
        return self._z

    @property
    def gate_sigma(self) -> float:
        """Innovation gate in standard deviations (None or inf disables gating)."""
        return self._gate_sigma

    @gate_sigma.setter
    def gate_sigma(self, value: float | None) -> None:
        value = math.inf if value is None else float(value)
        if not value > 0.0:
            raise ValueError("gate_sigma must be > 0")
        self._gate_sigma = value

    @property
    def fixed(self) -> np.ndarray:
        """Bool mask of the fixed elements (a copy)."""
        return self._fixed.copy()

    # ------------------------------------------------------------------ public API
    def covariance(self) -> np.ndarray:
        """P (n, n) (a new array)."""
        return self._cov()

    def sigma(self) -> np.ndarray:
        """sqrt(diag P)."""
        return np.sqrt(np.maximum(self._var(), 0.0))

    def variance(self) -> np.ndarray:
        """diag P (a new array)."""
        return self._var()

    def reset(self, z0: np.ndarray, P0: np.ndarray) -> None:
        """Restart from (z0, P0) (P0 (n,n) or variances (n,)); clears any pending
        measurement. Fixed flags are kept: those elements are held at their z0
        value with zero variance (P0's variance is what un-fixing restores)."""
        z0 = np.array(z0, dtype=float).reshape(-1)
        P0 = np.array(P0, dtype=float)
        if P0.ndim == 1:
            P0 = np.diag(P0)
        if z0.size != self.n or P0.shape != (self.n, self.n):
            raise ValueError("z0 must be (n,) and P0 (n,n) or (n,)")
        if not (np.isfinite(z0).all() and np.isfinite(P0).all()):
            raise ValueError("z0 and P0 must be finite")
        P0 = 0.5 * (P0 + P0.T)
        if (np.diagonal(P0) < 0.0).any():
            raise ValueError("P0 has a negative variance")
        self._z = z0
        self._clear_pending()
        f = self._fixed
        if f.any():
            self._saved_var[f] = np.diagonal(P0)[f]
            self._fixed_value[f] = z0[f]
            P0[f, :] = 0.0
            P0[:, f] = 0.0
        self._init_cov(P0)

    def set_fixed(
        self, index: int, fixed: bool, value: float | None = None, sigma: float | None = None
    ) -> None:
        """Hold element ``index`` at its value (or ``value``), or release it.

        Fixing zeroes its covariance row and column (all gains for it are 0).
        Releasing restores variance ``sigma**2`` (or the variance it had when it
        was fixed) with zero cross-covariance; ``value`` then sets its estimate.
        Releasing an element that is not fixed changes only what is given.
        The U-D filter refactors U, D from P here (a rare operation).
        """
        i = int(index)
        if not 0 <= i < self.n:
            raise IndexError(index)
        if sigma is not None and not (math.isfinite(float(sigma)) and float(sigma) >= 0.0):
            raise ValueError("sigma must be finite and >= 0")
        P = self._cov()
        z = self._z.copy()
        if fixed:
            if not self._fixed[i]:
                self._saved_var[i] = P[i, i]
            if value is not None:
                z[i] = float(value)
            self._fixed[i] = True
            self._any_fixed = True
            self._fixed_value[i] = z[i]
            P[i, :] = 0.0
            P[:, i] = 0.0
        else:
            was_fixed = bool(self._fixed[i])
            self._fixed[i] = False
            self._any_fixed = bool(self._fixed.any())
            if value is not None:
                z[i] = float(value)
            if sigma is not None:
                var: float | None = float(sigma) ** 2
            elif was_fixed:
                var = float(self._saved_var[i])
            else:
                var = None
            if var is not None:
                P[i, :] = 0.0
                P[:, i] = 0.0
                P[i, i] = var
        self._z = z
        self._init_cov(P)

    def snapshot(self) -> FilterState:
        """Everything that evolves (estimate, covariance or factors, pending measurement,
        fixed flags and values, saved variances, gate), copied; not the models and not
        the counters."""
        return FilterState(self._z.copy(), self._get_factors(), self._pending.items,
                           self._fixed.copy(), self._fixed_value.copy(),
                           self._saved_var.copy(), self._gate_sigma)

    def restore(self, state: FilterState) -> None:
        """Return to a :meth:`snapshot` (models and counters are kept; ``state`` is not
        changed and can be restored again)."""
        self._z = state.z.copy()
        self._set_factors(state.factors)
        self._pending = PendingMeasurement(state.pending)
        fixed = self._fixed = state.fixed.copy()
        self._any_fixed = bool(fixed.any())
        self._fixed_value = state.fixed_value.copy()
        self._saved_var = state.saved_var.copy()
        self._gate_sigma = state.gate_sigma

    def predict(self, u: np.ndarray, dt: float, t: float | None = None,
                reference: Any = None) -> bool:
        """Time update over dt with input u; False (state unchanged) if refused. ``t``:
        the step's start (s), passed to the models (and to the pending measurement's of
        the joint filters): where a time-varying model takes its linearization point.
        ``reference`` (or None): an object with ``advance(z, u, dt)`` (the estimator's
        lagged Jacobian reference, models/lagged.py), stepped over dt from the estimate
        before the time update (refused or not), in the process model's fused call where
        it has one."""
        if self._FUSED_TIME_UPDATE and _compiled.use_kernels():
            if u.__class__ is not np.ndarray or u.dtype != _F8:
                u = np.asarray(u, dtype=float)
            if reference is None:  # (a model may take no reference argument)
                done = self.process.propagate_covariance(self._z, self._P, u, float(dt),
                                                         self._fixed, self._fixed_value, t)
            else:
                done = self.process.propagate_covariance(self._z, self._P, u, float(dt),
                                                         self._fixed, self._fixed_value, t,
                                                         reference)
            if done is not None:
                if not done:
                    return self._refuse()
                self.counters["predicts"] += 1
                return True
        elif reference is not None:  # (propagate_covariance steps it when called)
            reference.advance(self._z, u, dt)
        z_next, A, Gamma, q = self.process.propagate(
            self._z.copy(), np.asarray(u, dtype=float), float(dt), t
        )
        z_next = _vec(z_next)
        A = np.asarray(A, dtype=float)
        if Gamma.__class__ is not np.ndarray or Gamma.dtype != _F8 or Gamma.ndim != 2:
            Gamma = np.asarray(Gamma, dtype=float).reshape(self.n, -1)
        q = _vec(q)
        if q.size and not q.min() >= 0.0:  # negative or NaN variance
            return self._refuse()
        if self._any_fixed:
            z_next, A, Gamma = self._hold_fixed(z_next, A, Gamma)
        try:
            ok = self._time_update(z_next, A, Gamma, q, t)
        except np.linalg.LinAlgError:
            ok = False
        if not ok:
            return self._refuse()
        self.counters["predicts"] += 1
        return True

    def update(
        self,
        y: np.ndarray,
        channels: np.ndarray,
        R: np.ndarray,
        gate_sigma: float | None = None,
        t: float | None = None,
    ) -> UpdateResult:
        """Measurement update with y at the given channels and noise R.

        Channels whose normalized innovation exceeds the gate are rejected
        (counted in ``rejected_gate``); the others are applied together. ``t``: the
        measurement's time (s), passed to the measurement model (as in predict).
        """
        ch = channels
        if ch.__class__ is not np.ndarray or ch.dtype != _INTP or ch.ndim != 1:
            ch = np.asarray(channels, dtype=np.intp).reshape(-1)
        y = _vec(y)
        m = ch.size
        if y.size != m:
            raise ValueError(f"y has {y.size} values for {m} channels")
        R = as_noise(R, m)
        gate = self._gate_sigma if gate_sigma is None else float(gate_sigma)
        if m == 0:
            e = np.zeros(0)
            return UpdateResult(ch, e, np.zeros((0, 0)), math.nan, np.zeros(0, bool), False)
        if R.ndim == 1:  # innovation and update in one compiled call where there is one
            fused = self._fused_update(ch, y, R, gate, t)
            if fused is not None:
                return fused
        nu, H = self.measurement.innovation(self._z, y, ch, t)  # predict and residual in one
        H = _mat(H, m, self.n)
        nu = _vec(nu)
        if R.ndim == 1:
            compiled = self._compiled_update
            if compiled is not None:
                return compiled(ch, y, H, nu, R, gate)
        HPHt, aux = self._innovation_cov(H)
        S = add_noise(HPHt, R)
        s_diag = S.diagonal()
        if not (s_diag.min() > 0.0 and _finite(nu, S)):
            self._refuse()
            return UpdateResult(ch, nu, S, math.nan, np.zeros(m, bool), False)
        accepted = nu * nu <= (gate * gate) * s_diag
        idx = None
        if accepted.all():
            H_a, nu_a, R_a, S_a, y_a, ch_a = H, nu, R, S, y, ch
        else:
            idx = np.flatnonzero(accepted)
            self.counters["rejected_gate"] += m - idx.size
            if idx.size == 0:
                return UpdateResult(ch, nu, S, math.nan, accepted, False)
            H_a, nu_a, y_a, ch_a = H[idx], nu[idx], y[idx], ch[idx]
            R_a, S_a = noise_subset(R, idx), S[np.ix_(idx, idx)]
        try:
            nis = self._apply_update(H_a, nu_a, R_a, S_a, aux, idx)
        except np.linalg.LinAlgError:
            nis = None
        if nis is None:
            self._refuse()
            return UpdateResult(ch, nu, S, math.nan, np.zeros(m, bool), False)
        if self._any_fixed:
            self._z[self._fixed] = self._fixed_value[self._fixed]
        self.counters["updates"] += 1
        self._remember(ch_a, y_a, R_a)
        return UpdateResult(ch, nu, S, nis, accepted, True)

    # ------------------------------------------------------------------ helpers
    def _refuse(self) -> bool:
        self.counters["refused_nonfinite"] += 1
        return False

    def _hold_fixed(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Transition that keeps fixed elements constant: A row = e_i, Gamma row = 0."""
        f = self._fixed
        z_next = z_next.copy()
        A = A.copy()
        Gamma = Gamma.copy()
        z_next[f] = self._fixed_value[f]
        idx = np.flatnonzero(f)
        A[idx, :] = 0.0
        A[idx, idx] = 1.0
        Gamma[idx, :] = 0.0
        return z_next, A, Gamma

    def _zero_fixed(self, P: np.ndarray) -> np.ndarray:
        if self._any_fixed:
            P[self._fixed, :] = 0.0
            P[:, self._fixed] = 0.0
        return P

    def _fused_update(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray, gate: float,
                      t: float | None) -> UpdateResult | None:
        """update() from the innovation on in one compiled call with the measurement
        model's innovation (R as variances), or None (the steps one after the other)."""
        return None

    @property
    def _compiled_update(self) -> Any:
        """A compiled measurement update (ch, y, H, nu, R variances, gate) -> UpdateResult
        doing all of update()'s remaining steps, or None (the numpy steps below are used)."""
        return None

    # The pending measurement (the joint filters remember the updates' measurements; the
    # EKF's stays empty).
    def _clear_pending(self) -> None:
        """Forget any remembered measurement."""
        self._pending = PendingMeasurement()

    def _remember(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray) -> None:
        """Remember an applied measurement (joint filters)."""

    # Covariance-representation hooks.
    def _init_cov(self, P0: np.ndarray) -> None:
        """Set the covariance from P0 (fixed rows already zeroed)."""
        raise NotImplementedError

    def _get_factors(self) -> tuple[np.ndarray, ...]:
        """Copies of the covariance's arrays as kept (FilterState.factors)."""
        raise NotImplementedError

    def _set_factors(self, factors: tuple[np.ndarray, ...]) -> None:
        """Set the covariance's arrays from copies of ``factors``."""
        raise NotImplementedError

    def _cov(self) -> np.ndarray:
        raise NotImplementedError

    def _var(self) -> np.ndarray:
        raise NotImplementedError

    def _innovation_cov(self, H: np.ndarray) -> tuple[np.ndarray, Any]:
        """(H P H^T as a new array, auxiliary data passed on to _apply_update)."""
        raise NotImplementedError

    def _apply_update(
        self,
        H: np.ndarray,
        nu: np.ndarray,
        R: np.ndarray,
        S: np.ndarray,
        aux: Any,
        idx: np.ndarray | None,
    ) -> float | None:
        """Apply the accepted channels (R variances or matrix, S prior; idx: the
        accepted subset of the channels aux was computed for, None if all); NIS or None."""
        raise NotImplementedError

    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray,
        t: float | None,
    ) -> bool:
        """Commit the time update; False if refused (state unchanged). ``t``: predict's
        (for the pending measurement's model calls)."""
        raise NotImplementedError


class CovarianceFilter(Filter):
    """Common parts of the covariance-form filters: P storage, Joseph update."""

    def _init_cov(self, P0: np.ndarray) -> None:
        self._P = self._zero_fixed(np.array(P0, dtype=float, copy=True))

    def _get_factors(self) -> tuple[np.ndarray, ...]:
        return (self._P.copy(),)

    def _set_factors(self, factors: tuple[np.ndarray, ...]) -> None:
        self._P = factors[0].copy()

    def _cov(self) -> np.ndarray:
        return self._P.copy()

    def _var(self) -> np.ndarray:
        return self._P.diagonal().copy()

    def _innovation_cov(self, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        PHt = self._P @ H.T
        return H @ PHt, PHt

    @property
    def _compiled_update(self) -> Any:
        return self._update_kernel if _compiled.use_kernels() else None

    def _fused_update(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray, gate: float,
                      t: float | None) -> UpdateResult | None:
        if not _compiled.use_kernels():
            return None
        out = self.measurement.innovation_update(self._z, self._P, y, ch, R, gate,
                                                 self._fixed, self._fixed_value, t)
        if out is None:
            return None
        status, nis, nu, S, accepted = out  # z and P updated in place
        return self._update_result(status, nis, S, accepted, ch, y, nu, R)

    def _update_kernel(self, ch: np.ndarray, y: np.ndarray, H: np.ndarray, nu: np.ndarray,
                       R: np.ndarray, gate: float) -> UpdateResult:
        """update() from the innovation on, in one compiled call (same steps as
        _innovation_cov, the gate and _apply_update)."""
        status, nis, S, accepted = _compiled.cov_update(  # z and P updated in place
            self._z, self._P, H, nu, R, gate, self._fixed, self._fixed_value)
        return self._update_result(status, nis, S, accepted, ch, y, nu, R)

    def _update_result(self, status: int, nis: float, S: np.ndarray, accepted: np.ndarray,
                       ch: np.ndarray, y: np.ndarray, nu: np.ndarray,
                       R: np.ndarray) -> UpdateResult:
        """The counters, the remembered measurement and the result of a compiled update."""
        c = self.counters
        m = ch.size
        n_acc = accepted.tolist().count(True)  # cheaper than np.count_nonzero for a few
        if status == _APPLIED:  # the common case first
            if n_acc < m:
                c["rejected_gate"] += m - n_acc
                self._remember(ch[accepted], y[accepted], R[accepted])
            else:
                self._remember(ch, y, R)
            c["updates"] += 1
            return UpdateResult(ch, nu, S, nis, accepted, True)
        gate_reached = status != _compiled.REFUSED or n_acc > 0
        if gate_reached and n_acc < m:
            c["rejected_gate"] += m - n_acc
        if status == _compiled.REFUSED:
            c["refused_nonfinite"] += 1
            return UpdateResult(ch, nu, S, math.nan, np.zeros(m, bool), False)
        return UpdateResult(ch, nu, S, math.nan, accepted, False)  # GATED

    def _commit(self, z: np.ndarray, P: np.ndarray, symmetric: bool = False) -> bool:
        """Symmetrize (unless P is exactly symmetric already), zero fixed rows, guard,
        and store; False if refused."""
        if not symmetric:
            P = symmetrize(P)
        self._zero_fixed(P)
        if not (P.diagonal().min() >= 0.0 and _finite1(z) and _finite1(P)):
            return False
        self._z = z
        self._P = P
        return True

    def _apply_update(
        self,
        H: np.ndarray,
        nu: np.ndarray,
        R: np.ndarray,
        S: np.ndarray,
        aux: np.ndarray,
        idx: np.ndarray | None,
    ) -> float | None:
        """Eqs. 10-12: K = P H^T S^-1 (Cholesky solve), Joseph-form covariance."""
        P = self._P
        n = self.n
        PHt = aux if idx is None else aux[:, idx]
        B = np.empty((nu.size, n + 1))
        B[:, :n] = PHt.T
        B[:, n] = nu
        X = chol_solve(S, B)  # [K^T | S^-1 nu]
        K = X[:, :n].T
        Sinv_nu = X[:, n]
        z = self._z + PHt @ Sinv_nu
        IKH = eye(n) - K @ H
        if R.ndim == 1:
            Pn, sym = sandwich(IKH, P, K, R)  # Joseph: (I-KH) P (I-KH)^T + K R K^T
        else:
            Pn, sym = IKH @ P @ IKH.T + K @ R @ K.T, False
        if not self._commit(z, Pn, sym):
            return None
        return float(nu @ Sinv_nu)
