"""U-D primitives: factor, Bierman update, Thornton MWGS, robustness, Dyer-McReynolds."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import ud

PATHS = ["numpy", "numba"]


@pytest.fixture(params=PATHS)
def path(request, monkeypatch):
    """Run a test on the pure-numpy path and (if installed) the numba path."""
    if request.param == "numba":
        if not jit.HAVE_NUMBA:
            pytest.skip("numba not installed")
        monkeypatch.setattr(jit, "USE_NUMBA", True)
    else:
        monkeypatch.setattr(jit, "USE_NUMBA", False)
    return request.param


def random_spd(rng: np.random.Generator, n: int, cond: float = 1e3) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    ev = np.logspace(0, -np.log10(cond), n)
    return (Q * ev) @ Q.T


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


# ------------------------------------------------------------------ factor


@pytest.mark.parametrize("n", [1, 2, 5, 24])
def test_udu_round_trip(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        P = random_spd(rng, n)
        U, d = ud.udu(P)
        assert np.array_equal(np.tril(U, -1), np.zeros((n, n)))
        assert np.array_equal(np.diagonal(U), np.ones(n))
        assert (d > 0).all()
        assert rel(ud.udu_to_cov(U, d), P) < 1e-12


def test_udu_semidefinite_and_not_psd():
    rng = np.random.default_rng(1)
    B = rng.standard_normal((6, 3))
    P = B @ B.T  # rank 3
    P[2, :] = 0.0
    P[:, 2] = 0.0
    U, d = ud.udu(P)
    assert np.isfinite(U).all()
    assert (d >= 0).all()
    assert d[2] == 0.0
    assert rel(ud.udu_to_cov(U, d), P) < 1e-12
    with pytest.raises(ValueError):
        ud.udu(np.diag([1.0, -1.0, 1.0]))


# ------------------------------------------------------------------ Bierman


def joseph(P, x, h, r, res):
    s = h @ P @ h + r
    K = P @ h / s
    IKH = np.eye(len(x)) - np.outer(K, h)
    return IKH @ P @ IKH.T + r * np.outer(K, K), x + K * res


def test_bierman_equals_joseph(path):
    rng = np.random.default_rng(2)
    for trial in range(200):
        n = int(rng.integers(1, 25))
        P = random_spd(rng, n, cond=10.0 ** rng.uniform(0, 6))
        U, d = ud.udu(P)
        x = rng.standard_normal(n)
        h = rng.standard_normal(n)
        r = 10.0 ** rng.uniform(-3, 1)
        res = rng.standard_normal()
        U2, d2, x2 = ud.bierman_update(U, d, x, h, r, res)
        Pj, xj = joseph(P, x, h, r, res)
        assert rel(ud.udu_to_cov(U2, d2), Pj) < 1e-12, trial
        assert rel(x2, xj) < 1e-12, trial
        assert (d2 > 0).all()
        assert np.array_equal(np.tril(U2, -1), np.zeros((n, n)))


def test_bierman_sequence_equals_batch_and_nis(path):
    rng = np.random.default_rng(3)
    n, m = 24, 6
    P = random_spd(rng, n)
    U, d = ud.udu(P)
    x0 = rng.standard_normal(n)
    H = rng.standard_normal((m, n))
    r = rng.uniform(0.1, 1.0, m)
    nu = rng.standard_normal(m)
    x = x0.copy()
    nis = ud.bierman_sequence(U, d, x, H, r, nu)
    S = H @ P @ H.T + np.diag(r)
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(n) - K @ H
    Pb = IKH @ P @ IKH.T + (K * r) @ K.T
    assert rel(ud.udu_to_cov(U, d), Pb) < 1e-11
    assert rel(x, x0 + K @ nu) < 1e-11
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-11)


def test_bierman_rejects_nonpositive_r():
    with pytest.raises(ValueError):
        ud.bierman_update(np.eye(2), np.ones(2), np.zeros(2), np.ones(2), 0.0, 1.0)


# ------------------------------------------------------------------ Thornton


def test_thornton_reproduces_weighted_product(path):
    rng = np.random.default_rng(4)
    for trial in range(100):
        n = int(rng.integers(1, 25))
        N = n + int(rng.integers(0, 40))
        Y = rng.standard_normal((n, N))
        w = 10.0 ** rng.uniform(-4, 1, N)
        U, d = ud.thornton_mwgs(Y, w)
        target = (Y * w) @ Y.T
        assert rel(ud.udu_to_cov(U, d), target) < 1e-12, trial
        assert np.array_equal(np.tril(U, -1), np.zeros((n, n)))
        assert np.array_equal(np.diagonal(U), np.ones(n))
        assert (d > 0).all()


def test_thornton_zero_weights_and_zero_rows(path):
    rng = np.random.default_rng(5)
    n, N = 8, 14
    Y = rng.standard_normal((n, N))
    w = rng.uniform(0.5, 2.0, N)
    w[[0, 3, 7]] = 0.0  # zero weights
    Y[5] = 0.0  # a row of zero weighted norm (a fixed element)
    Y[2, w > 0] = 0.0  # nonzero only where the weight is zero
    U, d = ud.thornton_mwgs(Y, w)
    assert np.isfinite(U).all() and np.isfinite(d).all()
    assert d[5] == 0.0 and d[2] == 0.0
    assert np.array_equal(U[:5, 5], np.zeros(5))
    assert np.array_equal(U[:2, 2], np.zeros(2))
    assert rel(ud.udu_to_cov(U, d), (Y * w) @ Y.T) < 1e-12
    # all-zero weights
    U0, d0 = ud.thornton_mwgs(Y, np.zeros(N))
    assert np.array_equal(U0, np.eye(n)) and np.array_equal(d0, np.zeros(n))
    with pytest.raises(ValueError):
        ud.thornton_mwgs(Y, -w)


def test_bierman_zero_d_entries(path):
    """A zero-variance element (zero row/column of P) gets exactly zero gain."""
    rng = np.random.default_rng(6)
    n = 7
    P = random_spd(rng, n)
    for k in (0, 3, 6):
        P[k, :] = 0.0
        P[:, k] = 0.0
    U, d = ud.udu(P)
    assert d[0] == d[3] == d[6] == 0.0
    x = rng.standard_normal(n)
    h = rng.standard_normal(n)
    U2, d2, x2 = ud.bierman_update(U, d, x, h, 0.3, 1.7)
    assert np.isfinite(U2).all()
    assert x2[0] == x[0] and x2[3] == x[3] and x2[6] == x[6]
    assert d2[0] == d2[3] == d2[6] == 0.0
    Pj, xj = joseph(P, x, h, 0.3, 1.7)
    P2 = ud.udu_to_cov(U2, d2)
    assert rel(P2, Pj) < 1e-12
    assert np.array_equal(P2[3], np.zeros(n))
    # all-zero D: nothing changes
    U3, d3, x3 = ud.bierman_update(np.eye(n), np.zeros(n), x, h, 0.3, 1.7)
    assert np.array_equal(x3, x) and np.array_equal(d3, np.zeros(n))


@pytest.mark.parametrize("m", [0, 1, 6])
def test_ud_time_update_equals_congruence(path, m):
    """U'D'U'^T = M P M^T + Gamma Q Gamma^T + J W J^T, M = A - [0; Kb] H, J = [0; Jc]."""
    rng = np.random.default_rng(8 + m)
    n, nx, nw = 24, 6, 30
    P = random_spd(rng, n)
    U, d = ud.udu(P)
    A = np.eye(n)
    A[:nx] = rng.standard_normal((nx, n))
    Gamma = rng.standard_normal((n, nw))
    q = rng.uniform(0.0, 1.0, nw)
    q[:3] = 0.0
    if m:
        Kb = rng.standard_normal((n - nx, m))
        H = rng.standard_normal((m, n))
        Jc = rng.standard_normal((n - nx, m))
        wj = rng.uniform(0.1, 1.0, m)
        U2, d2 = ud.ud_time_update(U, d, A, Gamma, q, nx, Kb, H, Jc, wj)
        J = np.zeros((n, m))
        J[nx:] = Kb
        M = A - J @ H
        Jf = np.zeros((n, m))
        Jf[nx:] = Jc
    else:
        U2, d2 = ud.ud_time_update(U, d, A, Gamma, q, nx)
        M, Jf, wj = A, np.zeros((n, 0)), np.zeros(0)
    target = M @ P @ M.T + (Gamma * q) @ Gamma.T + (Jf * wj) @ Jf.T
    assert rel(ud.udu_to_cov(U2, d2), target) < 1e-12
    Y = np.hstack([M @ U, Gamma, Jf])
    U3, d3 = ud.thornton_mwgs(Y, np.r_[d, q, wj])
    assert np.allclose(U2, U3, rtol=1e-12, atol=1e-12)
    assert np.allclose(d2, d3, rtol=1e-12, atol=0.0)


def test_numba_and_numpy_paths_agree(monkeypatch):
    if not jit.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(7)
    n, N, m = 24, 60, 6
    Y = rng.standard_normal((n, N))
    w = rng.uniform(0.0, 2.0, N)
    P = random_spd(rng, n)
    U0, d0 = ud.udu(P)
    H = rng.standard_normal((m, n))
    r = rng.uniform(0.1, 1.0, m)
    nu = rng.standard_normal(m)
    A = np.eye(n)
    A[:6] = rng.standard_normal((6, n))
    Kb = rng.standard_normal((n - 6, m))
    out = {}
    for flag in (False, True):
        monkeypatch.setattr(jit, "USE_NUMBA", flag)
        U, d = ud.thornton_mwgs(Y, w)
        Ub, db, xb = U0.copy(), d0.copy(), np.zeros(n)
        nis = ud.bierman_sequence(Ub, db, xb, H, r, nu)
        Ut, dt = ud.ud_time_update(U0, d0, A, Y[:, :30], w[:30], 6, Kb, H, Kb, r)
        out[flag] = (U, d, Ub, db, xb, nis, Ut, dt)
    for a, b in zip(out[False], out[True], strict=True):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ Dyer-McReynolds


def _exact_posterior(H: np.ndarray, r: float) -> tuple[list, list]:
    """Exact (rational) posterior P = (I + H^T H / r)^-1 of the float data, and its D."""
    n = H.shape[1]
    Hf = [[Fraction(float(v)) for v in row] for row in H]
    rf = Fraction(float(r))
    info = [
        [Fraction(int(i == j)) + sum(hr[i] * hr[j] for hr in Hf) / rf for j in range(n)]
        for i in range(n)
    ]
    M = [row[:] + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(info)]
    for c in range(n):  # Gauss-Jordan, exact
        p = next(k for k in range(c, n) if M[k][c] != 0)
        M[c], M[p] = M[p], M[c]
        pv = M[c][c]
        M[c] = [v / pv for v in M[c]]
        for k in range(n):
            if k != c and M[k][c] != 0:
                f = M[k][c]
                M[k] = [a - f * b for a, b in zip(M[k], M[c], strict=True)]
    P = [row[n:] for row in M]
    return P, _exact_pivots(P)


def _exact_pivots(P: list) -> list:
    """Exact U-D pivots (last to first, reported in index order) of a rational matrix."""
    n = len(P)
    M = [[Fraction(v) for v in row] for row in P]
    piv = [Fraction(0)] * n
    for j in range(n - 1, -1, -1):
        dj = M[j][j]
        piv[j] = dj
        if dj == 0:
            continue
        for i in range(j):
            for k in range(j):
                M[i][k] -= M[i][j] * M[k][j] / dj
    return piv


def _conventional(H: np.ndarray, r: float, joseph_form: bool) -> list:
    """Sequential scalar Kalman covariance updates in plain IEEE float arithmetic."""
    n = H.shape[1]
    P = [[float(i == j) for j in range(n)] for i in range(n)]
    for h in H.tolist():
        PHt = [sum(P[i][k] * h[k] for k in range(n)) for i in range(n)]
        s = sum(h[i] * PHt[i] for i in range(n)) + r
        K = [v / s for v in PHt]
        hP = [sum(h[k] * P[k][j] for k in range(n)) for j in range(n)]
        if joseph_form:
            I_KH = [[float(i == j) - K[i] * h[j] for j in range(n)] for i in range(n)]
            T = [[sum(I_KH[i][k] * P[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
            P = [
                [sum(T[i][k] * I_KH[j][k] for k in range(n)) + r * K[i] * K[j] for j in range(n)]
                for i in range(n)
            ]
        else:
            P = [[P[i][j] - K[i] * hP[j] for j in range(n)] for i in range(n)]
    return P


def test_dyer_mcreynolds_ill_conditioned(path):
    delta = 2.0 ** (-52 * 2 / 3)  # eps^(2/3): 1 + delta^2 == 1 in double precision
    assert 1.0 + delta * delta == 1.0
    H = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0 + delta]])
    r = delta * delta
    P_exact_q, D_exact_q = _exact_posterior(H, r)
    P_exact = np.array([[float(v) for v in row] for row in P_exact_q])
    D_exact = np.array([float(v) for v in D_exact_q])
    assert D_exact[0] < 1e-20  # the problem is nearly singular

    # U-D (Bierman): positive definite and close to the exact answer, factors too.
    U, d, x = np.eye(3), np.ones(3), np.zeros(3)
    for h in H:
        U, d, x = ud.bierman_update(U, d, x, h, r, 0.0)
    assert (d > 0).all()
    assert np.allclose(d, D_exact, rtol=1e-9, atol=0.0)  # even the ~1e-21 pivot
    assert rel(ud.udu_to_cov(U, d), P_exact) < 1e-9

    # Conventional P - K H P: indefinite (an exactly negative pivot) and 27 % wrong.
    P_conv = _conventional(H, r, joseph_form=False)
    assert min(_exact_pivots(P_conv)) < 0
    assert rel(np.array(P_conv), P_exact) > 0.1
    # The scalar Joseph form does not save it here either (indefinite as well).
    P_jos = _conventional(H, r, joseph_form=True)
    assert min(_exact_pivots(P_jos)) < 0
