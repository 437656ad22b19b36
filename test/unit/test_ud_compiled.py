"""The compiled U-D joint filter steps (filters/_ud_compiled.py) == the numpy path.

- the kernels against the numpy reference functions (ud.thornton_mwgs and the
  time update exactly as joint_ud's numpy path computes it), on random factors with
  zero pivots, zero weights, unit columns, vector and matrix R;
- the filter, step by step (each step from the same state, so the difference is that
  of one step) over a few hundred steps of a random linear model and of the aircraft
  model: gating rejections (some updates entirely gated), fixed elements, a
  non-diagonal R, refused non-finite steps, predicts with and without a pending
  measurement, two updates between predicts; then the same free-running;
- refused kernel calls leave z, U, d untouched;
- with FSE_NO_NUMBA=1 there are no kernels and the numbers are the numpy path's.

(joint_ud == joint is checked in test_filters_linear.py on both paths.)
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import _ud_compiled as udc
from flight_state_estimator.core.filters import joint_ud, make_filter, ud
from flight_state_estimator.core.filters.base import (
    ProcessModelBase,
    chol_solve,
)
from flight_state_estimator.core.filters.linear import LinearMeasurement, LinearProcess
from flight_state_estimator.core.models.aircraft import AircraftModel, AircraftOutputs
from flight_state_estimator.core.models.compiled import CompiledAircraftOutputs
from flight_state_estimator.core.names import (
    N_AUG,
    N_ERROR,
    N_STATE,
)

ROOT = Path(__file__).resolve().parents[2]
needs_kernels = pytest.mark.skipif(not udc.HAVE_KERNELS, reason="numba not installed")

TOL = 1e-12  # one step, relative
TOL_FREE = 1e-10  # a few hundred free-running steps (round-off accumulates)
WORST: dict[str, float] = {}  # largest differences seen


def _note(key: str, value: float) -> None:
    WORST[key] = max(WORST.get(key, 0.0), float(value))


@pytest.fixture(scope="module", autouse=True)
def _print_worst():
    """Print the largest compiled-vs-numpy differences of this module (pytest -s)."""
    yield
    for k, v in sorted(WORST.items()):
        print(f"\n  {k}: {v:.2e}", end="")


def _random_ud(rng: np.random.Generator, n: int, zero: tuple[int, ...] = (),
               cond: float = 1e4) -> tuple[np.ndarray, np.ndarray]:
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    P = (Q * np.logspace(0, -np.log10(cond), n)) @ Q.T
    for i in zero:  # a fixed element: zero row and column, d_i = 0
        P[i, :] = 0.0
        P[:, i] = 0.0
    return ud.udu(P)


def _cov_diff(Ua: np.ndarray, da: np.ndarray, Ub: np.ndarray, db: np.ndarray) -> float:
    """max |Pa - Pb| / sqrt(Pb_ii Pb_jj) (0 where both are exactly 0)."""
    Pa, Pb = ud.udu_to_cov(Ua, da), ud.udu_to_cov(Ub, db)
    s = np.sqrt(np.outer(np.diag(Pb), np.diag(Pb)))
    diff = np.abs(Pa - Pb)
    assert np.all(diff[s == 0.0] == 0.0)
    return float(np.max(diff[s > 0.0] / s[s > 0.0], initial=0.0))


# ------------------------------------------------------------------ kernels


@needs_kernels
@pytest.mark.parametrize("seed", range(6))
def test_mwgs_kernel_equals_numpy(seed):
    """Sorted-prefix MWGS == ud._mwgs_np: staircase and unit columns, zero weights,
    zero columns and rows, an all-zero weight vector part."""
    rng = np.random.default_rng(seed)
    n, N = 24, 60
    Y = rng.standard_normal((n, N))
    w = rng.uniform(0.1, 2.0, N)
    for k in range(n, n + 18):  # random-walk-like unit columns
        Y[:, k] = 0.0
        Y[rng.integers(n), k] = 1.0
    for k in rng.choice(N, 8, replace=False):  # staircase: zero below a random row
        Y[rng.integers(n) + 1:, k] = 0.0
    w[rng.choice(N, 4, replace=False)] = 0.0  # zero weights
    Y[:, rng.integers(N)] = 0.0  # a zero column
    Y[rng.integers(n), :] = 0.0  # a zero row: d_j = 0, zero column of U
    Uref, dref = np.eye(n), np.zeros(n)
    ud._mwgs_np(Y.copy(), w, Uref, dref)
    U, d = np.eye(n), np.zeros(n)
    Yc = Y.copy()
    udc._mwgs_core(Yc, w, U, d)
    assert np.array_equal(Yc, Y)  # works on its own copy
    assert np.array_equal(d == 0.0, dref == 0.0)
    assert np.array_equal(U[:, d == 0.0], np.eye(n)[:, d == 0.0])
    err = _cov_diff(U, d, Uref, dref)
    _note("mwgs covariance", err)
    assert err < TOL
    Y[3, 7] = math.nan  # a NaN reaches d (the filters' guard refuses the step)
    U, d = np.eye(n), np.zeros(n)
    udc._mwgs_core(Y, w if w[7] else w + 1.0, U, d)
    assert not (np.isfinite(U).all() and np.isfinite(d).all())


def _numpy_time_update(U, d, A, Gamma, q, z_next, nx, H, eta, R):
    """The time update exactly as JointUDFilter._time_update's numpy path."""
    if H.shape[0] == 0:
        return (*ud._time_update_np(U, d, A, Gamma, q, nx, *ud._empty_operands(
            U.shape[0], U.shape[0] - nx)), z_next.copy())
    F = U.T @ H.T
    DF = d[:, None] * F
    Rbar = F.T @ DF + (np.diag(R) if R.ndim == 1 else R)
    Kb = chol_solve(Rbar, DF.T @ U[nx:].T).T
    z_new = z_next.copy()
    z_new[nx:] += Kb @ eta
    if R.ndim == 1:
        Jc, wj = Kb, R
    else:
        Jc, wj = Kb @ np.linalg.cholesky(R), np.ones(R.shape[0])
    Un, dn = ud._time_update_np(U, d, A, Gamma, q, nx, Kb, H, Jc, wj)
    return Un, dn, z_new


def _joint_problem(rng: np.random.Generator, n: int, nx: int, m: int, r_matrix: bool,
                   zero: tuple[int, ...] = ()):
    U, d = _random_ud(rng, n, zero)
    A = np.eye(n)
    A[:nx] = 0.3 * rng.standard_normal((nx, n))
    A[:nx, :nx] += np.eye(nx)
    for i in zero:  # the filters' hold-fixed transition: A row e_i, Gamma row 0
        A[i] = 0.0
        A[i, i] = 1.0
    nw = nx + (n - nx)
    Gamma = np.zeros((n, nw))
    Gamma[:nx, :nx] = 0.1 * rng.standard_normal((nx, nx))
    Gamma[nx:, nx:] = np.eye(n - nx)  # random walks
    q = rng.uniform(1e-6, 1e-2, nw)
    q[-1] = 0.0  # a zero noise variance
    Gamma[list(zero), :] = 0.0
    H = np.zeros((m, n))
    H[:, :nx] = rng.standard_normal((m, nx)) * (rng.random((m, nx)) < 0.6)
    H[np.arange(m), n - m + np.arange(m)] = 1.0
    eta = 0.1 * rng.standard_normal(m)
    if r_matrix:
        L = np.tril(0.05 * rng.standard_normal((m, m)))
        R = L @ L.T + np.diag(rng.uniform(0.01, 0.05, m))
    else:
        R = rng.uniform(0.01, 0.05, m)
    z_next = rng.standard_normal(n)
    return U, d, A, Gamma, q, z_next, H, eta, R


@needs_kernels
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("r_matrix", [False, True])
def test_ud_predict_kernel_equals_numpy(seed, r_matrix):
    rng = np.random.default_rng(100 + seed)
    n, nx, m = [(24, 6, 6), (9, 4, 3), (5, 0, 2), (7, 6, 1)][seed % 4]
    zero = ((3,), (), (nx + 1,), ())[seed % 4] if seed >= 4 else ()
    U, d, A, Gamma, q, z_next, H, eta, R = _joint_problem(rng, n, nx, m, r_matrix, zero)
    for with_measurement in (True, False):
        Hm, em, Rm = (H, eta, R) if with_measurement else (
            np.zeros((0, n)), np.zeros(0), np.zeros(0))
        Uref, dref, zref = _numpy_time_update(U, d, A, Gamma, q, z_next, nx, Hm, em, Rm)
        Uk, dk, zk = U.copy(), d.copy(), np.zeros(n)
        assert udc.ud_predict(Uk, dk, zk, A, Gamma, q, z_next, nx, Hm, em, Rm)
        err = _cov_diff(Uk, dk, Uref, dref)
        zerr = float(np.max(np.abs(zk - zref) / np.maximum(np.abs(zref), 1.0)))
        _note("ud_predict covariance", err)
        _note("ud_predict state", zerr)
        assert err < TOL and zerr < TOL
        assert np.array_equal(dk == 0.0, dref == 0.0)
        assert np.all(np.diag(Uk) == 1.0) and np.all(np.tril(Uk, -1) == 0.0)


@needs_kernels
def test_refused_kernel_calls_leave_the_state_untouched():
    rng = np.random.default_rng(3)
    n, nx, m = 24, 6, 6
    U, d, A, Gamma, q, z_next, H, eta, R = _joint_problem(rng, n, nx, m, False)
    z = rng.standard_normal(n)
    fixed, fixed_value = np.zeros(n, bool), np.zeros(n)

    def untouched(call) -> None:
        Uc, dc, zc = U.copy(), d.copy(), z.copy()
        assert not call(Uc, dc, zc)
        assert np.array_equal(Uc, U) and np.array_equal(dc, d) and np.array_equal(zc, z)

    for name, value in (("A", A), ("Gamma", Gamma), ("q", q), ("z_next", z_next),
                        ("H", H), ("eta", eta)):
        for bad in (math.nan, math.inf):
            args = dict(A=A, Gamma=Gamma, q=q, z_next=z_next, H=H, eta=eta)
            v = value.copy()
            v.reshape(-1)[-1] = bad
            args[name] = v
            untouched(lambda Uc, dc, zc, a=args: udc.ud_predict(
                Uc, dc, zc, a["A"], a["Gamma"], a["q"], a["z_next"], nx, a["H"], a["eta"], R))
    R_indef = np.diag(R) - 0.2 * np.eye(m)  # a matrix R that is not positive definite
    R_indef[0, 1] = R_indef[1, 0] = 1.0
    untouched(lambda Uc, dc, zc: udc.ud_predict(
        Uc, dc, zc, A, Gamma, q, z_next, nx, H, eta, R_indef))
    huge = H * 1e200  # Rbar overflows: not positive definite, refused
    untouched(lambda Uc, dc, zc: udc.ud_predict(
        Uc, dc, zc, A, Gamma, q, z_next, nx, huge, eta, R))
    for bad_nu in (np.full(m, math.nan), np.full(m, math.inf)):
        def upd(Uc, dc, zc, nu=bad_nu):
            status, nis, S, acc, na = udc.ud_update(zc, Uc, dc, H, nu, R, 5.0, fixed,
                                                    fixed_value)
            assert status == udc.REFUSED and math.isnan(nis) and na == 0 and not acc.any()
            return False
        untouched(upd)

    # applied: fixed elements are set to fixed_value (as Filter.update does afterwards)
    fx, fv = fixed.copy(), np.zeros(n)
    fx[[1, nx + 2]] = True
    fv[[1, nx + 2]] = (7.0, -3.0)
    zc, Uc, dc = z.copy(), U.copy(), d.copy()
    status, nis, _, acc, na = udc.ud_update(zc, Uc, dc, H, 0.01 * eta, R, 5.0, fx, fv)
    assert status == udc.APPLIED and math.isfinite(nis) and na == m and acc.all()
    assert zc[1] == 7.0 and zc[nx + 2] == -3.0 and not np.array_equal(dc, d)

    def gated(Uc, dc, zc):
        status, _, _, acc, na = udc.ud_update(zc, Uc, dc, H, np.full(m, 1e3), R, 3.0,
                                              fixed, fixed_value)
        assert status == udc.GATED and na == 0 and not acc.any()
        return False
    untouched(gated)


# ------------------------------------------------------------------ the filter


class _Process(ProcessModelBase):
    """A process model whose output can be poisoned (NaN z_next or NaN in Gamma)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.poison = ""

    def propagate(self, z, u, dt, t=None):
        z_next, A, Gamma, q = self.inner.propagate(z, u, dt)
        if self.poison == "z":
            z_next = z_next * math.nan
        elif self.poison == "gamma":
            Gamma = np.array(Gamma, copy=True)
            Gamma[0, 0] = math.nan
        return z_next, A, Gamma, q


def _linear_case(seed: int):
    rng = np.random.default_rng(seed)
    nx, nb, m = 6, 18, 6
    n = nx + nb
    Qo, _ = np.linalg.qr(rng.standard_normal((nx, nx)))
    A = np.eye(n)
    A[:nx, :nx] = 0.98 * Qo
    A[:nx, nx:] = 0.02 * rng.standard_normal((nx, nb))
    B = np.zeros((n, 2))
    B[:nx] = rng.standard_normal((nx, 2))
    Gamma = np.zeros((n, nx + nb))
    Gamma[:nx, :nx] = 0.1 * rng.standard_normal((nx, nx))
    Gamma[nx:, nx:] = np.eye(nb)
    q = np.r_[np.full(nx, 1e-2), np.full(nb, 1e-8)]
    H = np.zeros((m, n))
    H[:, :nx] = rng.standard_normal((m, nx))
    H[np.arange(m), n - m + np.arange(m)] = 1.0
    r = rng.uniform(0.01, 0.05, m)
    proc, meas = _Process(LinearProcess(A, B, Gamma, q)), LinearMeasurement(H)
    z0 = np.zeros(n)
    return proc, meas, z0, np.eye(n), nx, r, lambda k: np.array([np.sin(0.1 * k), 1.0])


def _aircraft_case(innovation: bool):
    rw = np.full(N_ERROR, 1e-5)
    rw[[4, 11]] = 0.0  # two constant parameters (zero noise columns dropped)
    model = AircraftModel(9.80665, np.r_[np.full(3, 0.05), np.full(3, 0.002)],
                          np.full(6, 0.01), rw)
    z0 = np.zeros(N_AUG)
    z0[:6] = (60.0, 0.5, 3.0, 0.05, 0.02, 1000.0)
    P0 = np.diag(np.r_[np.full(3, 1.0), np.full(2, 0.01), 25.0, np.full(N_ERROR, 1e-2)])
    r = np.r_[4.0, 0.25, np.full(4, 1e-5)]

    def u_fn(k):
        s = np.sin(0.01 * k)
        return np.array([0.5, 0.1 * s, -9.8, 0.02 * s, 0.01, 0.01 * s])

    meas = CompiledAircraftOutputs() if innovation else AircraftOutputs()
    return _Process(model), meas, z0, P0, N_STATE, r, u_fn


def _same(a, b, label: str, tol: float = TOL) -> None:
    """a (compiled) vs b (numpy): state relative to max(|z|, sigma), covariance relative
    to sqrt(P_ii P_jj); fixed elements exactly."""
    Pb = b.covariance()
    sig = np.sqrt(np.diag(Pb))
    zerr = float(np.max(np.abs(a.z - b.z) / np.maximum(np.maximum(np.abs(b.z), sig), 1e-300)))
    perr = _cov_diff(a._U, a._d, b._U, b._d)
    _note(f"{label} state", zerr)
    _note(f"{label} covariance", perr)
    assert zerr < tol, (label, zerr)
    assert perr < tol, (label, perr)
    f = a.fixed
    assert np.all(a.sigma()[f] == 0.0) and np.all(b.sigma()[f] == 0.0)
    if tol == TOL:  # the same prior state: held exactly at the same value
        assert np.array_equal(a.z[f], b.z[f])
    assert list(a.pending_channels()) == list(b.pending_channels())


def _same_result(ra, rb, tol: float = TOL) -> None:
    assert ra.applied == rb.applied
    assert ra.accepted.tolist() == rb.accepted.tolist()
    if tol == TOL:  # the same prior: the same innovation
        assert np.array_equal(ra.innovation, rb.innovation, equal_nan=True)
    sd = np.sqrt(np.diag(rb.S))
    if np.isfinite(rb.S).all():
        assert np.max(np.abs(ra.S - rb.S) / np.outer(sd, sd)) < tol
    if rb.applied:
        assert ra.nis == pytest.approx(rb.nis, rel=100 * tol)
    else:
        assert math.isnan(ra.nis) and math.isnan(rb.nis)


def _scenario(a, b, model, steps: int, seed: int, sync: bool, monkeypatch, label: str):
    """Drive a (kernels on) and b (numpy path) through the same steps. With sync, b starts
    every step from a's state, so each comparison is the difference of one step."""
    proc, meas, _, _, nx, r, u_fn = model
    rng = np.random.default_rng(seed)
    m = r.size

    def run(f, kernels: bool, op, *args):
        monkeypatch.setattr(jit, "USE_NUMBA", kernels)
        return getattr(f, op)(*args)

    tol = TOL if sync else TOL_FREE

    def do(op, *args):
        if sync:
            b.__dict__.update({k: copy.deepcopy(v) for k, v in a.__dict__.items()
                               if k not in ("process", "measurement", "counters")})
        ra = run(a, True, op, *args)
        rb = run(b, False, op, *args)
        if op == "predict":
            assert ra == rb
        else:
            _same_result(ra, rb, tol)
        _same(a, b, label, tol)
        return ra

    fixed_index = (2, nx + 5)  # a dynamic state and a parameter
    for k in range(steps):
        if k == steps // 4:
            for f in (a, b):
                f.set_fixed(fixed_index[0], True)
                f.set_fixed(fixed_index[1], True, value=0.01)
        if k == steps // 2:
            for f in (a, b):
                f.set_fixed(fixed_index[0], False)
        u = u_fn(k)
        if k % 53 == 17:  # refused: NaN state, NaN in Gamma, infinite input
            proc.poison = "z" if k % 2 else "gamma"
            assert do("predict", u, 0.005) is False
            proc.poison = ""
            with np.errstate(invalid="ignore"):
                assert do("predict", np.full(u.size, math.inf), 0.005) is False
        assert do("predict", u, 0.005)
        if k % 9 == 4:
            continue  # the next predict has no pending measurement
        for _ in range(2 if k % 7 == 3 else 1):  # sometimes two updates (concatenated)
            ch = np.flatnonzero(rng.random(m) < 0.7)
            if ch.size == 0:
                ch = np.arange(m)
            y_pred = meas.predict(a.z, ch)[0]
            sd = np.sqrt(r[ch])
            y = y_pred + sd * rng.standard_normal(ch.size)
            if k % 5 == 0:  # an outlier: gated
                y[rng.integers(ch.size)] += 50.0 * sd.max() + 5.0
            if k % 61 == 30:  # everything gated
                y = y_pred + 1e4
            if k % 47 == 20:  # a NaN measurement: refused
                y[0] = math.nan
            if k % 11 == 6 and ch.size > 1:  # a correlated R (numpy update, compiled predict)
                L = np.tril(0.3 * rng.standard_normal((ch.size, ch.size))) * sd[:, None]
                R = L @ L.T + np.diag(r[ch])
            else:
                R = r[ch]
            do("update", y, ch, R)
    assert a.counters == b.counters
    c = a.counters
    assert c["rejected_gate"] > 0 and c["refused_nonfinite"] > 0 and c["updates"] > steps // 2


@needs_kernels
@pytest.mark.parametrize("sync", [True, False], ids=["step", "free"])
@pytest.mark.parametrize("case", ["linear", "aircraft", "aircraft_innovation"])
def test_filter_compiled_equals_numpy(case, sync, monkeypatch):
    model = (_linear_case(5) if case == "linear"
             else _aircraft_case(innovation=case == "aircraft_innovation"))
    proc, meas, z0, P0, nx, r, _ = model
    a, b = (make_filter("joint_ud", z0, P0, proc, meas, nx, gate_sigma=4.0) for _ in range(2))
    seen: list[tuple] = []  # what the kernels were asked to do
    ud_predict, ud_update = udc.ud_predict, udc.ud_update

    def spy_predict(U, d, z, A, Gamma, q, z_next, nx, H, eta, R):
        ok = ud_predict(U, d, z, A, Gamma, q, z_next, nx, H, eta, R)
        seen.append(("predict", H.shape[0] > 0, R.ndim, ok))
        return ok

    def spy_update(*args):
        out = ud_update(*args)
        seen.append(("update", out[0]))
        return out

    monkeypatch.setattr(udc, "ud_predict", spy_predict)
    monkeypatch.setattr(udc, "ud_update", spy_update)
    steps = 300 if sync else 200
    _scenario(a, b, model, steps, 11, sync, monkeypatch, f"filter {case} {'step' if sync else 'free'}")
    # every branch was exercised: predicts with a pending measurement (vector and matrix
    # R) and without, refused predicts; applied, gated and refused updates
    for want in (("predict", True, 1, True), ("predict", True, 2, True),
                 ("predict", False, 1, True), ("update", udc.APPLIED),
                 ("update", udc.GATED), ("update", udc.REFUSED)):
        assert want in seen, want
    assert any(s[0] == "predict" and not s[3] for s in seen)


@needs_kernels
def test_kernels_are_the_path_taken(monkeypatch):
    """With kernels on, joint_ud calls neither ud.bierman_sequence nor ud.ud_time_update."""
    proc, meas, z0, P0, nx, r, u_fn = _linear_case(6)
    f = make_filter("joint_ud", z0, P0, proc, meas, nx)

    def boom(*args, **kw):
        raise AssertionError("numpy path used")

    monkeypatch.setattr(ud, "bierman_sequence", boom)
    monkeypatch.setattr(ud, "ud_time_update", boom)
    monkeypatch.setattr(jit, "USE_NUMBA", True)
    for k in range(3):
        assert f.predict(u_fn(k), 0.01)
        assert f.update(meas.predict(f.z, np.arange(6))[0], np.arange(6), r).applied
    monkeypatch.setattr(jit, "USE_NUMBA", False)
    with pytest.raises(AssertionError, match="numpy path used"):
        f.predict(u_fn(3), 0.01)


# ------------------------------------------------------------------ without numba

_SCRIPT = """
import json, sys
import numpy as np
from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import _ud_compiled as udc, make_filter
sys.path.insert(0, sys.argv[1])
from test_ud_compiled import _linear_case
proc, meas, z0, P0, nx, r, u_fn = _linear_case(7)
f = make_filter("joint_ud", z0, P0, proc, meas, nx, gate_sigma=4.0)
for k in range(40):
    f.predict(u_fn(k), 0.01)
    ch = np.arange(6) if k % 3 else np.array([0, 2, 5])
    f.update(meas.predict(f.z, ch)[0] + 0.01 * np.cos(k + ch), ch, r[ch])
print(json.dumps({"kernels": [udc.HAVE_KERNELS, udc.use_kernels(), jit.HAVE_NUMBA],
                  "z": f.z.tolist(), "P": f.covariance().tolist(), "c": f.counters}))
"""


def test_without_numba_the_numpy_path_gives_the_same_numbers(monkeypatch):
    env = {**os.environ, "FSE_NO_NUMBA": "1", "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(ROOT / "test" / "unit")],
                         capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    slow = json.loads(res.stdout.strip().splitlines()[-1])
    assert slow["kernels"] == [False, False, False]
    monkeypatch.setattr(jit, "USE_NUMBA", False)  # the same numpy path in this process
    proc, meas, z0, P0, nx, r, u_fn = _linear_case(7)
    f = make_filter("joint_ud", z0, P0, proc, meas, nx, gate_sigma=4.0)
    for k in range(40):
        f.predict(u_fn(k), 0.01)
        ch = np.arange(6) if k % 3 else np.array([0, 2, 5])
        f.update(meas.predict(f.z, ch)[0] + 0.01 * np.cos(k + ch), ch, r[ch])
    assert slow["z"] == f.z.tolist()  # bit for bit
    assert slow["P"] == f.covariance().tolist()
    assert slow["c"] == f.counters
    assert joint_ud._udc.use_kernels() is False
