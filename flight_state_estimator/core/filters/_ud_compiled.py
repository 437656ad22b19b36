"""Compiled (numba) steps of the U-D joint filter (filter = "joint_ud").

- :func:`ud_update`: the whole measurement update (R as variances) in one call:
  S = F^T D F + R with F = U^T H^T, the guards on S and nu, the per-channel gate,
  Bierman scalar updates of the accepted channels (each residual corrected for the
  earlier ones), the NIS, the guards on the result, fixed elements held.
- :func:`ud_predict`: the whole time update in one call: with a pending measurement
  F = U^T H^T, Rbar = F^T D F + R, Kb = (U_b D F) Rbar^-1 (Cholesky), b += Kb eta,
  J = Kb (R variances) or Kb chol(R) (unit weights); then Y = [M U | Gamma | J],
  M = A - [0; Kb] H, and Thornton's MWGS with weights (d, q, wj); the guards.
  Without a pending measurement Y = [A U | Gamma].

Same algorithms as ``ud.py`` and ``joint_ud.py`` (the numpy reference, used without
numba or with ``jit.USE_NUMBA = False``), arranged for speed; the results differ by
round-off only (summation order), checked in test/unit/test_ud_compiled.py:

- MWGS works on the active part of Y only: processing rows from the last to the
  first, a column k stays zero below its last nonzero row top(k) (fill-in only moves
  upwards), so with the columns sorted by top(k), descending, row j's nonzeros lie in
  a prefix of the columns. This skips exactly the zero work (e.g. a random-walk
  column e_r in every step below row r, the state-noise columns in the parameter
  rows) without a branch in the inner loops. Columns with zero weight (fixed
  elements: d_j = 0; q_k = 0) are dropped: they never enter a pivot or U.
- The dense products of the time update (M U, (D F)^T U_b^T, Kb H, Kb L) are BLAS calls
  (numba's ``@``), in the numpy path's association; the small ones with m rows
  (F^T = H U, F^T D F) are loops over full-length rows, skipping the exact zeros of
  H (0 * finite = 0). To keep the guards' verdict, every input is checked to be
  finite first (a NaN or inf anywhere makes the step refused, as in the numpy path,
  where it would reach the result).
- Dot products are compiled with ``fastmath={"reassoc"}`` only (so they vectorize;
  NaN and inf keep their IEEE meaning): their summation order is the compiler's,
  like BLAS's in the numpy path.
- Bierman's column recursion runs on U^T (contiguous inner loops).

Why it is fast (profile in docs/filters.md): one compiled call per predict and per
update instead of ~30 small numpy calls around two kernels, loops written so that
LLVM vectorizes them (no variable loop starts, no data-dependent branches inside),
and the sorted-prefix MWGS.

P is never formed. The kernels write the new z, U, d into the filter's arrays only
after every guard has passed (a refused step leaves them untouched), as
``_compiled.cov_update`` does for P; the numpy path rebinds new arrays instead.

About 520 lines: each kernel sits beside its numpy reference (``_*_py``), which the
equality tests compare; that doubles the code on purpose.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from ._compiled import _gate_core

__all__ = ["APPLIED", "GATED", "HAVE_KERNELS", "REFUSED", "ud_predict", "ud_update",
           "use_kernels"]

HAVE_KERNELS = jit.HAVE_NUMBA

# status codes of ud_update (the same as _compiled.cov_update's)
APPLIED, GATED, REFUSED = 0, 1, 2

UpdateOut = tuple[int, float, np.ndarray, np.ndarray, int]
"""(status, nis, S, accepted, number accepted) of :func:`ud_update`."""


# ----------------------------------------------------------------------------------
# Helpers (compiled; plain Python without numba, never called then)
# ----------------------------------------------------------------------------------


def _finite_py(a: np.ndarray) -> bool:  # pragma: no cover - compiled by numba
    """True if every element of a (1-D or 2-D) is finite: sum of a * 0 is 0, else NaN.

    (Compiled with reassoc: if the compiler factors the sum, an overflow of huge
    finite values can only make the check stricter.)"""
    b = a.ravel()
    t = 0.0
    for k in range(b.size):
        t += b[k] * 0.0
    return t == 0.0


def _rowdot_py(X: np.ndarray, i: int, Y: np.ndarray,
               j: int) -> float:  # pragma: no cover - compiled by numba
    """X[i] . Y[j] (rows of equal length; compiled with reassoc: vectorized)."""
    s = 0.0
    for k in range(X.shape[1]):
        s += X[i, k] * Y[j, k]
    return s


def _vecdot_py(X: np.ndarray, i: int, c: np.ndarray,
               p: int) -> float:  # pragma: no cover - compiled by numba
    """X[i, :p] . c[:p] (compiled with reassoc: vectorized)."""
    s = 0.0
    for k in range(p):
        s += X[i, k] * c[k]
    return s


def _hdf_py(
    H: np.ndarray, U: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled by numba
    """(H P H^T = F^T D F (m, m), exactly symmetric; F^T = H U (m, n); V = (D F)^T).

    Loops (cheaper than two BLAS calls for m rows), the exact zeros of H skipped;
    full-length rows (U is zero below its diagonal, so they add exact zeros)."""
    m, n = H.shape
    FT = np.zeros((m, n))
    for c in range(m):
        for i in range(n):
            h = H[c, i]
            if h != 0.0:
                for k in range(n):
                    FT[c, k] += h * U[i, k]
    V = np.empty((m, n))
    for c in range(m):
        for k in range(n):
            V[c, k] = FT[c, k] * d[k]
    S = np.empty((m, m))
    for b in range(m):
        for a in range(b, m):
            t = _rowdot_core(FT, a, V, b)
            S[a, b] = t
            S[b, a] = t
    return S, FT, V


def _chol_py(S: np.ndarray) -> tuple[np.ndarray, bool]:  # pragma: no cover - compiled
    """(L lower, ok): S = L L^T from the lower triangle of S; ok False if S is not
    (numerically) positive definite (a pivot not > 0, or NaN)."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return L, False
        dj = math.sqrt(s)
        L[j, j] = dj
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / dj
    return L, True


def _chol_solve_py(L: np.ndarray, X: np.ndarray) -> None:  # pragma: no cover - compiled
    """X <- (L L^T)^-1 X in place, X (m, k)."""
    m, k = X.shape
    for a in range(m):  # forward: L y = b
        for c in range(a):
            lac = L[a, c]
            for j in range(k):
                X[a, j] -= lac * X[c, j]
        laa = L[a, a]
        for j in range(k):
            X[a, j] /= laa
    for a in range(m - 1, -1, -1):  # back: L^T x = y
        for c in range(a + 1, m):
            lca = L[c, a]
            for j in range(k):
                X[a, j] -= lca * X[c, j]
        laa = L[a, a]
        for j in range(k):
            X[a, j] /= laa


def _bierman_py(
    UT: np.ndarray, d: np.ndarray, x: np.ndarray, H: np.ndarray, r: np.ndarray,
    nu: np.ndarray, idx: np.ndarray, na: int,
) -> float:  # pragma: no cover - compiled by numba
    """Sequential Bierman updates (ESL umeas) of the channels idx[:na], in place on
    UT = U^T (so the column recursion runs along contiguous rows), d and x; the
    residuals nu are at the prior x. Returns the NIS sum e_k^2 / alpha_k.

    Same recursion as ud._bierman_seq_py; a column with f_j = 0 is skipped (its
    lambda and v_j are 0: U, d_j and the gain are unchanged, exactly).
    """
    n = x.shape[0]
    x0 = x.copy()
    f = np.empty(n)
    v = np.empty(n)
    b = np.empty(n)
    nis = 0.0
    for t in range(na):
        c = idx[t]
        res = nu[c]
        for i in range(n):
            res -= H[c, i] * (x[i] - x0[i])
        # f = U^T h (f_j = h_j + sum_{i<j} U_ij h_i; UT[j, i] = 0 for i > j), v = D f
        for j in range(n):
            f[j] = _rowdot_core(UT, j, H, c)
            v[j] = d[j] * f[j]
        alpha = r[c]
        for j in range(n):
            fj = f[j]
            if fj == 0.0:
                b[j] = 0.0
                continue
            a_prev = alpha
            alpha = a_prev + fj * v[j]
            d[j] = d[j] * (a_prev / alpha)
            lam = -fj / a_prev
            vj = v[j]
            for i in range(j):
                uij = UT[j, i]
                UT[j, i] = uij + lam * b[i]
                b[i] += vj * uij
            b[j] = vj
        g = res / alpha
        for i in range(n):
            x[i] += b[i] * g
        nis += res * g
    return nis


def _mwgs_py(
    Y: np.ndarray, w: np.ndarray, U: np.ndarray, d: np.ndarray
) -> None:  # pragma: no cover - compiled by numba
    """Thornton MWGS: U diag(d) U^T = Y diag(w) Y^T; U must be eye(n), d zeros(n).

    Same recursion as ud._mwgs_np (rows from the last to the first: pivot
    d_j = y_j^T W y_j, column U[:j, j] = Y[:j] W y_j / d_j, Y[:j] -= U[:j, j] y_j^T), on
    a copy of Y whose columns are sorted by their last nonzero row, descending (stable
    counting sort), so that step j only touches the prefix of columns that can be
    nonzero in row j; zero-weight and all-zero columns are left out.
    """
    n, N = Y.shape
    top = np.full(N, -1, dtype=np.int64)
    for k in range(N):
        if w[k] != 0.0:
            for i in range(n - 1, -1, -1):
                if Y[i, k] != 0.0:
                    top[k] = i
                    break
    cnt = np.zeros(n + 1, dtype=np.int64)
    for k in range(N):
        if top[k] >= 0:
            cnt[top[k]] += 1
    p = np.zeros(n, dtype=np.int64)  # p[j]: number of columns with top >= j
    pos = np.empty(n, dtype=np.int64)  # first slot of the columns with top == j
    acc = 0
    for j in range(n - 1, -1, -1):
        pos[j] = acc
        acc += cnt[j]
        p[j] = acc
    nc = acc
    Ys = np.empty((n, nc))
    ws = np.empty(nc)
    for k in range(N):
        tk = top[k]
        if tk >= 0:
            col = pos[tk]
            pos[tk] += 1
            ws[col] = w[k]
            for i in range(n):
                Ys[i, col] = Y[i, k]
    c = np.empty(nc)
    for j in range(n - 1, -1, -1):
        pj = p[j]
        for k in range(pj):
            c[k] = Ys[j, k] * ws[k]
        dj = _vecdot_core(Ys, j, c, pj)
        if dj > 0.0:
            d[j] = dj
            for i in range(j):
                s = _vecdot_core(Ys, i, c, pj) / dj
                U[i, j] = s
                for k in range(pj):
                    Ys[i, k] -= s * Ys[j, k]
        elif dj != dj:
            d[j] = dj  # keep NaN visible
        else:
            d[j] = 0.0  # zero pivot: d_j = 0, column j of U stays zero


# ----------------------------------------------------------------------------------
# Measurement update
# ----------------------------------------------------------------------------------


def _update_py(
    z: np.ndarray, U: np.ndarray, d: np.ndarray, H: np.ndarray, nu: np.ndarray,
    R: np.ndarray, gate: float, fixed: np.ndarray, fixed_value: np.ndarray,
) -> UpdateOut:  # pragma: no cover - compiled by numba
    """(status, nis, S, accepted, n accepted) of one update, R as variances (m,);
    z, U, d are overwritten with the result only if APPLIED.

    Same steps as Filter.update with JointUDFilter._apply_update.
    """
    n = U.shape[0]
    m = H.shape[0]
    accepted = np.zeros(m, dtype=np.bool_)
    S, _, _ = _hdf_core(H, U, d)  # H P H^T = F^T D F, F = U^T H^T
    for a in range(m):
        S[a, a] += R[a]
    ok = _finite_core(nu) and _finite_core(S)
    for a in range(m):
        if not S[a, a] > 0.0:
            ok = False
    if not ok:
        return REFUSED, math.nan, S, accepted, 0
    idx = np.empty(m, dtype=np.int64)
    na = _gate_core(nu, S, gate, accepted, idx)
    if na == 0:
        return GATED, math.nan, S, accepted, 0
    UT = np.ascontiguousarray(U.T)
    d2 = d.copy()
    z2 = z.copy()
    nis = _bierman_core(UT, d2, z2, H, R, nu, idx, na)
    ok = math.isfinite(nis) and _finite_core(UT) and _finite_core(z2)
    for j in range(n):
        if not d2[j] >= 0.0:  # negative or NaN
            ok = False
    if not ok:
        return REFUSED, math.nan, S, accepted, na
    for i in range(n):  # commit
        z[i] = fixed_value[i] if fixed[i] else z2[i]
        d[i] = d2[i]
        for j in range(n):
            U[i, j] = UT[j, i]
    return APPLIED, nis, S, accepted, na


# ----------------------------------------------------------------------------------
# Time update
# ----------------------------------------------------------------------------------


def _predict_core_py(
    U: np.ndarray, d: np.ndarray, z: np.ndarray, A: np.ndarray, Gamma: np.ndarray,
    q: np.ndarray, z_next: np.ndarray, nx: int, H: np.ndarray, eta: np.ndarray,
    Rm: np.ndarray, diag: bool,
) -> bool:  # pragma: no cover - compiled by numba
    """The joint U-D time update; True with U, d, z overwritten, or False (untouched).

    m = H.shape[0] = 0: no pending measurement. Rm (m, m): R (diag True: only its
    diagonal is used, as variances).
    """
    n = U.shape[0]
    nw = Gamma.shape[1]
    m = H.shape[0]
    nb = n - nx
    if not (_finite_core(A) and _finite_core(Gamma) and _finite_core(q)
            and _finite_core(z_next) and _finite_core(H) and _finite_core(eta)
            and _finite_core(Rm) and _finite_core(U) and _finite_core(d)):
        return False
    z_new = z_next.copy()
    N = n + nw + m
    Y = np.empty((n, N))
    w = np.empty(N)
    M = A.copy()  # becomes M = A - [0; Kb] H
    if m:
        Rbar, _, V = _hdf_core(H, U, d)  # H P H^T = F^T D F, F = U^T H^T; V = (D F)^T
        for a in range(m):
            if diag:
                Rbar[a, a] += Rm[a, a]
            else:
                for c in range(m):
                    Rbar[a, c] += Rm[a, c]
        L, ok = _chol_core(Rbar)
        if not ok:
            return False
        X = V @ np.ascontiguousarray(U[nx:].T)  # (U_b D F)^T = [P21 P22] H^T, transposed
        _chol_solve_core(L, X)  # X = Kb^T (m, nb), eq. 15
        Kb = np.ascontiguousarray(X.T)
        for i in range(nb):  # (14): b += Kb eta; x from the model with the old b (13)
            e = 0.0
            for c in range(m):
                e += Kb[i, c] * eta[c]
            z_new[nx + i] += e
        KH = Kb @ H
        for i in range(nb):
            for k in range(n):
                M[nx + i, k] -= KH[i, k]
        # J columns: J = [0; Kb] (weights R) or [0; Kb L] (unit weights)
        if diag:
            J = Kb
            for c in range(m):
                w[n + nw + c] = Rm[c, c]
        else:
            Lr, ok = _chol_core(Rm)
            if not ok:
                return False
            J = Kb @ Lr
            for c in range(m):
                w[n + nw + c] = 1.0
        for i in range(nx):
            for c in range(m):
                Y[i, n + nw + c] = 0.0
        for i in range(nb):
            for c in range(m):
                Y[nx + i, n + nw + c] = J[i, c]
    MU = M @ U
    for i in range(n):
        for k in range(n):
            Y[i, k] = MU[i, k]
        for k in range(nw):
            Y[i, n + k] = Gamma[i, k]
    for k in range(n):
        w[k] = d[k]
    for k in range(nw):
        w[n + k] = q[k]
    U_new = np.eye(n)
    d_new = np.zeros(n)
    _mwgs_core(Y, w, U_new, d_new)
    if not (_finite_core(U_new) and _finite_core(d_new) and _finite_core(z_new)):
        return False
    for i in range(n):  # commit
        z[i] = z_new[i]
        d[i] = d_new[i]
        for j in range(n):
            U[i, j] = U_new[i, j]
    return True


def _predict_vec_py(
    U: np.ndarray, d: np.ndarray, z: np.ndarray, A: np.ndarray, Gamma: np.ndarray,
    q: np.ndarray, z_next: np.ndarray, nx: int, H: np.ndarray, eta: np.ndarray,
    r: np.ndarray,
) -> bool:  # pragma: no cover - compiled by numba
    """_predict_core with R as variances r (m,)."""
    m = r.shape[0]
    Rm = np.zeros((m, m))
    for a in range(m):
        Rm[a, a] = r[a]
    return _predict_core(U, d, z, A, Gamma, q, z_next, nx, H, eta, Rm, True)


def _predict_mat_py(
    U: np.ndarray, d: np.ndarray, z: np.ndarray, A: np.ndarray, Gamma: np.ndarray,
    q: np.ndarray, z_next: np.ndarray, nx: int, H: np.ndarray, eta: np.ndarray,
    R: np.ndarray,
) -> bool:  # pragma: no cover - compiled by numba
    """_predict_core with R as an (m, m) matrix."""
    return _predict_core(U, d, z, A, Gamma, q, z_next, nx, H, eta, R, False)


if jit.HAVE_NUMBA:
    _jit = jit.njit
    _jit_reassoc = jit.compiled(fastmath={"reassoc"})
    _finite_core = _jit_reassoc(_finite_py)
    _vecdot_core = _jit_reassoc(_vecdot_py)
    _rowdot_core = _jit_reassoc(_rowdot_py)
    _hdf_core = _jit(_hdf_py)
    _chol_core = _jit(_chol_py)
    _chol_solve_core = _jit(_chol_solve_py)
    _bierman_core = _jit(_bierman_py)
    _mwgs_core = _jit(_mwgs_py)
    _update_nb = _jit(_update_py)
    _predict_core = _jit(_predict_core_py)
    _predict_vec_nb = _jit(_predict_vec_py)
    _predict_mat_nb = _jit(_predict_mat_py)
else:  # pragma: no cover - never called without numba (use_kernels() is False)
    _finite_core = _finite_py
    _vecdot_core = _vecdot_py
    _rowdot_core = _rowdot_py
    _hdf_core = _hdf_py
    _chol_core = _chol_py
    _chol_solve_core = _chol_solve_py
    _bierman_core = _bierman_py
    _mwgs_core = _mwgs_py
    _update_nb = _update_py
    _predict_core = _predict_core_py
    _predict_vec_nb = _predict_vec_py
    _predict_mat_nb = _predict_mat_py


def use_kernels() -> bool:
    """True when the compiled kernels are to be used (core/jit.py)."""
    return jit.enabled()


_F8 = np.dtype(float)


def _c(a: np.ndarray) -> np.ndarray:
    """a as a C-contiguous float64 array (itself when it already is one)."""
    if a.__class__ is np.ndarray and a.dtype == _F8 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=float)


def ud_update(
    z: np.ndarray, U: np.ndarray, d: np.ndarray, H: np.ndarray, nu: np.ndarray,
    R: np.ndarray, gate: float, fixed: np.ndarray, fixed_value: np.ndarray,
) -> UpdateOut:
    """Compiled U-D measurement update, R as variances (m,).

    Returns (status, nis, S, accepted, n_accepted). status: APPLIED (z, U, d,
    updated in place, are the new estimate and factors; fixed elements at
    fixed_value), GATED (no channel passed the gate) or REFUSED (S, nu or the result
    not finite, or a negative d); z, U, d are left as they were unless APPLIED.
    ``accepted`` is the gate's verdict per channel (all False, n_accepted 0, when S
    itself was refused, before the gate). All arrays float64 (fixed: bool); U, d, z
    (written in place) C-contiguous, as the filter's own arrays are.
    """
    return _update_nb(z, U, d, _c(H), nu, R, float(gate), fixed, fixed_value)


def ud_predict(
    U: np.ndarray, d: np.ndarray, z: np.ndarray, A: np.ndarray, Gamma: np.ndarray,
    q: np.ndarray, z_next: np.ndarray, nx: int, H: np.ndarray, eta: np.ndarray,
    R: np.ndarray,
) -> bool:
    """Compiled joint U-D time update; True with U, d, z updated in place, or False
    (refused: untouched).

    z_next, A, Gamma, q from the process model (fixed elements already held); H
    (m, n), eta (m,) post-fit residual and R ((m,) variances or (m, m)) of the pending
    measurement, m = 0 for none. Refused if an input or the result is not finite,
    or Rbar (or a matrix R) is not positive definite. All arrays float64; U, d, z
    (written in place) C-contiguous, as the filter's own arrays are.
    """
    c = _c
    if R.ndim == 1:
        return _predict_vec_nb(U, d, z, c(A), c(Gamma), q, z_next, int(nx), c(H), eta, R)
    return _predict_mat_nb(U, d, z, c(A), c(Gamma), q, z_next, int(nx), c(H), eta, R)
