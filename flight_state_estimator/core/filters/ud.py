"""U-D factorization primitives: factor, Bierman measurement update, Thornton MWGS.

P = U diag(d) U^T with U unit upper triangular and d >= 0.

- :func:`udu` factors a symmetric positive semi-definite P.
- :func:`bierman_update` is Bierman's scalar measurement update (ESL ``umeas``).
- :func:`thornton_mwgs` is Thornton's modified weighted Gram-Schmidt time update
  (ESL ``wgsg``): given Y (n, N) and weights w (N,) >= 0 it returns U, d with
  U diag(d) U^T = Y diag(w) Y^T, never forming that product.

All routines accept zero entries of d / w: a zero pivot gives a zero column of U
(no division by zero), which is how fixed (zero-variance) elements are carried.

Speed: the inner loops are vectorized with numpy. If numba is importable, compiled
kernels of the same algorithms are used instead (numba is optional; the switch is
core/jit.py: ``jit.USE_NUMBA = False``, or ``FSE_NO_NUMBA=1`` before import, forces the
pure-numpy path); both paths agree to round-off (~1e-15 relative).
"""

from __future__ import annotations

import numpy as np

from .. import jit

__all__ = [
    "bierman_sequence",
    "bierman_update",
    "thornton_mwgs",
    "ud_time_update",
    "udu",
    "udu_to_cov",
]


_use_numba = jit.enabled


# ----------------------------------------------------------------------------------
# Factor and reconstruction
# ----------------------------------------------------------------------------------


def udu(P: np.ndarray, *, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Factor a symmetric PSD matrix P = U diag(d) U^T (U unit upper triangular).

    A pivot that is zero (or negative within ``tol`` times the largest diagonal
    element, i.e. round-off) gives d_j = 0 and a zero column of U. A clearly
    negative pivot raises ValueError (P not positive semi-definite).
    """
    P = np.array(P, dtype=float, copy=True)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ValueError("P must be square")
    if not np.isfinite(P).all():
        raise ValueError("P must be finite")
    n = P.shape[0]
    P = 0.5 * (P + P.T)
    scale = float(np.max(np.abs(np.diagonal(P)))) if n else 0.0
    U = np.eye(n)
    d = np.zeros(n)
    for j in range(n - 1, -1, -1):
        dj = P[j, j]
        if dj > 0.0:
            d[j] = dj
            if j:
                col = P[:j, j] / dj
                U[:j, j] = col
                P[:j, :j] -= dj * np.outer(col, col)
        elif dj < -tol * scale:
            raise ValueError(f"P is not positive semi-definite (pivot {j} = {dj:g})")
        # else: zero pivot -> d_j = 0, column j of U stays zero
    return U, d


def udu_to_cov(U: np.ndarray, d: np.ndarray) -> np.ndarray:
    """P = U diag(d) U^T, exactly symmetric."""
    P = (U * d) @ U.T
    return 0.5 * (P + P.T)


# ----------------------------------------------------------------------------------
# Bierman scalar measurement update
# ----------------------------------------------------------------------------------


def _bierman_np(
    U: np.ndarray, d: np.ndarray, h: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One scalar update, vectorized: returns (U_new, d_new, gain K, alpha).

    Same arithmetic as Bierman's column recursion: with f = U^T h, v = d f,
    alpha_j = r + sum_{k<=j} f_k v_k, the unscaled gain after column j-1 restricted
    to rows i < j is b_i = sum_{i<=k<j} U_ik v_k, i.e. a row-wise cumulative sum
    of U diag(v) (U is exactly zero below the diagonal).
    """
    f = h @ U
    v = d * f
    alpha = r + np.cumsum(f * v)
    a_prev = np.empty_like(alpha)
    a_prev[0] = r
    a_prev[1:] = alpha[:-1]
    d_new = d * (a_prev / alpha)
    lam = -f / a_prev
    C = np.cumsum(U * v, axis=1)
    U_new = U.copy()
    U_new[:, 1:] += C[:, :-1] * lam[1:]
    K = C[:, -1] / alpha[-1]
    return U_new, d_new, K, alpha[-1]


def _bierman_seq_np(
    U: np.ndarray, d: np.ndarray, x: np.ndarray, Hs: np.ndarray, rs: np.ndarray, nus: np.ndarray
) -> float:
    """Sequential scalar updates in place; nus are residuals at the prior x."""
    x0 = x.copy()
    nis = 0.0
    for k in range(Hs.shape[0]):
        h = Hs[k]
        res = nus[k] - h @ (x - x0)
        U_new, d_new, K, alpha = _bierman_np(U, d, h, rs[k])
        U[...] = U_new
        d[...] = d_new
        x += K * res
        nis += res * res / alpha
    return nis


def _bierman_seq_py(
    U: np.ndarray, d: np.ndarray, x: np.ndarray, Hs: np.ndarray, rs: np.ndarray, nus: np.ndarray
) -> float:  # pragma: no cover - compiled by numba; the loops mirror Bierman's umeas
    n = x.shape[0]
    m = Hs.shape[0]
    x0 = x.copy()
    f = np.empty(n)
    v = np.empty(n)
    b = np.empty(n)
    nis = 0.0
    for k in range(m):
        res = nus[k]
        for i in range(n):
            res -= Hs[k, i] * (x[i] - x0[i])
        for j in range(n):
            s = Hs[k, j]
            for i in range(j):
                s += U[i, j] * Hs[k, i]
            f[j] = s
            v[j] = d[j] * s
        alpha = rs[k]
        for j in range(n):
            a_prev = alpha
            alpha = a_prev + f[j] * v[j]
            d[j] = d[j] * (a_prev / alpha)
            lam = -f[j] / a_prev
            vj = v[j]
            for i in range(j):
                uij = U[i, j]
                U[i, j] = uij + lam * b[i]
                b[i] += vj * uij
            b[j] = vj
        g = res / alpha
        for i in range(n):
            x[i] += b[i] * g
        nis += res * g
    return nis


def bierman_sequence(
    U: np.ndarray, d: np.ndarray, x: np.ndarray, Hs: np.ndarray, rs: np.ndarray, nus: np.ndarray
) -> None:
    """m sequential scalar Bierman updates, IN PLACE on U, d, x.

    Hs (m, n) rows, rs (m,) > 0 variances, nus (m,) residuals evaluated at the
    prior x; each later residual is corrected linearly for the earlier updates
    (nu_k - h_k (x - x_prior)), so the sequence equals one batch update with
    uncorrelated noise. Arrays must be float64 and C-contiguous. Returns the
    NIS of the sequence, sum_k e_k^2 / alpha_k (= nu^T S^-1 nu of the batch).
    """
    if _use_numba():
        return float(_bierman_seq_nb(U, d, x, Hs, rs, nus))
    return _bierman_seq_np(U, d, x, Hs, rs, nus)


def bierman_update(
    U: np.ndarray, d: np.ndarray, x: np.ndarray, h_row: np.ndarray, r: float, residual: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bierman's scalar measurement update; returns new (U, d, x) (inputs untouched).

    Measurement y = h_row x + v, var(v) = r > 0; ``residual`` = y - h_row x.
    Zero entries of d are allowed (their gain is exactly zero).
    """
    r = float(r)
    if not r > 0.0:
        raise ValueError("measurement variance r must be > 0")
    U = np.array(U, dtype=float, order="C", copy=True)
    d = np.array(d, dtype=float, copy=True)
    x = np.array(x, dtype=float, copy=True)
    Hs = np.ascontiguousarray(np.reshape(h_row, (1, -1)), dtype=float)
    bierman_sequence(U, d, x, Hs, np.array([r]), np.array([float(residual)]))
    return U, d, x


# ----------------------------------------------------------------------------------
# Thornton modified weighted Gram-Schmidt
# ----------------------------------------------------------------------------------


def _mwgs_np(Y: np.ndarray, w: np.ndarray, U: np.ndarray, d: np.ndarray) -> None:
    """MWGS, rows from the last to the first; Y is overwritten; U must be eye(n)."""
    for j in range(Y.shape[0] - 1, -1, -1):
        yj = Y[j]
        c = yj * w
        dj = float(yj @ c)
        if dj > 0.0:
            d[j] = dj
            if j:
                col = (Y[:j] @ c) / dj
                U[:j, j] = col
                Y[:j] -= col[:, None] * yj
        else:
            d[j] = dj if dj != dj else 0.0  # keep NaN visible; zero pivot -> 0


def _mwgs_py(
    Y: np.ndarray, w: np.ndarray, U: np.ndarray, d: np.ndarray
) -> None:  # pragma: no cover - compiled by numba; mirrors _mwgs_np
    n, N = Y.shape
    c = np.empty(N)
    for j in range(n - 1, -1, -1):
        dj = 0.0
        for k in range(N):
            c[k] = Y[j, k] * w[k]
            dj += Y[j, k] * c[k]
        if dj > 0.0:
            d[j] = dj
            for i in range(j):
                s = 0.0
                for k in range(N):
                    s += Y[i, k] * c[k]
                s /= dj
                U[i, j] = s
                for k in range(N):
                    Y[i, k] -= s * Y[j, k]
        elif dj != dj:
            d[j] = dj
        else:
            d[j] = 0.0


def _thornton_inplace(Y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Internal: Y (float64, C-contiguous) is overwritten; no validation."""
    n = Y.shape[0]
    U = np.eye(n)
    d = np.zeros(n)
    if _use_numba():
        _mwgs_nb(Y, w, U, d)
    else:
        _mwgs_np(Y, w, U, d)
    return U, d


def thornton_mwgs(Y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thornton MWGS: (U, d) with U diag(d) U^T = Y diag(w) Y^T; Y (n, N), w (N,) >= 0.

    Rows whose weighted norm is zero give d_j = 0 and a zero column of U.
    """
    Y = np.array(Y, dtype=float, order="C", copy=True)
    w = np.ascontiguousarray(w, dtype=float).reshape(-1)
    if Y.ndim != 2 or Y.shape[1] != w.size:
        raise ValueError("Y must be (n, N) and w (N,)")
    if (w < 0.0).any():
        raise ValueError("weights must be >= 0")
    return _thornton_inplace(Y, w)


# ----------------------------------------------------------------------------------
# Complete U-D time update (Y assembly + MWGS)
# ----------------------------------------------------------------------------------


def _time_update_np(
    U: np.ndarray,
    d: np.ndarray,
    A: np.ndarray,
    Gamma: np.ndarray,
    q: np.ndarray,
    nx: int,
    Kb: np.ndarray,
    H: np.ndarray,
    Jc: np.ndarray,
    wj: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    n = U.shape[0]
    nw = Gamma.shape[1]
    mj = Jc.shape[1]
    Y = np.empty((n, n + nw + mj))
    if Kb.shape[1]:
        M = A.copy()
        M[nx:] -= Kb @ H
        Y[:, :n] = M @ U
    else:
        Y[:, :n] = A @ U
    Y[:, n : n + nw] = Gamma
    if mj:
        Y[:nx, n + nw :] = 0.0
        Y[nx:, n + nw :] = Jc
    w = np.concatenate((d, q, wj))
    U_new = np.eye(n)
    d_new = np.zeros(n)
    _mwgs_np(Y, w, U_new, d_new)
    return U_new, d_new


def _time_update_py(
    U: np.ndarray,
    d: np.ndarray,
    A: np.ndarray,
    Gamma: np.ndarray,
    q: np.ndarray,
    nx: int,
    Kb: np.ndarray,
    H: np.ndarray,
    Jc: np.ndarray,
    wj: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled by numba
    n = U.shape[0]
    nw = Gamma.shape[1]
    mk = Kb.shape[1]
    mj = Jc.shape[1]
    N = n + nw + mj
    Y = np.zeros((n, N))
    w = np.empty(N)
    row = np.empty(n)
    for i in range(n):
        # row i of M = A - [0; Kb] H
        for k in range(n):
            row[k] = A[i, k]
        if i >= nx:
            for c in range(mk):
                kb = Kb[i - nx, c]
                for k in range(n):
                    row[k] -= kb * H[c, k]
        # Y[i, :n] = (M U)[i, :], U unit upper triangular
        for j in range(n):
            s = row[j]
            for k in range(j):
                s += row[k] * U[k, j]
            Y[i, j] = s
        for k in range(nw):
            Y[i, n + k] = Gamma[i, k]
        if i >= nx:
            for k in range(mj):
                Y[i, n + nw + k] = Jc[i - nx, k]
    for k in range(n):
        w[k] = d[k]
    for k in range(nw):
        w[n + k] = q[k]
    for k in range(mj):
        w[n + nw + k] = wj[k]
    U_new = np.eye(n)
    d_new = np.zeros(n)
    _mwgs_core(Y, w, U_new, d_new)
    return U_new, d_new


_F8 = np.dtype(float)
_EMPTY: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}


def _contig(a: np.ndarray) -> np.ndarray:
    """a as a C-contiguous float64 array (itself when it already is one)."""
    if a.__class__ is np.ndarray and a.dtype == _F8 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=float)


def _empty_operands(n: int, nb: int) -> tuple[np.ndarray, ...]:
    """(Kb, H, Jc, wj) with no columns (read-only, cached)."""
    e = _EMPTY.get((n, nb))
    if e is None:
        e = (np.zeros((nb, 0)), np.zeros((0, n)), np.zeros((nb, 0)), np.zeros(0))
        for a in e:
            a.flags.writeable = False
        _EMPTY[(n, nb)] = e
    return e


def ud_time_update(
    U: np.ndarray,
    d: np.ndarray,
    A: np.ndarray,
    Gamma: np.ndarray,
    q: np.ndarray,
    nx: int = 0,
    Kb: np.ndarray | None = None,
    H: np.ndarray | None = None,
    Jc: np.ndarray | None = None,
    wj: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One Thornton MWGS time update of the U-D factors of P (n,n):

        U' D' U'^T = M P M^T + Gamma diag(q) Gamma^T + J diag(wj) J^T,
        M = A - [0; Kb] H,  J = [0; Jc]  (zero rows for the first nx elements),

    i.e. MWGS of Y = [M U | Gamma | J] with weights (d, q, wj). Without Kb/H/Jc
    it is the ordinary update Y = [A U | Gamma]. P is never formed.
    """
    n = U.shape[0]
    f = _contig
    U, d, A, Gamma, q = f(U), f(d), f(A), f(Gamma), f(q)
    nb = n - nx
    if Kb is None and Jc is None:  # the ordinary update: cached empty operands
        Kb, H, Jc, wj = _empty_operands(n, nb)
    else:
        Kb = np.zeros((nb, 0)) if Kb is None else f(Kb)
        H = np.zeros((Kb.shape[1], n)) if H is None else f(H)
        Jc = np.zeros((nb, 0)) if Jc is None else f(Jc)
        wj = np.zeros(Jc.shape[1]) if wj is None else f(wj)
    if _use_numba():
        return _time_update_nb(U, d, A, Gamma, q, int(nx), Kb, H, Jc, wj)
    return _time_update_np(U, d, A, Gamma, q, int(nx), Kb, H, Jc, wj)


if jit.HAVE_NUMBA:
    _jit = jit.njit
    _bierman_seq_nb = _jit(_bierman_seq_py)
    _mwgs_nb = _jit(_mwgs_py)
    _mwgs_core = _mwgs_nb  # called from inside the compiled time update
    _time_update_nb = _jit(_time_update_py)
else:  # pragma: no cover
    _bierman_seq_nb = _bierman_seq_py
    _mwgs_nb = _mwgs_py
    _mwgs_core = _mwgs_py
    _time_update_nb = _time_update_py
