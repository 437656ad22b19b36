"""The output-error fit's process-noise share and the model-error level (core/oem_sim.py
process_noise, state_covariances, process_cross, pair_products; core/oem_level.py): the
kernels against their numpy references and an explicit linear map, the share against
noise drawn through the fit's own model and refitted, the level's prediction against the
same draws, and the level on flights with and without model error."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_oem import QUIET_IMU, filter_then_fit, flight, params, segment, truth

from flight_state_estimator.core import jit, oem, oem_level, oem_sim
from flight_state_estimator.core.models.aircraft import AircraftModel
from flight_state_estimator.core.names import ERROR_NAMES, N_STATE, OUTPUT_NAMES, STATE_NAMES
from flight_state_estimator.core.oem_data import KIND_CHANNELS, Segment
from flight_state_estimator.core.oem_verdict import oem_verdict

G = 9.80665
RATES = {"air_data": 4, "altitude": 8, "attitude": 4}
"""IMU samples between the stamps of each kind in the drawn flights (50 and 25 Hz)."""


@pytest.fixture(scope="module")
def linear_case():
    """A 40-sample stretch of a flight: transitions, random weights and noise levels."""
    r = flight(3, duration=3.0, quiet=False)
    t, u = r.samples["imu"]["t"][:40], r.samples["imu"]["meas"][:40]
    Phis, _ = oem_sim.transitions(r.state[0, :N_STATE], truth(r), t, u, G)
    rng = np.random.default_rng(5)
    n = t.size
    A = rng.normal(size=(n, 5, N_STATE))
    qd = np.outer(np.diff(t), np.array([0.01, 0.02, 0.01, 1e-6, 2e-6, 0.01]))
    h = rng.normal(size=(30, N_STATE))
    row_sample = np.sort(rng.integers(0, n, 30))
    return Phis, A, qd, h, row_sample


def _explicit(Phis: np.ndarray, n: int) -> np.ndarray:
    """L (n, 6, 6 (n-1)): dx_k = L_k w, w the stacked step noises."""
    L = np.zeros((n, N_STATE, N_STATE * (n - 1)))
    for k in range(n - 1):
        L[k + 1] = Phis[k] @ L[k]
        L[k + 1][:, N_STATE * k : N_STATE * (k + 1)] += np.eye(N_STATE)
    return L


def test_process_noise_kernels(linear_case):
    """The compiled kernels equal their numpy references, and all equal the moments of
    the explicit linear map w -> dx_k: Cov(sum A_k dx_k), Cov(dx_k), E[s dx_k'] h',
    E[(h_a dx_a)(h_b dx_b)]."""
    Phis, A, qd, h, ks = linear_case
    n = A.shape[0]
    L = _explicit(Phis, n)
    Q = qd.ravel()
    S = np.einsum("kpi,kic->pc", A, L)  # s = S w
    cov = oem_sim.process_noise(A, Phis, qd)
    np.testing.assert_allclose(cov, (S * Q) @ S.T, rtol=1e-10, atol=1e-14)
    Sig = oem_sim.state_covariances(Phis, qd)
    np.testing.assert_allclose(Sig, np.einsum("kic,c,kjc->kij", L, Q, L), rtol=1e-10,
                               atol=1e-16)
    Xi = oem_sim.process_cross(A, Phis, Sig, h, ks)
    np.testing.assert_allclose(Xi, np.einsum("pc,c,ric,ri->rp", S, Q, L[ks], h),
                               rtol=1e-9, atol=1e-14)
    ia, ib = np.arange(29), np.arange(1, 30)
    yy = oem_sim.pair_products(Phis, Sig, h, ia, ib, ks)
    ya = np.einsum("ri,ric->rc", h, L[ks])  # y_r = ya_r w
    np.testing.assert_allclose(yy, np.einsum("rc,c,rc->r", ya[ia], Q, ya[ib]), rtol=1e-9,
                               atol=1e-14)
    if jit.HAVE_NUMBA:
        np.testing.assert_allclose(cov, oem_sim.process_noise(A, Phis, qd, use_jit=False),
                                   rtol=1e-12, atol=1e-16)
        np.testing.assert_allclose(Sig, oem_sim.state_covariances(Phis, qd, use_jit=False),
                                   rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(Xi, oem_sim.process_cross(A, Phis, Sig, h, ks,
                                                             use_jit=False),
                                   rtol=1e-12, atol=1e-16)
        np.testing.assert_allclose(yy, oem_sim.pair_products(Phis, Sig, h, ia, ib, ks,
                                                             use_jit=False),
                                   rtol=1e-12, atol=1e-16)


def test_level_estimate_and_its_significance():
    """k is the weighted slope of the observed over the predicted lag-1 sums, 0 when
    not significant or negative; channels without pairs are left out."""
    pred = np.array([10.0, 20.0, 0.0, 5.0, 0.0, 1.0])
    ss, rows = np.full(6, 2000.0), np.full(6, 1000.0)
    pairs = np.array([999, 999, 999, 999, 0, 999])
    obs = 0.8 * pred
    me = oem_level.estimate_level(obs, pred, np.zeros(6), ss, rows, pairs)
    W = (ss - obs) / rows
    p = pred / (W * np.sqrt(999))
    assert me.estimate == pytest.approx(0.8, rel=1e-12)
    assert me.significance == pytest.approx(0.8 * math.sqrt(p @ p), rel=1e-12)
    assert me.level == (me.estimate if me.significance > oem_level.Z_MIN else 0.0)
    weak = oem_level.estimate_level(0.01 * pred, pred, np.zeros(6), ss, rows, pairs)
    assert weak.level == 0.0 and 0 < weak.significance < oem_level.Z_MIN
    neg = oem_level.estimate_level(-50 * pred, pred, np.zeros(6), ss, rows, pairs)
    assert neg.level == 0.0 and neg.estimate < 0


def _drawn_segment(base, rng: np.random.Generator, qp: np.ndarray,
                   noise: dict[str, np.ndarray]) -> Segment:
    """The flight ``base`` (its IMU, errors and initial state) flown again through the
    fit's own model with white noise of densities^2 qp on the state derivatives (variance
    qp dt after every IMU step), measured at RATES with the given noise (fixed)."""
    t, u = base.samples["imu"]["t"], base.samples["imu"]["meas"]
    e = truth(base)
    model = AircraftModel(G, np.zeros(6))
    z = np.concatenate([base.state[0, :N_STATE], e])
    X = np.empty((t.size, N_STATE))
    for k in range(t.size):
        X[k] = z[:N_STATE]
        if k + 1 < t.size:
            dt = t[k + 1] - t[k]
            z = model.propagate(z, 0.5 * (u[k] + u[k + 1]), dt)[0]
            z[:N_STATE] += rng.standard_normal(N_STATE) * np.sqrt(qp * dt)
    meas = {}
    for kind, every in RATES.items():
        idx = np.arange(0, t.size, every)
        ch = np.array(KIND_CHANNELS[kind])
        stamp = np.repeat(np.arange(idx.size), ch.size)
        chan = np.tile(ch, idx.size)
        y = -oem_sim.residual_rows(X[idx], np.zeros((idx.size, 6, 18)), e, stamp, chan,
                                   np.zeros(stamp.size), False)[0]
        meas[kind] = (t[idx], y.reshape(idx.size, ch.size) + noise[kind])
    return Segment(t, u, meas, base.state[0, :N_STATE], "drawn")


@pytest.fixture(scope="module")
def drawn():
    """30 draws of process noise at the default process_noise.* through the fit's model
    on one 20 s flight, the measurement noise the same in all (so that the estimates'
    scatter over the draws is the process noise's alone); each refitted from the truth."""
    base = flight(31, duration=20.0)
    p = params()
    qp = np.array([p["process_noise." + s] for s in STATE_NAMES]) ** 2
    rng = np.random.default_rng(77)
    n = {k: base.samples["imu"]["t"][::every].size for k, every in RATES.items()}
    noise = {k: rng.standard_normal((n[k], len(KIND_CHANNELS[k])))
             * np.array([p["noise." + OUTPUT_NAMES[c]] for c in KIND_CHANNELS[k]])
             for k in RATES}
    fits = [oem.fit([_drawn_segment(base, rng, qp, noise)], p, truth(base))
            for _ in range(30)]
    return base, fits


def test_process_share_matches_drawn_noise(drawn):
    """The estimates' sample covariance over the draws against the share the fit computes
    (cov_process, at the configured process_noise.*), over the errors it informs: each
    variance ratio within the chi-square spread of 30 draws, their mean within 3 of its
    standard errors (the ratios are correlated: taken as 3 independent ones)."""
    _, fits = drawn
    assert all(f.converged for f in fits)
    th = np.array([f.theta for f in fits])
    sample = np.var(th, axis=0, ddof=1)
    pred = np.mean([np.diag(f.cov_process) for f in fits], axis=0)
    p = params()
    f0 = fits[0]
    prior = np.array([p["prior_sigma." + ERROR_NAMES[e]] for e in f0.free])
    informed = np.r_[np.ones(N_STATE, bool), np.sqrt(np.maximum(pred[N_STATE:], 0.0)) > 0.05 * prior]
    informed &= pred > np.diag(f0.cov_cr)  # the share dominates the (fixed) noise's
    ratio = sample[informed] / pred[informed]
    m = len(fits)
    assert informed.sum() >= 12, informed.sum()
    assert np.all((ratio > 0.35) & (ratio < 2.0)), dict(
        zip(np.array(f0.names)[informed], ratio.round(2), strict=True))
    assert abs(np.mean(ratio) - 1.0) < 3.0 * math.sqrt(2.0 / (m - 1) / 3.0), ratio.mean()


def test_level_is_one_at_the_configured_noise(drawn):
    """On the draws at exactly process_noise.* the level is 1 on average (its scatter
    over the draws is a single realisation's; the mean within 3 standard errors), and
    significant on every draw."""
    _, fits = drawn
    k = np.array([f.model_error.estimate for f in fits])
    assert all(f.model_error.level > 0 for f in fits)
    se = k.std(ddof=1) / math.sqrt(k.size)
    assert abs(k.mean() - 1.0) < 3.0 * se + 0.03, (k.mean(), se)
    # the product's covariance holds the IMU noise's share and k times the process one
    for f in fits[:3]:
        lvl = f.model_error.level
        floor = oem.floored_covariance(f.cov_coloured,
                                       f.cov_cr + f.cov_imu + lvl * f.cov_process)
        np.testing.assert_allclose(f.cov, floor, rtol=1e-12, atol=0)


def test_no_model_error_no_level_and_the_sigma_of_before():
    """Without model error (no process noise, a quiet IMU) the level is 0 and the
    covariance is exactly the coloured one floored at Cramer-Rao + the IMU noise's share
    (at the default noise.*), and with the IMU's noise.* 0 at the plain Cramer-Rao one, to
    the bit, as without the shares; with turbulence at process_noise.* (open loop) it is near 1 and the verdict
    says so."""
    p = params()
    quiet = filter_then_fit([flight(41)], p)
    assert quiet.model_error.level == 0.0
    assert abs(quiet.model_error.significance) < oem_level.Z_MIN
    assert np.array_equal(quiet.cov, oem.floored_covariance(
        quiet.cov_coloured, quiet.cov_cr + quiet.cov_imu))
    assert np.any(quiet.error_sigmas("imu_noise"))
    p0 = dict(p, **{f"noise.{k}": 0.0 for k in QUIET_IMU})
    zero = oem.fit([segment(flight(41))], p0, truth(flight(41)))
    assert not np.any(zero.cov_imu) and zero.model_error.level == 0.0
    assert np.array_equal(zero.cov, oem.floored_covariance(zero.cov_coloured, zero.cov_cr))
    assert not np.any(quiet.error_sigmas("process_noise"))
    assert not any("process-noise share" in r for r in oem_verdict(quiet, p).reasons)
    dist = {s: p["process_noise." + s] for s in STATE_NAMES}
    turb = filter_then_fit([flight(41, disturbance=dist, disturbance_feedback=False)], p)
    me = turb.model_error
    assert 0.3 < me.level < 3.0 and me.significance > 10, (me.level, me.significance)
    assert np.all(turb.error_sigmas() >= turb.error_sigmas("process_noise") * (1 - 1e-9))
    v = oem_verdict(turb, p)
    assert any("process-noise share" in r for r in v.reasons), v.reasons
    quiet_imu = {f"noise.{k}": 1e-12 for k in QUIET_IMU}  # the IMU share off: the same
    assert filter_then_fit([flight(41)], params(**quiet_imu)).model_error.level == 0.0
