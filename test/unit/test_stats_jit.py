"""The compiled bookkeeping of an update (core/_stats_jit.py) == its numpy reference.

FlightEstimator._update_stats (InnovationHealth.add, NoiseEstimator.add and .variance)
and _stats_jit.add_update are fed the same random updates: one to three channels, some
innovations far outside the gate, some not finite, some S with a zero or negative
diagonal, rejected channels, updates with and without output rates, stamps crossing the
whiteness bins, forgetting on and off, adapt_noise on and off. After every update the
health table, the noise estimate's arrays and the noise variances of the next update
must be the same bit for bit (the kernel does the same IEEE operations in the same order).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from synthetic import flight

from flight_state_estimator.core import _stats_jit, jit
from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.filters.base import UpdateResult
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as params

needs_numba = pytest.mark.skipif(not jit.HAVE_NUMBA, reason="numba not installed")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit (NaN where NaN)."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _random_update(rng: np.random.Generator, t: float) -> tuple[np.ndarray, UpdateResult,
                                                                np.ndarray | None]:
    m = int(rng.integers(1, 4))
    ch = np.sort(rng.choice(6, size=m, replace=False)).astype(np.int64)
    A = rng.normal(size=(m, m)) * rng.uniform(0.01, 2.0)
    S = A @ A.T + np.diag(rng.uniform(1e-4, 1.0, m))
    nu = rng.normal(size=m) * np.sqrt(np.diagonal(S)) * rng.choice([0.5, 1.0, 3.0, 20.0])
    u = rng.uniform()
    if u < 0.03:
        nu[rng.integers(m)] = rng.choice([math.nan, math.inf, -math.inf])
    elif u < 0.06:
        S[rng.integers(m), rng.integers(m)] = 0.0 if u < 0.045 else -1.0
    accepted = rng.uniform(size=m) < 0.85
    rates = rng.normal(size=6) * 3.0 if rng.uniform() < 0.8 else None
    res = UpdateResult(ch, nu, S, math.nan, accepted, bool(accepted.any()))
    return ch, res, rates


@needs_numba
@pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt")
@pytest.mark.parametrize("adapt,window", [(True, 500.0), (True, 0.0), (False, 500.0)])
def test_add_update_equals_numpy(adapt: bool, window: float) -> None:
    prm = params.defaults()
    prm.update(adapt_noise=adapt, adapt_noise_window=window)
    est = FlightEstimator(prm)  # the numpy reference: its _update_stats
    health, noise = copy.deepcopy(est.health), copy.deepcopy(est._noise)
    rng = np.random.default_rng(7)
    t = 100.0
    r_kernel = est.r_var.copy()
    added = 0
    for i in range(3000):
        t += float(rng.choice([0.004, 0.02, 0.3, 1.7]))
        ch, res, rates = _random_update(rng, t)
        r = r_kernel[ch]
        gate = float(rng.choice([3.0, 5.0]))
        before = est.health.table.copy()
        est._update_stats(t, ch, res, rates, gate, r)
        r_new = _stats_jit.add_update(health, noise, t, ch, res.innovation, res.S,
                                      res.accepted, rates, gate, r)
        if r_new is not None:
            r_kernel = r_new
        added += not _same(before, est.health.table)
        assert _same(est.health.table, health.table), i
        if adapt:
            for a, b in zip(est._noise.state(), noise.state(), strict=True):
                assert _same(a, b), i
            assert _same(est.r_var, r_kernel), i
        else:
            assert r_new is None
    assert added > 2000  # most updates went in; the refused ones did not
    assert np.isfinite(health.summary(("h", "V", "alpha", "beta", "theta", "phi"))["V"]["tau"])


@needs_numba
@pytest.mark.parametrize("filt", ["ekf", "joint_ud"])
def test_flight_updates_equal_numpy(monkeypatch: pytest.MonkeyPatch, filt: str) -> None:
    """On a simulated flight (real innovations and S of the filter), every call of the
    kernel gives what the numpy reference gives from the same statistics."""
    kernel = _stats_jit.add_update
    ref = FlightEstimator(dict(params.defaults(), adapt_noise=True))
    calls = []

    def both(health, noise, t, ch, nu, S, accepted, rates, gate, r):
        ref.health.set_state(health.state())
        ref._noise.set_state(noise.state())
        res = UpdateResult(ch, nu, S, math.nan, accepted, True)
        ref._update_stats(t, ch, res, rates, gate, r)
        r_new = kernel(health, noise, t, ch, nu, S, accepted, rates, gate, r)
        assert _same(ref.health.table, health.table)
        assert all(_same(a, b) for a, b in zip(ref._noise.state(), noise.state(), strict=True))
        assert r_new is not None and _same(ref.r_var, r_new)
        calls.append(t)
        return r_new

    monkeypatch.setattr(_stats_jit, "add_update", both)
    prm = dict(params.defaults(), adapt_noise=True, filter=filt)
    est = FlightEstimator(prm)
    seq = Sequencer(est, prm["reorder_window"])
    samples, _ = flight(duration=6.0, seed=2)
    for s in samples:
        seq.push(s)
    assert est.model.use_jit
    assert len(calls) > 500


def test_numpy_path_without_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    """With numba switched off the estimator never calls the kernel."""
    monkeypatch.setattr(jit, "USE_NUMBA", False)
    monkeypatch.setattr(_stats_jit, "add_update", lambda *a: pytest.fail("kernel called"))
    prm = dict(params.defaults(), adapt_noise=True)
    est = FlightEstimator(prm)
    seq = Sequencer(est, prm["reorder_window"])
    samples, _ = flight(duration=2.0, seed=2)
    for s in samples:
        seq.push(s)
    assert not est.model.use_jit
    assert est.health.table[:, 0].sum() > 100  # the updates went into the health
