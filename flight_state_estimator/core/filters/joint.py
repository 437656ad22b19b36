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

from .base import CovarianceFilter, add_noise, chol_solve, sandwich

__all__ = ["JointFilter", "check_joint_structure"]


_B_ROWS: dict[tuple[int, int], np.ndarray] = {}


def check_joint_structure(A: np.ndarray, n_state: int) -> None:
    """Raise ValueError unless the b rows of A are [0, I] (b constant in the model)."""
    n = A.shape[0]
    key = (n, n_state)
    expected = _B_ROWS.get(key)
    if expected is None:
        expected = _B_ROWS[key] = np.eye(n)[n_state:]
    if not np.array_equal(A[n_state:], expected):
        raise ValueError("joint filters need A = [[Phi, G], [0, I]] (b rows of A must be [0, I])")


class JointFilter(CovarianceFilter):
    """Paper eqs. 10-18, covariance form."""

    name = "joint"

    _structure_checked = False

    def _remember(self, ch: np.ndarray, y: np.ndarray, R: np.ndarray) -> None:
        self._pending.add(ch, y, R)

    def pending_channels(self) -> np.ndarray:
        """Channels of the measurement the next predict will use (empty if none)."""
        return self._pending.channels()

    def _time_update(
        self, z_next: np.ndarray, A: np.ndarray, Gamma: np.ndarray, q: np.ndarray,
        t: float | None,
    ) -> bool:
        """Eqs. 13-18, grouped to few matrix products (identical algebra).

        With A = [[Phi, G], [0, I]]:  A P A^T + Gamma Q Gamma^T has x-x block eq. 16,
        b-x block [P21 P22][Phi^T; G^T] and b-b block P22 (+ random walk). The
        measurement terms of eqs. 17-18 are the rows C = Kb (A P H^T)^T = Kb H P A^T:
        C[:, :nx] = Kb H P [Phi^T; G^T] (eq. 18) and C[:, nx:] = Kb H [P12; P22]
        (eq. 17), subtracted from the b rows (and C[:, :nx]^T from the x-b block).
        """
        nx = self.n_state
        if not self._structure_checked:
            check_joint_structure(A, nx)
            self._structure_checked = True
        P = self._P
        # A P A^T + Gamma Q Gamma^T: eq. 16 block; b blocks before the Kb terms
        Pn, sym = sandwich(A, P, Gamma, q)
        z_new = z_next
        if self._pending:
            ch, y, R = self._pending.stacked()
            y_pred, H = self.measurement.predict(self._z.copy(), ch, t)
            H = np.asarray(H, dtype=float).reshape(ch.size, self.n)
            eta = np.asarray(self.measurement.residual(y, np.asarray(y_pred, float), ch), float)
            PHt = P @ H.T
            Rbar = add_noise(H @ PHt, R)  # R + H P H^T
            Kb = chol_solve(Rbar, PHt[nx:].T).T  # (15): [P21 P22] H^T Rbar^-1
            z_new = z_next.copy()
            z_new[nx:] += Kb @ eta  # (14); x from the model with the old b (13)
            C = Kb @ (A @ PHt).T  # Kb H P A^T
            Pn[nx:] -= C  # (17), (18)
            Pn[:nx, nx:] -= C[:, :nx].T
            sym = False
        if not self._commit(z_new, Pn, sym):
            return False
        self._pending.clear()
        return True
