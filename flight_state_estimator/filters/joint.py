"""The paper's joint state and parameter filter, covariance form (filter = "joint").

Measurement update: eqs. 10-12 (Kalman gain by solve, Joseph form). The filter
remembers the accepted channels, y and R of the updates since the last predict.

Time update k -> k+1 with that pending measurement (eqs. 13-18):

    eta   = residual(y_k, h(z_{k/k}))               post-fit residual
    Rbar  = R_k + H P_{k/k} H^T
    Kb    = [P21 P22] H^T Rbar^-1                   (15)
    x'    = f(x_{k/k}, b_{k/k}, u)                  (13)  (old b)
    b'    = b_{k/k} + Kb eta                        (14)
    P11'  = Phi P11 Phi^T + Gamma Q Gamma^T + Phi P12 G^T + G P22 G^T + G P21 Phi^T  (16)
    P22'  = P22 - [P21 P22] H^T Rbar^-1 H [P12; P22]                               (17)
    P21'  = ([P21 P22] - Kb H P) [Phi^T; G^T]                                      (18)

with A = [[Phi, G], [0, I]] from the process model; a random-walk part of
Gamma diag(q) Gamma^T on b (nonzero b rows of Gamma) is added to the b blocks.
Without a pending measurement Kb = 0 and this is the ordinary time update.
Equivalently P' = M P M^T + W Dw W^T, M = A - [0; Kb] H, W = blkdiag(Gamma, Kb),
Dw = blkdiag(Q, R) (see notes/ud-correlated-noise.md; asserted in the tests).
"""

from __future__ import annotations

import numpy as np

from .base import CovarianceFilter, PendingMeasurement

__all__ = ["JointFilter", "check_joint_structure"]


def check_joint_structure(A: np.ndarray, n_state: int) -> None:
    """Raise ValueError unless the b rows of A are [0, I] (b constant in the model)."""
    nx = n_state
    Ab = A[nx:]
    if Ab.size and (
        np.count_nonzero(Ab[:, :nx]) or not np.array_equal(Ab[:, nx:], np.eye(A.shape[0] - nx))
    ):
        raise ValueError("joint filters need A = [[Phi, G], [0, I]] (b rows of A must be [0, I])")


class JointFilter(CovarianceFilter):
    """Paper eqs. 10-18, covariance form."""

    name = "joint"

    def _clear_pending(self) -> None:
        self._pending = PendingMeasurement()

    def _remember(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray, r_diag: bool) -> None:
        self._pending.add(ch, y, R, r_diag)

    def pending_channels(self) -> np.ndarray:
        """Channels of the measurement the next predict will use (empty if none)."""
        return self._pending.stacked()[0] if self._pending else np.zeros(0, dtype=np.intp)

    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray
    ) -> bool:
        nx = self.n_state
        check_joint_structure(A, nx)
        P = self._P
        z = self._z
        Phi, G = A[:nx, :nx], A[:nx, nx:]
        P11, P12 = P[:nx, :nx], P[:nx, nx:]
        P21, P22 = P[nx:, :nx], P[nx:, nx:]
        Gx = Gamma[:nx]
        # (16)
        P11n = (
            Phi @ P11 @ Phi.T + (Gx * q) @ Gx.T + Phi @ P12 @ G.T + G @ P22 @ G.T + G @ P21 @ Phi.T
        )
        Pb = P[nx:]  # [P21 P22]
        Ax = A[:nx]  # [Phi G]
        z_new = z_next.copy()
        if self._pending:
            ch, y, R, _ = self._pending.stacked()
            y_pred, H = self.measurement.predict(z.copy(), ch)
            H = np.asarray(H, dtype=float).reshape(ch.size, self.n)
            eta = np.asarray(self.measurement.residual(y, np.asarray(y_pred, float), ch), float)
            PHt = P @ H.T
            Rbar = R + H @ PHt
            PbHt = PHt[nx:]  # [P21 P22] H^T
            Kb = np.linalg.solve(Rbar, PbHt.T).T  # (15)
            z_new[nx:] = z_next[nx:] + Kb @ eta  # (14); x from propagate with old b (13)
            P22n = P22 - Kb @ PbHt.T  # (17)
            P21n = (Pb - Kb @ PHt.T) @ Ax.T  # (18)
        else:
            P22n = P22.copy()
            P21n = Pb @ Ax.T
        Gb = Gamma[nx:]
        if Gb.size and np.count_nonzero(Gb):
            Gq = Gamma * q
            P22n += Gq[nx:] @ Gb.T
            P21n += Gq[nx:] @ Gx.T
        Pn = np.empty_like(P)
        Pn[:nx, :nx] = P11n
        Pn[nx:, :nx] = P21n
        Pn[:nx, nx:] = P21n.T
        Pn[nx:, nx:] = P22n
        if not self._commit(z_new, Pn):
            return False
        self._pending.clear()
        return True
