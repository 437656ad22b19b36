"""Compiled (numba) steps of the covariance-form filters; generic linear algebra only.

- :func:`sandwich`: T P T^T + G diag(w) G^T, skipping the exact zeros of T and G;
- :func:`cov_predict`: the whole covariance time update in one call: the
  sandwich, symmetrized, fixed rows and columns zeroed, and the filters' guards
  (negative or NaN noise variance, negative variance, non-finite result);
- :func:`cov_update`: the whole measurement update in one call, in place: S = H P H^T
  + R, the per-channel gate, Cholesky solve of the accepted channels, Joseph-form
  covariance (as a rank-m update), the guards, the NIS.

They are used only while core/jit.py enables numba; the numpy code in
base.py is the reference and the fallback, and the tests check that both agree
to round-off. A skipped term is 0 * (finite) = 0, so only the summation order
differs from the dense products.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from . import ud as _ud

__all__ = ["HAVE_KERNELS", "cov_predict", "cov_update", "sandwich"]

HAVE_KERNELS = jit.HAVE_NUMBA

# status codes of cov_update
APPLIED, GATED, REFUSED = 0, 1, 2


def _product_py(
    T: np.ndarray, TP: np.ndarray, G: np.ndarray, w: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled by numba
    """0.5 (M + M^T), M = T (TP)^T + G diag(w) G^T, skipping the exact zeros of T and G.

    With TP = T P for a symmetric P this is T P T^T + G diag(w) G^T.
    """
    n = TP.shape[0]
    nw = G.shape[1]
    # M = T (T P)^T: rows of T times columns of (T P)^T
    TPt = np.ascontiguousarray(TP.T)
    M = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            t = T[i, k]
            if t != 0.0:
                for j in range(n):
                    M[i, j] += t * TPt[k, j]
    rows = np.empty(n, dtype=np.int64)
    for k in range(nw):
        m = 0
        for i in range(n):
            if G[i, k] != 0.0:
                rows[m] = i
                m += 1
        wk = w[k]
        for a in range(m):
            ra = rows[a]
            ga = G[ra, k] * wk
            for b in range(m):
                rb = rows[b]
                M[ra, rb] += ga * G[rb, k]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (M[i, j] + M[j, i])
    return out


def _sandwich_py(
    T: np.ndarray, P: np.ndarray, G: np.ndarray, w: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled by numba
    """0.5 (M + M^T), M = T P T^T + G diag(w) G^T, skipping the exact zeros of T and G.

    P must be symmetric and finite (the filters' invariant).
    """
    n = P.shape[0]
    TP = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            t = T[i, k]
            if t != 0.0:
                for j in range(n):
                    TP[i, j] += t * P[k, j]
    return _product_core(T, TP, G, w)


def _guard_py(P: np.ndarray, z: np.ndarray, fixed: np.ndarray) -> bool:  # pragma: no cover
    """Zero the fixed rows and columns of P (in place); True if z and P are finite and
    every variance is >= 0 (the filters' commit guard)."""
    n = P.shape[0]
    for i in range(n):
        if fixed[i]:
            for j in range(n):
                P[i, j] = 0.0
                P[j, i] = 0.0
    for i in range(n):
        if not P[i, i] >= 0.0:
            return False
        if not math.isfinite(z[i]):
            return False
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
    return True


def _cov_predict_py(
    A: np.ndarray, P: np.ndarray, G: np.ndarray, w: np.ndarray, z: np.ndarray,
    fixed: np.ndarray,
) -> tuple[np.ndarray, bool]:  # pragma: no cover - compiled by numba
    """(A P A^T + G diag(w) G^T symmetrized with fixed rows zeroed, ok)."""
    for k in range(w.shape[0]):
        if not w[k] >= 0.0:  # negative or NaN noise variance
            return P, False
    Pn = _sandwich_core(A, P, G, w)
    return Pn, _guard_core(Pn, z, fixed)


def _gate_py(
    nu: np.ndarray, S: np.ndarray, gate: float, accepted: np.ndarray, idx: np.ndarray
) -> int:  # pragma: no cover - compiled by numba
    """The innovation gate: channels with nu_i^2 <= gate^2 S_ii are marked in ``accepted``
    and their indices written to idx[:na]; returns na (shared by both update kernels)."""
    g2 = gate * gate
    na = 0
    for a in range(nu.shape[0]):
        if nu[a] * nu[a] <= g2 * S[a, a]:
            accepted[a] = True
            idx[na] = a
            na += 1
    return na


def _cov_update_py(
    z: np.ndarray, P: np.ndarray, H: np.ndarray, nu: np.ndarray, R: np.ndarray, gate: float,
    fixed: np.ndarray, fixed_value: np.ndarray, S: np.ndarray, accepted: np.ndarray,
) -> tuple[int, float]:  # pragma: no cover - compiled by numba
    """(status, nis) of one measurement update, R as variances; z, P in place; S (m, m)
    and accepted (m,) bool, all False, are outputs the caller allocates (cheaper than
    new arrays returned from the compiled code).

    Same steps as Filter.update with CovarianceFilter._apply_update: S = H P H^T + R;
    refused if a diagonal of S is not > 0 or nu, S are not finite; channels with
    nu_i^2 > gate^2 S_ii rejected; the accepted ones applied together with
    K = P H^T S^-1 (Cholesky) and the Joseph form; refused if S of the accepted
    channels is not positive definite or the result fails the guard (``accepted``
    then still says which channels passed the gate). Only an applied update
    changes z and P.
    """
    n = P.shape[0]
    m = H.shape[0]
    HP = np.zeros((m, n))  # H P = (P H^T)^T (P symmetric)
    for c in range(m):
        for k in range(n):
            h = H[c, k]
            if h != 0.0:
                for j in range(n):
                    HP[c, j] += h * P[k, j]
    ok = True
    for a in range(m):
        if not math.isfinite(nu[a]):
            ok = False
        for c in range(m):
            s = 0.0
            for k in range(n):
                h = H[c, k]
                if h != 0.0:
                    s += HP[a, k] * h
            S[a, c] = s
        S[a, a] += R[a]
    for a in range(m):
        if not S[a, a] > 0.0:
            ok = False
        for c in range(m):
            if not math.isfinite(S[a, c]):
                ok = False
    if not ok:
        return REFUSED, math.nan
    idx = np.empty(m, dtype=np.int64)
    na = _gate_core(nu, S, gate, accepted, idx)
    if na == 0:
        return GATED, math.nan
    # Cholesky of S over the accepted channels (upper triangle, as LAPACK dposv)
    L = np.zeros((na, na))
    for j in range(na):
        s = S[idx[j], idx[j]]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return REFUSED, math.nan
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, na):
            s = S[idx[j], idx[i]]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    # X = S^-1 [H P | nu] over the accepted channels: K^T = X[:, :n], S^-1 nu = X[:, n]
    X = np.empty((na, n + 1))
    for a in range(na):
        for j in range(n):
            X[a, j] = HP[idx[a], j]
        X[a, n] = nu[idx[a]]
    for a in range(na):  # forward: L y = b
        for k in range(a):
            lak = L[a, k]
            for j in range(n + 1):
                X[a, j] -= lak * X[k, j]
        inv = 1.0 / L[a, a]
        for j in range(n + 1):
            X[a, j] *= inv
    for a in range(na - 1, -1, -1):  # back: L^T x = y
        for k in range(a + 1, na):
            lka = L[k, a]
            for j in range(n + 1):
                X[a, j] -= lka * X[k, j]
        inv = 1.0 / L[a, a]
        for j in range(n + 1):
            X[a, j] *= inv
    zn = z.copy()
    nis = 0.0
    for a in range(na):
        c = idx[a]
        sn = X[a, n]
        nis += nu[c] * sn
        for j in range(n):
            zn[j] += HP[c, j] * sn  # z + P H^T S^-1 nu
    # Joseph form, low rank: with TP = (I - K H) P = P - K (H P) and V = TP H^T,
    # (I - K H) P (I - K H)^T + K R K^T = TP + (K R - V) K^T
    Pn = P.copy()
    for i in range(n):
        for a in range(na):
            kia = X[a, i]
            if kia != 0.0:
                hp = HP[idx[a]]
                for j in range(n):
                    Pn[i, j] -= kia * hp[j]
    V = np.zeros((n, na))
    for a in range(na):
        c = idx[a]
        for k in range(n):
            h = H[c, k]
            if h != 0.0:
                for i in range(n):
                    V[i, a] += Pn[i, k] * h
    for i in range(n):
        for a in range(na):
            q = X[a, i] * R[idx[a]] - V[i, a]
            if q != 0.0:
                for j in range(n):
                    Pn[i, j] += q * X[a, j]
    for i in range(n):
        for j in range(i):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = v
            Pn[j, i] = v
    if not _guard_core(Pn, zn, fixed):
        return REFUSED, math.nan
    for i in range(n):
        z[i] = fixed_value[i] if fixed[i] else zn[i]
        for j in range(n):
            P[i, j] = Pn[i, j]
    return APPLIED, nis


if jit.HAVE_NUMBA:
    _product_core = _ud._jit(_product_py)
    _sandwich_core = _ud._jit(_sandwich_py)
    _guard_core = _ud._jit(_guard_py)
    _gate_core = _ud._jit(_gate_py)
    _cov_predict_nb = _ud._jit(_cov_predict_py)
    _cov_update_nb = _ud._jit(_cov_update_py)
else:  # pragma: no cover
    _product_core = _product_py
    _sandwich_core = _sandwich_py
    _guard_core = _guard_py
    _gate_core = _gate_py
    _cov_predict_nb = _cov_predict_py
    _cov_update_nb = _cov_update_py


cov_update_kernel = _cov_update_nb
"""The compiled update itself (cov_update's, with its output arrays given), for compiled
code that computes the innovation first in the same call (models/_jit.py)."""


def use_kernels() -> bool:
    """True when the compiled kernels are to be used (core/jit.py)."""
    return jit.enabled()


def sandwich(
    T: np.ndarray, P: np.ndarray, G: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, bool]:
    """(T P T^T + G diag(w) G^T, exactly symmetric?) for symmetric P; w (k,) >= 0.

    With numba: one compiled kernel that skips the exact zeros of T and G (the
    sparse rows [0, I] of A, the identity part of I - K H, the unit columns of
    Gamma) and returns the symmetrized result. Without: the dense numpy products
    (not yet symmetrized).
    """
    if jit.enabled():
        c = np.ascontiguousarray
        return _sandwich_core(c(T), P, c(G), c(w)), True
    return T @ P @ T.T + (G * w) @ G.T, False


def cov_predict(
    A: np.ndarray, P: np.ndarray, G: np.ndarray, w: np.ndarray, z: np.ndarray,
    fixed: np.ndarray,
) -> tuple[np.ndarray, bool]:
    """Compiled covariance time update: (P', ok); P' = A P A^T + G diag(w) G^T, symmetric,
    fixed rows and columns zero. ok is False (P' meaningless) if a noise variance is
    negative or NaN, a variance of P' is negative, or z or P' is not finite."""
    c = np.ascontiguousarray
    return _cov_predict_nb(c(A), P, c(G), c(w), z, fixed)


def cov_update(
    z: np.ndarray, P: np.ndarray, H: np.ndarray, nu: np.ndarray, R: np.ndarray, gate: float,
    fixed: np.ndarray, fixed_value: np.ndarray,
) -> tuple[int, float, np.ndarray, np.ndarray]:
    """Compiled measurement update (R as variances): (status, nis, S, accepted).

    status: APPLIED (z and P, updated in place, are the new estimate), GATED (no
    channel passed the gate) or REFUSED (non-finite or not positive definite); z and
    P are left as they were unless APPLIED. ``accepted`` is the gate's verdict per
    channel (all False when S itself was refused, before the gate).
    """
    c = np.ascontiguousarray
    m = nu.shape[0]
    S = np.empty((m, m))
    accepted = np.zeros(m, dtype=bool)
    status, nis = _cov_update_nb(z, P, c(H), c(nu), c(R), float(gate), fixed, fixed_value,
                                 S, accepted)
    return status, nis, S, accepted
