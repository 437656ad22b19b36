"""The paper's joint filter in U-D factorized form (filter = "joint_ud").

P = U diag(d) U^T is never formed inside the filter (only by covariance()).

Measurement update: gating with the full prior S = F^T D F + R, F = U^T H^T;
then Bierman scalar updates of the accepted channels (a non-diagonal R is first
decorrelated with its Cholesky factor L: H' = L^-1 H, nu' = L^-1 nu, r' = 1).
The NIS is the sum of the sequential e_k^2 / alpha_k (= nu^T S^-1 nu).
The accepted channels, y and R are remembered for the next predict.

Time update (notes/ud-correlated-noise.md): with the pending measurement,
F = U^T H^T, H P H^T = F^T D F, [P21 P22] H^T = U_b D F, Kb = [P21 P22] H^T Rbar^-1
(eq. 15, Cholesky solve), x from the model with the old b (eq. 13), b += Kb eta
(eq. 14), and one Thornton MWGS of

    Y = [M U | Gamma | J],  weights (d, q, diag R),   M = A - J H,  J = [0; Kb]

(for a non-diagonal R the J columns are J L with unit weights), which gives
U' D' U'^T = M P M^T + Gamma Q Gamma^T + J R J^T = eqs. 16-18.
Without a pending measurement Y = [A U | Gamma], weights (d, q).

Speed: with numba (``ud.USE_NUMBA``), the measurement update after the innovation
(vector R) and the whole time update after the model calls are one compiled call
each (filters/_ud_compiled.py, same steps); the numpy code below is the reference
and the fallback.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import _ud_compiled as _udc
from . import ud
from .base import (
    Filter,
    UpdateResult,
    _finite,
    _mat,
    _vec,
    add_noise,
    chol_solve,
)
from .joint import check_joint_structure

__all__ = ["JointUDFilter"]


class JointUDFilter(Filter):
    """Paper eqs. 10-18, U-D factorized (Bierman + Thornton)."""

    name = "joint_ud"
    _structure_checked = False

    # ------------------------------------------------------------ representation
    def _init_cov(self, P0: np.ndarray) -> None:
        self._U, self._d = ud.udu(self._zero_fixed(np.array(P0, dtype=float, copy=True)))

    def _get_factors(self) -> tuple[np.ndarray, ...]:
        return (self._U.copy(), self._d.copy())

    def _set_factors(self, factors: tuple[np.ndarray, ...]) -> None:
        self._U, self._d = factors[0].copy(), factors[1].copy()

    def _cov(self) -> np.ndarray:
        return ud.udu_to_cov(self._U, self._d)

    def _var(self) -> np.ndarray:
        return (self._U * self._U) @ self._d

    def factors(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (U, d)."""
        return self._U.copy(), self._d.copy()

    def _innovation_cov(self, H: np.ndarray) -> tuple[np.ndarray, None]:
        F = self._U.T @ H.T  # H P H^T = F^T D F, P never formed
        return F.T @ (self._d[:, None] * F), None

    # ------------------------------------------------------------ pending measurement
    def _remember(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray) -> None:
        self._pending.add(ch, y, R)

    def pending_channels(self) -> np.ndarray:
        """Channels of the measurement the next predict will use (empty if none)."""
        return self._pending.channels()

    # ------------------------------------------------------------ measurement update
    @property
    def _compiled_update(self) -> Any:
        return self._update_kernel if _udc.use_kernels() else None

    def _update_kernel(self, ch: np.ndarray, y: np.ndarray, H: np.ndarray, nu: np.ndarray,
                       R: np.ndarray, gate: float) -> UpdateResult:
        """update() from the innovation on, in one compiled call (the same steps as
        _innovation_cov, the gate, _apply_update and the fixed-element hold)."""
        status, nis, S, accepted, n_acc = _udc.ud_update(  # z, U, d in place if applied
            self._z, self._U, self._d, H, nu, R, gate, self._fixed, self._fixed_value)
        c = self.counters
        m = ch.size
        if status == _udc.APPLIED:
            if n_acc == m:
                self._pending.add(ch, y, R)
            else:
                c["rejected_gate"] += m - n_acc
                self._pending.add(ch[accepted], y[accepted], R[accepted])
            c["updates"] += 1
            return UpdateResult(ch, nu, S, nis, accepted, True)
        if status == _udc.GATED:
            c["rejected_gate"] += m
            return UpdateResult(ch, nu, S, math.nan, accepted, False)
        if n_acc:  # refused after the gate (n_acc = 0: refused before it, S or nu)
            c["rejected_gate"] += m - n_acc
        c["refused_nonfinite"] += 1
        return UpdateResult(ch, nu, S, math.nan, np.zeros(m, bool), False)

    def _apply_update(
        self,
        H: np.ndarray,
        nu: np.ndarray,
        R: np.ndarray,
        S: np.ndarray,
        aux: None,
        idx: np.ndarray | None,
    ) -> float | None:
        """Bierman scalar updates of the accepted channels; returns the NIS."""
        if R.ndim == 1:
            Hs = np.ascontiguousarray(H)
            rs = R
            nus = nu
        else:
            L = np.linalg.cholesky(R)
            Hs = np.ascontiguousarray(np.linalg.solve(L, H))
            nus = np.linalg.solve(L, nu)
            rs = np.ones(nu.size)
        U = self._U.copy()
        d = self._d.copy()
        z = self._z.copy()
        nis = ud.bierman_sequence(U, d, z, Hs, np.asarray(rs, float), np.asarray(nus, float))
        if not (d.min() >= 0.0 and _finite(U, d, z) and np.isfinite(nis)):
            return None
        self._U, self._d, self._z = U, d, z
        return float(nis)

    # ------------------------------------------------------------ time update
    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray,
        t: float | None,
    ) -> bool:
        nx = self.n_state
        if not self._structure_checked:
            check_joint_structure(A, nx)
            self._structure_checked = True
        if _udc.use_kernels():
            return self._time_update_kernel(z_next, A, Gamma, q, t)
        U, d = self._U, self._d
        z_new = z_next
        if self._pending:
            ch, y, R = self._pending.stacked()
            m = ch.size
            y_pred, H = self.measurement.predict(self._z.copy(), ch, t)
            H = np.asarray(H, dtype=float).reshape(m, self.n)
            eta = np.asarray(self.measurement.residual(y, np.asarray(y_pred, float), ch), float)
            F = U.T @ H.T  # (n, m)
            DF = d[:, None] * F
            Rbar = add_noise(F.T @ DF, R)  # R + H P H^T
            Kb = chol_solve(Rbar, DF.T @ U[nx:].T).T  # (15): [P21 P22] H^T = U_b D F
            z_new = z_next.copy()
            z_new[nx:] += Kb @ eta  # (14); x from the model with the old b (13)
            if R.ndim == 1:
                Jc, wj = Kb, R
            else:
                Jc, wj = Kb @ np.linalg.cholesky(R), np.ones(m)
            # MWGS of [M U | Gamma | J], M = A - [0; Kb] H, weights (d, q, wj)
            U_new, d_new = ud.ud_time_update(U, d, A, Gamma, q, nx, Kb, H, Jc, wj)
        else:
            U_new, d_new = ud.ud_time_update(U, d, A, Gamma, q, nx)
        # A NaN/inf anywhere in Y or the weights reaches d (a non-finite pivot is kept) or U.
        if not _finite(d_new, U_new, z_new):
            return False
        self._U, self._d, self._z = U_new, d_new, z_new
        self._pending.clear()
        return True

    def _time_update_kernel(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray,
        t: float | None,
    ) -> bool:
        """_time_update after the model calls in one compiled call (the same steps)."""
        n = self.n
        pending = self._pending
        if pending:
            ch, y, R = pending.stacked()
            m = ch.size
            eta, H = self.measurement.innovation(self._z, y, ch, t)  # residual and H in one
            H = _mat(H, m, n)
            eta = _vec(eta)
        else:
            H, eta, R = _no_measurement(n)
        if not _udc.ud_predict(  # U, d, z updated in place unless refused
                self._U, self._d, self._z, A, Gamma, q, z_next, self.n_state, H, eta, R):
            return False
        pending.clear()
        return True


_NONE: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _no_measurement(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H (0, n), eta (0,), R (0,)): no pending measurement (cached; empty, so
    nothing can be written to them)."""
    e = _NONE.get(n)
    if e is None:
        e = _NONE[n] = (np.zeros((0, n)), np.zeros(0), np.zeros(0))
    return e
