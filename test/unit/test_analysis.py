"""analysis: NEES / ANEES bands, convergence time, the posterior CRB recursion, the MC glue."""

import math

import numpy as np
import pytest
from scipy import stats

from flight_state_estimator.core import stats as cstats
from flight_state_estimator.core.estimator import KIND_ORDER
from flight_state_estimator.core.names import AUG_NAMES
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim


def test_nees_values_batch_and_not_positive_definite():
    P2 = np.diag([4.0, 0.25])
    assert cstats.nees(np.array([2.0, 0.5]), P2) == pytest.approx(2.0)
    C = np.array([[2.0, 1.0], [1.0, 2.0]])
    e = np.array([1.0, -1.0])
    assert cstats.nees(e, C) == pytest.approx(e @ np.linalg.solve(C, e))
    batch = cstats.nees(np.tile(e, (3, 4, 1)), np.broadcast_to(C, (3, 4, 2, 2)))
    assert batch.shape == (3, 4)
    np.testing.assert_allclose(batch, 2.0)
    assert math.isnan(cstats.nees(e, np.array([[1.0, 2.0], [2.0, 1.0]])))
    assert math.isnan(cstats.nees(np.array([np.nan, 0.0]), C))


def test_anees_band_is_the_chi_square_of_n_runs_times_dof():
    lo, hi = cstats.anees_band(1, 1)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 1))
    assert hi == pytest.approx(stats.chi2.ppf(0.975, 1))
    lo, hi = cstats.anees_band(24, 50)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 1200) / 1200)
    assert 0.9 < lo < 1.0 < hi < 1.1
    with pytest.raises(ValueError):
        cstats.anees_band(0, 5)


def test_anees_band_coverage_is_95_percent():
    """Consistent Gaussian errors: ANEES of N runs falls in the band ~95% of the time."""
    rng = np.random.default_rng(1)
    n, N, reps = 3, 20, 4000
    C = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, -0.3], [0.0, -0.3, 0.5]])
    L = np.linalg.cholesky(C)
    e = rng.standard_normal((reps, N, n)) @ L.T
    a = cstats.anees(np.moveaxis(cstats.nees(e, np.broadcast_to(C, (reps, N, n, n))), 1, 0), n)
    lo, hi = cstats.anees_band(n, N)
    cover = np.mean((a >= lo) & (a <= hi))
    assert abs(cover - 0.95) < 0.015


def test_time_averaged_anees_of_constant_errors_needs_the_one_epoch_band():
    """Constant errors (like instrument biases) repeated over K epochs: the band of N*K*dof
    samples is far too narrow; the one-epoch band keeps (at least) its coverage."""
    rng = np.random.default_rng(2)
    N, K, reps = 10, 50, 4000
    e = rng.standard_normal((reps, N))  # one constant error per run, 1 dof, sigma 1
    tavg = np.mean(np.repeat((e**2)[:, :, None], K, axis=2), axis=(1, 2))
    lo1, hi1 = cstats.anees_band(1, N)
    loK, hiK = cstats.anees_band(1, N * K)
    assert np.mean((tavg >= lo1) & (tavg <= hi1)) > 0.93
    assert np.mean((tavg >= loK) & (tavg <= hiK)) < 0.5


def test_nis_band():
    lo, hi = cstats.nis_band(300, 100)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 300) / 100)
    assert hi == pytest.approx(stats.chi2.ppf(0.975, 300) / 100)
    assert lo < 3.0 < hi


def test_convergence_time():
    t = np.arange(6.0)
    s = np.ones(6)
    assert an.convergence_time(t, np.zeros(6), s) == 0.0
    assert an.convergence_time(t, np.array([5, 3, 0.1, 3, 1, 1.0]), s) == 4.0
    assert math.isnan(an.convergence_time(t, np.array([0, 0, 0, 0, 0, 3.0]), s))
    assert math.isnan(an.convergence_time(t, np.array([0, 0, 0, 0, 0, np.nan]), s))
    # scalar sigma (settling to the final accuracy)
    assert an.convergence_time(t, np.array([5, 3, 1.5, 0.5, 0.2, 0.1]), 0.5, k=2.0) == 3.0


def test_crb_recursion_of_a_constant_is_information_addition():
    P0 = np.array([[4.0]])
    steps = [(np.eye(1), np.zeros((1, 1)), np.zeros(1))] * 10
    upd = [None] + [(np.ones((1, 1)), np.array([0.5]))] * 10
    Pn, rec = an.crb_recursion(P0, steps, upd, record=[0, 5, 10])
    assert Pn[0, 0] == pytest.approx(1.0 / (1.0 / 4.0 + 10 / 0.5))
    np.testing.assert_allclose(rec[:, 0], [4.0, 1 / (0.25 + 10.0), 1 / (0.25 + 20.0)])


def test_crb_recursion_equals_the_information_form():
    """J_{k+1} = (Q + A J_k^-1 A^T)^-1 + H^T R^-1 H (the brief's form) for an invertible Q."""
    rng = np.random.default_rng(3)
    n, m = 4, 2
    J = np.eye(n) / 2.0
    P0 = np.linalg.inv(J)
    steps, upd = [], [None]
    for _ in range(30):
        Am = np.eye(n) + 0.1 * rng.standard_normal((n, n))
        G = rng.standard_normal((n, n))
        q = rng.uniform(0.01, 0.1, n)
        H = rng.standard_normal((m, n))
        r = rng.uniform(0.1, 1.0, m)
        steps.append((Am, G, q))
        upd.append((H, r))
        Q = (G * q) @ G.T
        J = np.linalg.inv(Q + Am @ np.linalg.inv(J) @ Am.T) + H.T @ np.diag(1 / r) @ H
    Pn, _ = an.crb_recursion(P0, steps, upd)
    np.testing.assert_allclose(Pn, np.linalg.inv(J), rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def tiny_flight():
    prm = pr.defaults()
    cfg = an.sim_config(prm, seed=11, duration=8.0)
    res = sim.simulate_flight(cfg)
    return prm, res, an.samples_from_simulation(res)


def test_sim_config_draws_errors_from_the_filter_prior_and_matches_noise():
    prm = pr.defaults()
    cfgs = [an.sim_config(prm, seed=s, duration=5.0) for s in range(200)]
    for k in ("ax", "q", "V", "alpha"):
        assert cfgs[0].noise[k] == prm["noise." + k]
    for name in ("bias_q", "scale_az", "bias_V"):
        draws = np.array([c.errors[name] for c in cfgs])
        # sample std of 200 normal draws is within ~15% of sigma
        assert draws.std() == pytest.approx(prm["prior_sigma." + name], rel=0.15)
    assert an.sim_config(prm, 3, 5.0).errors == an.sim_config(prm, 3, 5.0).errors
    real = an.sim_config(prm, 3, 5.0, noise="simulator", errors="simulator")
    assert real.errors is None and real.noise == sim.NOISE_SIGMA


def test_samples_are_the_simulated_measurements_in_stamp_order(tiny_flight):
    _, res, samples = tiny_flight
    keys = [(round(s.stamp * 1e9), KIND_ORDER[s.kind]) for s in samples]
    assert keys == sorted(keys)
    imu = np.array([s.values for s in samples if s.kind == "imu"])
    np.testing.assert_allclose(imu, res.samples["imu"]["meas"], atol=1e-12)
    att = np.array([s.values[:2] for s in samples if s.kind == "attitude"])
    np.testing.assert_allclose(att, res.samples["attitude"]["meas"], atol=1e-9)
    air = np.array([s.values for s in samples if s.kind == "air_data"])
    np.testing.assert_allclose(air, res.samples["air_data"]["meas"], atol=1e-12)


def test_ekf_covariance_approaches_the_crb_when_its_linearization_is_at_the_truth(tiny_flight):
    """With no instrument errors and tiny noise the EKF linearizes (almost) on the truth,
    so its covariance must be the CRB recursion's: this checks the CRB's model, input,
    measurement schedule and timing against the estimator's."""
    prm, _, _ = tiny_flight
    cfg = an.sim_config(prm, seed=11, duration=8.0)
    cfg.errors = dict.fromkeys(cfg.errors, 0.0)
    cfg.noise = {k: 1e-3 * v for k, v in cfg.noise.items()}
    res = sim.simulate_flight(cfg)
    p = dict(prm, filter="ekf", adapt_noise=False)  # the CRB takes the configured R
    run = an.run_filter(res, p, record_every=1.0)
    assert run.idx[0] == 0
    crb = an.crb_along_truth(res, p, run.P[0], 0, run.idx.tolist())
    np.testing.assert_allclose(run.sigma, crb, rtol=0.02)
    # and the CRB says what the estimator tests say: bias_h stays at its prior
    i = AUG_NAMES.index("bias_h")
    assert crb[-1, i] == pytest.approx(prm["prior_sigma.bias_h"], rel=1e-3)
    assert crb[-1, AUG_NAMES.index("bias_q")] < 0.1 * prm["prior_sigma.bias_q"]


def test_a_filter_linearized_about_the_truth_has_the_crb_as_its_covariance(tiny_flight):
    """With prior-size instrument errors and full noise, the EKF linearized about the true
    trajectory (truth_reference) must have the CRB along the truth as its covariance (both
    take every Jacobian at the truth; the CRB with noise-free inputs), while the ordinary
    EKF, linearized about its estimate, does not."""
    prm, res, samples = tiny_flight
    p = dict(prm, filter="ekf", adapt_noise=False)  # the CRB takes the configured R
    ref = an.truth_reference(res)
    np.testing.assert_array_equal(ref.z, an.true_augmented(res))
    run = an.run_filter(res, p, samples, record_every=1.0, reference=ref)
    crb = an.crb_along_truth(res, p, run.P[0], int(run.idx[0]), run.idx.tolist())
    np.testing.assert_allclose(run.sigma, crb, rtol=0.01)  # measured: 0.0024
    plain = an.run_filter(res, p, samples, record_every=1.0)
    assert np.max(np.abs(plain.sigma[-1] / crb[-1] - 1.0)) > 0.1  # measured: 0.30
    with pytest.raises(ValueError, match="exclude"):
        an.run_filter(res, dict(p, relinearize=True), samples, reference=ref)


def test_run_filter_records_final_estimate_and_errors(tiny_flight):
    prm, res, samples = tiny_flight
    run = an.run_filter(res, dict(prm, filter="joint_ud"), samples, record_every=2.0)
    n = res.t_imu.size
    assert run.idx[-1] == n - 1
    assert list(run.idx[:-1]) == list(range(0, n - 1, 400))
    truth = an.true_augmented(res, run.idx)
    np.testing.assert_allclose(run.err, an.wrap_error(run.z - truth))
    assert run.n_steps == n and run.wall_s > 0
    assert set(run.nis) == {"air_data", "altitude", "attitude"}
