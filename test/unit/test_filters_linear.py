"""The three generic filters on linear systems with known constant biases."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import FILTER_NAMES, make_filter
from flight_state_estimator.core.filters.base import (
    FilterState,
    UpdateResult,
)
from flight_state_estimator.core.filters.linear import LinearMeasurement
from flight_state_estimator.core.filters.linear import LinearProcess as _Linear


class LinearProcess(_Linear):
    """The linear process, whose output can be poisoned (NaN z_next)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, Gamma: np.ndarray, q: np.ndarray) -> None:
        super().__init__(A, B, Gamma, q)
        self.poison = False

    def propagate(self, z, u, dt, t=None):
        z_next, A, Gamma, q = super().propagate(z, u, dt)
        if self.poison:
            z_next = z_next * np.nan
        return z_next, A, Gamma, q


class LinearSystem:
    """x_{k+1} = Phi x + Bx b1 + Bu u + Gx w;  y = Hx x + Hb b2 + v;  z = [x; b1; b2]."""

    def __init__(
        self,
        seed: int,
        nx: int = 4,
        nb1: int = 2,
        m: int = 5,
        walk: float = 0.0,
        rho: float = 0.97,
        bx: float = 0.1,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        nb2 = min(m - 2, 3)  # the first nb2 channels carry an output bias
        n = nx + nb1 + nb2
        Qo, _ = np.linalg.qr(rng.standard_normal((nx, nx)))
        Phi = rho * Qo
        Bx = bx * rng.standard_normal((nx, nb1))
        A = np.eye(n)
        A[:nx, :nx] = Phi
        A[:nx, nx : nx + nb1] = Bx
        Bu = np.zeros((n, 2))
        Bu[:nx] = rng.standard_normal((nx, 2))
        nw = nx
        Gamma = np.zeros((n, nw + (nb1 + nb2 if walk else 0)))
        Gamma[:nx, :nw] = 0.3 * rng.standard_normal((nx, nw))
        q = np.full(nw, 0.01)
        if walk:
            Gamma[nx:, nw:] = np.eye(nb1 + nb2)
            q = np.r_[q, np.full(nb1 + nb2, walk**2)]
        H = np.zeros((m, n))
        H[:, :nx] = rng.standard_normal((m, nx))
        H[np.arange(nb2), nx + nb1 + np.arange(nb2)] = 1.0
        self.nx, self.nb1, self.nb2, self.n, self.m = nx, nb1, nb2, n, m
        self.process = LinearProcess(A, Bu, Gamma, q)
        self.measurement = LinearMeasurement(H)
        self.r = rng.uniform(0.01, 0.05, m)
        self.z = np.r_[rng.standard_normal(nx), rng.uniform(-1, 1, nb1 + nb2)]
        self.P0 = np.diag(np.r_[np.ones(nx), np.ones(nb1 + nb2)])

    def step(self) -> np.ndarray:
        """Advance the truth; returns the input used."""
        u = self.rng.standard_normal(2)
        p = self.process
        w = np.sqrt(p.q) * self.rng.standard_normal(p.q.size)
        self.z = p.A @ self.z + p.B @ u + p.Gamma @ w
        return u

    def measure(self, ch: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        if R is None:
            v = np.sqrt(self.r[ch]) * self.rng.standard_normal(ch.size)
        else:
            v = np.linalg.cholesky(R) @ self.rng.standard_normal(ch.size)
        return self.measurement.H[ch] @ self.z + v


def filters_for(sys: LinearSystem, names=FILTER_NAMES, gate=5.0, z0=None):
    z0 = np.zeros(sys.n) if z0 is None else z0
    return {
        k: make_filter(k, z0, sys.P0, sys.process, sys.measurement, sys.nx, gate_sigma=gate)
        for k in names
    }


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.fixture(params=["numpy", "numba"])
def path(request, monkeypatch):
    if request.param == "numba" and not jit.HAVE_NUMBA:
        pytest.skip("numba not installed")
    monkeypatch.setattr(jit, "USE_NUMBA", request.param == "numba")
    return request.param


# ------------------------------------------------------------------ joint == joint_ud


@pytest.mark.parametrize(
    "seed,kw", [(10, {}), (11, {"walk": 1e-3}), (12, {"nx": 6, "nb1": 12, "m": 6, "walk": 1e-4})]
)
def test_joint_and_joint_ud_agree(path, seed, kw):
    sys = LinearSystem(seed, **kw)
    fs = filters_for(sys, ("joint", "joint_ud"), gate=np.inf)
    a, b = fs["joint"], fs["joint_ud"]
    rng = np.random.default_rng(seed + 100)
    worst_z = worst_p = 0.0
    for k in range(2000):
        u = sys.step()
        assert a.predict(u, 0.01) and b.predict(u, 0.01)
        # mixed channel subsets and rates; some steps without an update, some with two
        for _ in range(int(rng.choice([0, 0, 1, 1, 1, 2]))):
            ch = np.flatnonzero(rng.random(sys.m) < 0.6)
            if ch.size == 0:
                continue
            if k % 7 == 0 and ch.size > 1:  # a correlated R (Cholesky-decorrelated in U-D)
                L = np.tril(0.05 * rng.standard_normal((ch.size, ch.size)))
                R = L @ L.T + np.diag(sys.r[ch])
            else:
                R = sys.r[ch]
            y = sys.measure(ch, R if R.ndim == 2 else None)
            ra, rb = a.update(y, ch, R), b.update(y, ch, R)
            assert ra.applied and rb.applied
            assert ra.nis == pytest.approx(rb.nis, rel=1e-9)
            assert rel(rb.S, ra.S) < 1e-9
        if k % 20 == 0 or k == 1999:
            worst_z = max(worst_z, rel(b.z, a.z))
            worst_p = max(worst_p, rel(b.covariance(), a.covariance()))
    print(f"joint vs joint_ud over 2000 steps: state {worst_z:.1e}, covariance {worst_p:.1e}")
    assert worst_z < 1e-9
    assert worst_p < 1e-9
    assert np.allclose(b.sigma(), a.sigma(), rtol=1e-9)
    assert a.counters == b.counters


# ------------------------------------------------------------------ eqs. 16-18


def printed_eqs_16_18(P, z, A, Gamma, q, H, R, eta, nx):
    """Eqs. 13-18 exactly as printed (covariance blocks), for the test."""
    Phi, G = A[:nx, :nx], A[:nx, nx:]
    P11, P12, P21, P22 = P[:nx, :nx], P[:nx, nx:], P[nx:, :nx], P[nx:, nx:]
    Gx = Gamma[:nx]
    Q = np.diag(q)
    Rbar = R + H @ P @ H.T
    P2_ = P[nx:]  # [P21 P22]
    Kb = P2_ @ H.T @ np.linalg.inv(Rbar)  # (15) (inverse acceptable in a reference)
    x = Phi @ z[:nx] + G @ z[nx:]  # (13)
    b = z[nx:] + Kb @ eta  # (14)
    P11n = (
        Phi @ P11 @ Phi.T + Gx @ Q @ Gx.T + Phi @ P12 @ G.T + G @ P22 @ G.T + G @ P21 @ Phi.T
    )  # (16)
    P22n = P22 - P2_ @ H.T @ np.linalg.inv(Rbar) @ H @ np.vstack([P12, P22])  # (17)
    PhiG = np.vstack([Phi.T, G.T])
    P21n = P2_ @ PhiG - Kb @ H @ P @ PhiG  # (18), first form
    P21n_b = P2_ @ (np.eye(P.shape[0]) - H.T @ np.linalg.inv(Rbar) @ H @ P) @ PhiG  # second form
    assert np.allclose(P21n, P21n_b, rtol=1e-12, atol=1e-14)
    Pn = np.block([[P11n, P21n.T], [P21n, P22n]])
    # the random-walk part of Gamma Q Gamma^T on b (rows of Gamma for b)
    GQG = Gamma @ Q @ Gamma.T
    Pn[nx:, :] += GQG[nx:, :]
    Pn[:nx, nx:] += GQG[:nx, nx:]
    return np.r_[x, b], Pn, Kb


@pytest.mark.parametrize("walk", [0.0, 1e-2])
def test_eqs_16_18_equal_congruence_form_and_filters(path, walk):
    sys = LinearSystem(20, walk=walk)
    fs = filters_for(sys, ("joint", "joint_ud"), gate=np.inf)
    nx, n = sys.nx, sys.n
    for _ in range(5):  # get a general (correlated) P
        u = sys.step()
        ch = np.arange(sys.m)
        y = sys.measure(ch)
        for f in fs.values():
            f.predict(u, 0.01)
            f.update(y, ch, sys.r)
    u = sys.step()
    for f in fs.values():
        f.predict(u, 0.01)  # consumes the pending measurement of the loop
    ch = np.array([0, 2, 3])
    y = sys.measure(ch)
    R = np.diag(sys.r[ch])
    for f in fs.values():
        f.update(y, ch, sys.r[ch])
    jf = fs["joint"]
    P, z = jf.covariance(), jf.z
    A, Gamma, q = sys.process.A, sys.process.Gamma, sys.process.q
    H = sys.measurement.H[ch]
    eta = y - H @ z  # post-fit residual
    z_exp, P_exp, Kb = printed_eqs_16_18(P, z, A, Gamma, q, H, R, eta, nx)
    # the note's form: M P M^T + W Dw W^T, M = A - J H, W = blkdiag(Gamma, Kb)
    J = np.zeros((n, ch.size))
    J[nx:] = Kb
    M = A - J @ H
    W = np.hstack([Gamma, J])
    Dw = np.diag(np.r_[q, np.diag(R)])
    P_note = M @ P @ M.T + W @ Dw @ W.T
    assert rel(P_note, P_exp) < 1e-12
    assert rel(P_note, P_note.T) == 0.0 or rel(P_note, P_note.T) < 1e-15
    u = np.zeros(2)
    for name, f in fs.items():
        assert f.predict(u, 0.01)
        assert rel(f.covariance(), P_exp) < 1e-11, name
        assert rel(f.z, z_exp) < 1e-12, name
        assert f.pending_channels().size == 0


def test_predict_without_measurement_is_ordinary():
    sys = LinearSystem(21, walk=1e-3)
    fs = filters_for(sys)
    u = np.ones(2)
    for f in fs.values():
        f.predict(u, 0.01)
    P = sys.process.A @ sys.P0 @ sys.process.A.T
    P += (sys.process.Gamma * sys.process.q) @ sys.process.Gamma.T
    for f in fs.values():
        assert rel(f.covariance(), P) < 1e-13
        assert rel(f.z, sys.process.B @ u) < 1e-15


def test_pending_measurements_concatenate():
    sys = LinearSystem(22)
    fs = filters_for(sys, ("joint", "joint_ud"), gate=np.inf)
    y1, y2 = sys.measure(np.array([0, 1])), sys.measure(np.array([3]))
    for f in fs.values():
        f.update(y1, [0, 1], sys.r[[0, 1]])
        f.update(y2, [3], sys.r[[3]])
        assert list(f.pending_channels()) == [0, 1, 3]
    a, b = fs["joint"], fs["joint_ud"]
    a.predict(np.zeros(2), 0.01)
    b.predict(np.zeros(2), 0.01)
    assert rel(b.covariance(), a.covariance()) < 1e-12
    assert rel(b.z, a.z) < 1e-12


# ------------------------------------------------------------------ convergence


def test_all_filters_converge_to_true_biases():
    sys = LinearSystem(30, nx=3, nb1=2, m=5, bx=1.0)
    fs = filters_for(sys)
    nx = sys.nx
    sig0 = {k: f.sigma()[nx:].copy() for k, f in fs.items()}
    sig_half = {}
    for k in range(3000):
        u = sys.step()
        for f in fs.values():
            assert f.predict(u, 0.01)
        if k % 2 == 0:  # biased channels at 50 Hz-like, all channels every 10th step
            ch = np.arange(sys.m) if k % 10 == 0 else np.arange(sys.nb2)
            y = sys.measure(ch)
            for f in fs.values():
                assert f.update(y, ch, sys.r[ch]).applied
        if k == 1500:
            sig_half = {name: f.sigma()[nx:].copy() for name, f in fs.items()}
    b_true = sys.z[nx:]
    for name, f in fs.items():
        err = f.z[nx:] - b_true
        sig = f.sigma()[nx:]
        assert (np.abs(err) < 3 * sig).all(), (name, err / sig)
        assert (sig < 0.2 * sig0[name]).all(), (name, sig / sig0[name])
        assert (sig < sig_half[name]).all(), name
        assert f.counters["refused_nonfinite"] == 0 and f.counters["rejected_gate"] == 0


# ------------------------------------------------------------------ gating


@pytest.mark.parametrize("name", FILTER_NAMES)
def test_gate_rejects_20_sigma_outlier(name):
    sys = LinearSystem(40)
    f = filters_for(sys, (name,))[name]
    ch = np.arange(sys.m)
    for _ in range(50):
        u = sys.step()
        f.predict(u, 0.01)
        f.update(sys.measure(ch), ch, sys.r)
    u = sys.step()
    f.predict(u, 0.01)
    y = sys.measure(ch)
    y_pred, _ = sys.measurement.predict(f.z, ch)
    S = sys.measurement.H @ f.covariance() @ sys.measurement.H.T + np.diag(sys.r)
    y[2] = y_pred[2] + 20.0 * np.sqrt(S[2, 2])
    rej0 = f.counters["rejected_gate"]
    res = f.update(y, ch, sys.r)
    assert isinstance(res, UpdateResult)
    assert res.applied
    assert list(res.accepted) == [True, True, False, True, True]
    assert f.counters["rejected_gate"] == rej0 + 1
    assert np.allclose(res.S, S, rtol=1e-10)
    acc = res.accepted
    nu = res.innovation[acc]
    assert res.nis == pytest.approx(nu @ np.linalg.solve(res.S[np.ix_(acc, acc)], nu), rel=1e-9)
    # a per-call gate override, and all channels rejected -> not applied, nis nan
    z_before = f.z
    res2 = f.update(y_pred + 100.0, ch, sys.r, gate_sigma=3.0)
    assert not res2.applied and not res2.accepted.any() and np.isnan(res2.nis)
    assert np.array_equal(f.z, z_before)
    f.gate_sigma = np.inf
    assert f.update(y, ch, sys.r).accepted.all()


# ------------------------------------------------------------------ guards


@pytest.mark.parametrize("name", FILTER_NAMES)
def test_nonfinite_guard_refuses_and_counts(name):
    sys = LinearSystem(50)
    f = filters_for(sys, (name,))[name]
    ch = np.arange(sys.m)
    f.predict(np.zeros(2), 0.01)
    f.update(sys.measure(ch), ch, sys.r)
    z, P = f.z, f.covariance()
    sys.process.poison = True
    assert f.predict(np.zeros(2), 0.01) is False
    sys.process.poison = False
    assert f.counters["refused_nonfinite"] == 1
    assert np.array_equal(f.z, z) and np.array_equal(f.covariance(), P)
    y = sys.measure(ch)
    y[1] = np.nan
    res = f.update(y, ch, sys.r)
    assert not res.applied and not res.accepted.any()
    assert f.counters["refused_nonfinite"] == 2
    assert np.array_equal(f.z, z) and np.array_equal(f.covariance(), P)
    # an infinite input
    with np.errstate(invalid="ignore"):
        assert f.predict(np.array([np.inf, 1.0]), 0.01) is False
    assert f.counters["refused_nonfinite"] == 3
    assert np.array_equal(f.z, z) and np.array_equal(f.covariance(), P)
    # a NaN only in Gamma (z_next finite): caught in the covariance / factors
    G = sys.process.Gamma
    sys.process.Gamma = G.copy()
    sys.process.Gamma[0, 0] = np.nan
    assert f.predict(np.zeros(2), 0.01) is False
    sys.process.Gamma = G
    assert f.counters["refused_nonfinite"] == 4
    assert np.array_equal(f.z, z) and np.array_equal(f.covariance(), P)
    assert f.predict(np.zeros(2), 0.01)  # recovers
    assert np.isfinite(f.covariance()).all()
    with pytest.raises(ValueError):
        f.update(sys.measure(ch), ch, -sys.r)


# ------------------------------------------------------------------ fixed elements


@pytest.mark.parametrize("name", FILTER_NAMES)
@pytest.mark.parametrize("index", [1, 5])  # a dynamic state and an output bias
def test_set_fixed_holds_and_releases(name, index):
    sys = LinearSystem(60, walk=1e-2)
    f = filters_for(sys, (name,), gate=np.inf)[name]  # a held state differs from the truth
    ch = np.arange(sys.m)
    for _ in range(20):
        u = sys.step()
        f.predict(u, 0.01)
        f.update(sys.measure(ch), ch, sys.r)
    var_before = f.covariance()[index, index]
    f.set_fixed(index, True, value=0.25)
    assert f.fixed[index]
    for _ in range(30):
        u = sys.step()
        assert f.predict(u, 0.01)
        assert f.update(sys.measure(ch), ch, sys.r).applied
        P = f.covariance()
        assert f.z[index] == 0.25
        assert np.array_equal(P[index], np.zeros(sys.n))
        assert np.array_equal(P[:, index], np.zeros(sys.n))
        assert f.sigma()[index] == 0.0
    assert np.isfinite(f.covariance()).all() and f.counters["refused_nonfinite"] == 0
    f.set_fixed(index, False)
    P = f.covariance()
    assert P[index, index] == pytest.approx(var_before, rel=1e-12)
    off = np.delete(P[index], index)
    assert np.array_equal(off, np.zeros(sys.n - 1))
    f.set_fixed(index, True)
    f.set_fixed(index, False, sigma=0.5)
    assert f.covariance()[index, index] == pytest.approx(0.25, rel=1e-12)
    u = sys.step()
    assert f.predict(u, 0.01)
    assert f.update(sys.measure(ch), ch, sys.r).applied
    assert f.z[index] != 0.25  # free again


def test_fixed_joint_and_joint_ud_agree():
    sys = LinearSystem(61, walk=1e-3)
    fs = filters_for(sys, ("joint", "joint_ud"), gate=np.inf)
    for f in fs.values():
        f.set_fixed(6, True)
    ch = np.arange(sys.m)
    for k in range(300):
        u = sys.step()
        y = sys.measure(ch)
        for f in fs.values():
            f.predict(u, 0.01)
            f.update(y, ch, sys.r)
        if k == 150:
            for f in fs.values():
                f.set_fixed(6, False, sigma=0.3)
    a, b = fs["joint"], fs["joint_ud"]
    assert rel(b.covariance(), a.covariance()) < 1e-9
    assert rel(b.z, a.z) < 1e-9


# ------------------------------------------------------------------ R forms, API


@pytest.mark.parametrize("name", FILTER_NAMES)
def test_full_diagonal_R_equals_vector_R(name):
    sys = LinearSystem(70)
    fa, fb = (filters_for(sys, (name,))[name] for _ in range(2))
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = sys.step()
        ch = np.flatnonzero(rng.random(sys.m) < 0.7)
        y = sys.measure(ch)
        for f, R in ((fa, sys.r[ch]), (fb, np.diag(sys.r[ch]))):
            f.predict(u, 0.01)
            if ch.size:
                f.update(y, ch, R)
    assert np.array_equal(fa.z, fb.z)
    assert np.array_equal(fa.covariance(), fb.covariance())


def test_api_and_counters():
    sys = LinearSystem(80)
    with pytest.raises(ValueError):
        make_filter("nope", np.zeros(sys.n), sys.P0, sys.process, sys.measurement, sys.nx)
    for name in FILTER_NAMES:
        f = make_filter(name, np.zeros(sys.n), sys.P0, sys.process, sys.measurement, sys.nx)
        assert f.name == name
        assert set(f.counters) == {"updates", "rejected_gate", "refused_nonfinite", "predicts"}
        assert f.gate_sigma == 5.0
        z = f.z
        z[0] = 99.0
        assert f.z[0] == 0.0  # copy-safe
        f.predict(np.zeros(2), 0.01)
        f.update(sys.measure(np.arange(2)), np.arange(2), sys.r[:2])
        assert f.counters["predicts"] == 1 and f.counters["updates"] == 1
        assert np.allclose(f.sigma(), np.sqrt(np.diagonal(f.covariance())), rtol=1e-12)
        f.reset(np.ones(sys.n), sys.P0)
        assert np.array_equal(f.z, np.ones(sys.n))
        assert np.allclose(f.covariance(), sys.P0)
        with pytest.raises(ValueError):
            f.gate_sigma = 0.0


@pytest.mark.parametrize("name", FILTER_NAMES)
def test_snapshot_is_a_value_restored_any_number_of_times(path, name):
    sys = LinearSystem(90)
    f = filters_for(sys, (name,))[name]
    ch = np.arange(sys.m)
    f.set_fixed(sys.n - 1, True)  # a held element: flags, value and saved variance
    f.update(sys.measure(ch), ch, sys.r)  # leaves a pending measurement (joint filters)
    y2 = sys.measure(ch)

    def run():
        f.predict(np.ones(2), 0.01)
        f.update(y2, ch, sys.r)
        f.update(y2[:2], ch[:2], sys.r[:2])
        f.predict(np.ones(2), 0.01)
        return f.z, f.covariance()

    snap = f.snapshot()
    assert isinstance(snap, FilterState)
    assert len(snap.factors) == (2 if name == "joint_ud" else 1)
    assert (len(snap.pending) > 0) == (name != "ekf")
    assert snap.fixed[-1] and snap.saved_var[-1] > 0.0 and snap.gate_sigma == 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.z = np.zeros(sys.n)  # type: ignore[misc]
    before = copy.deepcopy(snap)
    z_ref, P_ref = run()
    for _ in range(2):  # the kernels work in place: the state must not be shared
        f.restore(snap)
        z_a, P_a = run()
        assert np.array_equal(z_a, z_ref)
        assert np.array_equal(P_a, P_ref)
    for a, b in zip(dataclasses.astuple(snap), dataclasses.astuple(before), strict=True):
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b)  # the state itself is unchanged
    f.set_fixed(sys.n - 1, False)
    f.gate_sigma = 3.0
    f.restore(snap)
    assert f.fixed[-1] and f.gate_sigma == 5.0


class _TimedProcess(_Linear):
    """The linear process, recording the time every call is given."""

    def __init__(self, inner: _Linear) -> None:
        super().__init__(inner.A, inner.B, inner.Gamma, inner.q)
        self.times: list = []

    def propagate_covariance(self, z, P, u, dt, fixed, fixed_value, t=None):
        self.times.append(("fused", t))
        return None  # no fused step: the filter goes on to propagate

    def propagate(self, z, u, dt, t=None):
        self.times.append(("propagate", t))
        return super().propagate(z, u, dt, t)


class _TimedMeasurement(LinearMeasurement):
    def __init__(self, H: np.ndarray) -> None:
        super().__init__(H)
        self.times: list = []

    def predict(self, z, channels, t=None):
        self.times.append(("predict", t))
        return super().predict(z, channels, t)


@pytest.mark.parametrize("name", FILTER_NAMES)
def test_the_time_reaches_every_model_call(path, name):
    """predict's t reaches the process model and the joint filters' pending measurement,
    update's t the measurement model: the models' (linearization) time is an argument."""
    sys = LinearSystem(91)
    process = _TimedProcess(sys.process)
    measurement = _TimedMeasurement(sys.measurement.H)
    f = make_filter(name, np.zeros(sys.n), sys.P0, process, measurement, sys.nx)
    ch = np.arange(sys.m)
    f.update(sys.measure(ch), ch, sys.r, t=2.0)
    assert measurement.times == [("predict", 2.0)]
    measurement.times.clear()
    assert f.predict(np.ones(2), 0.01, t=2.5)
    assert {t for _, t in process.times} == {2.5} and ("propagate", 2.5) in process.times
    # the joint filters evaluate the pending (post-fit) measurement in their time update
    want = [("predict", 2.5)] if name != "ekf" else []
    assert measurement.times == want


def test_joint_filters_require_constant_b_rows():
    sys = LinearSystem(95)
    sys.process.A = sys.process.A.copy()
    sys.process.A[-1, -1] = 0.99  # a Gauss-Markov parameter: not the paper's structure
    for name in ("joint", "joint_ud"):
        f = filters_for(sys, (name,))[name]
        with pytest.raises(ValueError, match=r"\[0, I\]"):
            f.predict(np.zeros(2), 0.01)
    assert filters_for(sys, ("ekf",))["ekf"].predict(np.zeros(2), 0.01)  # the EKF does not care
